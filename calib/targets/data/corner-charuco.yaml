# The default target: three perpendicular 50 x 50 cm faces meeting at the origin of the target
# frame (the planes x = 0, y = 0 and z = 0, sheets spanning [0, 0.5] m, seen from the positive
# octant), as Puig et al.'s three-plane target. Each face is a 9 x 9 ChArUco board (8 x 8 = 64 inner
# corners) with its own marker ids, so one face alone identifies itself and there is no
# 180-degree ambiguity. Corner ids: x0 0..63, y0 64..127, z0 128..191 (row-major per face).
# (9 x 9 rather than 7 x 7: on rendered catadioptric images of 800-1000 px it gives about 1.8x the
# corners and brings the median ray-angle error of a 3-image calibration from about 0.02-0.04
# down to about 0.015 degrees, with every marker still detected.)
name: corner-charuco
description: three-face corner, 9x9 ChArUco per face, 50 mm squares, 36 mm DICT_4X4_250 markers
faces:
  - label: x0
    type: charuco
    squares: [9, 9]
    square: 0.05
    marker: 0.036
    dictionary: DICT_4X4_250
    first_marker_id: 0
    margin: 0.025
    target_from_face:          # face x -> +y, face y (down) -> -z, into the board -> -x
      R: [[0, 0, -1], [1, 0, 0], [0, -1, 0]]
      t: [0.0, 0.025, 0.475]
  - label: y0
    type: charuco
    squares: [9, 9]
    square: 0.05
    marker: 0.036
    dictionary: DICT_4X4_250
    first_marker_id: 40
    margin: 0.025
    target_from_face:          # face x -> -x, face y -> -z, into the board -> -y
      R: [[-1, 0, 0], [0, 0, -1], [0, -1, 0]]
      t: [0.475, 0.0, 0.475]
  - label: z0
    type: charuco
    squares: [9, 9]
    square: 0.05
    marker: 0.036
    dictionary: DICT_4X4_250
    first_marker_id: 80
    margin: 0.025
    target_from_face:          # face x -> +x, face y -> -y, into the board -> -z
      R: [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
      t: [0.025, 0.475, 0.0]

# The default target: three perpendicular 50 x 50 cm faces meeting at the origin of the target
# frame (the planes x = 0, y = 0 and z = 0, sheets spanning [0, 0.5] m, seen from the positive
# octant), as the seed's three-plane target. Each face is a 7 x 7 ChArUco board (6 x 6 = 36 inner
# corners) with its own marker ids, so one face alone identifies itself and there is no
# 180-degree ambiguity. Corner ids: x0 0..35, y0 36..71, z0 72..107 (row-major per face).
name: corner-charuco
description: three-face corner, 7x7 ChArUco per face, 65 mm squares, 45 mm DICT_4X4_250 markers
faces:
  - label: x0
    type: charuco
    squares: [7, 7]
    square: 0.065
    marker: 0.045
    dictionary: DICT_4X4_250
    first_marker_id: 0
    margin: 0.0225
    target_from_face:          # face x -> +y, face y (down) -> -z, into the board -> -x
      R: [[0, 0, -1], [1, 0, 0], [0, -1, 0]]
      t: [0.0, 0.0225, 0.4775]
  - label: y0
    type: charuco
    squares: [7, 7]
    square: 0.065
    marker: 0.045
    dictionary: DICT_4X4_250
    first_marker_id: 24
    margin: 0.0225
    target_from_face:          # face x -> -x, face y -> -z, into the board -> -y
      R: [[-1, 0, 0], [0, 0, -1], [0, -1, 0]]
      t: [0.4775, 0.0, 0.4775]
  - label: z0
    type: charuco
    squares: [7, 7]
    square: 0.065
    marker: 0.045
    dictionary: DICT_4X4_250
    first_marker_id: 48
    margin: 0.0225
    target_from_face:          # face x -> +x, face y -> -y, into the board -> -z
      R: [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
      t: [0.0225, 0.4775, 0.0]

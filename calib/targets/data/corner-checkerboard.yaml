# The three-face corner of corner-charuco with plain checkerboards (45 mm squares, 20 mm white
# margin). The faces have different numbers of inner corners (9x8, 8x7, 7x6) so that a detected
# board tells which face it is, and each has one odd and one even number of squares so that the
# 180-degree corner-ordering ambiguity is resolved by the square colours (calib.detect).
# Sheets lie against the corner's edges in the planes x = 0, y = 0, z = 0 (seen from the positive
# octant). Corner ids: x0 0..71, y0 72..127, z0 128..169.
name: corner-checkerboard
description: three-face corner, checkerboards 9x8 / 8x7 / 7x6 inner corners, 45 mm squares
faces:
  - label: x0
    type: checkerboard
    corners: [9, 8]
    square: 0.045
    margin: 0.02
    target_from_face:
      R: [[0, 0, -1], [1, 0, 0], [0, -1, 0]]
      t: [0.0, 0.02, 0.425]
  - label: y0
    type: checkerboard
    corners: [8, 7]
    square: 0.045
    margin: 0.02
    target_from_face:
      R: [[-1, 0, 0], [0, 0, -1], [0, -1, 0]]
      t: [0.425, 0.0, 0.38]
  - label: z0
    type: checkerboard
    corners: [7, 6]
    square: 0.045
    margin: 0.02
    target_from_face:
      R: [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
      t: [0.02, 0.335, 0.0]

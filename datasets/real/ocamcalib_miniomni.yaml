name: ocamcalib_miniomni
folder: ocamcalib_miniomni
camera:
  kind: catadioptric
  description: small catadioptric camera
images:
  count: 15
  format: JPG
  width: 752
  height: 480
board: checkerboard:11x7:0.03
board_note: square size unknown
scene: moving camera, static room
source: urbste/ImprovedOcamCalib @ b1efd67 (OCamCalib v3.0 sample data)
licence: not stated
good_for:
- calibration from the room's board
- multi-view reconstruction of a moving camera

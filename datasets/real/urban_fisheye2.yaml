name: urban_fisheye2
folder: urban_fisheye2
camera:
  kind: fisheye
  description: fisheye
images:
  count: 16
  format: JPG
  width: 748
  height: 480
board: checkerboard:8x6:0.03
board_note: square size uncertain; 15 unique images
scene: moving camera, static room
source: urbste/ImprovedOcamCalib @ b1efd67
licence: not stated
good_for:
- multi-view reconstruction of a moving fisheye

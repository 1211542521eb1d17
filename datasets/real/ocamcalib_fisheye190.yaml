name: ocamcalib_fisheye190
folder: ocamcalib_fisheye190
camera:
  kind: fisheye
  description: 190 degree fisheye
images:
  count: 8
  format: JPG
  width: 752
  height: 480
board: checkerboard:7x6:0.03
scene: moving board
source: urbste/ImprovedOcamCalib @ b1efd67 (OCamCalib v3.0 sample data)
licence: not stated
good_for:
- calibration of a fisheye wider than 180 degrees (rays with z < 0)

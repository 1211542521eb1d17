name: ocamcalib_vmr
folder: ocamcalib_vmr
camera:
  kind: catadioptric
  description: catadioptric camera
images:
  count: 10
  format: JPG
  width: 1024
  height: 768
board: checkerboard:7x6:0.03
scene: moving board
source: urbste/ImprovedOcamCalib @ b1efd67 (OCamCalib v3.0 sample data)
licence: not stated
good_for:
- calibration
- checkerboard detection in a mirror

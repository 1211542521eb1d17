name: ocamcalib_ladybug
folder: ocamcalib_ladybug
camera:
  kind: fisheye
  description: one wide-angle Ladybug head
images:
  count: 9
  format: JPG
  width: 1024
  height: 768
board: checkerboard:8x5:0.03
scene: moving board
source: urbste/ImprovedOcamCalib @ b1efd67; JarnoRalli/python_camera_library @ 8e48406
licence: BSD-3-Clause (python_camera_library); not stated in ImprovedOcamCalib
good_for:
- calibration of a wide-angle lens with radial-tangential distortion

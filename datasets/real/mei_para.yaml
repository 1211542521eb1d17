name: mei_para
folder: mei_para
camera:
  kind: catadioptric
  description: parabolic mirror (para-catadioptric)
images:
  count: 10
  format: PGM
  width: 1280
  height: 1024
board: checkerboard:8x6:0.042
scene: static camera, moving board
source: xmba15/omnidirectional_camera @ 5c30016 (data from C. Mei's toolbox)
licence: not stated
good_for:
- calibration of a para-catadioptric camera
- comparison with cv2.omnidir

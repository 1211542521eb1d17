name: opencv_omnidir_cata
folder: opencv_omnidir_cata
camera:
  kind: catadioptric
  description: convex mirror
images:
  count: 18
  format: JPG
  width: 1280
  height: 960
board: checkerboard:9x6:0.03
board_note: 'square size unknown: 0.03 m only scales the board poses'
scene: static camera, moving board
source: jiuerbujie/omnidirectional_calibration @ 428436f
licence: not stated (OpenCV code headers)
good_for:
- calibration
- comparison with cv2.omnidir

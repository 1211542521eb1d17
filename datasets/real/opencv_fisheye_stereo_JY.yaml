name: opencv_fisheye_stereo_JY
folder: opencv_fisheye_stereo_JY
subfolders:
- left
- right
camera:
  kind: fisheye
  description: fisheye stereo rig (two cameras)
images:
  count: 68
  format: JPG
  width: 1280
  height: 800
board: checkerboard:8x6:0.0244
scene: static rig, moving board (34 left/right pairs)
source: jiuerbujie/omnidirectional_calibration @ 428436f
licence: not stated (OpenCV test data)
good_for:
- calibration of each camera
- 'stereo rig: baseline, board size and right angles'
- an axial camera (the two cameras seen as one)

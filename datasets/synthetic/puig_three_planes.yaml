name: puig_three_planes
kind: three-plane calibration target
description: 'Puig et al. 2011, Sect. 6.1: three perpendicular 50 cm faces, 11x11
  points at 5 cm, a hyper-catadioptric camera (xi 0.96, f 360, 1000x1000) 45 cm from
  the corner on the diagonal'
builder: calib.sim.three_planes.puig_setup
parameters:
  xi: 0.96
  f: 360.0
  distance: 0.45
  noise_px: 1.0
  n_images: 1
  size: 1000

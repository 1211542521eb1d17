name: random_multi_view
kind: multi-view scene
description: points in a shell 2-8 m around the cameras (all around, so that many
  rays have z < 0), five cameras, xi 0.9, f 300, 1000x1000
builder: omnisfm.sim.scenes.random_scene
parameters:
  n_points: 500
  n_images: 5
  near: 2.0

name: puig_two_view_target
kind: two-view reconstruction of a three-plane target
description: 'Puig et al. 2011, Sect. 6.3: a three-plane target with faces at 90.06,
  89.60 and 90.54 degrees, two views 15 cm apart at 40 cm'
builder: omnisfm.sim.target_views.puig_sfm_target
parameters:
  distance: 0.4
  baseline: 0.15

"""Simulation: the three-plane target of Puig et al. 2011 (Sect. 5) with exact
correspondences, a renderer of targets through the sphere model, and rendered sequences of a
textured room with their true poses."""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "three_planes": "calib.sim.three_planes",
    "render": "calib.sim.render",
    "textured_scene": "calib.sim.textured_scene",
    "puig_setup": "calib.sim.three_planes",
    "look_at": "calib.sim.three_planes",
})

"""Simulation: the three-plane target of Puig et al. 2011 (Sect. 5) with exact
correspondences, and a renderer of targets through the sphere model."""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "three_planes": "calib.sim.three_planes",
    "render": "calib.sim.render",
    "puig_setup": "calib.sim.three_planes",
    "look_at": "calib.sim.three_planes",
})

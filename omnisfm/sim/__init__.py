"""Multi-view simulation: random scenes seen by sphere cameras, and the two-view
three-plane target of Puig et al. 2011, Sect. 6.3."""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "scenes": "omnisfm.sim.scenes",
    "target_views": "omnisfm.sim.target_views",
    "Scene": "omnisfm.sim.scenes",
    "random_scene": "omnisfm.sim.scenes",
})

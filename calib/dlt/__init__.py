"""Linear initialisation: lifted coordinates, the lifted DLT of Puig et al. 2011 (the
6x10 projection matrix and its closed-form decomposition), the pinhole DLT for xi = 0 and the
planar-board initialisation."""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "lifted": "calib.dlt.lifted",
    "lifted_dlt": "calib.dlt.lifted_dlt",
    "pinhole": "calib.dlt.pinhole",
    "planar": "calib.dlt.planar",
    "estimate_pcata": "calib.dlt.lifted_dlt",
    "decompose_pcata": "calib.dlt.lifted_dlt",
    "DegenerateTargetError": "calib.errors",
})

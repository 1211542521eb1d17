"""Visualisation: rerun recordings of every stage, and calibration report figures. It
reads results; no computation imports it."""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "log": "omnisfm.viz.log",
    "report": "omnisfm.viz.report",
    "recording": "omnisfm.viz.log",
})

"""Calibration targets: definitions (YAML files, inline specs, shipped targets in
data/) and printable boards."""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "definitions": "calib.targets.definitions",
    "Target": "calib.targets.definitions",
    "Face": "calib.targets.definitions",
    "load_target": "calib.targets.definitions",
    "shipped_targets": "calib.targets.definitions",
    "DEFAULT_TARGET": "calib.targets.definitions",
    "render_printable": "calib.targets.definitions",
})

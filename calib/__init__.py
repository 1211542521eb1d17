"""Camera models and calibration for omnidirectional cameras.

The sphere camera model, the lifted-coordinates DLT of Puig et al. 2011 and its maximum-likelihood
refinement, calibration targets and their detection in images, simulation, and generic ray-based
calibration (Ramalingam and Sturm 2017). ``calib`` never imports ``omnisfm``.
"""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "calibrate": "calib.calibrate",
    "image_calibration": "calib.image_calibration",
    "camera": "calib.camera",
    "dlt": "calib.dlt",
    "io": "calib.io",
    "targets": "calib.targets",
    "detect": "calib.detect",
    "sim": "calib.sim",
    "optim": "calib.optim",
    "errors": "calib.errors",
    "SphereCamera": "calib.camera.sphere",
    "InputError": "calib.errors",
    "load_target": "calib.targets.definitions",
    "read_calibration": "calib.io.calibration",
    "write_calibration": "calib.io.calibration",
    "read_correspondences": "calib.io.correspondences:read_csv",
})

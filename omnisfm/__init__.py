"""Structure from motion for calibrated omnidirectional cameras, on unit rays.

Geometry on rays, incremental reconstruction, joint refinement in a GTSAM factor graph, plane
measurement, rerun visualisation and the ``omnisfm`` command. The pipeline
(:mod:`omnisfm.sfm.pipeline`) chains the stages.
"""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "geometry": "omnisfm.geometry",
    "io": "omnisfm.io",
    "bundle": "omnisfm.bundle",
    "measure": "omnisfm.measure",
    "sfm": "omnisfm.sfm",
    "sim": "omnisfm.sim",
    "viz": "omnisfm.viz",
    "demo": "omnisfm.demo",
    "cli": "omnisfm.cli",
    "PipelineOptions": "omnisfm.sfm.pipeline",
    "PipelineInputs": "omnisfm.sfm.pipeline",
    "MaskMode": "omnisfm.sfm.pipeline",
    "run_pipeline": "omnisfm.sfm.pipeline:run",
    "Reconstruction": "omnisfm.io.reconstruction",
    "read_reconstruction": "omnisfm.io.reconstruction:read",
    "write_reconstruction": "omnisfm.io.reconstruction:write",
})

"""Reconstruction files: the reconstruction folder and the COLMAP export."""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "reconstruction": "omnisfm.io.reconstruction",
    "colmap": "omnisfm.io.colmap",
    "Reconstruction": "omnisfm.io.reconstruction",
    "ImagePose": "omnisfm.io.reconstruction",
    "Rig": "omnisfm.io.reconstruction",
    "RigCamera": "omnisfm.io.reconstruction",
    "Frame": "omnisfm.io.reconstruction",
})

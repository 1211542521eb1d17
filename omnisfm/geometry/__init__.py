"""Geometry on unit rays: RANSAC, relative pose (essential matrix), absolute pose
(P3P), triangulation, similarity alignment."""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "ransac": "omnisfm.geometry.ransac",
    "relative_pose": "omnisfm.geometry.relative_pose",
    "absolute_pose": "omnisfm.geometry.absolute_pose",
    "triangulation": "omnisfm.geometry.triangulation",
    "similarity": "omnisfm.geometry.similarity",
    "equirect": "omnisfm.geometry.equirect",
    "estimate_relative_pose": "omnisfm.geometry.relative_pose",
    "estimate_absolute_pose": "omnisfm.geometry.absolute_pose",
    "triangulate": "omnisfm.geometry.triangulation",
    "similarity_align": "omnisfm.geometry.similarity",
})

"""Bundle adjustment of sphere-model cameras, poses and points in a GTSAM factor graph.

`run(BundleOptions(...), BundleProblem(...)) -> BundleResult` refines free intrinsics, poses
(cam_from_world) and points (world, metres) from pixel observations, with robust losses, outlier
rounds, gauge handling and covariances.

Modules: adjust (`run`, `run_local`: only some images free), problem (options, problem, result, enums), factor (the GTSAM sphere factor
and the one Pose3 world_from_cam <-> cam_from_world conversion), graph (one round's factor graph and
its gauge), schur (normal equations with the points eliminated), banded (the reduced camera system
in bordered band storage), kernels (the compiled kernels, omnisfm/bundle/_kernels.c), optimise
(Levenberg-Marquardt over the graph), determinability (undetermined points and intrinsics),
covariance, rig (cam_from_rig variables).
"""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "adjust": "omnisfm.bundle.adjust",
    "factor": "omnisfm.bundle.factor",
    "run": "omnisfm.bundle.adjust",
    "run_local": "omnisfm.bundle.adjust",
    "BundleOptions": "omnisfm.bundle.problem",
    "BundleProblem": "omnisfm.bundle.problem",
    "BundleResult": "omnisfm.bundle.problem",
    "Loss": "omnisfm.bundle.problem",
    "Optimizer": "omnisfm.bundle.problem",
    "LinearSolver": "omnisfm.bundle.problem",
    "ScaleGauge": "omnisfm.bundle.problem",
    "DEFAULT_FREE_INTRINSICS": "omnisfm.bundle.problem",
    "pose3_from_cam_from_world": "omnisfm.bundle.factor",
    "cam_from_world_from_pose3": "omnisfm.bundle.factor",
})

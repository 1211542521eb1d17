"""The compiled kernels of the bundle adjustment (omnisfm/bundle/_kernels.c, plain C built at
install): the observations' residuals and Jacobians and the reduced camera system in band storage.

Imported through here so that a missing build gives one message saying how to build it."""
try:
    from omnisfm.bundle._kernels import (MAX_BORDER_BLOCKS, MAX_POSE_BLOCKS, back_substitute, camera_hessian,
                                         point_blocks, pose_pairs, project_observations, retract_poses, schur,
                                         whiten_rows)
except ImportError as exc:  # pragma: no cover - depends on the installation
    raise ImportError("omnisfm.bundle._kernels is not built (the bundle adjustment's C kernels): install with "
                      "`python3 -m pip install -e .`, which needs a C compiler and the Python headers") from exc

__all__ = ["MAX_BORDER_BLOCKS", "MAX_POSE_BLOCKS", "back_substitute", "camera_hessian", "point_blocks", "pose_pairs",
           "project_observations", "retract_poses", "schur", "whiten_rows"]

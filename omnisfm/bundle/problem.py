"""The bundle adjustment's inputs and outputs: problem, options, result and their enums.

A `BundleProblem` holds cameras (sphere model, calib.camera.sphere), poses cam_from_world
(x_cam = R X_world + t, metres), points in the world frame (metres) and pixel observations;
`BundleOptions` says what is free, the gauge, the noise and robust loss, and how to solve;
`BundleResult` is what omnisfm.bundle.adjust.run returns.
"""
from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from calib.camera.sphere import INTRINSIC_NAMES, SphereCamera
from calib.io.calibration import IntrinsicsCovariance
from calib.optim.robust import Loss  # one robust-loss enum for calibration and refinement

__all__ = [
    "DEFAULT_FREE_INTRINSICS",
    "Loss",
    "Optimizer",
    "LinearSolver",
    "ScaleGauge",
    "BundleOptions",
    "BundleProblem",
    "BundleResult",
    "check_options",
]

DEFAULT_FREE_INTRINSICS = ("xi", "fx", "fy", "cx", "cy")


class Optimizer(enum.Enum):
    #: Levenberg-Marquardt of calib.optim.lm over the graph and its Values; the linear system is
    #: solved as `BundleOptions.linear_solver` says (every Values the callbacks see is Python-owned, so
    #: pybind11 passes it by reference).
    LM = "lm"
    #: gtsam.LevenbergMarquardtOptimizer with .iterate() called in a loop. pybind11 COPIES the
    #: optimiser's internal Values for every Python callback (O(variables) per factor call), so
    #: it is only practical for small problems. Use diagonal_damping=False with it: GTSAM's
    #: diagonal damping includes the stiff scale-gauge prior and then converges very slowly.
    GTSAM_LM = "gtsam_lm"


class LinearSolver(enum.Enum):
    """How Optimizer.LM solves the damped normal equations of the graph (omnisfm.bundle.optimise)."""

    #: points eliminated in closed form (numpy, batched 3x3 blocks), reduced camera system by Cholesky
    SCHUR = "schur"
    #: graph.linearize() through the factor callbacks and GaussianFactorGraph.optimize()
    GTSAM = "gtsam"


class ScaleGauge(enum.Enum):
    CAMERA_DISTANCE = "camera_distance"  # |C_scale_image - C_fixed_image|
    POINT_DISTANCE = "point_distance"  # |X_a - X_b| for scale_points = (a, b)


@dataclass(frozen=True, kw_only=True)
class BundleOptions:
    """Options of `run`.

    free_intrinsics: names from INTRINSIC_NAMES refined for every camera; the others are held.
    intrinsics_priors: {camera index: calib.io.calibration.IntrinsicsCovariance} a Gaussian prior
        N(values, matrix) on the camera's free intrinsics, full covariance (omnisfm.bundle.graph),
        e.g. the calibration's; parameters of the prior that are held stay at their initial values.
    pixel_sigma: observation noise (pixels) assumed a priori; loss, loss_scale_px: robust loss
        and its scale, applied per observation (IRLS weights inside the point factors).
    sigma_known: pixel_sigma is the true noise: the covariances are those of pixel_sigma.
        Otherwise (default) the a-posteriori variance factor sigma0^2 = 2 F_obs / r (F_obs the
        observations' cost in units of pixel_sigma, r their redundancy, omnisfm.bundle.covariance)
        scales the covariances, and with intrinsics priors `run` refines again with pixel_sigma
        sigma0 (at most sigma_rounds times, until sigma0 is within sigma_tolerance of 1) so that
        the data and the prior are weighted as the estimated noise says.
    optimizer, linear_solver: see omnisfm.bundle.optimise.
    max_iterations, relative_tolerance: stop when (F_prev - F) / F_prev < relative_tolerance.
    outlier_threshold_px: after convergence drop observations with |r_k| above it and refine again
        (outlier_rounds times at most); None disables. It is set for the a-priori pixel_sigma and,
        with outlier_follows_sigma and the noise not known, follows the estimated noise (scaled
        by sigma0 with pixel_sigma, see adjust.run).
    detect_undetermined: hold intrinsics whose information, after marginalising poses, points and
        the intrinsics kept free, is below undetermined_tolerance times their information with
        everything else known (pivoted Cholesky of the normalised marginal information).
    point_condition_tolerance: a free point whose 3x3 information has min/max eigenvalue ratio below
        it (or with fewer than 2 valid observations) is undetermined: its observations are left out
        and the point keeps its initial value. More than max_undetermined_point_fraction such
        points: the problem is reported degenerate (success=False).
    """

    free_intrinsics: tuple[str, ...] = DEFAULT_FREE_INTRINSICS
    fixed_points: bool = False
    fixed_image: int = 0
    scale_gauge: ScaleGauge = ScaleGauge.CAMERA_DISTANCE
    scale_image: int | None = None  # None: the image whose centre is farthest from fixed_image's
    scale_points: tuple[int, int] | None = None
    scale_distance: float | None = None  # None: the initial distance
    scale_sigma: float = 1e-6  # relative to the distance
    intrinsics_priors: Mapping[int, IntrinsicsCovariance] = field(default_factory=dict)
    pixel_sigma: float = 1.0
    sigma_known: bool = False
    sigma_rounds: int = 2
    sigma_tolerance: float = 0.05
    loss: Loss = Loss.LINEAR
    loss_scale_px: float = 1.0
    optimizer: Optimizer = Optimizer.LM
    linear_solver: LinearSolver = LinearSolver.SCHUR
    max_iterations: int = 100
    relative_tolerance: float = 1e-10
    diagonal_damping: bool = True
    lambda_initial: float = 1e-5
    outlier_threshold_px: float | None = None
    outlier_follows_sigma: bool = True
    outlier_rounds: int = 1
    detect_undetermined: bool = True
    undetermined_tolerance: float = 1e-6
    point_condition_tolerance: float = 1e-10
    max_undetermined_point_fraction: float = 0.5
    compute_covariances: bool = True
    point_covariances: bool = True
    joint_point_covariance: bool = False  # BundleResult.joint_point_covariance (omnisfm.bundle.covariance)


def _as_int_vector(a, name: str) -> np.ndarray:
    arr = np.asarray(a)
    if arr.ndim != 1 or (arr.size and not np.issubdtype(arr.dtype, np.integer)):
        raise ValueError(f"{name} must be a 1-D integer array, got shape {arr.shape} dtype {arr.dtype}")
    return arr.astype(int)


@dataclass(frozen=True)
class BundleProblem:
    """Cameras, poses (cam_from_world), points (world, metres) and observations (pixels).

    cameras: list of SphereCamera (n_cameras); poses: list of (R (3,3), t (3,)) per image;
    image_camera (n_images,) int; points_in_world (P, 3); obs_image, obs_point (M,) int;
    obs_pixels (M, 2).
    """

    cameras: list
    poses: list
    image_camera: np.ndarray
    points_in_world: np.ndarray
    obs_image: np.ndarray
    obs_point: np.ndarray
    obs_pixels: np.ndarray

    def __post_init__(self):
        cams = list(self.cameras)
        if not cams or not all(isinstance(c, SphereCamera) for c in cams):
            raise ValueError(f"cameras must be a non-empty list of SphereCamera, got {type(self.cameras)}")
        poses = []
        for i, pose in enumerate(self.poses):
            R, t = pose
            R = np.asarray(R, dtype=float)
            t = np.asarray(t, dtype=float)
            if R.shape != (3, 3) or t.shape not in ((3,), (3, 1)):
                raise ValueError(f"pose {i} must be (R (3, 3), t (3,)), got {R.shape} and {t.shape}")
            poses.append((R, t.reshape(3)))
        n_images = len(poses)
        image_camera = _as_int_vector(self.image_camera, "image_camera")
        if image_camera.shape != (n_images,):
            raise ValueError(f"image_camera must have shape ({n_images},), got {image_camera.shape}")
        if n_images and (image_camera.min() < 0 or image_camera.max() >= len(cams)):
            raise ValueError(f"image_camera must index {len(cams)} cameras")
        X = np.asarray(self.points_in_world, dtype=float)
        if X.ndim != 2 or X.shape[1] != 3:
            raise ValueError(f"points_in_world must have shape (P, 3), got {X.shape}")
        oi = _as_int_vector(self.obs_image, "obs_image")
        op = _as_int_vector(self.obs_point, "obs_point")
        uv = np.asarray(self.obs_pixels, dtype=float)
        if op.shape != oi.shape or uv.shape != (len(oi), 2):
            raise ValueError(f"obs_image (M,), obs_point (M,), obs_pixels (M, 2) disagree: "
                             f"{oi.shape}, {op.shape}, {uv.shape}")
        if len(oi) and (oi.min() < 0 or oi.max() >= n_images or op.min() < 0 or op.max() >= len(X)):
            raise ValueError(f"observations index {n_images} images and {len(X)} points; got image "
                             f"range [{oi.min()}, {oi.max()}], point range [{op.min()}, {op.max()}]")
        for name, val in (("cameras", cams), ("poses", poses), ("image_camera", image_camera),
                          ("points_in_world", X), ("obs_image", oi), ("obs_point", op), ("obs_pixels", uv)):
            object.__setattr__(self, name, val)

    @property
    def n_images(self) -> int:
        return len(self.poses)


@dataclass(frozen=True)
class BundleResult:
    """Outcome of `run`. Costs are GTSAM graph errors (omnisfm.bundle.adjust); RMS over the
    observations used in the last round, sqrt(mean |r_k|^2) in pixels. residuals (M, 2) are for
    every input observation at the refined state (NaN where not projectable); used (M,) marks
    those in the final refinement. cost_history holds one tuple of costs per round (initial cost
    first). fixed_intrinsics[c]: names held for camera c because the data cannot determine them.
    With compute_covariances, the covariances are None when the reduced system at the optimum is
    not positive definite (the refinement still succeeds; a warning and the message say so)."""

    success: bool
    message: str
    cameras: list
    poses: list
    points_in_world: np.ndarray
    cost_history: tuple
    initial_cost: float
    final_cost: float
    initial_rms_px: float
    final_rms_px: float
    residuals: np.ndarray
    used: np.ndarray
    intrinsics_covariances: list | None
    pose_covariances: np.ndarray | None
    point_covariances: np.ndarray | None
    warnings: tuple
    n_outliers_removed: int
    fixed_intrinsics: tuple
    iterations: int
    time_s: float
    #: a-posteriori variance factor sqrt(2 F_obs / r) (pixel_sigma units; sigma0 * pixel_sigma is
    #: the estimated pixel noise) and the observations' redundancy r (omnisfm.bundle.covariance)
    sigma0: float = float("nan")
    redundancy: float = float("nan")
    pixel_sigma: float = float("nan")  # the pixel_sigma of the final refinement
    covariance_scale: float = 1.0  # the factor applied to the covariances (sigma0^2, or 1 when known)
    joint_point_covariance: object = None  # covariance.JointPointCovariance with options.joint_point_covariance
    #: the refined extra variables of the constraints (gtsam.Values, e.g. the cam_from_rig of
    #: omnisfm.bundle.rig.RigConstraints; None without them)
    constraint_values: object = None


def check_options(options: BundleOptions, problem: BundleProblem) -> None:
    """Raise ValueError naming the option that does not fit the problem."""
    bad = [n for n in options.free_intrinsics if n not in INTRINSIC_NAMES]
    if bad:
        raise ValueError(f"unknown intrinsic names {bad}; choose from {INTRINSIC_NAMES}")
    for c, prior in options.intrinsics_priors.items():
        if not 0 <= int(c) < len(problem.cameras):
            raise ValueError(f"intrinsics_priors: camera {c} out of range for {len(problem.cameras)} cameras")
        names = tuple(getattr(prior, "names", ()))
        mat = np.asarray(getattr(prior, "matrix", np.zeros(0)), float)
        if any(n not in INTRINSIC_NAMES for n in names) or mat.shape != (len(names),) * 2 or \
                np.shape(getattr(prior, "values", None)) != (len(names),):
            raise ValueError(f"intrinsics_priors[{c}] must be an IntrinsicsCovariance over intrinsic names")
    if not 0 <= options.fixed_image < problem.n_images:
        raise ValueError(f"fixed_image {options.fixed_image} out of range for {problem.n_images} images")
    if options.pixel_sigma <= 0 or options.loss_scale_px <= 0 or options.scale_sigma <= 0:
        raise ValueError("pixel_sigma, loss_scale_px and scale_sigma must be positive")
    if options.scale_gauge is ScaleGauge.POINT_DISTANCE and not options.fixed_points:
        sp_ = options.scale_points
        if sp_ is None or len(sp_) != 2 or sp_[0] == sp_[1] or not all(
                0 <= int(q) < len(problem.points_in_world) for q in sp_):
            raise ValueError(f"ScaleGauge.POINT_DISTANCE needs scale_points = (a, b), two distinct "
                             f"point indices below {len(problem.points_in_world)}, got {sp_}")

"""Bundle adjustment of sphere-model cameras, poses and points in a GTSAM factor graph.

Model and cost
--------------
Observation k sees world point X_j (metres) in image i taken by camera c = image_camera[i]:

    r_k = project_in_cam(theta_c, R_i X_j + t_i) - u_k                  (pixels, (2,))

with (R_i, t_i) cam_from_world and theta_c the 12 intrinsics (calib.camera.INTRINSIC_NAMES).
The cost minimised (GTSAM's graph error) is

    F = sum_k rho(|r_k| / sigma_px) + 1/2 sum_priors |e / sigma|^2,

rho(s) = s^2 / 2 without a robust loss (so F = 1/2 sum |r_k / sigma_px|^2), Huber or Cauchy
(gtsam.noiseModel.mEstimator, scale given in pixels) otherwise.

Gauge
-----
With free points the problem is defined up to a similarity. The pose of `fixed_image` is held
constant (it is not a variable, so the gauge is exact) and the scale by a distance prior of
relative sigma `scale_sigma`: either the distance between the camera centres of `fixed_image` and
`scale_image` or between two points, kept at its initial value unless `scale_distance` is given.
With `fixed_points=True` (a calibration target) the points are constants and every pose is free.

Variables (see omnisfm.sphere_factor): Pose3 world_from_cam of every free image (key x<i>),
Point3 world of every free point (l<j>), and per camera a Vector of its free intrinsics only
(k<c>), in INTRINSIC_NAMES order.

Solving
-------
The model is one GTSAM NonlinearFactorGraph per round: one sphere factor per point covering all its
observations (omnisfm.sphere_factor; sigma and the robust loss are applied PER OBSERVATION inside
the factor, IRLS rows whitened by sqrt(w_k) when linearising, sum_k rho(e_k) as the error), the
scale-gauge factor and the intrinsics priors, over a gtsam.Values. Optimizer.LM is
Levenberg-Marquardt over that graph and those Values: the cost of a candidate is the graph error,
the step is the damped Gauss-Newton step of the graph's linearisation (GTSAM's IRLS whitening),
and candidates are Values.retract(delta). How the linear system is solved is `linear_solver`:

- LinearSolver.SCHUR (default): the observation factors' linearisation is taken from the one
  vectorised pass that also serves their callbacks (the same rows and Jacobians; no callback is
  made), the points are eliminated in closed form (3x3 blocks, batched in numpy; the elimination
  GTSAM does with the points ordered first), the reduced camera system (poses, intrinsics, and any
  point used by the gauge factor) gets the gauge and prior factors from GTSAM's own linearize() and
  is solved by dense Cholesky; the points are back-substituted. The cost is the same vectorised
  pass plus GTSAM's error() of the gauge and prior factors (equal to graph.error(), tested).
- LinearSolver.GTSAM: graph.linearize() through the factor callbacks, damping as JacobianFactors,
  GaussianFactorGraph.optimize() (multifrontal, points first) and graph.error(). Same steps, about
  10x slower; kept as the reference.

Optimizer.GTSAM_LM runs gtsam.LevenbergMarquardtOptimizer on the same graph.

Uncertainty (Gauss-Newton approximation at the optimum, relative to the gauge)
-----------
The information matrix of the graph's linearisation (with the IRLS weights, as gtsam.Marginals
has it) is reduced over the points by the same Schur complement S; Cov_c = S^-1 is the joint
covariance of poses, intrinsics (and gauge points), and a point's covariance is
Cov(X_j) = H_jj^-1 + H_jj^-1 W_j Cov_c W_j^T H_jj^-1 with H_jj its 3x3 information and W_j its
coupling to the camera variables (no per-point gtsam.Marginals call; equal to them, tested).
- intrinsics: (12, 12) per camera in INTRINSIC_NAMES order, zero rows/columns for held parameters;
- poses: (6, 6) per image in GTSAM's tangent of world_from_cam, xi = (omega [rad], v [m]) with
  T_wc = T_wc_hat Exp(xi) (right perturbation, rotation first); zero for the fixed image;
- points: (3, 3) per point in world coordinates (m^2); zero for points that are not variables.
"""
from __future__ import annotations

import enum
import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import gtsam
import numpy as np
import scipy.linalg
import scipy.sparse as sp

from calib.optim.blas import single_threaded_blas
from calib.camera.sphere import INTRINSIC_NAMES, N_INTRINSICS, SphereCamera
from calib.calibrate import Loss  # one robust-loss enum for calibration and refinement
from omnisfm.bundle.factor import FactorLayout, RobustLoss, SphereObservationCache, cam_from_world_from_pose3, distance_factor, intrinsics_key, point_key, pose3_from_cam_from_world, pose_key

logger = logging.getLogger(__name__)

__all__ = [
    "Loss",
    "ScaleGauge",
    "Optimizer",
    "LinearSolver",
    "BundleOptions",
    "BundleProblem",
    "BundleResult",
    "run",
    "pose3_from_cam_from_world",
    "cam_from_world_from_pose3",
]

DEFAULT_FREE_INTRINSICS = ("xi", "fx", "fy", "cx", "cy")
# Which intrinsics to keep free first when the data cannot determine all of them.
_KEEP_PRIORITY = ("fx", "fy", "cx", "cy", "xi", "k1", "k2", "p1", "p2", "skew", "tilt_x", "tilt_y")


class Optimizer(enum.Enum):
    #: Levenberg-Marquardt written here over the graph and its Values; the linear system is solved
    #: as `BundleOptions.linear_solver` says (every Values the callbacks see is Python-owned, so
    #: pybind11 passes it by reference).
    LM = "lm"
    #: gtsam.LevenbergMarquardtOptimizer with .iterate() called in a loop. pybind11 COPIES the
    #: optimiser's internal Values for every Python callback (O(variables) per factor call), so
    #: it is only practical for small problems. Use diagonal_damping=False with it: GTSAM's
    #: diagonal damping includes the stiff scale-gauge prior and then converges very slowly.
    GTSAM_LM = "gtsam_lm"


class LinearSolver(enum.Enum):
    """How Optimizer.LM solves the damped normal equations of the graph (module docstring)."""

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
    intrinsics_prior_sigmas: {name: sigma} Gaussian priors centred on the initial values of free
        intrinsics (units of the parameter).
    pixel_sigma: observation noise (pixels); loss, loss_scale_px: robust loss and its scale,
        applied per observation (IRLS weights inside the point factors).
    optimizer, linear_solver: see the module docstring.
    max_iterations, relative_tolerance: stop when (F_prev - F) / F_prev < relative_tolerance.
    outlier_threshold_px: after convergence drop observations with |r_k| above it and refine again
        (outlier_rounds times at most); None disables.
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
    intrinsics_prior_sigmas: Mapping[str, float] = field(default_factory=dict)
    pixel_sigma: float = 1.0
    loss: Loss = Loss.LINEAR
    loss_scale_px: float = 1.0
    optimizer: Optimizer = Optimizer.LM
    linear_solver: LinearSolver = LinearSolver.SCHUR
    max_iterations: int = 100
    relative_tolerance: float = 1e-10
    diagonal_damping: bool = True
    lambda_initial: float = 1e-5
    outlier_threshold_px: float | None = None
    outlier_rounds: int = 1
    detect_undetermined: bool = True
    undetermined_tolerance: float = 1e-6
    point_condition_tolerance: float = 1e-10
    max_undetermined_point_fraction: float = 0.5
    compute_covariances: bool = True
    point_covariances: bool = True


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
    """Outcome of `run`. Costs are GTSAM graph errors (see module docstring); RMS over the
    observations used in the last round, sqrt(mean |r_k|^2) in pixels. residuals (M, 2) are for
    every input observation at the refined state (NaN where not projectable); used (M,) marks
    those in the final refinement. cost_history holds one tuple of costs per round (initial cost
    first). fixed_intrinsics[c]: names held for camera c because the data cannot determine them."""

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


# ------------------------------------------------------------------------------------------------
# graph construction
# ------------------------------------------------------------------------------------------------


def _loss(options: BundleOptions) -> RobustLoss:
    """The per-observation loss in whitened units (threshold loss_scale_px / pixel_sigma)."""
    k = float(options.loss_scale_px) / float(options.pixel_sigma)
    return RobustLoss("none" if options.loss is Loss.LINEAR else options.loss.value, k)


@dataclass
class _Setup:
    """Everything one round needs: layout, cache over the used observations, gauge description."""

    layout: FactorLayout
    cache: SphereObservationCache
    used: np.ndarray  # (M,) bool over the problem's observations
    gauge: tuple | None  # ("pose", fixed_image, scale_image, d, sigma) or ("point", a, b, d, sigma)
    _cols: "_Columns | None" = None

    @property
    def cols(self) -> "_Columns":
        if self._cols is None:
            self._cols = _Columns(self.layout, self.gauge, self.cache)
        return self._cols


def _other_factors(setup: _Setup, options: BundleOptions, initial_params: np.ndarray):
    """The gauge and intrinsics-prior factors (initial_params (n_cameras, 12) centre the priors)."""
    cache, layout = setup.cache, setup.layout
    out = gtsam.NonlinearFactorGraph()
    if setup.gauge is not None:
        kind, a, b, d, sigma = setup.gauge
        if kind == "pose":
            C_a = -cache.R[a].T @ cache.t[a]
            out.add(distance_factor(None, pose_key(b), "pose", d, sigma, constant_a=C_a))
        else:
            out.add(distance_factor(point_key(a), point_key(b), "point", d, sigma))
    for c, idx in enumerate(layout.free_index):
        if not len(idx) or not options.intrinsics_prior_sigmas:
            continue
        sig = np.array([options.intrinsics_prior_sigmas.get(INTRINSIC_NAMES[q], 1e12) for q in idx], float)
        if np.all(sig >= 1e12):
            continue
        out.add(gtsam.PriorFactorVector(intrinsics_key(c), initial_params[c, idx].copy(),
                                        gtsam.noiseModel.Diagonal.Sigmas(sig)))
    return out


@dataclass
class _Round:
    """The factor graph of one round, its parts and the initial Values.

    graph = the point factors of the cache (one CustomFactor per point) + `other` (gauge and priors).
    The point factors are created on first use of `graph` (LinearSolver.GTSAM, Optimizer.GTSAM_LM,
    tests); the Schur solver evaluates the same factors through the cache without callbacks."""

    setup: _Setup
    other: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    _graph: gtsam.NonlinearFactorGraph | None = None

    @property
    def graph(self) -> gtsam.NonlinearFactorGraph:
        if self._graph is None:
            g = gtsam.NonlinearFactorGraph()
            for f in self.setup.cache.make_factors():
                g.add(f)
            g.push_back(self.other)
            self._graph = g
        return self._graph

    def error(self, values: gtsam.Values) -> float:
        """graph.error(values), the observation part from one vectorised pass."""
        self.setup.cache.sync(values, with_jacobians=False)
        return self.setup.cache.cost() + float(self.other.error(values))


def _build_round(setup: _Setup, options: BundleOptions, initial_params: np.ndarray) -> _Round:
    values = gtsam.Values()
    setup.cache.insert_initial(values)
    return _Round(setup, _other_factors(setup, options, initial_params), values)


# ------------------------------------------------------------------------------------------------
# normal equations: points eliminated in closed form (Schur complement)
# ------------------------------------------------------------------------------------------------

#: Above this many entries of the dense point-camera coupling W (3 P x D) it is kept sparse.
_DENSE_COUPLING_LIMIT = 4_000_000


class _Columns:
    """Column layout of the reduced ("camera") system and the row maps of one cache.

    Columns, in order: the free poses (6 each, image order), the free intrinsics (camera order),
    then the free points the gauge factor uses (3 each): they are coupled by that factor, so they
    are kept in the reduced system. Every other free point is eliminated (3x3 blocks).
    """

    def __init__(self, layout: FactorLayout, gauge, cache: SphereObservationCache):
        n_img, P = len(layout.free_image), len(layout.free_point)
        extra = np.zeros(P, bool)
        if gauge is not None and gauge[0] == "point":
            extra[[gauge[1], gauge[2]]] = True
        extra &= layout.free_point
        self.keys, self.dims = [], []
        self.pose_col = -np.ones(n_img, int)
        self.intr_col = -np.ones(len(layout.free_index), int)
        self.extra_col = -np.ones(P, int)
        off = 0
        for i in np.flatnonzero(layout.free_image):
            self.pose_col[i] = off
            self.keys.append(pose_key(i))
            self.dims.append(6)
            off += 6
        for c, idx in enumerate(layout.free_index):
            if len(idx):
                self.intr_col[c] = off
                self.keys.append(intrinsics_key(c))
                self.dims.append(len(idx))
                off += len(idx)
        self.D_cam = off
        for j in np.flatnonzero(extra):
            self.extra_col[j] = off
            self.keys.append(point_key(j))
            self.dims.append(3)
            off += 3
        self.D = off
        self.offsets = np.r_[0, np.cumsum(self.dims)].astype(int)[:-1]
        self.key_col = dict(zip(self.keys, self.offsets.tolist()))
        self.free_index = layout.free_index
        self.elim = layout.free_point & ~extra
        self.elim_points = np.flatnonzero(self.elim)
        self.elim_index = -np.ones(P, int)
        self.elim_index[self.elim_points] = np.arange(len(self.elim_points))
        self.elim_keys = [point_key(j) for j in self.elim_points]
        self.extra_points = np.flatnonzero(extra)
        # Row maps of the cache (its row order).
        oi, op, oc = cache.obs_image, cache.obs_point, cache.obs_camera
        D = self.D
        self.n_max = max([len(ix) for ix in layout.free_index] + [0])
        wc = 6 + self.n_max
        C = np.full((cache.M, wc), D, dtype=int)  # column D: a dummy, dropped
        pc = self.pose_col[oi]
        C[:, :6] = np.where(pc[:, None] >= 0, pc[:, None] + np.arange(6), D)
        for c, idx in enumerate(layout.free_index):
            rows = cache._cam_groups[c]
            if len(idx) and len(rows):
                C[rows, 6:6 + len(idx)] = self.intr_col[c] + np.arange(len(idx))
        self.C = C
        self.wc = wc
        self.cam_groups = [(c, rows) for c, rows in enumerate(cache._cam_groups) if len(rows)]
        x_row = self.extra_col[op] >= 0
        self.extra_rows = np.flatnonzero(x_row)
        self.elim_rows = np.flatnonzero(self.elim[op])
        self.elim_pt = self.elim_index[op[self.elim_rows]]
        # per image: rows (not of gauge points) and their common columns
        self.image_groups = []
        for i in range(n_img):
            rows = np.flatnonzero((oi == i) & ~x_row)
            if len(rows) and np.any(C[rows[0]] < D):
                self.image_groups.append((rows, C[rows[0]]))
        self.dense = 3 * len(self.elim_points) * (D + 1) <= _DENSE_COUPLING_LIMIT
        self.pose_free_row = (pc >= 0).astype(float)
        self.all_poses_free = bool(np.all(pc >= 0))
        self.all_rows_elim = len(self.elim_rows) == cache.M
        ept = self.elim_pt
        self.elim_seg = np.flatnonzero(np.r_[True, ept[1:] != ept[:-1]]) if len(ept) else np.zeros(0, int)
        if len(self.elim_seg) != len(self.elim_points):
            raise ValueError("every free point needs an observation")
        Ce = C[self.elim_rows]
        flat = ((ept * 3)[:, None, None] + np.arange(3)[None, :, None]) * (D + 1) + Ce[:, None, :]
        if self.dense:
            self.W_flat = flat.ravel()
        else:
            keep = (np.broadcast_to(Ce[:, None, :], flat.shape) < D).ravel()
            self.W_keep = keep
            self.W_rows = (flat.ravel() // (D + 1))[keep]
            self.W_cols = (flat.ravel() % (D + 1))[keep]

    def vector_values(self, dc: np.ndarray, dx: np.ndarray) -> gtsam.VectorValues:
        vv = gtsam.VectorValues()
        for key, o, d in zip(self.keys, self.offsets.tolist(), self.dims):
            vv.insert(key, dc[o:o + d])
        for key, row in zip(self.elim_keys, dx):
            vv.insert(key, row)
        return vv


def _other_hessian(other: gtsam.NonlinearFactorGraph, values: gtsam.Values, cols: _Columns):
    """GTSAM's linearisation of the gauge and prior factors as (H (D, D), eta (D,), f) with the
    linearised cost 1/2 d^T H d - eta^T d + 1/2 f."""
    D = cols.D
    H, eta, f = np.zeros((D, D)), np.zeros(D), 0.0
    if other.size() == 0:
        return H, eta, f
    lin = other.linearize(values)
    present = set(lin.keyVector())
    keys = [k for k in cols.keys if k in present]
    order = gtsam.Ordering()
    idx = []
    for k in keys:
        order.push_back(k)
        o = cols.key_col[k]
        idx.append(np.arange(o, o + cols.dims[cols.keys.index(k)]))
    idx = np.concatenate(idx)
    aug = lin.augmentedHessian(order)
    n = len(idx)
    H[np.ix_(idx, idx)] = aug[:n, :n]
    eta[idx] = aug[:n, n]
    return H, eta, float(aug[n, n])


class _NormalEquations:
    """The linearisation of the graph at the cache's state, points eliminable in closed form.

    Rows: observation k gives the whitened rows r_k' = s_k r_k and the Jacobian s_k J_k (s_k =
    sqrt(w_k) / sigma, see SphereObservationCache.whitened), as the point factors' linearize().
    The Gauss-Newton system is

        [ H_cc  W^T ] [d_c]     [g_c]
        [ W     H_xx] [d_x] = - [g_x]      (H_xx block diagonal, 3x3 per eliminated point)

    with the gauge and prior factors in H_cc, g_c (GTSAM's linearize of them).
    """

    def __init__(self, cache: SphereObservationCache, cols: _Columns, s: np.ndarray, rw: np.ndarray,
                 other: tuple):
        D, wc = cols.D, cols.wc
        self.cols, self.s, self.rw = cols, s, rw
        M = cache.M
        # camera-side Jacobian rows A (M, 2, wc) in columns cols.C
        A = np.empty((M, 2, wc))
        if cols.all_poses_free:
            np.multiply(cache.J_pose, s[:, None, None], out=A[:, :, :6])
        else:
            np.multiply(cache.J_pose, (s * cols.pose_free_row)[:, None, None], out=A[:, :, :6])
        if cols.n_max:
            A[:, :, 6:] = 0.0
            for c, rows in cols.cam_groups:
                idx = cols.free_index[c]
                if len(idx):
                    if len(rows) == M:
                        A[:, :, 6:6 + len(idx)] = cache.J_intr_full[:, :, idx] * s[:, None, None]
                    else:
                        A[rows, :, 6:6 + len(idx)] = cache.J_intr_full[rows][:, :, idx] * s[rows, None, None]
        self.A = A
        Hcc = np.zeros((D + 1, D + 1))
        for rows, cc in cols.image_groups:
            Ai = A[rows].reshape(-1, wc)
            Hcc[np.ix_(cc, cc)] += Ai.T @ Ai
        Ar = A[:, 0] * rw[:, 0:1] + A[:, 1] * rw[:, 1:2]  # A^T r per row (M, wc)
        gc = np.bincount(cols.C.ravel(), Ar.ravel(), minlength=D + 1)
        # rows of the gauge points: their point columns are camera-side too
        xr = cols.extra_rows
        if len(xr):
            Jx = cache.J_point[xr] * s[xr, None, None]
            Ax = np.concatenate([A[xr], Jx], axis=2)
            Cx = np.concatenate([cols.C[xr], cols.extra_col[cache.obs_point[xr]][:, None] + np.arange(3)], axis=1)
            Hx = np.einsum("mri,mrj->mij", Ax, Ax)
            np.add.at(Hcc, (Cx[:, :, None], Cx[:, None, :]), Hx)
            gc += np.bincount(Cx[:, wc:].ravel(), np.einsum("mri,mr->mi", Jx, rw[xr]).ravel(), minlength=D + 1)
        self.diag_c = np.clip(np.diag(Hcc)[:D], 1e-6, 1e32)
        H_o, eta_o, f_o = other
        self.H_o, self.eta_o, self.f_o = H_o, eta_o, f_o
        self.Hcc = Hcc[:D, :D] + H_o
        self.gc = gc[:D] - eta_o
        # eliminated points (the cache is sorted by point: their rows are contiguous segments)
        er = cols.elim_rows
        Pe = len(cols.elim_points)
        self.Pe = Pe
        Jx = cache.J_point[er] * s[er, None, None] if not cols.all_rows_elim else cache.J_point * s[:, None, None]
        self.Jx = Jx
        Ae = A[er] if not cols.all_rows_elim else A
        rwe = rw[er] if not cols.all_rows_elim else rw
        J0, J1 = Jx[:, 0], Jx[:, 1]
        seg = cols.elim_seg
        if Pe:
            self.Hxx = np.add.reduceat(J0[:, :, None] * J0[:, None, :] + J1[:, :, None] * J1[:, None, :], seg, axis=0)
            self.gx = np.add.reduceat(J0 * rwe[:, 0:1] + J1 * rwe[:, 1:2], seg, axis=0)
        else:
            self.Hxx, self.gx = np.zeros((0, 3, 3)), np.zeros((0, 3))
        self.diag_x = np.clip(np.diagonal(self.Hxx, axis1=1, axis2=2), 1e-6, 1e32)
        G = J0[:, :, None] * Ae[:, 0, None, :] + J1[:, :, None] * Ae[:, 1, None, :]  # (n_e, 3, wc)
        if cols.dense:
            W = np.bincount(cols.W_flat, G.ravel(), minlength=3 * Pe * (D + 1)).reshape(3 * Pe, D + 1)
            self.W = np.ascontiguousarray(W[:, :D])
        else:
            keep = cols.W_keep
            self.W = sp.csr_matrix((G.ravel()[keep], (cols.W_rows, cols.W_cols)), shape=(3 * Pe, D))
        self.L0 = 0.5 * float(np.sum(rw * rw)) + 0.5 * f_o

    def _block_diag(self, B: np.ndarray):
        Pe = len(B)
        indptr = np.arange(0, 9 * Pe + 1, 3)
        indices = (np.repeat(3 * np.arange(Pe), 9) + np.tile(np.arange(3), 3 * Pe))
        return sp.csr_matrix((B.reshape(-1), indices, indptr), shape=(3 * Pe, 3 * Pe))

    def reduce(self, lam: float, diag_c=None, diag_x=None):
        """Damped reduced system: (S (D, D), rhs (D,), Hinv (Pe, 3, 3), V, u) with
        S = H_cc + lam diag_c - W^T Hxx_d^-1 W, rhs = g_c - W^T Hxx_d^-1 g_x, V = Hxx_d^-1 W,
        u = Hxx_d^-1 g_x (Hxx_d = Hxx + lam diag_x)."""
        D, Pe = self.cols.D, self.Pe
        S = self.Hcc.copy()
        Hd = self.Hxx
        if lam:
            S[np.diag_indices(D)] += lam * (self.diag_c if diag_c is None else diag_c)
            Hd = Hd.copy()
            Hd[:, np.arange(3), np.arange(3)] += lam * (self.diag_x if diag_x is None else diag_x)
        Hinv = np.linalg.inv(Hd) if Pe else Hd
        u = np.einsum("pij,pj->pi", Hinv, self.gx)
        rhs = self.gc.copy()
        if self.cols.dense:
            V = (Hinv @ self.W.reshape(Pe, 3, D)).reshape(3 * Pe, D)
            S -= self.W.T @ V
            rhs -= self.W.T @ u.ravel()
        else:
            V = (self._block_diag(Hinv) @ self.W).tocsr()
            S -= (self.W.T @ V).toarray()
            rhs -= self.W.T @ u.ravel()
        return 0.5 * (S + S.T), rhs, Hinv, V, u

    def solve(self, lam: float, diag_c=None, diag_x=None):
        """The damped Gauss-Newton step (d_c (D,), d_x (Pe, 3)); raises LinAlgError when the
        reduced system is not positive definite."""
        S, rhs, Hinv, V, u = self.reduce(lam, diag_c, diag_x)
        if self.cols.D:
            dc = -scipy.linalg.cho_solve(scipy.linalg.cho_factor(S, check_finite=True), rhs)
        else:
            dc = np.zeros(0)
        dx = -(u + (V @ dc).reshape(self.Pe, 3))
        return dc, dx

    def model(self, dc: np.ndarray, dx: np.ndarray) -> float:
        """The linearised cost L(d) (L(0) = self.L0), evaluated row by row."""
        cols = self.cols
        dce = np.r_[dc, 0.0]
        r = self.rw + np.einsum("mri,mi->mr", self.A, dce[cols.C])
        er = cols.elim_rows
        r[er] += np.einsum("mri,mi->mr", self.Jx, dx[cols.elim_pt])
        xr = cols.extra_rows
        if len(xr):
            cache_pts = self._extra_point_cols
            r[xr] += np.einsum("mri,mi->mr", self._Jx_extra, dce[cache_pts])
        quad = 0.5 * dc @ self.H_o @ dc - self.eta_o @ dc if cols.D else 0.0
        return 0.5 * float(np.sum(r * r)) + float(quad) + 0.5 * self.f_o


def _normal_equations(cache: SphereObservationCache, cols: _Columns, other_hessian: tuple,
                      unit_weights: bool = False) -> _NormalEquations:
    """The normal equations at the cache's (evaluated, with Jacobians) state; unit_weights: no
    robust weights (s = 1 / sigma) and zero residuals (for information analyses)."""
    if unit_weights:
        s = np.where(cache.valid, 1.0 / cache.sigma, 0.0)
        rw = np.zeros((cache.M, 2))
    else:
        s, rw = cache.whitened()
    ne = _NormalEquations(cache, cols, s, rw, other_hessian)
    xr = cols.extra_rows
    ne._Jx_extra = cache.J_point[xr] * s[xr, None, None]
    ne._extra_point_cols = cols.extra_col[cache.obs_point[xr]][:, None] + np.arange(3)
    return ne


# ------------------------------------------------------------------------------------------------
# determinability analysis (numpy, at the initial linearisation point)
# ------------------------------------------------------------------------------------------------


def _point_information(cache: SphereObservationCache, n_points: int, sigma: float):
    """Per point 3x3 information sum_k J_point^T J_point / sigma^2 and the valid count."""
    v = cache.valid
    J = cache.J_point * (v / sigma)[:, None, None]
    H = np.zeros((n_points, 3, 3))
    count = np.bincount(cache.obs_point[v], minlength=n_points)
    if cache.M:
        J0, J1 = J[:, 0], J[:, 1]
        H[cache.factor_point] = np.add.reduceat(J0[:, :, None] * J0[:, None, :] + J1[:, :, None] * J1[:, None, :],
                                                cache.factor_start[:-1], axis=0)
    return H, count


def _undetermined_points(H: np.ndarray, count: np.ndarray, tol: float) -> np.ndarray:
    ev = np.linalg.eigvalsh(H)
    with np.errstate(all="ignore"):
        ratio = ev[:, 0] / ev[:, 2]
    return (count < 2) | ~(ratio > tol)


def _intrinsics_marginal_information(cache: SphereObservationCache, cols: _Columns, other_hessian: tuple):
    """Marginal information of all free intrinsics (poses, points eliminated; no robust weights)
    and the direct information diag(H) of the same parameters (gauge and priors included). Returns
    (M, direct, labels) with labels (camera, parameter index) per row; None if no intrinsics are
    free."""
    labels, icols = [], []
    for c, idx in enumerate(cols.free_index):
        if len(idx) and cols.intr_col[c] >= 0:
            labels += [(c, int(q)) for q in idx]
            icols += list(range(cols.intr_col[c], cols.intr_col[c] + len(idx)))
    if not labels:
        return None
    ne = _normal_equations(cache, cols, other_hessian, unit_weights=True)
    icols = np.array(icols)
    direct = np.diag(ne.Hcc)[icols].copy()
    S = ne.reduce(0.0)[0]
    ocols = np.setdiff1d(np.arange(cols.D), icols)
    S_ii, S_oi, S_oo = S[np.ix_(icols, icols)], S[np.ix_(ocols, icols)], S[np.ix_(ocols, ocols)]
    Minfo = S_ii - S_oi.T @ np.linalg.lstsq(S_oo, S_oi, rcond=1e-14)[0] if len(ocols) else S_ii
    return 0.5 * (Minfo + Minfo.T), direct, labels


def _pivoted_selection(Minfo: np.ndarray, direct: np.ndarray, names: list[str], tol: float):
    """Greedy pivoted Cholesky of the normalised information; returns the indices to hold fixed.

    A = D^-1/2 M D^-1/2 with D = direct information. At each step the parameter with the largest
    remaining diagonal (within a factor 10, the one first in _KEEP_PRIORITY) is kept and
    marginalised out of A; parameters whose remaining diagonal falls below tol are held."""
    n = len(direct)
    ok = direct > 0
    scale = np.where(ok, 1.0 / np.sqrt(np.where(ok, direct, 1.0)), 0.0)
    A = Minfo * np.outer(scale, scale)
    remaining = [q for q in range(n) if ok[q]]
    while remaining:
        diag = np.array([A[q, q] for q in remaining])
        mx = diag.max()
        if not mx > tol:
            break
        cand = [q for q, d in zip(remaining, diag) if d >= 0.1 * mx]
        q = min(cand, key=lambda r: _KEEP_PRIORITY.index(names[r]))
        remaining.remove(q)
        A = A - np.outer(A[:, q], A[q, :]) / A[q, q]
    return sorted(set(remaining) | {q for q in range(n) if not ok[q]})




# ------------------------------------------------------------------------------------------------
# the optimisation
# ------------------------------------------------------------------------------------------------


def _optimise_gtsam(rnd: _Round, options: BundleOptions, progress, it0: int):
    """gtsam.LevenbergMarquardtOptimizer, .iterate() called here. Correct but slow for large
    problems: pybind11 copies the optimiser's internal Values for every Python callback."""
    params = gtsam.LevenbergMarquardtParams()
    params.setlambdaInitial(options.lambda_initial)
    params.setDiagonalDamping(options.diagonal_damping)
    params.setVerbosity("SILENT")
    opt = gtsam.LevenbergMarquardtOptimizer(rnd.graph, rnd.values, params)
    history = [float(opt.error())]
    if progress is not None:
        progress(it0, history[0])
    for n in range(options.max_iterations):
        opt.iterate()
        err = float(opt.error())
        history.append(err)
        if progress is not None:
            progress(it0 + n + 1, err)
        prev = history[-2]
        if prev - err <= options.relative_tolerance * max(prev, 1e-300) or err == 0.0:
            break
    return opt.values(), history


class _SchurStepper:
    """LM steps by the Schur complement (LinearSolver.SCHUR)."""

    def __init__(self, rnd: _Round, options: BundleOptions):
        self.rnd, self.cols, self.diagonal = rnd, rnd.setup.cols, options.diagonal_damping

    def linearise(self, values):
        cache = self.rnd.setup.cache
        cache.sync(values, with_jacobians=True)
        self.ne = _normal_equations(cache, self.cols, _other_hessian(self.rnd.other, values, self.cols))
        return self.ne.L0

    def step(self, values, lam):
        ne = self.ne
        if self.diagonal:
            dc, dx = ne.solve(lam)
        else:
            dc, dx = ne.solve(lam, np.ones(self.cols.D), np.ones((ne.Pe, 3)))
        return values.retract(self.cols.vector_values(dc, dx)), ne.model(dc, dx)

    def error(self, values):
        return self.rnd.error(values)


class _GtsamStepper:
    """LM steps by GTSAM's linearize() and multifrontal elimination (LinearSolver.GTSAM):
    damping rows sqrt(lambda D) as JacobianFactors, points ordered first."""

    def __init__(self, rnd: _Round, options: BundleOptions):
        self.rnd, self.cols, self.diagonal = rnd, rnd.setup.cols, options.diagonal_damping
        self.graph = rnd.graph
        self.ordering = gtsam.Ordering()
        for k in self.cols.elim_keys + self.cols.keys:
            self.ordering.push_back(k)

    def linearise(self, values):
        self.lin = self.graph.linearize(values)
        cache, cols = self.rnd.setup.cache, self.cols
        # The damping diagonal diag(J^T W J) of the observation factors, from the same pass.
        ne = _normal_equations(cache, cols, (np.zeros((cols.D, cols.D)), np.zeros(cols.D), 0.0))
        dims = [(k, o, d) for k, o, d in zip(cols.keys, cols.offsets.tolist(), cols.dims)]
        if self.diagonal:
            self.damp = [(k, ne.diag_c[o:o + d]) for k, o, d in dims] + list(zip(cols.elim_keys, ne.diag_x))
        else:
            self.damp = [(k, np.ones(d)) for k, o, d in dims] + [(k, np.ones(3)) for k in cols.elim_keys]
        zero = gtsam.VectorValues()
        for k, d in self.damp:
            zero.insert(k, np.zeros(len(d)))
        return float(self.lin.error(zero))

    def step(self, values, lam):
        damped = gtsam.GaussianFactorGraph()
        damped.push_back(self.lin)
        for key, d in self.damp:
            damped.push_back(gtsam.JacobianFactor(key, np.diag(np.sqrt(lam * d)), np.zeros(len(d)), _unit(len(d))))
        delta = damped.optimize(self.ordering)
        return values.retract(delta), float(self.lin.error(delta))

    def error(self, values):
        return float(self.graph.error(values))


def _optimise_lm(rnd: _Round, options: BundleOptions, progress, it0: int):
    """Levenberg-Marquardt over the round's graph and Values.

    Each iteration: linearise the graph at x (IRLS-whitened rows, per observation), solve
    (J^T W J + lambda D) delta = -J^T W r (D = diag(J^T W J) of the observation factors, clamped to
    [1e-6, 1e32] as GTSAM's LM, or I), x' = x.retract(delta) and accept when F(x') < F(x); lambda
    follows Nielsen's rule with the gain ratio rho = (F(x) - F(x')) / (L(0) - L(delta)), L the
    linearised cost. The cost never increases.
    """
    stepper = (_GtsamStepper if options.linear_solver is LinearSolver.GTSAM else _SchurStepper)(rnd, options)
    values = rnd.values
    err = stepper.error(values)
    history = [err]
    if progress is not None:
        progress(it0, err)
    lam, nu = float(options.lambda_initial), 2.0
    for n in range(options.max_iterations):
        L0 = stepper.linearise(values)
        accepted = False
        while lam < 1e16:
            try:
                new_values, lin_err = stepper.step(values, lam)
            except (RuntimeError, np.linalg.LinAlgError):
                lam *= nu
                nu *= 2.0
                continue
            new_err = stepper.error(new_values)
            denom = L0 - lin_err
            rho = (err - new_err) / denom if denom > 0 else -1.0
            if new_err < err and rho > 0:
                values, accepted = new_values, True
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                break
            lam *= nu
            nu *= 2.0
        prev = err
        if accepted:
            err = new_err
        history.append(err)
        if progress is not None:
            progress(it0 + n + 1, err)
        if not accepted or prev - err <= options.relative_tolerance * max(prev, 1e-300) or err == 0.0:
            break
    return values, history


_UNIT_CACHE: dict = {}


def _unit(d: int):
    if d not in _UNIT_CACHE:
        _UNIT_CACHE[d] = gtsam.noiseModel.Unit.Create(d)
    return _UNIT_CACHE[d]


def _failure(problem, message, warnings, t0, cost=np.nan):
    logger.warning("bundle adjustment failed: %s", message)
    M = len(problem.obs_image)
    return BundleResult(False, message, list(problem.cameras), list(problem.poses),
                        problem.points_in_world.copy(), (), cost, cost, np.nan, np.nan,
                        np.full((M, 2), np.nan), np.zeros(M, bool), None, None, None,
                        tuple(warnings), 0, tuple(() for _ in problem.cameras), 0,
                        time.perf_counter() - t0)


def _check_options(options: BundleOptions, problem: BundleProblem):
    bad = [n for n in options.free_intrinsics if n not in INTRINSIC_NAMES]
    if bad:
        raise ValueError(f"unknown intrinsic names {bad}; choose from {INTRINSIC_NAMES}")
    bad = [n for n in options.intrinsics_prior_sigmas if n not in INTRINSIC_NAMES]
    if bad:
        raise ValueError(f"unknown intrinsic names in intrinsics_prior_sigmas {bad}")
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




@single_threaded_blas
def run(options: BundleOptions, problem: BundleProblem,
        progress: Callable[[int, float], None] | None = None) -> BundleResult:
    """Refine cameras (free intrinsics), poses and points; see the module docstring.

    progress(iteration, cost) is called with the initial cost and after every LM iteration
    (iterations counted across outlier rounds)."""
    t0 = time.perf_counter()
    if not isinstance(options, BundleOptions) or not isinstance(problem, BundleProblem):
        raise TypeError("run(options: BundleOptions, problem: BundleProblem, progress=None)")
    _check_options(options, problem)
    warnings: list[str] = []

    def warn(msg):
        logger.warning(msg)
        warnings.append(msg)

    n_cams, n_img, P = len(problem.cameras), problem.n_images, len(problem.points_in_world)
    params0 = np.array([c.params for c in problem.cameras])
    R0 = np.array([p[0] for p in problem.poses])
    t0v = np.array([p[1] for p in problem.poses])
    X0 = problem.points_in_world.copy()
    M = len(problem.obs_image)
    sigma = float(options.pixel_sigma)
    loss = _loss(options)

    free_image = np.ones(n_img, dtype=bool)
    if not options.fixed_points:
        free_image[options.fixed_image] = False
    free_idx = np.array([INTRINSIC_NAMES.index(n) for n in INTRINSIC_NAMES if n in options.free_intrinsics], int)

    # Observations that cannot be projected at the initial state cannot be linearised: leave out.
    res_init = _all_residuals(problem, (params0, R0, t0v, X0))
    used = np.all(np.isfinite(res_init), axis=1)
    if (~used).any():
        warn(f"{int((~used).sum())} of {M} observations are not projectable at the initial state "
             f"(ray outside the model's field of view) and are left out")

    def make_setup(used, current, warn_points=True):
        params, R, t, X = current
        cams_seen = np.bincount(problem.image_camera[problem.obs_image[used]], minlength=n_cams) > 0
        layout_idx = []
        for c in range(n_cams):
            if not cams_seen[c] and len(free_idx):
                warn(f"camera {c} has no usable observation: its intrinsics are held")
                layout_idx.append(np.zeros(0, int))
            else:
                layout_idx.append(free_idx.copy())
        rows_used = np.flatnonzero(used)
        # One pass with Jacobians over the used observations; the round's cache takes its rows.
        probe = SphereObservationCache(FactorLayout(free_image, np.ones(P, bool), tuple(layout_idx)),
                                       problem.image_camera, params, R, t, X, problem.obs_image[rows_used],
                                       problem.obs_point[rows_used], problem.obs_pixels[rows_used],
                                       sigma=sigma, loss=loss)
        probe.obs_index = rows_used[probe.obs_index]
        probe.evaluate(params, R, t, X, with_jacobians=True)
        free_point = np.zeros(P, dtype=bool)
        keep = np.ones(probe.M, bool)
        if not options.fixed_points:
            Hpt, count = _point_information(probe, P, sigma)
            observed = count > 0
            und = _undetermined_points(Hpt, count, options.point_condition_tolerance) & observed
            free_point = observed & ~und
            n_und = int(und.sum())
            if n_und and warn_points:
                warn(f"{n_und} of {int(observed.sum())} observed points are undetermined (fewer than 2 "
                     f"observations or rays without parallax); their observations are left out")
            if n_und > options.max_undetermined_point_fraction * max(int(observed.sum()), 1):
                return None, (f"degenerate problem: {n_und} of {int(observed.sum())} points are "
                              f"undetermined (cameras without baseline?)")
            used = used & free_point[problem.obs_point]
            keep = free_point[probe.obs_point]
        seen_img = np.bincount(problem.obs_image[used], minlength=n_img) > 0
        if (free_image & ~seen_img).any():
            warn(f"images {np.flatnonzero(free_image & ~seen_img).tolist()} have no usable observation: "
                 f"their poses are held")
        layout = FactorLayout(free_image & seen_img, free_point, tuple(layout_idx))
        gauge = None
        if not options.fixed_points:
            fi = options.fixed_image
            if options.scale_gauge is ScaleGauge.CAMERA_DISTANCE:
                C = -np.einsum("nji,nj->ni", R, t)
                dist = np.linalg.norm(C - C[fi], axis=1)
                b = (options.scale_image if options.scale_image is not None
                     else int(np.argmax(np.where(layout.free_image, dist, -1.0))))
                if not layout.free_image[b]:
                    return None, f"scale image {b} has no usable observation"
                d_init = float(dist[b])
                scene = float(np.max(np.linalg.norm(X[free_point] - C[fi], axis=1))) if free_point.any() else 1.0
                if b == fi or not d_init > 1e-9 * max(scene, 1e-300):
                    return None, ("degenerate problem: the camera centres coincide, the scale gauge "
                                  "(distance between two camera centres) is undefined")
                d = float(options.scale_distance) if options.scale_distance is not None else d_init
                gauge = ("pose", fi, b, d, options.scale_sigma * d)
            else:
                a, b = (int(q) for q in options.scale_points)
                if not (free_point[a] and free_point[b]):
                    return None, f"scale points {a}, {b} are not determined by the data"
                d_init = float(np.linalg.norm(X[a] - X[b]))
                d = float(options.scale_distance) if options.scale_distance is not None else d_init
                if not d > 0:
                    return None, "degenerate problem: the two scale points coincide"
                gauge = ("point", a, b, d, options.scale_sigma * d)
        cache = probe.subset(np.flatnonzero(keep), layout)
        return _Setup(layout, cache, used, gauge), None

    current = (params0, R0, t0v, X0)
    setup, err = make_setup(used, current)
    if setup is None:
        return _failure(problem, err, warnings, t0)

    # Intrinsics the data cannot determine are held (per camera).
    fixed_names: list[list[str]] = [[] for _ in range(n_cams)]
    rnd0 = None
    if options.detect_undetermined and len(free_idx):
        setup.cache.ensure(*current, with_jacobians=True)
        rnd0 = _build_round(setup, options, params0)
        ana = _intrinsics_marginal_information(setup.cache, setup.cols,
                                               _other_hessian(rnd0.other, rnd0.values, setup.cols))
        if ana is not None:
            Minfo, direct, labels = ana
            hold = _pivoted_selection(Minfo, direct, [INTRINSIC_NAMES[q] for _, q in labels],
                                      options.undetermined_tolerance)
            if hold:
                new_idx = [list(ix) for ix in setup.layout.free_index]
                for h in hold:
                    c, q = labels[h]
                    new_idx[c].remove(q)
                    fixed_names[c].append(INTRINSIC_NAMES[q])
                for c in range(n_cams):
                    if fixed_names[c]:
                        warn(f"camera {c}: the data cannot determine {fixed_names[c]}; held at their "
                             f"initial values")
                layout = FactorLayout(setup.layout.free_image, setup.layout.free_point,
                                      tuple(np.array(ix, int) for ix in new_idx))
                cache = setup.cache.subset(np.arange(setup.cache.M), layout)
                setup = _Setup(layout, cache, setup.used, setup.gauge)
                rnd0 = None

    histories, n_removed, iterations = [], 0, 0
    initial_rms = np.nan
    rnd = None
    try:
        for rnd_i in range(1 + max(int(options.outlier_rounds), 0)):
            rnd = rnd0 if rnd_i == 0 and rnd0 is not None else _build_round(setup, options, params0)
            if rnd_i == 0:
                setup.cache.ensure(*current, with_jacobians=False)
                initial_rms = float(np.sqrt(np.mean(np.sum(setup.cache.res[setup.cache.valid] ** 2, axis=1))))
            if options.optimizer is Optimizer.GTSAM_LM:
                values, hist = _optimise_gtsam(rnd, options, progress, iterations)
            else:
                values, hist = _optimise_lm(rnd, options, progress, iterations)
            iterations += len(hist) - 1
            histories.append(tuple(hist))
            current = setup.cache.read(values)
            if options.outlier_threshold_px is None or rnd_i == options.outlier_rounds:
                break
            res_all = _all_residuals(problem, current)
            err_px = np.linalg.norm(res_all, axis=1)
            outlier = setup.used & ~(err_px <= options.outlier_threshold_px)
            if not outlier.any():
                break
            n_removed += int(outlier.sum())
            logger.info("removing %d observations with reprojection error above %g px",
                        int(outlier.sum()), options.outlier_threshold_px)
            setup_new, err = make_setup(setup.used & ~outlier, current)
            if setup_new is None:
                warn(f"after removing outliers: {err}; keeping the previous refinement")
                break
            setup = setup_new
    except RuntimeError as exc:  # gtsam's IndeterminantLinearSystemException and friends
        return _failure(problem, f"optimisation failed: {exc}", warnings, t0)

    params, R, t, X = current
    cameras = [problem.cameras[c].with_params(params[c]) for c in range(n_cams)]
    poses = [(R[i].copy(), t[i].copy()) for i in range(n_img)]
    res_all = _all_residuals(problem, current)
    used_final = setup.used
    final_rms = float(np.sqrt(np.mean(np.sum(res_all[used_final] ** 2, axis=1)))) if used_final.any() else np.nan

    cov_int = cov_pose = cov_pt = None
    success, message = True, "converged"
    if histories and len(histories[-1]) - 1 >= options.max_iterations:
        message = f"stopped after max_iterations = {options.max_iterations}"
    if options.compute_covariances:
        try:
            cov_int, cov_pose, cov_pt = _covariances(rnd, values, options, n_cams, n_img, P)
        except (RuntimeError, np.linalg.LinAlgError) as exc:
            success = False
            message = f"covariances unavailable (indeterminate system): {exc}"
            warn(message)
    return BundleResult(success, message, cameras, poses, X, tuple(histories),
                        histories[0][0], histories[-1][-1], initial_rms, final_rms, res_all, used_final,
                        cov_int, cov_pose, cov_pt, tuple(warnings), n_removed,
                        tuple(tuple(f) for f in fixed_names), iterations, time.perf_counter() - t0)


def _all_residuals(problem: BundleProblem, state) -> np.ndarray:
    """(M, 2) pixel residuals of every observation in problem order, NaN where not projectable."""
    params, R, t, X = state
    n_cams = len(params)
    layout = FactorLayout(np.zeros(problem.n_images, bool), np.zeros(len(X), bool),
                          tuple(np.zeros(0, int) for _ in range(n_cams)))
    cache = SphereObservationCache(layout, problem.image_camera, params, R, t, X,
                                   problem.obs_image, problem.obs_point, problem.obs_pixels)
    cache.evaluate(params, R, t, X, with_jacobians=False)
    res = np.empty_like(cache.res)
    res[cache.obs_index] = np.where(cache.valid[:, None], cache.res, np.nan)
    return res


def _covariances(rnd: _Round, values, options: BundleOptions, n_cams, n_img, P):
    """Covariances from the Schur complement of the graph's information at `values` (module
    docstring): Cov_c = S^-1, Cov(X_j) = H_jj^-1 + V_j Cov_c V_j^T with V_j = H_jj^-1 W_j."""
    setup = rnd.setup
    cache, cols, layout = setup.cache, setup.cols, setup.layout
    cache.sync(values, with_jacobians=True)
    ne = _normal_equations(cache, cols, _other_hessian(rnd.other, values, cols))
    S, _, Hinv, V, _ = ne.reduce(0.0)
    D = cols.D
    if D:
        cf = scipy.linalg.cho_factor(S)
        cov_c = scipy.linalg.cho_solve(cf, np.eye(D))
        cov_c = 0.5 * (cov_c + cov_c.T)
    else:
        cov_c = np.zeros((0, 0))
    cov_int = []
    for c in range(n_cams):
        full = np.zeros((N_INTRINSICS, N_INTRINSICS))
        idx = layout.free_index[c]
        if len(idx) and cols.intr_col[c] >= 0:
            o = cols.intr_col[c]
            full[np.ix_(idx, idx)] = cov_c[o:o + len(idx), o:o + len(idx)]
        cov_int.append(full)
    cov_pose = np.zeros((n_img, 6, 6))
    for i in np.flatnonzero(cols.pose_col >= 0):
        o = cols.pose_col[i]
        cov_pose[i] = cov_c[o:o + 6, o:o + 6]
    cov_pt = None
    if options.point_covariances:
        cov_pt = np.zeros((P, 3, 3))
        for j in cols.extra_points:
            o = cols.extra_col[j]
            cov_pt[j] = cov_c[o:o + 3, o:o + 3]
        Pe = ne.Pe
        if Pe:
            out = Hinv.copy()
            chunk = max(1, 2_000_000 // max(3 * D, 1))
            for a in range(0, Pe, chunk):
                b = min(Pe, a + chunk)
                Vb = V[3 * a:3 * b]
                Vb = Vb.toarray() if sp.issparse(Vb) else Vb
                Vb = np.asarray(Vb).reshape(b - a, 3, D)
                U = (Vb.reshape(-1, D) @ cov_c).reshape(b - a, 3, D)
                out[a:b] += np.einsum("pid,pjd->pij", U, Vb)
            cov_pt[cols.elim_points] = out
    return cov_int, cov_pose, cov_pt

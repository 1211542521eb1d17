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

Uncertainty (gtsam.Marginals at the optimum, Gauss-Newton approximation, relative to the gauge)
-----------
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
import scipy.sparse as sp

from calib.camera import INTRINSIC_NAMES, N_INTRINSICS, SphereCamera
from omnisfm.sphere_factor import (
    FactorLayout,
    SphereObservationCache,
    cam_from_world_from_pose3,
    distance_factor,
    intrinsics_key,
    point_key,
    pose3_from_cam_from_world,
    pose_key,
)

logger = logging.getLogger(__name__)

__all__ = [
    "Loss",
    "ScaleGauge",
    "Optimizer",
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


class Loss(enum.Enum):
    NONE = "none"
    HUBER = "huber"
    CAUCHY = "cauchy"


class Optimizer(enum.Enum):
    #: Levenberg-Marquardt written here over GTSAM's linearisation and elimination (fast: every
    #: Values the callbacks see is Python-owned, so pybind11 passes it by reference).
    LM = "lm"
    #: gtsam.LevenbergMarquardtOptimizer with .iterate() called in a loop. pybind11 COPIES the
    #: optimiser's internal Values for every Python callback (O(variables) per factor call), so
    #: it is only practical for small problems. Use diagonal_damping=False with it: GTSAM's
    #: diagonal damping includes the stiff scale-gauge prior and then converges very slowly.
    GTSAM_LM = "gtsam_lm"


class ScaleGauge(enum.Enum):
    CAMERA_DISTANCE = "camera_distance"  # |C_scale_image - C_fixed_image|
    POINT_DISTANCE = "point_distance"  # |X_a - X_b| for scale_points = (a, b)


@dataclass(frozen=True, kw_only=True)
class BundleOptions:
    """Options of `run`.

    free_intrinsics: names from INTRINSIC_NAMES refined for every camera; the others are held.
    intrinsics_prior_sigmas: {name: sigma} Gaussian priors centred on the initial values of free
        intrinsics (units of the parameter).
    pixel_sigma: observation noise (pixels); loss, loss_scale_px: robust loss and its scale.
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
    loss: Loss = Loss.NONE
    loss_scale_px: float = 1.0
    optimizer: Optimizer = Optimizer.LM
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


def _noise_model(options: BundleOptions):
    base = gtsam.noiseModel.Isotropic.Sigma(2, float(options.pixel_sigma))
    k = float(options.loss_scale_px) / float(options.pixel_sigma)
    if options.loss is Loss.HUBER:
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(k), base)
    if options.loss is Loss.CAUCHY:
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(k), base)
    return base


@dataclass
class _Setup:
    """Everything one round needs: layout, cache over the used observations, gauge description."""

    layout: FactorLayout
    cache: SphereObservationCache
    used: np.ndarray  # (M,) bool over the problem's observations
    gauge: tuple | None  # ("pose", fixed_image, scale_image, d, sigma) or ("point", a, b, d, sigma)


def _build_graph(setup: _Setup, options: BundleOptions, initial_params: np.ndarray):
    """Build (graph, values) of one round: the observation factors, the scale gauge and the
    intrinsics priors. initial_params (n_cameras, 12) centre the priors."""
    cache, layout = setup.cache, setup.layout
    graph = gtsam.NonlinearFactorGraph()
    for f in cache.make_factors(_noise_model(options)):
        graph.add(f)
    if setup.gauge is not None:
        kind, a, b, d, sigma = setup.gauge
        if kind == "pose":
            C_a = -cache.R[a].T @ cache.t[a]
            graph.add(distance_factor(None, pose_key(b), "pose", d, sigma, constant_a=C_a))
        else:
            graph.add(distance_factor(point_key(a), point_key(b), "point", d, sigma))
    for c, idx in enumerate(layout.free_index):
        if not len(idx) or not options.intrinsics_prior_sigmas:
            continue
        sig = np.array([options.intrinsics_prior_sigmas.get(INTRINSIC_NAMES[q], 1e12) for q in idx], float)
        if np.all(sig >= 1e12):
            continue
        graph.add(gtsam.PriorFactorVector(intrinsics_key(c), initial_params[c, idx].copy(),
                                          gtsam.noiseModel.Diagonal.Sigmas(sig)))
    values = gtsam.Values()
    cache.insert_initial(values)
    return graph, values


# ------------------------------------------------------------------------------------------------
# determinability analysis (numpy, at the initial linearisation point)
# ------------------------------------------------------------------------------------------------


def _point_information(cache: SphereObservationCache, n_points: int, sigma: float):
    """Per point 3x3 information sum_k J_point^T J_point / sigma^2 and the valid count."""
    J = cache.J_point[cache.valid] / sigma
    pts = cache.obs_point[cache.valid]
    H = np.zeros((n_points, 3, 3))
    np.add.at(H, pts, np.einsum("kri,krj->kij", J, J))
    count = np.bincount(pts, minlength=n_points)
    return H, count


def _undetermined_points(H: np.ndarray, count: np.ndarray, tol: float) -> np.ndarray:
    ev = np.linalg.eigvalsh(H)
    with np.errstate(all="ignore"):
        ratio = ev[:, 0] / ev[:, 2]
    return (count < 2) | ~(ratio > tol)


def _intrinsics_marginal_information(cache: SphereObservationCache, layout: FactorLayout,
                                     sigma: float, gauge, prior_info: dict):
    """Marginal information of all free intrinsics (poses and points eliminated) and the direct
    information diag(J^T J) of the same parameters. Returns (M, direct, labels) with labels
    (camera, parameter index) per row; None if no intrinsics are free."""
    v = cache.valid
    obs_img, obs_cam, obs_pt = cache.obs_image[v], cache.obs_camera[v], cache.obs_point[v]
    m = int(v.sum())
    free_imgs = np.flatnonzero(layout.free_image)
    pose_col = -np.ones(len(layout.free_image), dtype=int)
    pose_col[free_imgs] = 6 * np.arange(len(free_imgs))
    D_pose = 6 * len(free_imgs)
    intr_col, labels, off = {}, [], D_pose
    for c, idx in enumerate(layout.free_index):
        if len(idx):
            intr_col[c] = off
            labels += [(c, int(q)) for q in idx]
            off += len(idx)
    D = off
    if D == D_pose:
        return None
    rows = np.arange(2 * m).reshape(m, 2)
    ri, ci, vals = [], [], []
    fi = layout.free_image[obs_img]
    Jp = cache.J_pose[v] / sigma
    for d in range(6):
        sel = np.flatnonzero(fi)
        ri.append(rows[sel].ravel())
        ci.append(np.repeat(pose_col[obs_img[sel]] + d, 2))
        vals.append(Jp[sel, :, d].ravel())
    Jfull = cache.J_intr_full[v] / sigma
    for c, col in intr_col.items():
        sel = np.flatnonzero(obs_cam == c)
        for n, q in enumerate(layout.free_index[c]):
            ri.append(rows[sel].ravel())
            ci.append(np.full(2 * len(sel), col + n))
            vals.append(Jfull[sel, :, q].ravel())
    Jc = sp.csr_matrix((np.concatenate(vals), (np.concatenate(ri), np.concatenate(ci))), shape=(2 * m, D))
    H = (Jc.T @ Jc).toarray()
    if gauge is not None and gauge[0] == "pose":
        _, a, b, d, s = gauge
        if layout.free_image[b]:
            C_a = -cache.R[a].T @ cache.t[a]
            C_b = -cache.R[b].T @ cache.t[b]
            u = (C_b - C_a) / np.linalg.norm(C_b - C_a)
            g = u @ cache.R[b].T  # d r / d v with R_wc = R^T
            sl = slice(pose_col[b] + 3, pose_col[b] + 6)
            H[sl, sl] += np.outer(g, g) / s**2
    for n, (c, q) in enumerate(labels):
        if (c, q) in prior_info:
            H[D_pose + n, D_pose + n] += prior_info[(c, q)]
    direct = np.diag(H)[D_pose:].copy()
    free_pt = layout.free_point[obs_pt]
    if free_pt.any():
        P = len(layout.free_point)
        Jx = cache.J_point[v] / sigma
        Hpp = np.zeros((P, 3, 3))
        np.add.at(Hpp, obs_pt[free_pt], np.einsum("kri,krj->kij", Jx[free_pt], Jx[free_pt]))
        used_pts = np.flatnonzero(layout.free_point)
        Hinv = np.zeros_like(Hpp)
        Hinv[used_pts] = np.linalg.pinv(Hpp[used_pts], hermitian=True)
        # J_point as a sparse (2m, 3P) matrix, then W = Jp^T Jc (3P, D), S -= W^T Hinv W.
        sel = np.flatnonzero(free_pt)
        r3 = np.repeat(rows[sel], 3, axis=1).ravel()
        c3 = np.tile(3 * obs_pt[sel][:, None] + np.arange(3), (1, 2)).ravel()
        Jxs = sp.csr_matrix((Jx[sel].reshape(len(sel), 6).ravel(), (r3, c3)), shape=(2 * m, 3 * P))
        W = (Jxs.T @ Jc).tocsr()
        Hinv_bd = sp.block_diag(list(Hinv), format="csr")
        H = H - (W.T @ (Hinv_bd @ W)).toarray()
    S_pp, S_pi, S_ii = H[:D_pose, :D_pose], H[:D_pose, D_pose:], H[D_pose:, D_pose:]
    if D_pose:
        Minfo = S_ii - S_pi.T @ np.linalg.lstsq(S_pp, S_pi, rcond=1e-14)[0]
    else:
        Minfo = S_ii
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


def _optimise_gtsam(graph, values, options: BundleOptions, progress, it0: int):
    """gtsam.LevenbergMarquardtOptimizer, .iterate() called here. Correct but slow for large
    problems: pybind11 copies the optimiser's internal Values for every Python callback."""
    params = gtsam.LevenbergMarquardtParams()
    params.setlambdaInitial(options.lambda_initial)
    params.setDiagonalDamping(options.diagonal_damping)
    params.setVerbosity("SILENT")
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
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


def _robust_weights(e: np.ndarray, options: BundleOptions) -> np.ndarray:
    """IRLS weights w(e) of the robust loss for whitened residual norms e (as GTSAM's mEstimator)."""
    k = options.loss_scale_px / options.pixel_sigma
    if options.loss is Loss.HUBER:
        return np.where(e <= k, 1.0, k / np.maximum(e, 1e-300))
    if options.loss is Loss.CAUCHY:
        return 1.0 / (1.0 + (e / k) ** 2)
    return np.ones_like(e)


def _damping_diagonal(setup: _Setup, options: BundleOptions) -> dict:
    """diag(J^T W J) of the observation factors per variable key, clamped to [1e-6, 1e32] (as
    GTSAM's LM); used for Marquardt damping."""
    cache, layout = setup.cache, setup.layout
    v = cache.valid
    w = _robust_weights(np.linalg.norm(cache.res, axis=1) / options.pixel_sigma, options) * v
    w = w / options.pixel_sigma**2
    out = {}
    n_img, P = len(layout.free_image), len(layout.free_point)
    dp = np.zeros((n_img, 6))
    np.add.at(dp, cache.obs_image, w[:, None] * np.einsum("kri,kri->ki", cache.J_pose, cache.J_pose))
    dx = np.zeros((P, 3))
    np.add.at(dx, cache.obs_point, w[:, None] * np.einsum("kri,kri->ki", cache.J_point, cache.J_point))
    for i in np.flatnonzero(layout.free_image):
        out[pose_key(i)] = dp[i]
    for j in np.flatnonzero(layout.free_point):
        out[point_key(j)] = dx[j]
    for c, idx in enumerate(layout.free_index):
        if len(idx):
            rows = cache.obs_camera == c
            J = cache.J_intr_full[rows][:, :, idx]
            out[intrinsics_key(c)] = (w[rows][:, None] * np.einsum("kri,kri->ki", J, J)).sum(0)
    return {k: np.clip(d, 1e-6, 1e32) for k, d in out.items()}


def _optimise_lm(graph, values, setup: _Setup, options: BundleOptions, progress, it0: int):
    """Levenberg-Marquardt on GTSAM's linearisation and multifrontal elimination.

    Each iteration: linearise the graph at x (GaussianFactorGraph of whitened, robust-reweighted
    Jacobian factors), solve (J^T W J + lambda D) delta = -J^T W r by adding the damping rows
    sqrt(lambda D) as Jacobian factors (points eliminated first), x' = x.retract(delta) and
    accept when F(x') < F(x); lambda follows Nielsen's rule with the gain ratio
    rho = (F(x) - F(x')) / (F(x) - L(delta)), L the linearised cost. The cost never increases.
    """
    err = float(graph.error(values))
    history = [err]
    if progress is not None:
        progress(it0, err)
    lam, nu = float(options.lambda_initial), 2.0
    ordering = None
    cam_keys = [pose_key(i) for i in np.flatnonzero(setup.layout.free_image)]
    cam_keys += [intrinsics_key(c) for c, idx in enumerate(setup.layout.free_index) if len(idx)]
    for n in range(options.max_iterations):
        lin = graph.linearize(values)
        if ordering is None:
            ordering = gtsam.Ordering.ColamdConstrainedLastGaussianFactorGraph(lin, cam_keys)
        diag = _damping_diagonal(setup, options) if options.diagonal_damping else None
        keys = diag.keys() if diag is not None else list(values.keys())
        accepted = False
        while lam < 1e16:
            damped = gtsam.GaussianFactorGraph()
            damped.push_back(lin)
            for key in keys:
                d = diag[key] if diag is not None else np.ones(_key_dim(values, key))
                damped.push_back(gtsam.JacobianFactor(key, np.diag(np.sqrt(lam * d)), np.zeros(len(d)),
                                                      _unit(len(d))))
            try:
                delta = damped.optimize(ordering)
            except RuntimeError:
                lam *= nu
                nu *= 2.0
                continue
            new_values = values.retract(delta)
            new_err = float(graph.error(new_values))
            lin_err = float(lin.error(delta))
            denom = err - lin_err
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


def _key_dim(values, key) -> int:
    ch = chr(gtsam.Symbol(key).chr())
    if ch == "x":
        return 6
    if ch == "l":
        return 3
    return len(values.atVector(key))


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

    free_image = np.ones(n_img, dtype=bool)
    if not options.fixed_points:
        free_image[options.fixed_image] = False
    free_idx = np.array([INTRINSIC_NAMES.index(n) for n in INTRINSIC_NAMES if n in options.free_intrinsics], int)

    # Observations that cannot be projected at the initial state cannot be linearised: leave out.
    probe = SphereObservationCache(FactorLayout(free_image, np.ones(P, bool), tuple(free_idx for _ in range(n_cams))),
                                   problem.image_camera, params0, R0, t0v, X0,
                                   problem.obs_image, problem.obs_point, problem.obs_pixels)
    probe.evaluate(params0, R0, t0v, X0, with_jacobians=True)
    used = probe.valid.copy()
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
        free_point = np.zeros(P, dtype=bool)
        if not options.fixed_points:
            probe_c = SphereObservationCache(FactorLayout(free_image, np.ones(P, bool), tuple(layout_idx)),
                                             problem.image_camera, params, R, t, X,
                                             problem.obs_image[used], problem.obs_point[used],
                                             problem.obs_pixels[used])
            probe_c.evaluate(params, R, t, X, with_jacobians=True)
            Hpt, count = _point_information(probe_c, P, sigma)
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
        cache = SphereObservationCache(layout, problem.image_camera, params, R, t, X,
                                       problem.obs_image[used], problem.obs_point[used],
                                       problem.obs_pixels[used])
        return _Setup(layout, cache, used, gauge), None

    current = (params0, R0, t0v, X0)
    setup, err = make_setup(used, current)
    if setup is None:
        return _failure(problem, err, warnings, t0)

    # Intrinsics the data cannot determine are held (per camera).
    fixed_names: list[list[str]] = [[] for _ in range(n_cams)]
    if options.detect_undetermined and len(free_idx):
        setup.cache.evaluate(*current, with_jacobians=True)
        prior_info = {}
        for c in range(n_cams):
            for q in setup.layout.free_index[c]:
                s = options.intrinsics_prior_sigmas.get(INTRINSIC_NAMES[q])
                if s:
                    prior_info[(c, int(q))] = 1.0 / s**2
        ana = _intrinsics_marginal_information(setup.cache, setup.layout, sigma, setup.gauge, prior_info)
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
                cache = SphereObservationCache(layout, problem.image_camera, params0, R0, t0v, X0,
                                               setup.cache.obs_image, setup.cache.obs_point,
                                               setup.cache.obs_pixels)
                setup = _Setup(layout, cache, setup.used, setup.gauge)

    histories, n_removed, iterations = [], 0, 0
    initial_rms = np.nan
    try:
        for rnd in range(1 + max(int(options.outlier_rounds), 0)):
            graph, values = _build_graph(setup, options, params0)
            if rnd == 0:
                setup.cache.evaluate(*current, with_jacobians=False)
                initial_rms = float(np.sqrt(np.mean(np.sum(setup.cache.res[setup.cache.valid] ** 2, axis=1))))
            if options.optimizer is Optimizer.GTSAM_LM:
                values, hist = _optimise_gtsam(graph, values, options, progress, iterations)
            else:
                values, hist = _optimise_lm(graph, values, setup, options, progress, iterations)
            iterations += len(hist) - 1
            histories.append(tuple(hist))
            current = setup.cache.read(values)
            if options.outlier_threshold_px is None or rnd == options.outlier_rounds:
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
            cov_int, cov_pose, cov_pt = _covariances(graph, values, setup, options, n_cams, n_img, P)
        except RuntimeError as exc:
            success = False
            message = f"covariances unavailable (indeterminate system): {exc}"
            warn(message)
    return BundleResult(success, message, cameras, poses, X, tuple(histories),
                        histories[0][0], histories[-1][-1], initial_rms, final_rms, res_all, used_final,
                        cov_int, cov_pose, cov_pt, tuple(warnings), n_removed,
                        tuple(tuple(f) for f in fixed_names), iterations, time.perf_counter() - t0)


def _all_residuals(problem: BundleProblem, state) -> np.ndarray:
    params, R, t, X = state
    n_cams = len(params)
    layout = FactorLayout(np.zeros(problem.n_images, bool), np.zeros(len(X), bool),
                          tuple(np.zeros(0, int) for _ in range(n_cams)))
    cache = SphereObservationCache(layout, problem.image_camera, params, R, t, X,
                                   problem.obs_image, problem.obs_point, problem.obs_pixels)
    cache.evaluate(params, R, t, X, with_jacobians=False)
    res = cache.res.copy()
    res[~cache.valid] = np.nan
    return res


def _covariances(graph, values, setup: _Setup, options: BundleOptions, n_cams, n_img, P):
    marg = gtsam.Marginals(graph, values)
    layout = setup.layout
    cov_int = []
    for c in range(n_cams):
        full = np.zeros((N_INTRINSICS, N_INTRINSICS))
        idx = layout.free_index[c]
        if len(idx):
            full[np.ix_(idx, idx)] = marg.marginalCovariance(intrinsics_key(c))
        cov_int.append(full)
    cov_pose = np.zeros((n_img, 6, 6))
    for i in np.flatnonzero(layout.free_image):
        cov_pose[i] = marg.marginalCovariance(pose_key(i))
    cov_pt = None
    if options.point_covariances:
        cov_pt = np.zeros((P, 3, 3))
        for j in np.flatnonzero(layout.free_point):
            cov_pt[j] = marg.marginalCovariance(point_key(j))
    return cov_int, cov_pose, cov_pt

"""Sphere-model reprojection factors for GTSAM: one factor per point, evaluated in one pass per
Values (compiled: omnisfm.bundle.kernels.project_observations).

Frames and conventions
----------------------
Our poses are cam_from_world: x_cam = R X + t (metres). GTSAM's Pose3 variable in the graph is
world_from_cam, T_wc = (R^T, -R^T t). The conversion happens ONLY in `pose3_from_cam_from_world`
and `cam_from_world_from_pose3`.

GTSAM's Pose3 tangent is xi = (omega, v) (rad, m) with the RIGHT perturbation
T_wc' = T_wc Exp(xi). Then T_cw' = Exp(-xi) T_cw and, to first order,

    x_cam' = Exp(-xi) x_cam = x_cam - omega x x_cam - v = x_cam + [x_cam]_x omega - v,

so d x_cam / d omega = [x_cam]_x and d x_cam / d v = -I. This is exactly minus
`calib.camera.sphere.pose_jacobian` (the left perturbation of cam_from_world, (w, tau)):

    d pixel / d xi = -pose_jacobian(x_cam, d_point)                      (2, 6)
    d pixel / d X_world = d_point @ R_cam_from_world                       (2, 3)
    d pixel / d theta_free = d_intrinsics[:, free_index]                   (2, n_free)

Per-observation residual r_k = projected - measured (pixels), whitened e_k = |r_k| / sigma.

Factors: one per point
----------------------
`SphereObservationCache.make_factors` returns one gtsam.CustomFactor per point, covering all its
observations (keys: the point if it is a variable, the pose of every observing free image in image
order, the intrinsics of every observing camera with free intrinsics in camera order), with a Unit
noise model: the sigma and the robust loss are applied per observation inside the factor, never
by a GTSAM noise model over the whole point (a gtsam Robust model would give all observations of a
point ONE weight from the norm of the stacked residual). For observation k with loss rho and IRLS
weight w(e) = rho'(e) / e (GTSAM's mEstimator definitions):

- error-only call (H is None): the rows are  r_k / sigma * sqrt(2 rho(e_k)) / e_k,  so the
  factor's error 1/2 |rows|^2 is exactly sum_k rho(e_k), what GTSAM's Robust model gives per
  observation;
- linearisation call (H given): the rows are  sqrt(w_k) r_k / sigma  with the Jacobian rows
  sqrt(w_k) J_k / sigma: the IRLS system that GTSAM's Robust model builds (whitenSystem), per
  observation.

Without a loss (rho = e^2 / 2, w = 1) both are r_k / sigma. The two returns differ with a loss just
as GTSAM's robust linearisation differs from its error (lin.error(0) = 1/2 sum w e^2 != sum rho).

Speed
-----
Every Python CustomFactor callback carries a fixed GTSAM/pybind11 overhead per call.
`SphereObservationCache` therefore evaluates every residual and Jacobian of one Values in a single
numpy pass (on the first callback of a pass) and the per-factor callbacks only hand out slices of
the cached arrays (the pose and intrinsics blocks of every factor are laid out once per pass in one
buffer). A new pass is detected by the callback of the first factor of the cache, a callback out of
index order, or a different Values object (the cache holds a reference to the last one, so identity
is meaningful); the cache then re-reads all variables and recomputes only when they changed. GTSAM
evaluates the (non-sendable) custom factors serially in graph order, so a full-graph error() or
linearize() always starts with the first factor. Not detected: a Values object mutated in place
(Values.update) between hand calls of consecutive factors k, k+1; use a new Values instead.

The same arrays also serve code that needs no callbacks at all (the Schur-complement solver of
omnisfm.bundle.schur and the vectorised cost of omnisfm.bundle.graph.Round.error): `cost()` is the observation part of the graph error and
`whitened()` the rows and Jacobians of the factors' linearisation.

pybind11 passes a Python-owned Values by reference, but a Values owned by C++ (e.g. inside
gtsam.LevenbergMarquardtOptimizer) is COPIED for every callback; that costs O(number of
variables) per call and defeats the cache's identity test, so every callback then re-reads the
variables (correct, slow). omnisfm.bundle.optimise therefore runs the LM loop of calib.optim.lm over
Python-owned Values.
"""
from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

import gtsam
import numpy as np

from calib.camera.sphere import N_INTRINSICS, tilt_derivatives, tilt_matrix
from calib.optim import robust
from calib.optim.robust import INVALID_RESIDUAL_PX, Loss
from omnisfm.bundle import kernels as _kernels

logger = logging.getLogger(__name__)

__all__ = [
    "INVALID_RESIDUAL_PX",
    "RobustLoss",
    "FactorLayout",
    "SphereObservationCache",
    "RoundState",
    "pose_key",
    "point_key",
    "intrinsics_key",
    "pose3_from_cam_from_world",
    "cam_from_world_from_pose3",
    "distance_factor",
    "unit_noise",
]


def pose_key(i: int) -> int:
    return gtsam.symbol("x", int(i))


def point_key(j: int) -> int:
    return gtsam.symbol("l", int(j))


_POINT_CHR = gtsam.symbol("l", 0)


def point_keys(js) -> list[int]:
    """[point_key(j) for j in js] at once (GTSAM's Symbol key: the character in the top 8 bits,
    the index in the low 56)."""
    return (np.asarray(js, dtype=np.int64) | _POINT_CHR).tolist()


def intrinsics_key(c: int) -> int:
    return gtsam.symbol("k", int(c))


def pose3_from_cam_from_world(R_cam_from_world: np.ndarray, t_cam_from_world: np.ndarray) -> gtsam.Pose3:
    """cam_from_world (R (3,3), t (3,)) -> GTSAM Pose3 world_from_cam = (R^T, -R^T t)."""
    R = np.asarray(R_cam_from_world, dtype=float)
    t = np.asarray(t_cam_from_world, dtype=float).reshape(3)
    if R.shape != (3, 3):
        raise ValueError(f"R_cam_from_world must have shape (3, 3), got {R.shape}")
    return gtsam.Pose3(gtsam.Rot3(R.T), -R.T @ t)


def _pose3_row(pose: gtsam.Pose3) -> np.ndarray:
    """A Pose3 as gtsam.utilities.extractPose3 gives it: (12,) rotation row-major, translation."""
    return np.r_[pose.rotation().matrix().ravel(), np.asarray(pose.translation(), dtype=float)]


def cam_from_world_from_pose3(pose: gtsam.Pose3) -> tuple[np.ndarray, np.ndarray]:
    """GTSAM Pose3 world_from_cam -> cam_from_world (R (3,3), t (3,))."""
    R_wc = pose.rotation().matrix()
    t_wc = np.asarray(pose.translation(), dtype=float)
    return R_wc.T.copy(), -R_wc.T @ t_wc


@dataclass(frozen=True)
class RobustLoss:
    """Per-observation loss rho(e) of the whitened residual norm e = |r| / sigma: the loss of
    calib.optim.robust with scale k (the threshold in whitened units), which is GTSAM's
    noiseModel.mEstimator Huber / Cauchy with threshold k. kind: a calib.optim.robust.Loss or its
    value ("none" is Loss.LINEAR)."""

    kind: Loss | str = Loss.LINEAR
    k: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "kind", robust.as_loss(self.kind))
        if not self.k > 0:
            raise ValueError(f"robust loss threshold must be positive, got {self.k}")

    def rho(self, e: np.ndarray) -> np.ndarray:
        """rho(e) = 1/2 k^2 rho_robust((e / k)^2); e^2 / 2 without a loss."""
        return robust.cost_terms(e, self.kind, self.k)

    def weight(self, e: np.ndarray) -> np.ndarray:
        """IRLS weight w(e) = rho'(e) / e."""
        return robust.weights(e, self.kind, self.k)


@dataclass(frozen=True)
class FactorLayout:
    """Which variables the observations connect to.

    free_image[i]: image i's pose is a variable (else a constant); free_point[j] likewise;
    free_index[c]: indices into INTRINSIC_NAMES of camera c's free intrinsics (may be empty:
    then camera c has no intrinsics variable)."""

    free_image: np.ndarray
    free_point: np.ndarray
    free_index: tuple[np.ndarray, ...]


@dataclass(frozen=True, eq=False)
class RoundState:
    """The variables of a round as arrays (the cache's form), free and held alike: params
    (n_cameras, 12), R (n_images, 3, 3) and t (n_images, 3) cam_from_world, points (P, 3) world
    (metres); extra: the extra Pose3 variables (gtsam.Values, e.g. omnisfm.bundle.rig's
    rig_from_cam) or None. The Schur stepper's LM iterates on these (omnisfm.bundle.schur.
    Columns.retract); gtsam.Values are made of them only where GTSAM evaluates factors
    (SphereObservationCache.values_of). A state is never mutated."""

    params: np.ndarray
    R: np.ndarray
    t: np.ndarray
    points: np.ndarray
    extra: object = None

    @property
    def arrays(self) -> tuple:
        """(params, R, t, points)."""
        return self.params, self.R, self.t, self.points


class SphereObservationCache:
    """Residuals and Jacobians of M observations, evaluated for a whole Values at once.

    Constant parts (fixed poses, fixed points, fixed intrinsic components) come from the
    initial arrays given here. obs_image, obs_point (M,) int; obs_pixels (M, 2);
    image_camera (n_images,) int; params (n_cameras, 12); R (n_images, 3, 3), t (n_images, 3)
    cam_from_world; points (P, 3) world; sigma (pixels) and loss whiten the residuals.

    The cache keeps the observations sorted by point (stable): its row m is input observation
    obs_index[m], and every per-row array (obs_*, res, valid, J_*) is in that order. The factors of
    `make_factors` are one per observed point, in point order; factor f covers the rows
    factor_start[f]:factor_start[f + 1].
    """

    def __init__(self, layout: FactorLayout, image_camera, params, R, t, points,
                 obs_image, obs_point, obs_pixels, *, sigma: float = 1.0, loss: RobustLoss | None = None):
        self.layout = layout
        self.image_camera = np.asarray(image_camera, dtype=int)
        self.params = np.array(params, dtype=float)
        self.R = np.array(R, dtype=float)
        self.t = np.array(t, dtype=float)
        self.points = np.array(points, dtype=float)
        self.sigma = float(sigma)
        self.loss = loss if loss is not None else RobustLoss()
        obs_point = np.asarray(obs_point, dtype=int)
        self.obs_index = np.argsort(obs_point, kind="stable")
        self.obs_image = np.asarray(obs_image, dtype=int)[self.obs_index]
        self.obs_point = obs_point[self.obs_index]
        self.obs_pixels = np.asarray(obs_pixels, dtype=float)[self.obs_index]
        self.obs_camera = self.image_camera[self.obs_image]
        self.M = len(self.obs_image)
        self._free_images = np.flatnonzero(layout.free_image)
        self._free_points = np.flatnonzero(layout.free_point)
        self._free_cams = [c for c, idx in enumerate(layout.free_index) if len(idx)]
        self._point_keys = point_keys(self._free_points)
        self.n_variables = len(self._free_images) + len(self._free_points) + len(self._free_cams)
        self._cam_groups = [np.flatnonzero(self.obs_camera == c) for c in range(len(self.params))]
        self._pose_keys = np.array([pose_key(i) for i in self._free_images], dtype=np.int64)
        # Factors: one per observed point.
        if self.M:
            first = np.r_[True, self.obs_point[1:] != self.obs_point[:-1]]
            self.factor_start = np.r_[np.flatnonzero(first), self.M]
        else:
            self.factor_start = np.zeros(1, dtype=int)
        self.factor_point = self.obs_point[self.factor_start[:-1]]
        self.n_factors = len(self.factor_point)
        self.state = None
        self._tilt_key = None
        self._have_eval = False
        self._have_jac = False
        self._blocks_for = -1
        self._factor_data = None
        # State of the pass protocol.
        self._last = -2
        self._last_values = None
        self.n_evaluations = 0  # vectorised passes actually computed
        self.n_calls = 0  # factor callbacks served

    # -- variables <-> arrays ---------------------------------------------------------------
    def initial_state(self, extra=None) -> RoundState:
        """The cache's initial state (its constant parts), with the extra variables `extra`."""
        return RoundState(self.params, self.R, self.t, self.points, extra)

    def variables_of(self, keys) -> tuple:
        """The round's variables with these keys as (key, kind, index) for values_of: kind "x"
        a free pose (image index), "l" a free point, "k" a camera's free intrinsics, "e" an extra
        variable; KeyError for a key that is none of them."""
        lay, out = self.layout, []
        for k in keys:
            sym = gtsam.Symbol(k)
            ch, i = chr(sym.chr()), int(sym.index())
            if ch == "x" and i < len(lay.free_image) and lay.free_image[i]:
                out.append((k, "x", i))
            elif ch == "l" and i < len(lay.free_point) and lay.free_point[i]:
                out.append((k, "l", i))
            elif ch == "k" and i < len(lay.free_index) and len(lay.free_index[i]):
                out.append((k, "k", i))
            elif ch not in "xlk":
                out.append((k, "e", i))
            else:
                raise KeyError(f"{sym} is not a variable of the round")
        return tuple(out)

    def values_of(self, state: RoundState, variables=None) -> gtsam.Values:
        """gtsam.Values of `state`: every free variable and the extra ones (variables None), or
        only `variables` (from variables_of, e.g. those of the gauge and prior factors)."""
        out = gtsam.Values()
        if variables is None:
            for i in self._free_images:
                out.insert(pose_key(i), pose3_from_cam_from_world(state.R[i], state.t[i]))
            ins = out.insert  # as a Vector (3,): gtsam.utilities.extractVectors reads them back at once
            for key, p in zip(self._point_keys, state.points[self._free_points]):
                ins(key, p)
            for c in self._free_cams:
                out.insert(intrinsics_key(c), state.params[c, self.layout.free_index[c]].copy())
            if state.extra is not None:
                out.insert(state.extra)
            return out
        for k, kind, i in variables:
            if kind == "x":
                out.insert(k, pose3_from_cam_from_world(state.R[i], state.t[i]))
            elif kind == "l":
                out.insert(k, state.points[i].copy())
            elif kind == "k":
                out.insert(k, state.params[i, self.layout.free_index[i]].copy())
            elif state.extra is not None and state.extra.exists(k):
                out.insert(k, state.extra.atPose3(k))
            else:
                raise KeyError(f"{gtsam.Symbol(k)} is not a variable of the round")
        return out

    def read_state(self, values: gtsam.Values, extra_keys=()) -> RoundState:
        """The state of `values` (`read`), with the extra variables extra_keys taken from it."""
        extra = None
        if len(extra_keys):
            extra = gtsam.Values()
            for k in extra_keys:
                extra.insert(k, values.atPose3(k))
        return RoundState(*self.read(values), extra)

    @functools.cached_property
    def _pose0(self) -> np.ndarray:
        """The free poses as values_of inserts them at the initial state, to read them back exactly
        (a Pose3 round trip changes t by an ulp; read() returns the initial arrays for a pose still
        initial)."""
        return np.array([_pose3_row(pose3_from_cam_from_world(self.R[i], self.t[i])) for i in self._free_images])

    def read(self, values: gtsam.Values):
        """Return (params, R, t, points) with the free parts taken from `values`."""
        params = self.params.copy()
        R = self.R.copy()
        t = self.t.copy()
        points = self.points.copy()
        for c in self._free_cams:
            params[c, self.layout.free_index[c]] = values.atVector(intrinsics_key(c))
        if len(self._free_images):
            # all Pose3 values at once (rows R_world_from_cam row-major, t), in key order: ours
            # (pose_key, increasing with the image) unless other Pose3 variables are present
            P = gtsam.utilities.extractPose3(values)
            if P.shape[0] != len(self._free_images):
                P = P[np.isin(np.array(gtsam.utilities.allPose3s(values).keys(), dtype=np.int64), self._pose_keys)]
            moved = np.any(P != self._pose0, axis=1)
            if moved.any():
                R_wc = P[moved, :9].reshape(-1, 3, 3)
                idx = self._free_images[moved]
                R[idx] = np.transpose(R_wc, (0, 2, 1))
                t[idx] = -np.einsum("nji,nj->ni", R_wc, P[moved, 9:])
        if len(self._free_points):
            # All Vector values with symbol character 'l', in key (= point index) order; only ours
            # when the count matches (a foreign 'l' variable would make it disagree).
            pts = gtsam.utilities.extractVectors(values, "l")
            if pts.shape == (len(self._free_points), 3):
                points[self._free_points] = pts
            else:
                points[self._free_points] = [values.atPoint3(k) for k in self._point_keys]
        return params, R, t, points

    # -- evaluation -----------------------------------------------------------------------------
    def evaluate(self, params, R, t, points, with_jacobians: bool):
        """One pass over all rows (the compiled kernel omnisfm.bundle.kernels.project_observations,
        calib.camera.sphere.project_in_cam row by row). Sets res (M, 2) px, valid (M,), x_cam
        (M, 3) and, with_jacobians, J_pose (M, 2, 6) (GTSAM right perturbation of world_from_cam),
        J_point (M, 2, 3) (world point) and J_intr_full (M, 2, 12), for every row whatever the
        layout (zero for rows that cannot be projected). Whitening: e (M,) = |res| / sigma, rho
        (M,), w (M,) IRLS weights."""
        M = self.M
        params = np.ascontiguousarray(params, dtype=float)
        R = np.ascontiguousarray(R, dtype=float)
        res, valid, x_cam = np.empty((M, 2)), np.empty(M, dtype=bool), np.empty((M, 3))
        shape = (M, 2) if with_jacobians else (0, 2)
        J_pose, J_point, J_intr = np.empty(shape + (6,)), np.empty(shape + (3,)), np.empty(shape + (N_INTRINSICS,))
        Rp, dRx, dRy = self._tilts(params[:, 10:12])
        # calib.camera.sphere.project_in_cam and the pose Jacobian, row by row in C
        _kernels.project_observations(params, self.obs_camera, R, np.ascontiguousarray(t, dtype=float),
                                      np.ascontiguousarray(points, dtype=float), self.obs_image, self.obs_point,
                                      self.obs_pixels, Rp, dRx, dRy, with_jacobians, res, valid, x_cam, J_pose,
                                      J_point, J_intr)
        bad = ~valid  # the kernel's valid: projectable with a finite residual
        has_bad = bool(bad.any())
        if has_bad:
            res[bad] = INVALID_RESIDUAL_PX
        self.res, self.valid, self.x_cam = res, ~bad, x_cam
        self.state = (params, R, t, points)
        self._have_eval = True
        self.n_evaluations += 1
        self.e = np.sqrt(res[:, 0] ** 2 + res[:, 1] ** 2) / self.sigma
        self.rho = self.loss.rho(self.e)
        self.w = self.loss.weight(self.e)
        if with_jacobians:
            if has_bad:
                J_pose[bad] = 0.0
                J_point[bad] = 0.0
                J_intr[bad] = 0.0
            self.J_pose, self.J_point, self.J_intr_full = J_pose, J_point, J_intr
        self._have_jac = with_jacobians

    def _tilts(self, tilt: np.ndarray):
        """Per camera R_p and its derivatives (n_cameras, 3, 3) each, kept while the tilts stay."""
        if self._tilt_key is None or not np.array_equal(self._tilt_key, tilt):
            mats = [(tilt_matrix(tx, ty),) + tilt_derivatives(tx, ty) for tx, ty in tilt]
            self._tilt_mats = tuple(np.ascontiguousarray([m[k] for m in mats]) for k in range(3))
            self._tilt_key = tilt.copy()
        return self._tilt_mats

    def ensure(self, params, R, t, points, with_jacobians: bool) -> None:
        """Make the cache correspond to this state (recomputing only if it changed)."""
        same = self._have_eval and all(np.array_equal(a, b) for a, b in zip((params, R, t, points), self.state))
        if not same or (with_jacobians and not self._have_jac):
            self.evaluate(params, R, t, points, with_jacobians=with_jacobians or (same and self._have_jac))

    def sync(self, values: gtsam.Values, with_jacobians: bool) -> None:
        """Make the cache correspond to `values` (recomputing only if the variables changed)."""
        self.ensure(*self.read(values), with_jacobians=with_jacobians)

    def subset(self, rows, layout: FactorLayout | None = None) -> "SphereObservationCache":
        """A cache of this one's rows `rows` (indices into this cache's order, increasing), with the
        current state as its initial state and, if this cache has been evaluated, its arrays."""
        rows = np.asarray(rows, dtype=int)
        params, R, t, points = self.state if self.state is not None else (self.params, self.R, self.t, self.points)
        new = SphereObservationCache(layout if layout is not None else self.layout, self.image_camera,
                                     params, R, t, points, self.obs_image[rows], self.obs_point[rows],
                                     self.obs_pixels[rows], sigma=self.sigma, loss=self.loss)
        new.obs_index = self.obs_index[rows][new.obs_index]
        if self._have_eval:
            # every row (in the same order): the arrays are shared, as no pass writes into them
            src = None if len(rows) == self.M else rows[np.argsort(self.obs_point[rows], kind="stable")]
            new.state = (new.params, new.R, new.t, new.points)
            names = ("res", "valid", "x_cam", "e", "rho", "w")
            names += ("J_pose", "J_point", "J_intr_full") if self._have_jac else ()
            for name in names:
                a = getattr(self, name)
                setattr(new, name, a if src is None else a[src])
            new._have_eval, new._have_jac = True, self._have_jac
        return new

    def cost(self) -> float:
        """sum_k rho(e_k): the observation factors' part of the graph error at the cached state."""
        return float(np.sum(self.rho))

    def whitened(self):
        """(s (M,), r_w (M, 2)): the linearisation rows are s_k * J_k and r_w = s_k * r_k with
        s_k = sqrt(w_k) / sigma (IRLS, per observation)."""
        s = np.sqrt(self.w) / self.sigma
        return s, self.res * s[:, None]

    def error_rows(self) -> np.ndarray:
        """(M, 2) rows whose 1/2 |.|^2 is rho(e_k) (the factors' error-only return)."""
        if self.loss.kind is Loss.LINEAR:
            return self.res / self.sigma
        with np.errstate(all="ignore"):
            scale = np.where(self.e > 0, np.sqrt(2.0 * self.rho) / self.e, 0.0)
        return self.res * (scale / self.sigma)[:, None]

    # -- factors --------------------------------------------------------------------------------
    def factor_keys(self, f: int) -> list[int]:
        """Keys of factor f: the point (if a variable), observing free poses, cameras with free
        intrinsics."""
        return self._factor_layout()[0][f]

    def _factor_layout(self):
        """Per factor: keys and the (offset, size, dim) of its pose / intrinsics blocks in the block
        buffer; per row the buffer destination of its pose and intrinsics Jacobian entries."""
        if self._factor_data is not None:
            return self._factor_data
        lay, M = self.layout, self.M
        fs = self.factor_start
        fid = np.repeat(np.arange(self.n_factors), np.diff(fs))
        m_f = np.diff(fs)
        local = np.arange(M) - fs[fid]
        n_img, n_cam = len(lay.free_image), len(lay.free_index)
        # slots: (factor, image) with a free pose, then (factor, camera) with free intrinsics
        pose_rows = np.flatnonzero(lay.free_image[self.obs_image])
        pk, pinv = np.unique(fid[pose_rows] * n_img + self.obs_image[pose_rows], return_inverse=True)
        dims_c = np.array([len(ix) for ix in lay.free_index], dtype=int)
        cam_rows = np.flatnonzero(dims_c[self.obs_camera] > 0)
        ck, cinv = np.unique(fid[cam_rows] * n_cam + self.obs_camera[cam_rows], return_inverse=True)
        sizes = np.r_[2 * m_f[pk // n_img] * 6, 2 * m_f[ck // n_cam] * dims_c[ck % n_cam]].astype(int)
        offsets = np.r_[0, np.cumsum(sizes)]
        n_pose_slots = len(pk)
        # destination of row k's (2, 6) pose block: offset + (2 l + r) * 6 + col
        rr = np.arange(2)[:, None] * 6 + np.arange(6)[None, :]
        pose_dest = (offsets[pinv] + 12 * local[pose_rows])[:, None, None] + rr[None]
        cam_dest = {}
        for c in range(n_cam):
            d = dims_c[c]
            if not d:
                continue
            sel = self.obs_camera[cam_rows] == c
            rows_c = cam_rows[sel]
            rr = np.arange(2)[:, None] * d + np.arange(d)[None, :]
            cam_dest[c] = (rows_c, (offsets[n_pose_slots + cinv[sel]] + 2 * d * local[rows_c])[:, None, None] + rr[None])
        keys = [[] for _ in range(self.n_factors)]
        slots = [[] for _ in range(self.n_factors)]
        fpt = lay.free_point[self.factor_point]
        for f in np.flatnonzero(fpt).tolist():
            keys[f].append(point_key(self.factor_point[f]))
        for s, key in enumerate(pk.tolist()):
            f, i = divmod(key, n_img)
            keys[f].append(pose_key(i))
            slots[f].append((int(offsets[s]), int(sizes[s]), 6))
        for s, key in enumerate(ck.tolist()):
            f, c = divmod(key, n_cam)
            keys[f].append(intrinsics_key(c))
            q = n_pose_slots + s
            slots[f].append((int(offsets[q]), int(sizes[q]), int(dims_c[c])))
        self._factor_data = (keys, slots, fpt.tolist(), pose_rows, pose_dest, cam_dest, int(offsets[-1]))
        self._buf = np.zeros(int(offsets[-1]))
        return self._factor_data

    def _fill_blocks(self) -> None:
        """Lay the whitened Jacobians of the current pass out for the callbacks."""
        if self._blocks_for == self.n_evaluations:
            return
        _, _, _, pose_rows, pose_dest, cam_dest, _ = self._factor_layout()
        s, rw = self.whitened()
        self._rw_flat = rw.ravel()
        self._jx_flat = (self.J_point * s[:, None, None]).reshape(2 * self.M, 3)
        buf = self._buf
        buf[pose_dest] = self.J_pose[pose_rows] * s[pose_rows, None, None]
        for c, (rows_c, dest) in cam_dest.items():
            buf[dest] = self.J_intr_full[rows_c][:, :, self.layout.free_index[c]] * s[rows_c, None, None]
        self._blocks_for = self.n_evaluations

    def callback(self, f: int, this, values, H):
        """The CustomFactor error function of factor f (point factor_point[f]): returns its
        2 m_f rows (see the module docstring: error-only rows or IRLS-whitened rows)."""
        if f == 0 or f != self._last + 1 or values is not self._last_values:
            self.sync(values, with_jacobians=H is not None)
            self._last_values = values
        elif H is not None and not self._have_jac:
            self.evaluate(*self.state, with_jacobians=True)
        self._last = f
        self.n_calls += 1
        a, b = 2 * int(self.factor_start[f]), 2 * int(self.factor_start[f + 1])
        if H is not None:
            self._fill_blocks()
            _, slots, fpt, *_ = self._factor_data
            q = 0
            if fpt[f]:
                H[0] = self._jx_flat[a:b]
                q = 1
            buf = self._buf
            for off, size, dim in slots[f]:
                H[q] = buf[off:off + size].reshape(-1, dim)
                q += 1
            return self._rw_flat[a:b]
        if self._err_for != self.n_evaluations:
            self._err_flat = self.error_rows().ravel()
            self._err_for = self.n_evaluations
        return self._err_flat[a:b]

    _err_for = -1

    def make_factors(self) -> list[gtsam.CustomFactor]:
        """One CustomFactor per observed point (Unit noise model, see the module docstring), in
        point order (the first one starts a pass)."""
        keys = self._factor_layout()[0]
        cb = self.callback
        factors = []
        for f in range(self.n_factors):
            factors.append(gtsam.CustomFactor(unit_noise(2 * int(self.factor_start[f + 1] - self.factor_start[f])),
                                              keys[f], lambda this, v, H, f=f: cb(f, this, v, H)))
        return factors


_UNIT_CACHE: dict = {}


def unit_noise(d: int) -> gtsam.noiseModel.Unit:
    """gtsam.noiseModel.Unit of dimension d (one shared instance per d)."""
    if d not in _UNIT_CACHE:
        _UNIT_CACHE[d] = gtsam.noiseModel.Unit.Create(d)
    return _UNIT_CACHE[d]


def distance_factor(key_a: int | None, key_b: int, kind: str, distance: float, sigma: float,
                    constant_a: np.ndarray | None = None) -> gtsam.CustomFactor:
    """Scale gauge: r = |c_b - c_a| - distance (metres), sigma in metres.

    kind "pose": c is the camera centre, the translation of the Pose3 world_from_cam; its right
    perturbation moves it by R_wc v, so d r / d xi_b = (0, u^T R_wc) with u = (c_b - c_a)/|.|.
    kind "point": c is the Point3, d r / d c_b = u^T, d r / d c_a = -u^T.
    key_a None: c_a is the constant `constant_a` (3,).
    """
    noise = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma))

    def centre(v, key):
        if kind == "pose":
            p = v.atPose3(key)
            return np.asarray(p.translation(), dtype=float), p.rotation().matrix()
        return np.asarray(v.atPoint3(key), dtype=float), None

    def jac(u, Rm):
        if kind == "pose":
            return np.concatenate([np.zeros(3), u @ Rm])[None, :]
        return u[None, :]

    def err(this, v, H):
        cb, Rb = centre(v, key_b)
        if key_a is None:
            ca, Ra = np.asarray(constant_a, dtype=float), None
        else:
            ca, Ra = centre(v, key_a)
        d = cb - ca
        n = float(np.linalg.norm(d))
        u = d / n if n > 0 else np.zeros(3)
        if H is not None:
            if key_a is None:
                H[0] = jac(u, Rb)
            else:
                H[0] = -jac(u, Ra)
                H[1] = jac(u, Rb)
        return np.array([n - distance])

    keys = [key_b] if key_a is None else [key_a, key_b]
    return gtsam.CustomFactor(noise, keys, err)

"""Sphere-model reprojection factors for GTSAM, evaluated in one vectorised pass per Values.

Frames and conventions
----------------------
Our poses are cam_from_world: x_cam = R X + t (metres). GTSAM's Pose3 variable in the graph is
world_from_cam, T_wc = (R^T, -R^T t). The conversion happens ONLY in `pose3_from_cam_from_world`
and `cam_from_world_from_pose3`.

GTSAM's Pose3 tangent is xi = (omega, v) (rad, m) with the RIGHT perturbation
T_wc' = T_wc Exp(xi). Then T_cw' = Exp(-xi) T_cw and, to first order,

    x_cam' = Exp(-xi) x_cam = x_cam - omega x x_cam - v = x_cam + [x_cam]_x omega - v,

so d x_cam / d omega = [x_cam]_x and d x_cam / d v = -I. This is exactly minus
`calib.camera.pose_jacobian` (the left perturbation of cam_from_world, (w, tau)):

    d pixel / d xi = -pose_jacobian(x_cam, d_point)                      (2, 6)
    d pixel / d X_world = d_point @ R_cam_from_world                       (2, 3)
    d pixel / d theta_free = d_intrinsics[:, free_index]                   (2, n_free)

Residual (pixels) = projected - measured; the noise model divides by sigma (and applies the robust
loss).

Speed
-----
A Python CustomFactor callback costs about 8 us of GTSAM/pybind overhead per linearisation call.
`SphereObservationCache` therefore evaluates every residual and Jacobian of one Values in a single
numpy pass (on the first callback of a pass) and the per-factor callbacks only read rows of the
cached arrays. A new pass is detected by the callback of the first factor of the cache, a callback out of index
order, or a different Values object (the cache holds a reference to the last one, so identity is
meaningful); the cache then re-reads all variables and recomputes only when they changed. GTSAM
evaluates the (non-sendable) custom factors serially in graph order, so a full-graph error() or
linearize() always starts with the first factor. Not detected: a Values object mutated in place
(Values.update) between hand calls of consecutive factors k, k+1; use a new Values instead.

pybind11 passes a Python-owned Values by reference, but a Values owned by C++ (e.g. inside
gtsam.LevenbergMarquardtOptimizer) is COPIED for every callback; that costs O(number of
variables) per call and defeats the cache's identity test, so every callback then re-reads the
variables (correct, slow). omnisfm.bundle therefore runs its own LM loop over Python-owned Values.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import gtsam
import numpy as np

from calib import so3
from calib.camera import N_INTRINSICS, project_in_cam

logger = logging.getLogger(__name__)

#: Residual (pixels, per coordinate) given to an observation whose ray cannot be projected
#: (p_z <= 0) at the current estimate; its Jacobians are zero. It makes LM reject such steps.
INVALID_RESIDUAL_PX = 1e5


def pose_key(i: int) -> int:
    return gtsam.symbol("x", int(i))


def point_key(j: int) -> int:
    return gtsam.symbol("l", int(j))


def intrinsics_key(c: int) -> int:
    return gtsam.symbol("k", int(c))


def pose3_from_cam_from_world(R_cam_from_world: np.ndarray, t_cam_from_world: np.ndarray) -> gtsam.Pose3:
    """cam_from_world (R (3,3), t (3,)) -> GTSAM Pose3 world_from_cam = (R^T, -R^T t)."""
    R = np.asarray(R_cam_from_world, dtype=float)
    t = np.asarray(t_cam_from_world, dtype=float).reshape(3)
    if R.shape != (3, 3):
        raise ValueError(f"R_cam_from_world must have shape (3, 3), got {R.shape}")
    return gtsam.Pose3(gtsam.Rot3(R.T), -R.T @ t)


def cam_from_world_from_pose3(pose: gtsam.Pose3) -> tuple[np.ndarray, np.ndarray]:
    """GTSAM Pose3 world_from_cam -> cam_from_world (R (3,3), t (3,))."""
    R_wc = pose.rotation().matrix()
    t_wc = np.asarray(pose.translation(), dtype=float)
    return R_wc.T.copy(), -R_wc.T @ t_wc


@dataclass(frozen=True)
class FactorLayout:
    """Which variables the observations connect to.

    free_image[i]: image i's pose is a variable (else a constant); free_point[j] likewise;
    free_index[c]: indices into INTRINSIC_NAMES of camera c's free intrinsics (may be empty:
    then camera c has no intrinsics variable)."""

    free_image: np.ndarray
    free_point: np.ndarray
    free_index: tuple[np.ndarray, ...]


class SphereObservationCache:
    """Residuals and Jacobians of M observations, evaluated for a whole Values at once.

    Constant parts (fixed poses, fixed points, fixed intrinsic components) come from the
    initial arrays given here. obs_image, obs_point (M,) int; obs_pixels (M, 2);
    image_camera (n_images,) int; params (n_cameras, 12); R (n_images, 3, 3), t (n_images, 3)
    cam_from_world; points (P, 3) world.
    """

    def __init__(self, layout: FactorLayout, image_camera, params, R, t, points,
                 obs_image, obs_point, obs_pixels):
        self.layout = layout
        self.image_camera = np.asarray(image_camera, dtype=int)
        self.params = np.array(params, dtype=float)
        self.R = np.array(R, dtype=float)
        self.t = np.array(t, dtype=float)
        self.points = np.array(points, dtype=float)
        self.obs_image = np.asarray(obs_image, dtype=int)
        self.obs_point = np.asarray(obs_point, dtype=int)
        self.obs_pixels = np.asarray(obs_pixels, dtype=float)
        self.obs_camera = self.image_camera[self.obs_image]
        self.M = len(self.obs_image)
        self._free_images = np.flatnonzero(layout.free_image)
        self._free_points = np.flatnonzero(layout.free_point)
        self._free_cams = [c for c, idx in enumerate(layout.free_index) if len(idx)]
        self._point_keys = [point_key(j) for j in self._free_points]
        self.n_variables = len(self._free_images) + len(self._free_points) + len(self._free_cams)
        self._cam_groups = [np.flatnonzero(self.obs_camera == c) for c in range(len(self.params))]
        # Plain Python lists: the callbacks index them (faster than numpy scalars).
        self._fi = layout.free_image[self.obs_image].tolist()
        self._fp = layout.free_point[self.obs_point].tolist()
        self._oc = self.obs_camera.tolist()
        self._has_intr = [len(idx) > 0 for idx in layout.free_index]
        row_in_cam = np.empty(self.M, dtype=int)
        for rows in self._cam_groups:
            row_in_cam[rows] = np.arange(len(rows))
        self._row_in_cam = row_in_cam.tolist()
        # State of the pass protocol.
        self._first = 0
        self._last = -2
        self._last_values = None
        self._have_eval = False
        self._have_jac = False
        self.n_evaluations = 0  # vectorised passes actually computed
        self.n_calls = 0  # factor callbacks served

    # -- variables <-> arrays ---------------------------------------------------------------
    def insert_initial(self, values: gtsam.Values) -> None:
        """Insert the free variables at the cache's current state into `values`."""
        for i in self._free_images:
            values.insert(pose_key(i), pose3_from_cam_from_world(self.R[i], self.t[i]))
        for j in self._free_points:
            values.insert(point_key(j), self.points[j].copy())
        for c in self._free_cams:
            values.insert(intrinsics_key(c), self.params[c, self.layout.free_index[c]].copy())

    def read(self, values: gtsam.Values):
        """Return (params, R, t, points) with the free parts taken from `values`."""
        params = self.params.copy()
        R = self.R.copy()
        t = self.t.copy()
        points = self.points.copy()
        for c in self._free_cams:
            params[c, self.layout.free_index[c]] = values.atVector(intrinsics_key(c))
        for i in self._free_images:
            R[i], t[i] = cam_from_world_from_pose3(values.atPose3(pose_key(i)))
        if len(self._free_points):
            # All Point3 values with symbol character 'l', in key (= point index) order; only ours
            # when the count matches (a foreign 'l' variable would make it disagree).
            pts = gtsam.utilities.extractVectors(values, "l")
            if pts.shape == (len(self._free_points), 3):
                points[self._free_points] = pts
            else:
                points[self._free_points] = [values.atPoint3(k) for k in self._point_keys]
        return params, R, t, points

    # -- evaluation -----------------------------------------------------------------------------
    def evaluate(self, params, R, t, points, with_jacobians: bool):
        """Vectorised pass. Sets res (M, 2) px, valid (M,), x_cam (M, 3) and, with_jacobians,
        J_pose (M, 2, 6) (GTSAM right perturbation of world_from_cam), J_point (M, 2, 3)
        (world point), J_intr (list per camera of (m_c, 2, n_free_c) in that camera's order)."""
        Ro = R[self.obs_image]
        Xo = points[self.obs_point]
        x_cam = np.einsum("mij,mj->mi", Ro, Xo) + t[self.obs_image]
        res = np.empty((self.M, 2))
        valid = np.empty(self.M, dtype=bool)
        d_point = np.empty((self.M, 2, 3)) if with_jacobians else None
        J_intr = np.zeros((self.M, 2, N_INTRINSICS)) if with_jacobians else None
        for c, rows in enumerate(self._cam_groups):
            if not len(rows):
                continue
            pr = project_in_cam(params[c], x_cam[rows], with_jacobians=with_jacobians)
            res[rows] = pr.pixels - self.obs_pixels[rows]
            valid[rows] = pr.valid
            if with_jacobians:
                d_point[rows] = pr.d_point
                J_intr[rows] = pr.d_intrinsics
        bad = ~(valid & np.all(np.isfinite(res), axis=1))
        res[bad] = INVALID_RESIDUAL_PX
        self.res, self.valid, self.x_cam = res, ~bad, x_cam
        self.state = (params, R, t, points)
        self._have_eval = True
        self.n_evaluations += 1
        if with_jacobians:
            d_point[bad] = 0.0
            J_intr[bad] = 0.0
            self.J_pose = np.concatenate([d_point @ so3.skew(x_cam), -d_point], axis=2)
            self.J_point = d_point @ Ro
            # Per camera, only its free components, as one contiguous block (m_c, 2, n_free_c).
            self._intr_blocks = [np.ascontiguousarray(J_intr[rows][:, :, idx]) if len(idx) else None
                                 for rows, idx in zip(self._cam_groups, self.layout.free_index)]
            self.J_intr_full = J_intr
        self._have_jac = with_jacobians

    def sync(self, values: gtsam.Values, with_jacobians: bool) -> None:
        """Make the cache correspond to `values` (recomputing only if the variables changed)."""
        state = self.read(values)
        same = self._have_eval and all(np.array_equal(a, b) for a, b in zip(state, self.state))
        if not same or (with_jacobians and not self._have_jac):
            self.evaluate(*state, with_jacobians=with_jacobians or (same and self._have_jac))

    # -- factors --------------------------------------------------------------------------------
    def keys(self, k: int) -> list[int]:
        i, j, c = int(self.obs_image[k]), int(self.obs_point[k]), int(self.obs_camera[k])
        keys = []
        if self.layout.free_image[i]:
            keys.append(pose_key(i))
        if self.layout.free_point[j]:
            keys.append(point_key(j))
        if len(self.layout.free_index[c]):
            keys.append(intrinsics_key(c))
        return keys

    def callback(self, k: int, this, values, H):
        """The CustomFactor error function of observation k: returns the (2,) pixel residual."""
        if k == self._first or k != self._last + 1 or values is not self._last_values:
            self.sync(values, with_jacobians=H is not None)
            self._last_values = values
        elif H is not None and not self._have_jac:
            self.evaluate(*self.state, with_jacobians=True)
        self._last = k
        self.n_calls += 1
        if H is not None:
            s = 0
            if self._fi[k]:
                H[0] = self.J_pose[k]
                s = 1
            if self._fp[k]:
                H[s] = self.J_point[k]
                s += 1
            c = self._oc[k]
            if self._has_intr[c]:
                H[s] = self._intr_blocks[c][self._row_in_cam[k]]
        return self.res[k]

    def make_factors(self, noise_model) -> list[gtsam.CustomFactor]:
        """One CustomFactor per observation, in observation order (the first one starts a pass)."""
        self._first = 0
        cb = self.callback
        factors = []
        for k in range(self.M):
            factors.append(gtsam.CustomFactor(noise_model, self.keys(k),
                                              lambda this, v, H, k=k: cb(k, this, v, H)))
        return factors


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

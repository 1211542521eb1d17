"""Triangulation from unit bearing vectors (rays) of central cameras.

Rays may point anywhere on the sphere (``z < 0`` is valid for omnidirectional
cameras); nothing here uses ``x/z`` coordinates or ``z > 0``.  A point is "in
front" of a camera when its depth ALONG THE RAY is positive:
``lambda = ray_in_cam . (R_cam_from_world @ X + t_cam_from_world) > 0``.

Conventions: ``x_cam = R_cam_from_world @ x_world + t_cam_from_world``; the
camera centre is ``c = -R_cam_from_world^T @ t_cam_from_world``.  Angles are
in radians unless the name ends in ``_deg``; lengths are in world units.

Angular residual
----------------
For an observed unit ray ``r`` and predicted direction ``d = p / |p|`` with
``p = R X + t``, the residual is the 2-vector ``theta * u / |u|`` where
``u = B^T d`` is ``d`` expressed in an orthonormal tangent basis ``B`` (3x2)
of ``r`` and ``theta = angle(r, d)``.  Its norm is exactly the angle between
the observed ray and the direction from the camera centre to the point.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from calib.optim.lm import LMOptions, minimise

logger = logging.getLogger(__name__)

__all__ = [
    "TriangulationOptions",
    "TriangulationResult",
    "TriangulatedPoint",
    "tangent_basis",
    "angular_residuals",
    "whitening",
    "triangulate_midpoint",
    "triangulate_linear",
    "refine_points",
    "refine_point",
    "triangulate",
    "triangulate_tracks",
]


# ---------------------------------------------------------------------------
# angular residual on the sphere
# ---------------------------------------------------------------------------


def tangent_basis(rays: np.ndarray) -> np.ndarray:
    """Orthonormal tangent basis of unit rays: (..., 3) -> (..., 3, 2).

    Columns ``b1, b2`` satisfy ``b1 . r = b2 . r = 0`` and ``b1 x b2 = r``.
    """
    r = np.asarray(rays, dtype=float)
    axis = np.argmin(np.abs(r), axis=-1)
    a = np.eye(3)[axis]
    b1 = np.cross(r, a)
    b1 /= np.linalg.norm(b1, axis=-1, keepdims=True)
    b2 = np.cross(r, b1)
    return np.stack([b1, b2], axis=-1)


def _log_map_terms(rays: np.ndarray, basis: np.ndarray, d: np.ndarray):
    """u = B^T d, theta, k = theta/s, q = (s - theta c)/s^3 (series near 0)."""
    u = np.einsum("...ij,...i->...j", basis, d)
    c = np.einsum("...i,...i->...", rays, d)
    s = np.linalg.norm(u, axis=-1)
    theta = np.arctan2(s, c)
    small = s < 1e-6
    s_safe = np.where(small, 1.0, s)
    k = np.where(small, 1.0, theta / s_safe)
    q = np.where(small, 1.0 / 3.0, (s_safe - theta * c) / s_safe**3)
    return u, theta, k, q


def angular_residuals(
    rays_in_cam: np.ndarray, points_in_cam: np.ndarray, basis: np.ndarray | None = None
) -> np.ndarray:
    """Log-map angular residual (..., 2) of points seen along observed rays.

    ``rays_in_cam`` (..., 3) unit observed rays; ``points_in_cam`` (..., 3)
    points in the same camera frame.  The norm of each residual is the angle
    (radians) between the ray and the direction to the point.
    """
    r = np.asarray(rays_in_cam, dtype=float)
    p = np.asarray(points_in_cam, dtype=float)
    if basis is None:
        basis = tangent_basis(r)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = p / np.linalg.norm(p, axis=-1, keepdims=True)
    u, _, k, _ = _log_map_terms(r, basis, d)
    return k[..., None] * u


# ---------------------------------------------------------------------------
# input handling
# ---------------------------------------------------------------------------


def _broadcast_cameras(R, t, n: int, v: int) -> tuple[np.ndarray, np.ndarray]:
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    if R.shape == (v, 3, 3) and t.shape == (v, 3):
        return np.broadcast_to(R, (n, v, 3, 3)), np.broadcast_to(t, (n, v, 3))
    if R.shape == (n, v, 3, 3) and t.shape == (n, v, 3):
        return R, t
    raise ValueError(
        f"R_cams_from_world / t_cams_from_world must have shapes (V, 3, 3)/(V, 3) or "
        f"(N, V, 3, 3)/(N, V, 3) with N={n}, V={v}; got {R.shape} and {t.shape}"
    )


def _as_batch_rays(rays) -> tuple[np.ndarray, bool]:
    rays = np.asarray(rays, dtype=float)
    if rays.ndim == 2 and rays.shape[1] == 3:
        return rays[None], True
    if rays.ndim == 3 and rays.shape[2] == 3:
        return rays, False
    raise ValueError(f"rays must have shape (V, 3) or (N, V, 3); got {rays.shape}")


def _as_mask(mask, n: int, v: int) -> np.ndarray:
    if mask is None:
        return np.ones((n, v), dtype=bool)
    m = np.asarray(mask, dtype=bool)
    if m.shape == (v,):
        m = np.broadcast_to(m, (n, v))
    if m.shape != (n, v):
        raise ValueError(f"observed mask must have shape ({n}, {v}) or ({v},); got {m.shape}")
    return m


# ---------------------------------------------------------------------------
# linear methods
# ---------------------------------------------------------------------------


def triangulate_midpoint(
    rays_in_world_dirs: np.ndarray, centers_in_world: np.ndarray, weights: np.ndarray | None = None
) -> np.ndarray:
    """Multi-view midpoint triangulation (least-squares point closest to the lines).

    Minimises ``sum_i w_i |(I - d_i d_i^T)(X - c_i)|^2`` over X, i.e. solves
    ``sum_i w_i (I - d_i d_i^T) X = sum_i w_i (I - d_i d_i^T) c_i``.

    Parameters
    ----------
    rays_in_world_dirs : (V, 3) or (N, V, 3) ray directions in the world frame
        (any norm; normalised here).
    centers_in_world : (V, 3) or (N, V, 3) camera centres in the world frame.
    weights : optional (V,) or (N, V) weights (0 marks a missing view).

    Returns
    -------
    (3,) or (N, 3) points in the world; NaN where the lines are (nearly)
    parallel or fewer than two views are used.
    """
    d, single = _as_batch_rays(rays_in_world_dirs)
    n, v, _ = d.shape
    c = np.asarray(centers_in_world, dtype=float)
    if c.shape == (v, 3):
        c = np.broadcast_to(c, (n, v, 3))
    if c.shape != (n, v, 3):
        raise ValueError(
            f"centers_in_world must have shape ({v}, 3) or ({n}, {v}, 3); got {c.shape} "
            f"(rays {np.shape(rays_in_world_dirs)})"
        )
    w = np.ones((n, v)) if weights is None else np.broadcast_to(np.asarray(weights, float), (n, v))
    with np.errstate(invalid="ignore", divide="ignore"):
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    P = np.eye(3) - np.einsum("nvi,nvj->nvij", d, d)  # (N, V, 3, 3)
    A = np.einsum("nv,nvij->nij", w, P)
    b = np.einsum("nv,nvij,nvj->ni", w, P, c)
    X = _safe_solve(A, b)
    return X[0] if single else X


def _safe_solve(A: np.ndarray, b: np.ndarray, rcond: float = 1e-10) -> np.ndarray:
    """Batched solve of symmetric 3x3 systems; NaN rows where ill-conditioned."""
    out = np.full(b.shape, np.nan)
    finite = np.all(np.isfinite(A), axis=(1, 2)) & np.all(np.isfinite(b), axis=1)
    if not np.any(finite):
        return out
    ev = np.linalg.eigvalsh(A[finite])
    ok = ev[:, 0] > rcond * np.maximum(ev[:, -1], 1e-300)
    idx = np.flatnonzero(finite)[ok]
    if idx.size:
        out[idx] = np.linalg.solve(A[idx], b[idx][..., None])[..., 0]
    return out


def triangulate_linear(
    rays_in_cams: np.ndarray,
    R_cams_from_world: np.ndarray,
    t_cams_from_world: np.ndarray,
    observed: np.ndarray | None = None,
) -> np.ndarray:
    """Linear (DLT) triangulation on rays: ``r_i x (R_i X + t_i) = 0``.

    Each view gives three rows ``[ [r_i]_x R_i | [r_i]_x t_i ]`` of a
    homogeneous system in ``(X, 1)`` solved by SVD, in a world frame
    translated to the mean camera centre and scaled by the mean centre
    distance (conditioning).  The constraint is sign-agnostic; check the
    depths along the rays afterwards.

    Parameters
    ----------
    rays_in_cams : (V, 3) or (N, V, 3) unit rays, each in its camera frame.
    R_cams_from_world : (V, 3, 3) or (N, V, 3, 3).
    t_cams_from_world : (V, 3) or (N, V, 3).
    observed : optional (V,) or (N, V) bool mask of the views used.

    Returns
    -------
    (3,) or (N, 3) points in the world (NaN for points at infinity).
    """
    r, single = _as_batch_rays(rays_in_cams)
    n, v, _ = r.shape
    R, t = _broadcast_cameras(R_cams_from_world, t_cams_from_world, n, v)
    m = _as_mask(observed, n, v)
    centers = -np.einsum("nvji,nvj->nvi", R, t)  # -R^T t
    wm = m.astype(float)
    cnt = np.maximum(wm.sum(axis=1), 1.0)
    c0 = np.einsum("nv,nvi->ni", wm, centers) / cnt[:, None]
    scale = np.einsum("nv,nv->n", wm, np.linalg.norm(centers - c0[:, None], axis=-1)) / cnt
    scale = np.where(scale > 1e-12, scale, 1.0)
    # X = c0 + s X'  =>  R X + t = s (R X' + t'),  t' = (R c0 + t) / s
    t_n = (np.einsum("nvij,nj->nvi", R, c0) + t) / scale[:, None, None]
    rx = np.zeros((n, v, 3, 3))
    rx[..., 0, 1], rx[..., 0, 2] = -r[..., 2], r[..., 1]
    rx[..., 1, 0], rx[..., 1, 2] = r[..., 2], -r[..., 0]
    rx[..., 2, 0], rx[..., 2, 1] = -r[..., 1], r[..., 0]
    A = np.concatenate(
        [np.einsum("nvij,nvjk->nvik", rx, R), np.einsum("nvij,nvj->nvi", rx, t_n)[..., None]],
        axis=-1,
    )  # (N, V, 3, 4)
    A = A * wm[..., None, None]
    A = A.reshape(n, 3 * v, 4)
    out = np.full((n, 3), np.nan)
    finite = np.all(np.isfinite(A), axis=(1, 2))
    if np.any(finite):
        _, _, Vt = np.linalg.svd(A[finite])
        h = Vt[:, -1, :]
        with np.errstate(invalid="ignore", divide="ignore"):
            Xn = h[:, :3] / h[:, 3:4]
        Xn[np.abs(h[:, 3]) < 1e-12] = np.nan
        out[finite] = c0[finite] + scale[finite, None] * Xn
    return out[0] if single else out


# ---------------------------------------------------------------------------
# nonlinear refinement of the angular error
# ---------------------------------------------------------------------------


def whitening(basis: np.ndarray, ray_covariances: np.ndarray) -> np.ndarray:
    """W (..., 2, 2) with W^T W = (B^T Sigma B)^-1 for tangent bases B (..., 3, 2) of rays with
    covariances Sigma (..., 3, 3) (calib.camera.rays.ray_covariances): W f expresses a tangent
    residual f (radians, in the basis B) in units of the ray's noise."""
    C = np.einsum("...ia,...ij,...jb->...ab", basis, ray_covariances, basis)
    return np.linalg.inv(np.linalg.cholesky(C))


def _whitening(B: np.ndarray, ray_covariances: np.ndarray, m: np.ndarray) -> np.ndarray:
    """:func:`whitening` for (N, V) rays; unobserved entries (mask m False) get W = I."""
    return whitening(B, np.where(m[..., None, None], ray_covariances, np.eye(3)))


def _residuals_and_jacobian(X, r, B, R, t, m, W=None):
    """f (N, V, 2) log-map residuals and J (N, V, 2, 3) = df/dX (masked); whitened by W
    (N, V, 2, 2) when given."""
    p = np.einsum("nvij,nj->nvi", R, X) + t
    rho = np.linalg.norm(p, axis=-1)
    rho_safe = np.where(rho > 0, rho, 1.0)
    d = p / rho_safe[..., None]
    u, _, k, q = _log_map_terms(r, B, d)
    f = k[..., None] * u
    # df/dd = k B^T - q u r^T ; dd/dX = (I - d d^T) R / rho
    Jd = k[..., None, None] * np.swapaxes(B, -1, -2) - q[..., None, None] * np.einsum(
        "nva,nvi->nvai", u, r
    )
    Pd = (np.eye(3) - np.einsum("nvi,nvj->nvij", d, d)) / rho_safe[..., None, None]
    J = np.einsum("nvai,nvij,nvjk->nvak", Jd, Pd, R)
    wm = m.astype(float)
    f = f * wm[..., None]
    J = J * wm[..., None, None]
    if W is not None:
        f = np.einsum("nvab,nvb->nva", W, f)
        J = np.einsum("nvab,nvbk->nvak", W, J)
    return f, J


def _check_covariances(ray_covariances, n: int, v: int) -> np.ndarray:
    cov = np.asarray(ray_covariances, dtype=float)
    if cov.shape != (n, v, 3, 3):
        raise ValueError(f"ray_covariances must have shape ({n}, {v}, 3, 3) like the rays; got {cov.shape}")
    return cov


class _AngularStepper:
    """calib.optim.lm stepper of the per-point angular refinement: B = N problems of 3 unknowns.

    Cost of point n: F_n = 1/2 sum_v |f_nv|^2 (f the log-map residuals, whitened by W when given);
    damped system (H + lambda diag(H)) delta = -g with H = J^T J, g = J^T f (3x3 per point). Rows
    are evaluated only for the points asked for; a trial's residuals and Jacobians are kept, so
    linearising at an accepted trial costs nothing."""

    def __init__(self, X0, r, B, R, t, m, W):
        self.r, self.B, self.R, self.t, self.m, self.W = r, B, R, t, m, W
        self.f, self.J = _residuals_and_jacobian(np.where(np.isfinite(X0), X0, 0.0), r, B, R, t, m, W)
        self.X_lin = X0.copy()
        self.X_trial = np.full_like(X0, np.nan)
        self.f_trial, self.J_trial = np.zeros_like(self.f), np.zeros_like(self.J)
        self.H = np.einsum("nvai,nvaj->nij", self.J, self.J)
        self.g = np.einsum("nvai,nva->ni", self.J, self.f)

    def _evaluate(self, X, idx):
        W = None if self.W is None else self.W[idx]
        return _residuals_and_jacobian(X[idx], self.r[idx], self.B[idx], self.R[idx], self.t[idx], self.m[idx], W)

    def linearise(self, X, which):
        at_lin = np.all(self.X_lin == X, axis=1)
        adopt = which & ~at_lin & np.all(self.X_trial == X, axis=1)
        compute = which & ~at_lin & ~adopt
        self.f[adopt], self.J[adopt] = self.f_trial[adopt], self.J_trial[adopt]
        idx = np.flatnonzero(compute)
        if idx.size:
            self.f[idx], self.J[idx] = self._evaluate(X, idx)
        idx = np.flatnonzero(which & ~at_lin)
        self.X_lin[idx] = X[idx]
        J, f = self.J[idx], self.f[idx]
        self.H[idx] = np.einsum("nvai,nvaj->nij", J, J)
        self.g[idx] = np.einsum("nvai,nva->ni", J, f)
        cost = 0.5 * np.sum(self.f[which] ** 2, axis=(1, 2))
        stationary = np.zeros(len(X), bool)
        stationary[which] = np.max(np.abs(self.g[which]), axis=1) <= 1e-14 * np.maximum(1.0, cost)
        return stationary

    def step(self, X, lam, which):
        idx = np.flatnonzero(which)
        H, g = self.H[idx], self.g[idx]
        D = np.einsum("nii->ni", H)
        delta = -_safe_solve(H + lam[idx, None, None] * D[:, :, None] * np.eye(3), g)
        decrease = np.full(len(X), np.nan)
        decrease[idx] = -np.einsum("ni,ni->n", g, delta) - 0.5 * np.einsum("ni,nij,nj->n", delta, H, delta)
        X_new = X.copy()
        ok = np.all(np.isfinite(delta), axis=1)
        X_new[idx[ok]] = X[idx[ok]] + delta[ok]
        return X_new, decrease

    def cost(self, X, which):
        idx = np.flatnonzero(which)
        f, J = self._evaluate(X, idx)
        self.X_trial[idx], self.f_trial[idx], self.J_trial[idx] = X[idx], f, J
        cost = np.full(len(X), np.nan)
        cost[idx] = 0.5 * np.sum(f**2, axis=(1, 2))
        return cost


def refine_points(
    points_in_world: np.ndarray,
    rays_in_cams: np.ndarray,
    R_cams_from_world: np.ndarray,
    t_cams_from_world: np.ndarray,
    observed: np.ndarray | None = None,
    max_iterations: int = 15,
    ray_covariances: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised Levenberg-Marquardt refinement of the angular error.

    Minimises, per point, ``sum_i |f_i(X)|^2`` where ``f_i`` is the log-map
    residual (module docstring), whose norm is the angle between the observed
    ray in camera i and the direction from camera i's centre to X; with
    ``ray_covariances`` (N, V, 3, 3) ``sum_i |W_i f_i|^2``, each residual in
    units of its ray's noise (``W_i^T W_i`` the inverse of the ray's tangent
    covariance): the maximum-likelihood point for that noise.

    The N points are N problems of calib.optim.lm's loop (Nielsen's damping
    of ``(H + lambda diag(H)) delta = -J^T f``, lambda from 1e-4); a point stops
    after ``max_iterations`` accepted steps, a relative cost decrease below
    1e-14, a step below 1e-12 of ``|X|``, or when lambda exceeds 1e8.

    Parameters
    ----------
    points_in_world : (N, 3) initial points (NaN rows are left untouched).
    rays_in_cams : (N, V, 3) unit rays; R/t : (V, 3, 3)/(V, 3) or per point.
    observed : optional (N, V) mask.

    Returns
    -------
    points_in_world (N, 3) and the Gauss-Newton information ``J^T J``
    (N, 3, 3) in rad^-2 world^-2 at the solution (multiply by
    ``1 / sigma^2`` for the inverse covariance); with ``ray_covariances``
    the inverse covariance itself (world^-2).
    """
    X = np.array(points_in_world, dtype=float)
    r, _ = _as_batch_rays(rays_in_cams)
    n, v, _ = r.shape
    if X.shape != (n, 3):
        raise ValueError(f"points_in_world must have shape ({n}, 3); got {X.shape} (rays {r.shape})")
    R, t = _broadcast_cameras(R_cams_from_world, t_cams_from_world, n, v)
    m = _as_mask(observed, n, v)
    B = tangent_basis(r)
    W = None if ray_covariances is None else _whitening(B, _check_covariances(ray_covariances, n, v), m)
    active = np.all(np.isfinite(X), axis=1)
    stepper = _AngularStepper(X, r, B, R, t, m, W)
    if active.any():
        options = LMOptions(max_iterations=max_iterations, ftol=1e-14, xtol=1e-12, lambda_initial=1e-4,
                            lambda_max=1e8)
        X = minimise(stepper, X, options, n_problems=n, active=active).x
        stepper.linearise(X, active)
    return X, stepper.H


def refine_point(
    point_in_world: np.ndarray,
    rays_in_cams: np.ndarray,
    R_cams_from_world: np.ndarray,
    t_cams_from_world: np.ndarray,
    max_iterations: int = 15,
) -> np.ndarray:
    """Refine one point (3,) from V >= 2 rays (V, 3) and cameras (V, 3, 3)/(V, 3).

    Minimises the sum of squared angles between each observed ray and the
    direction from that camera's centre to the point; returns X (3,) world.
    """
    X0 = np.asarray(point_in_world, dtype=float)
    r = np.asarray(rays_in_cams, dtype=float)
    if X0.shape != (3,) or r.ndim != 2 or r.shape[1] != 3:
        raise ValueError(f"expected point (3,) and rays (V, 3); got {X0.shape} and {r.shape}")
    X, _ = refine_points(X0[None], r[None], R_cams_from_world, t_cams_from_world, None, max_iterations)
    return X[0]


# ---------------------------------------------------------------------------
# full pipeline with quality checks
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class TriangulationOptions:
    """Options of :func:`triangulate`.

    min_angle_deg : reject points whose largest triangulation angle (angle at
        the point between the directions to two camera centres) is smaller.
    max_error_deg : reject points whose RMS angular error exceeds this.
    sigma_rad : angular noise (radians, per tangent axis) of a ray, used for
        the covariance ``sigma^2 (J^T J)^-1`` when no ray covariances are
        given to :func:`triangulate`.
    method : initialisation, ``"linear"`` (DLT on rays) or ``"midpoint"``.
    refine : run the angular Levenberg-Marquardt refinement.
    max_iterations : refinement iterations.
    """

    min_angle_deg: float = 1.0
    max_error_deg: float = 0.5
    sigma_rad: float = 1.0 / 300.0
    method: str = "linear"
    refine: bool = True
    max_iterations: int = 15


@dataclass(frozen=True)
class TriangulatedPoint:
    """One triangulated point; see :class:`TriangulationResult`."""

    point_in_world: np.ndarray
    success: bool
    reason: str
    triangulation_angle_deg: float
    rms_error_deg: float
    covariance: np.ndarray


@dataclass(frozen=True)
class TriangulationResult:
    """Per-point triangulation output (N points, V views).

    points_in_world : (N, 3) world coordinates (world units).
    success : (N,) bool.
    reason : (N,) str, ``"ok"`` or why the point was rejected:
        ``"non-finite input"``, ``"too few views"``, ``"degenerate"``,
        ``"behind a ray"`` (negative depth along some ray),
        ``"small angle"``, ``"large error"``.
    triangulation_angle_deg : (N,) largest angle at the point between two
        camera centres.
    rms_error_deg : (N,) RMS over views of the angle between the observed
        ray and the direction to the point.
    covariance : (N, 3, 3) ``sigma^2 (J^T J)^-1`` in world units^2.
    depths : (N, V) depth along each observed ray ``r . (R X + t)`` (NaN if
        not observed).
    success / message : overall status string for logging.
    """

    points_in_world: np.ndarray = field(repr=False)
    success: np.ndarray = field(repr=False)
    reason: np.ndarray = field(repr=False)
    triangulation_angle_deg: np.ndarray = field(repr=False)
    rms_error_deg: np.ndarray = field(repr=False)
    covariance: np.ndarray = field(repr=False)
    depths: np.ndarray = field(repr=False)
    message: str = ""

    @property
    def n_success(self) -> int:
        return int(np.count_nonzero(self.success))

    def point(self, i: int) -> TriangulatedPoint:
        return TriangulatedPoint(
            point_in_world=self.points_in_world[i],
            success=bool(self.success[i]),
            reason=str(self.reason[i]),
            triangulation_angle_deg=float(self.triangulation_angle_deg[i]),
            rms_error_deg=float(self.rms_error_deg[i]),
            covariance=self.covariance[i],
        )


def _triangulation_angle(X, centers, m):
    """Largest angle at X between directions to two observing centres (rad)."""
    dirs = X[:, None, :] - centers
    with np.errstate(invalid="ignore", divide="ignore"):
        dirs = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
    cos = np.einsum("nvi,nwi->nvw", dirs, dirs)
    pair = m[:, :, None] & m[:, None, :]
    cos = np.where(pair & np.isfinite(cos), cos, 1.0)
    return np.arccos(np.clip(cos.min(axis=(1, 2)), -1.0, 1.0))


def triangulate(
    rays_in_cams: np.ndarray,
    R_cams_from_world: np.ndarray,
    t_cams_from_world: np.ndarray,
    options: TriangulationOptions | None = None,
    observed: np.ndarray | None = None,
    ray_covariances: np.ndarray | None = None,
) -> TriangulationResult:
    """Triangulate N points seen in V views, with quality checks.

    Pipeline: linear DLT on rays (or midpoint) -> angular LM refinement ->
    checks (depth along every observed ray > 0, triangulation angle >=
    ``min_angle_deg``, RMS angular error <= ``max_error_deg``) -> covariance
    ``sigma_rad^2 (J^T J)^-1`` from the Gauss-Newton information.

    With ``ray_covariances`` (N, V, 3, 3), each ray's noise covariance
    (:func:`calib.camera.rays.ray_covariances` for pixel noise), the refinement
    weights every residual by its ray's noise (:func:`refine_points`) and
    the covariance is ``(J^T W^T W J)^-1``; the error check stays angular.

    Parameters
    ----------
    rays_in_cams : (N, V, 3) unit rays, ray [n, i] in camera i's frame
        (a (V, 3) array is treated as N = 1).
    R_cams_from_world : (V, 3, 3) or (N, V, 3, 3); t_cams_from_world (V, 3)
        or (N, V, 3): ``x_cam = R x_world + t``.
    options : :class:`TriangulationOptions`.
    observed : optional (N, V) bool mask of the views observing each point.

    Returns
    -------
    :class:`TriangulationResult` (never raises on degenerate geometry).
    """
    opt = options or TriangulationOptions()
    if opt.method not in ("linear", "midpoint"):
        raise ValueError(f"unknown triangulation method {opt.method!r}")
    r, _ = _as_batch_rays(rays_in_cams)
    n, v, _ = r.shape
    R, t = _broadcast_cameras(R_cams_from_world, t_cams_from_world, n, v)
    m = _as_mask(observed, n, v).copy()
    finite_in = (
        np.all(np.isfinite(r) | ~m[..., None], axis=(1, 2))
        & np.all(np.isfinite(R), axis=(1, 2, 3))
        & np.all(np.isfinite(t), axis=(1, 2))
    )
    r = np.where(finite_in[:, None, None] & m[..., None], r, np.array([0.0, 0.0, 1.0]))
    norms = np.linalg.norm(r, axis=-1)
    finite_in &= np.all((norms > 1e-12) | ~m, axis=1)
    r = r / np.where(norms > 1e-12, norms, 1.0)[..., None]
    R = np.where(finite_in[:, None, None, None], R, np.eye(3))
    t = np.where(finite_in[:, None, None], t, 0.0)
    enough = m.sum(axis=1) >= 2
    B = tangent_basis(r)
    W = cov_in = None
    if ray_covariances is not None:
        cov_in = _check_covariances(ray_covariances, n, v)
        C = np.einsum("nvia,nvij,nvjb->nvab", B, np.where(np.isfinite(cov_in), cov_in, 0.0), B)
        pd = (C[..., 0, 0] > 0) & (np.linalg.det(C) > 0) & np.all(np.isfinite(cov_in), axis=(2, 3))
        finite_in &= np.all(pd | ~m, axis=1)  # a ray's covariance must be finite and span its tangent plane
        cov_in = np.where((finite_in[:, None] & m)[..., None, None], cov_in, np.eye(3))
        W = _whitening(B, cov_in, m)

    centers = -np.einsum("nvji,nvj->nvi", R, t)
    if opt.method == "linear":
        X = triangulate_linear(r, R, t, m)
    else:
        dirs_world = np.einsum("nvji,nvj->nvi", R, r)  # R^T r
        X = triangulate_midpoint(dirs_world, centers, m.astype(float))
    X[~(finite_in & enough)] = np.nan

    def depths_of(Xc):
        p = np.einsum("nvij,nj->nvi", R, Xc) + t
        dep = np.einsum("nvi,nvi->nv", r, p)
        return np.where(m, dep, np.nan)

    dep0 = depths_of(X)
    front0 = np.all(np.where(m, dep0 > 0, True), axis=1)
    good_init = np.all(np.isfinite(X), axis=1)
    if opt.refine:
        to_refine = good_init & front0
        Xr, _ = refine_points(np.where(to_refine[:, None], X, np.nan), r, R, t, m, opt.max_iterations, cov_in)
        X = np.where(to_refine[:, None], Xr, X)
    Xz = np.where(np.isfinite(X), X, 0.0)
    f, J = _residuals_and_jacobian(Xz, r, B, R, t, m)
    if W is not None:
        J = np.einsum("nvab,nvbk->nvak", W, J)
    H = np.einsum("nvai,nvaj->nij", J, J)
    nv = np.maximum(m.sum(axis=1), 1)
    rms = np.sqrt(np.sum(f**2, axis=(1, 2)) / nv)
    dep = depths_of(X)
    front = np.all(np.where(m, dep > 0, True), axis=1)
    angle = _triangulation_angle(X, centers, m)
    cov = np.full((n, 3, 3), np.nan)
    okH = np.all(np.isfinite(H), axis=(1, 2)) & good_init
    if np.any(okH):
        ev = np.linalg.eigvalsh(H[okH])
        inv_ok = ev[:, 0] > 1e-14 * np.maximum(ev[:, -1], 1e-300)
        idx = np.flatnonzero(okH)[inv_ok]
        cov[idx] = (opt.sigma_rad**2 if W is None else 1.0) * np.linalg.inv(H[idx])

    reason = np.full(n, "ok", dtype=object)
    # order matters: the first failing check is reported
    checks = [
        (~finite_in, "non-finite input"),
        (~enough, "too few views"),
        (~good_init, "degenerate"),
        (~(front0 & front), "behind a ray"),
        (angle < np.deg2rad(opt.min_angle_deg), "small angle"),
        (rms > np.deg2rad(opt.max_error_deg), "large error"),
    ]
    for bad, why in reversed(checks):
        reason[bad] = why
    success = reason == "ok"
    reason = reason.astype(str)
    n_ok = int(np.count_nonzero(success))
    logger.debug("triangulated %d/%d points", n_ok, n)
    return TriangulationResult(
        points_in_world=X,
        success=success,
        reason=reason,
        triangulation_angle_deg=np.rad2deg(angle),
        rms_error_deg=np.rad2deg(rms),
        covariance=cov,
        depths=dep,
        message=f"{n_ok}/{n} points triangulated",
    )


def triangulate_tracks(
    tracks: list[tuple[np.ndarray, np.ndarray]],
    R_cams_from_world: np.ndarray,
    t_cams_from_world: np.ndarray,
    options: TriangulationOptions | None = None,
) -> TriangulationResult:
    """Triangulate tracks of varying length.

    Parameters
    ----------
    tracks : list of ``(camera_indices (k,), rays_in_cams (k, 3))``; ray j is
        in the frame of camera ``camera_indices[j]``.
    R_cams_from_world : (M, 3, 3), t_cams_from_world : (M, 3) for M cameras.

    Returns
    -------
    :class:`TriangulationResult` with V = longest track; ``depths`` columns
    follow each track's own order.
    """
    Rall = np.asarray(R_cams_from_world, dtype=float)
    tall = np.asarray(t_cams_from_world, dtype=float)
    if Rall.ndim != 3 or Rall.shape[1:] != (3, 3) or tall.shape != (Rall.shape[0], 3):
        raise ValueError(f"cameras must be (M, 3, 3) and (M, 3); got {Rall.shape} and {tall.shape}")
    n = len(tracks)
    v = max((len(np.atleast_1d(ci)) for ci, _ in tracks), default=1)
    v = max(v, 1)
    rays = np.zeros((n, v, 3))
    rays[..., 2] = 1.0
    R = np.broadcast_to(np.eye(3), (n, v, 3, 3)).copy()
    t = np.zeros((n, v, 3))
    m = np.zeros((n, v), dtype=bool)
    for i, (ci, ri) in enumerate(tracks):
        ci = np.atleast_1d(np.asarray(ci, dtype=int))
        ri = np.asarray(ri, dtype=float).reshape(-1, 3) if np.size(ri) else np.zeros((0, 3))
        if ri.shape != (ci.size, 3):
            raise ValueError(f"track {i}: camera indices {ci.shape} and rays {ri.shape} disagree")
        k = ci.size
        rays[i, :k] = ri
        R[i, :k] = Rall[ci]
        t[i, :k] = tall[ci]
        m[i, :k] = True
    return triangulate(rays, R, t, options, m)

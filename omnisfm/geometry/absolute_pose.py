"""Absolute camera pose from bearing vectors and known world points.

Rays are unit bearing vectors in the camera frame and may point anywhere on
the sphere (``z < 0`` is valid); a point is in front of the camera when its
depth along the ray is positive, never by a ``z > 0`` test.

Convention: ``x_cam = R_cam_from_world @ x_world + t_cam_from_world``.

Minimal solver
--------------
P3P on bearing vectors (after Persson and Nordberg 2018).  With unknown depths
``lambda_i > 0`` along rays ``y_i`` the camera-frame points are
``lambda_i y_i`` and the law of cosines gives three quadrics

    lambda_i^2 + lambda_j^2 - 2 (y_i . y_j) lambda_i lambda_j = |x_i - x_j|^2.

Two homogeneous combinations ``D1 = a23 M12 - a12 M23`` and
``D2 = a13 M12 - a12 M13`` define a pencil of conics; a root ``g`` of the
cubic ``det(D1 + g D2) = 0`` gives a degenerate conic (pair of lines) that
contains all real solutions.  Intersecting each line with the pencil and
fixing the scale gives up to four depth triples, refined by Gauss-Newton;
the pose follows from the 3-point rigid alignment (Kabsch 1976).

Angular error
-------------
The residual of a point is the angle between the observed ray and the
direction ``R X + t`` from the camera centre to the point (degrees in
``residuals_deg``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from omnisfm.geometry.checks import paired_rows
from omnisfm.geometry.ransac import RansacOptions, RobustEstimate, nan_array, ransac, refine_until_stable
from omnisfm.geometry.relative_pose import ROBUST_SCALE_SIGMA
from omnisfm.geometry.triangulation import angular_residuals, tangent_basis, whitening

logger = logging.getLogger(__name__)

__all__ = [
    "AbsolutePoseOptions",
    "AbsolutePoseResult",
    "p3p",
    "absolute_angular_errors",
    "estimate_absolute_pose",
]


def _check_inputs(rays_in_cam, points_in_world) -> tuple[np.ndarray, np.ndarray]:
    return paired_rows(rays_in_cam, points_in_world, "rays_in_cam", "points_in_world")


def _adj3(A: np.ndarray) -> np.ndarray:
    """Adjugate of a 3x3 matrix (columns are cross products of rows)."""
    return np.stack([np.cross(A[1], A[2]), np.cross(A[2], A[0]), np.cross(A[0], A[1])], axis=1)


def _kabsch(P: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising sum |P_i - (R X_i + t)|^2 (proper rotation)."""
    pc = P.mean(axis=0)
    xc = X.mean(axis=0)
    H = (P - pc).T @ (X - xc)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, 1.0 if np.linalg.det(U @ Vt) >= 0 else -1.0])
    R = U @ D @ Vt
    return R, pc - R @ xc


def p3p(rays_in_cam: np.ndarray, points_in_world: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Minimal P3P on bearing vectors.

    Parameters
    ----------
    rays_in_cam : (3, 3) unit rays (rows), any direction on the sphere.
    points_in_world : (3, 3) corresponding world points (rows).

    Returns
    -------
    list of up to 4 ``(R_cam_from_world (3, 3), t_cam_from_world (3,))`` with
    all three points at positive depth along their rays.  Empty for
    degenerate configurations (collinear points, coincident rays).
    """
    y, x = _check_inputs(rays_in_cam, points_in_world)
    if y.shape[0] != 3:
        raise ValueError(f"p3p needs exactly 3 correspondences; got {y.shape}")
    y = y / np.linalg.norm(y, axis=1, keepdims=True)
    c12, c13, c23 = y[0] @ y[1], y[0] @ y[2], y[1] @ y[2]
    a12 = float(np.sum((x[0] - x[1]) ** 2))
    a13 = float(np.sum((x[0] - x[2]) ** 2))
    a23 = float(np.sum((x[1] - x[2]) ** 2))
    scale = max(a12, a13, a23)
    if scale <= 0 or not np.isfinite(scale):
        return []
    # collinear or coincident world points: triangle area ~ 0
    area2 = np.sum(np.cross(x[1] - x[0], x[2] - x[0]) ** 2)
    if area2 < 1e-20 * scale**2:
        return []
    a12, a13, a23 = a12 / scale, a13 / scale, a23 / scale
    M12 = np.array([[1.0, -c12, 0.0], [-c12, 1.0, 0.0], [0.0, 0.0, 0.0]])
    M13 = np.array([[1.0, 0.0, -c13], [0.0, 0.0, 0.0], [-c13, 0.0, 1.0]])
    M23 = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, -c23], [0.0, -c23, 1.0]])
    Ms = (M12, M13, M23)
    As = (a12, a13, a23)
    D1 = a23 * M12 - a12 * M23
    D2 = a13 * M12 - a12 * M13
    coeffs = [
        np.linalg.det(D2),
        np.trace(_adj3(D2) @ D1),
        np.trace(_adj3(D1) @ D2),
        np.linalg.det(D1),
    ]
    if not np.all(np.isfinite(coeffs)):
        return []
    lead = np.max(np.abs(coeffs))
    if lead == 0:
        return []
    roots = np.roots(np.array(coeffs) / lead) if abs(coeffs[0]) > 1e-14 * lead else np.roots(
        np.array(coeffs[1:]) / lead
    )
    cands = [float(g.real) for g in np.atleast_1d(roots) if abs(g.imag) <= 1e-8 * max(1.0, abs(g))]
    if abs(coeffs[0]) <= 1e-10 * lead:
        cands.append(np.inf)  # D2 itself is (nearly) degenerate
    best = None
    for g in cands:
        D0 = D2.copy() if not np.isfinite(g) else (D1 + g * D2) / max(1.0, abs(g))
        w, V = np.linalg.eigh(D0)
        order = np.argsort(np.abs(w))
        w, V = w[order], V[:, order]
        prod = w[1] * w[2] / max(w[2] ** 2, 1e-300)
        if best is None or prod < best[0]:
            best = (prod, g, w, V)
    if best is None or best[0] >= -1e-12:
        return []
    _, g, w, V = best
    e3 = V[:, 0]
    if w[1] > 0:
        sp, sn, ep, en = w[1], w[2], V[:, 1], V[:, 2]
    else:
        sp, sn, ep, en = w[2], w[1], V[:, 2], V[:, 1]
    Dr = D1 if (not np.isfinite(g) or abs(g) >= 1.0) else D2
    sols = []
    for sgn in (1.0, -1.0):
        nrm = np.sqrt(sp) * ep - sgn * np.sqrt(-sn) * en
        q = np.cross(nrm, e3)
        qn = np.linalg.norm(q)
        if qn < 1e-14:
            continue
        q /= qn
        P2 = np.stack([e3, q], axis=1)
        S = P2.T @ Dr @ P2
        dirs = []
        disc = S[0, 1] ** 2 - S[0, 0] * S[1, 1]
        if disc < -1e-12 * max(1.0, np.max(np.abs(S)) ** 2):
            continue
        disc = np.sqrt(max(disc, 0.0))
        if abs(S[0, 0]) >= abs(S[1, 1]):
            if abs(S[0, 0]) < 1e-15:
                continue
            for tau in ((-S[0, 1] + disc) / S[0, 0], (-S[0, 1] - disc) / S[0, 0]):
                dirs.append(tau * e3 + q)
        else:
            for tau in ((-S[0, 1] + disc) / S[1, 1], (-S[0, 1] - disc) / S[1, 1]):
                dirs.append(e3 + tau * q)
        for wv in dirs:
            qs = np.array([wv @ M @ wv for M in Ms])
            k = int(np.argmax(qs))
            if qs[k] <= 0:
                continue
            lam = wv * np.sqrt(As[k] / qs[k])
            if lam.sum() < 0:
                lam = -lam
            # Gauss-Newton on the three law-of-cosines equations
            for _ in range(5):
                F = np.array([lam @ M @ lam - a for M, a in zip(Ms, As)])
                J = np.stack([2.0 * (M @ lam) for M in Ms])
                try:
                    step = np.linalg.solve(J, F)
                except np.linalg.LinAlgError:
                    break
                lam = lam - step
                if np.max(np.abs(step)) < 1e-15:
                    break
            if not np.all(lam > 0) or not np.all(np.isfinite(lam)):
                continue
            lam = lam * np.sqrt(scale)
            R, t = _kabsch(lam[:, None] * y, x)
            if any(np.allclose(R, Rs, atol=1e-9) and np.allclose(t, ts, atol=1e-9) for Rs, ts in sols):
                continue
            sols.append((R, t))
    return sols


def absolute_angular_errors(
    R_cam_from_world: np.ndarray,
    t_cam_from_world: np.ndarray,
    rays_in_cam: np.ndarray,
    points_in_world: np.ndarray,
) -> np.ndarray:
    """Angle (radians, (N,)) between each ray and ``R X + t`` (the direction to X)."""
    p = points_in_world @ R_cam_from_world.T + t_cam_from_world
    # atan2(|r x p|, r . p) is accurate for tiny angles (arccos is not)
    ang = np.arctan2(np.linalg.norm(np.cross(rays_in_cam, p), axis=1), np.einsum("ij,ij->i", rays_in_cam, p))
    return np.where(np.isfinite(ang), ang, np.pi)


@dataclass(frozen=True, kw_only=True)
class AbsolutePoseOptions:
    """Options of :func:`estimate_absolute_pose`.

    max_angular_error_deg : inlier threshold on the ray-to-point angle.
    ransac : :class:`~omnisfm.geometry.ransac.RansacOptions` (iteration
        bounds, confidence, seed) of the sampling loop.
    min_inliers : minimum number of inliers for success (>= 4).
    refine : nonlinear refinement (least_squares) of the angular error.
    min_point_spread : minimum ratio of the second to first singular value
        of the centred world points; below it the points are collinear.
    """

    max_angular_error_deg: float = 0.5
    ransac: RansacOptions = RansacOptions(max_iterations=1000, min_iterations=10)
    min_inliers: int = 6
    refine: bool = True
    min_point_spread: float = 1e-4


@dataclass(frozen=True)
class AbsolutePoseResult(RobustEstimate):
    """Result of :func:`estimate_absolute_pose`.

    ``x_cam = R_cam_from_world @ x_world + t_cam_from_world`` (world units).
    ``residuals_deg`` (N,) angle between each ray and the direction to its
    point under the estimated pose; ``inlier_mask`` (N,) residual below the
    threshold; the other fields are those of
    :class:`~omnisfm.geometry.ransac.RobustEstimate`.  On failure the pose
    fields are NaN and ``message`` says why.
    """

    estimate_name: ClassVar[str] = "absolute pose"

    R_cam_from_world: np.ndarray = field(repr=False, default_factory=nan_array(3, 3))
    t_cam_from_world: np.ndarray = field(repr=False, default_factory=nan_array(3))


_fail = AbsolutePoseResult.failure


def _point_spread(points: np.ndarray) -> float:
    if points.shape[0] < 2:
        return 0.0
    s = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return float(s[1] / s[0]) if s[0] > 0 else 0.0


def _refine(R0, t0, rays, points, thr, covariances=None):
    """Minimise the log-map angular residuals over ``R = exp([w]_x) R0``, ``t = t0 + dt``; with the
    rays' covariances (N, 3, 3) each residual is whitened to noise sigmas (Cauchy scale
    ROBUST_SCALE_SIGMA), else Cauchy scale half the inlier threshold."""
    B = tangent_basis(rays)
    W = None if covariances is None else whitening(B, covariances)

    def unpack(p):
        return Rotation.from_rotvec(p[:3]).as_matrix() @ R0, t0 + p[3:]

    def fun(p):
        R, t = unpack(p)
        f = angular_residuals(rays, points @ R.T + t, B)
        return (f if W is None else np.einsum("nab,nb->na", W, f)).ravel()

    sol = least_squares(fun, np.zeros(6), method="trf", loss="cauchy",
                        f_scale=0.5 * thr if W is None else ROBUST_SCALE_SIGMA)
    return unpack(sol.x)


def estimate_absolute_pose(
    rays_in_cam: np.ndarray,
    points_in_world: np.ndarray,
    options: AbsolutePoseOptions | None = None,
    *,
    covariances: np.ndarray | None = None,
) -> AbsolutePoseResult:
    """Robust absolute pose: adaptive RANSAC (:mod:`omnisfm.geometry.ransac`)
    over :func:`p3p` on rays, inliers by the angular error below
    ``options.max_angular_error_deg``; the best pose is refined on its inliers
    (``scipy.optimize.least_squares``, rotation-vector increment, Cauchy loss,
    log-map angular residuals of :func:`omnisfm.geometry.triangulation.angular_residuals`),
    the inliers recomputed and the refinement repeated until they are stable.

    Parameters
    ----------
    rays_in_cam : (N, 3) observed rays in the camera frame (normalised here).
    points_in_world : (N, 3) corresponding world points.
    options : :class:`AbsolutePoseOptions`.
    covariances : optional (N, 3, 3) noise covariances of the rays
        (:func:`calib.camera.rays.ray_covariances`): the refinement then weights
        each residual by its ray's (pixel) noise; RANSAC and the inlier test
        stay angular.

    Returns
    -------
    :class:`AbsolutePoseResult`.  Fewer than 4 points, NaN input, collinear
    world points or too few inliers give ``success=False`` with a message.

    Raises
    ------
    ValueError only for malformed shapes.
    """
    rays, pts = _check_inputs(rays_in_cam, points_in_world)
    opt = options or AbsolutePoseOptions()
    n = rays.shape[0]
    if not (np.all(np.isfinite(rays)) and np.all(np.isfinite(pts))):
        return _fail(n, "input contains NaN or inf")
    if covariances is not None:
        covariances = np.asarray(covariances, dtype=float)
        if covariances.shape != (n, 3, 3):
            raise ValueError(f"covariances must have shape ({n}, 3, 3) like the rays; got {covariances.shape}")
        if not np.isfinite(covariances).all():
            return _fail(n, "ray covariances contain NaN or inf (rays outside the camera model's domain?)")
    if n < 4:
        return _fail(n, f"too few points: {n} < 4")
    norms = np.linalg.norm(rays, axis=1)
    if np.any(norms < 1e-12):
        return _fail(n, "input rays contain zero vectors")
    rays = rays / norms[:, None]
    spread = _point_spread(pts)
    if spread < opt.min_point_spread:
        return _fail(n, f"degenerate: world points are collinear (spread {spread:.2e})")

    thr = np.deg2rad(opt.max_angular_error_deg)

    def inliers(pose):
        return absolute_angular_errors(*pose, rays, pts) <= thr

    def refit(pose, mask):
        return _refine(*pose, rays[mask], pts[mask], thr, None if covariances is None else covariances[mask])

    found = ransac(3, n, lambda idx: p3p(rays[idx], pts[idx]), inliers, opt.ransac)
    it = found.iterations
    if not found.success:
        return _fail(n, "P3P produced no valid pose in any sample", it)
    R, t = found.model
    mask = inliers((R, t))
    if opt.refine:
        (R, t), mask = refine_until_stable((R, t), mask, refit, inliers, min_inliers=4)
    residuals = np.rad2deg(absolute_angular_errors(R, t, rays, pts))
    mask = residuals <= opt.max_angular_error_deg
    n_in = int(np.count_nonzero(mask))
    need = max(4, opt.min_inliers)
    if n_in < need:
        return _fail(n, f"too few inliers: {n_in} of {n} (need {need})", it, residuals, mask)
    spread_in = _point_spread(pts[mask])
    if spread_in < opt.min_point_spread:
        return _fail(n, f"degenerate: inlier world points are collinear (spread {spread_in:.2e})",
                     it, residuals, mask)
    logger.debug("absolute pose: %d/%d inliers after %d iterations", n_in, n, it)
    return AbsolutePoseResult(
        success=True,
        message=f"ok: {n_in}/{n} inliers",
        R_cam_from_world=R,
        t_cam_from_world=t,
        inlier_mask=mask,
        n_inliers=n_in,
        residuals_deg=residuals,
        iterations=it,
    )

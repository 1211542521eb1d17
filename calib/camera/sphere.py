"""The sphere camera model (Geyer-Daniilidis / Mei), Puig et al. 2011, Sect. 2.2 and 3.3.

Convention, used by every stage and every file of the project:

    x_cam = R_cam_from_world @ X + t_cam_from_world          (metres)
    s     = x_cam / |x_cam|                                  (point on the unit sphere)
    p     = R_p @ (s_x, s_y, s_z + xi),  R_p = Ry(tilt_y) Rx(tilt_x)    (K = A_p R_p, Sect. 3.3)
    m     = (p_x / p_z, p_y / p_z)                           (valid only where p_z > 0)
    m'    = radial-tangential distortion of m, exactly as cv2.omnidir (eqs. 20-21):
            m'_x = m_x (1 + k1 r^2 + k2 r^4) + 2 p1 m_x m_y + p2 (r^2 + 2 m_x^2)
            m'_y = m_y (1 + k1 r^2 + k2 r^4) + p1 (r^2 + 2 m_y^2) + 2 p2 m_x m_y
    u     = fx m'_x + skew m'_y + cx,   v = fy m'_y + cy     (pixels; (0, 0) is the centre of the
                                                              top-left pixel)

The physically true image point is q+ (s as above); the second image point q- of the sphere
model comes from the antipode -s (Puig et al. 2011, Sect. 2.2). Validity is decided on the ray, by the sign
of the denominator p_z, never by z > 0: with xi > 0 the camera sees points behind its image plane.

xi = 0 is the pinhole camera, xi = 1 the para-catadioptric one. The intrinsic parameter vector has
the order of INTRINSIC_NAMES.
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import NamedTuple

import numpy as np

from calib.camera import so3

INTRINSIC_NAMES = ("xi", "fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "tilt_x", "tilt_y")
N_INTRINSICS = len(INTRINSIC_NAMES)
_EPS_DENOM = 1e-9


def check_points(points: np.ndarray, dim: int, name: str) -> np.ndarray:
    """Return points as a float (N, dim) array or raise ValueError naming the shape."""
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(f"{name} must have shape (N, {dim}), got {arr.shape}")
    return arr


class Projection(NamedTuple):
    """Pixels (N, 2), validity (N,) and, when asked for, the Jacobians of the pixels with respect
    to the camera-frame point (N, 2, 3) and to the intrinsics (N, 2, 12)."""

    pixels: np.ndarray
    valid: np.ndarray
    d_point: np.ndarray | None = None
    d_intrinsics: np.ndarray | None = None


def tilt_matrix(tilt_x: float, tilt_y: float) -> np.ndarray:
    """R_p = Ry(tilt_y) Rx(tilt_x) (Puig et al. 2011, Sect. 3.3), (3, 3)."""
    return so3.rot_y(tilt_y) @ so3.rot_x(tilt_x)


def tilt_derivatives(tilt_x: float, tilt_y: float) -> tuple[np.ndarray, np.ndarray]:
    """d R_p / d tilt_x and d R_p / d tilt_y of `tilt_matrix`, (3, 3) each."""
    cx, sx, cy, sy = np.cos(tilt_x), np.sin(tilt_x), np.cos(tilt_y), np.sin(tilt_y)
    dRx = np.array([[0.0, 0, 0], [0, -sx, -cx], [0, cx, -sx]])
    dRy = np.array([[-sy, 0, cy], [0, 0.0, 0], [-cy, 0, -sy]])
    return so3.rot_y(tilt_y) @ dRx, dRy @ so3.rot_x(tilt_x)


def distort(m: np.ndarray, k1: float, k2: float, p1: float, p2: float, with_jacobians: bool = False):
    """Radial-tangential distortion of normalised points m (N, 2), eqs. 20-21 as cv2.omnidir.

    Returns m' (N, 2) and, with_jacobians, dm'/dm (N, 2, 2) and dm'/d(k1, k2, p1, p2) (N, 2, 4).
    """
    x, y = m[:, 0], m[:, 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    out = np.empty_like(m)
    out[:, 0], out[:, 1] = xd, yd
    if not with_jacobians:
        return out
    drad = 2 * k1 + 4 * k2 * r2  # d radial / d r2 times 2
    J = np.empty((len(m), 2, 2))
    J[:, 0, 0] = radial + x * drad * x + 2 * p1 * y + 6 * p2 * x
    J[:, 0, 1] = x * drad * y + 2 * p1 * x + 2 * p2 * y
    J[:, 1, 0] = y * drad * x + 2 * p1 * x + 2 * p2 * y
    J[:, 1, 1] = radial + y * drad * y + 6 * p1 * y + 2 * p2 * x
    Jd = np.empty((len(m), 2, 4))
    xy2 = 2 * x * y
    Jd[:, 0, 0], Jd[:, 0, 1], Jd[:, 0, 2], Jd[:, 0, 3] = x * r2, x * r2 * r2, xy2, r2 + 2 * x * x
    Jd[:, 1, 0], Jd[:, 1, 1], Jd[:, 1, 2], Jd[:, 1, 3] = y * r2, y * r2 * r2, r2 + 2 * y * y, xy2
    return out, J, Jd


def undistort(md: np.ndarray, k1: float, k2: float, p1: float, p2: float,
              tol: float = 1e-12, max_iter: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Invert `distort` by Newton's method; returns m (N, 2) and a convergence mask (N,).

    Starts from the radial inverse at md, iterates only on the points not yet converged, with the
    2x2 Jacobian solved in closed form. Converged points satisfy |distort(m) - md| < tol
    (normalised units, about 1e-10 px at f = 100 px or more) where the Jacobian's determinant is
    positive (points past the fold of the distortion polynomial are not invertible)."""
    ok = np.all(np.isfinite(md), axis=1)
    if k1 == 0 and k2 == 0 and p1 == 0 and p2 == 0:
        return md.copy(), ok
    r2 = md[:, 0] ** 2 + md[:, 1] ** 2
    with np.errstate(all="ignore"):
        m = md / (1 + k1 * r2 + k2 * r2 * r2)[:, None]
    active = np.flatnonzero(ok)
    ok[:] = False
    for _ in range(max_iter):
        if active.size == 0:
            break
        x, y = m[active, 0], m[active, 1]
        xx, yy, xy = x * x, y * y, x * y
        r2 = xx + yy
        radial = 1 + k1 * r2 + k2 * r2 * r2
        ex = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * xx) - md[active, 0]
        ey = y * radial + p1 * (r2 + 2 * yy) + 2 * p2 * xy - md[active, 1]
        drad = 2 * k1 + 4 * k2 * r2
        a = radial + drad * xx + 2 * p1 * y + 6 * p2 * x
        b = drad * xy + 2 * p1 * x + 2 * p2 * y
        d = radial + drad * yy + 6 * p1 * y + 2 * p2 * x
        det = a * d - b * b
        done = (ex * ex + ey * ey < tol * tol) & (det > 0)
        ok[active[done]] = True
        keep = ~done
        active, ex, ey, a, b, d, det = active[keep], ex[keep], ey[keep], a[keep], b[keep], d[keep], det[keep]
        with np.errstate(all="ignore"):
            m[active, 0] -= (d * ex - b * ey) / det
            m[active, 1] -= (a * ey - b * ex) / det
    ok &= np.all(np.isfinite(m), axis=1)
    return m, ok


def project_in_cam(params: np.ndarray, points_in_cam: np.ndarray, *, antipode: bool = False,
                   with_jacobians: bool = False) -> Projection:
    """Project camera-frame points (N, 3) with the intrinsics `params` (12,) to pixels (N, 2).

    antipode=True gives the second image point q- of the sphere model (from -s). With
    with_jacobians, also d pixel / d x_cam (N, 2, 3) and d pixel / d params (N, 2, 12).
    A point is valid where p_z > 0 and |x_cam| > 0.
    """
    xi, fx, fy, cx, cy, sk, k1, k2, p1, p2, tx, ty = (float(v) for v in params)
    X = check_points(points_in_cam, 3, "points_in_cam")
    norm = np.sqrt(np.einsum("ni,ni->n", X, X))
    with np.errstate(all="ignore"):
        s = X / norm[:, None]
    if antipode:
        s = -s
    a = s.copy()
    a[:, 2] += xi
    tilted = bool(tx or ty)
    Rp = tilt_matrix(tx, ty)
    p = a @ Rp.T if tilted else a
    valid = (p[:, 2] > _EPS_DENOM) & (norm > 0) & np.isfinite(norm)
    with np.errstate(all="ignore"):
        inv_z = 1.0 / p[:, 2]
        m = p[:, :2] * inv_z[:, None]
    md = distort(m, k1, k2, p1, p2, with_jacobians=with_jacobians)
    if with_jacobians:
        md, J_dist, J_dcoef = md
    pixels = np.empty_like(md)
    pixels[:, 0] = fx * md[:, 0] + sk * md[:, 1] + cx
    pixels[:, 1] = fy * md[:, 1] + cy
    if not with_jacobians:
        return Projection(pixels, valid)

    n = len(X)
    # d pixel / d m = A_p[:2, :2] @ d m'/d m, then through m = p_xy / p_z.
    J_pix_m = np.empty((n, 2, 2))
    J_pix_m[:, 0] = fx * J_dist[:, 0] + sk * J_dist[:, 1]
    J_pix_m[:, 1] = fy * J_dist[:, 1]
    J_pix_p = np.empty((n, 2, 3))
    J_pix_p[:, :, :2] = J_pix_m * inv_z[:, None, None]
    J_pix_p[:, :, 2] = -(J_pix_m[:, :, 0] * m[:, 0:1] + J_pix_m[:, :, 1] * m[:, 1:2]) * inv_z[:, None]
    J_pix_a = J_pix_p @ Rp if tilted else J_pix_p
    # ds/dx = (I - s s^T) / |x|, negated for the antipode -s.
    sign = -1.0 if antipode else 1.0
    with np.errstate(all="ignore"):
        Js = J_pix_a - np.einsum("nij,nj->ni", J_pix_a, s)[:, :, None] * s[:, None, :]
        J_point = Js * (sign / norm)[:, None, None]
    J_int = np.zeros((n, 2, N_INTRINSICS))
    J_int[:, :, 0] = J_pix_a[:, :, 2]  # xi
    J_int[:, 0, 1] = md[:, 0]
    J_int[:, 1, 2] = md[:, 1]
    J_int[:, 0, 3] = 1.0
    J_int[:, 1, 4] = 1.0
    J_int[:, 0, 5] = md[:, 1]
    J_int[:, 0, 6:10] = fx * J_dcoef[:, 0] + sk * J_dcoef[:, 1]
    J_int[:, 1, 6:10] = fy * J_dcoef[:, 1]
    dRp_dx, dRp_dy = tilt_derivatives(tx, ty)
    J_int[:, :, 10] = np.einsum("nij,nj->ni", J_pix_p, a @ dRp_dx.T)
    J_int[:, :, 11] = np.einsum("nij,nj->ni", J_pix_p, a @ dRp_dy.T)
    return Projection(pixels, valid, J_point, J_int)


def unproject_to_rays(params: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lift pixels (N, 2) to unit rays in the camera frame (N, 3) and a validity mask (N,).

    Inverts the model: K^-1, Newton undistortion (to 1e-12 in normalised units), then
    d = R_p^T (m, 1) and s = lam d - xi e_z with |s| = 1 and lam > 0, the root of
    lam^2 |d|^2 - 2 lam xi d_z + xi^2 - 1 = 0 with the larger value (the physical q+ branch).
    Invalid where undistortion fails or, for xi > 1, where no such ray exists.
    """
    xi, fx, fy, cx, cy, sk, k1, k2, p1, p2, tx, ty = (float(v) for v in params)
    uv = check_points(pixels, 2, "pixels")
    my = (uv[:, 1] - cy) / fy
    mx = (uv[:, 0] - cx - sk * my) / fx
    m, ok = undistort(np.stack([mx, my], axis=1), k1, k2, p1, p2)
    d = np.concatenate([m, np.ones((len(m), 1))], axis=1)
    if tx or ty:
        d = d @ tilt_matrix(tx, ty)  # R_p^T (m, 1)
    dd = np.einsum("ni,ni->n", d, d)
    disc = (xi * d[:, 2]) ** 2 - dd * (xi * xi - 1.0)
    with np.errstate(all="ignore"):
        lam = (xi * d[:, 2] + np.sqrt(disc)) / dd
    rays = lam[:, None] * d
    rays[:, 2] -= xi
    ok &= (disc >= 0) & (lam > 0)
    with np.errstate(all="ignore"):
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    ok &= np.all(np.isfinite(rays), axis=1)
    rays[~ok] = np.nan
    return rays, ok


@dataclass(frozen=True, kw_only=True)
class SphereCamera:
    """Sphere-model camera: intrinsics (see module docstring) and image size in pixels."""

    width: int
    height: int
    xi: float
    fx: float
    fy: float
    cx: float
    cy: float
    skew: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    tilt_x: float = 0.0
    tilt_y: float = 0.0

    def __post_init__(self):
        if not (int(self.width) > 0 and int(self.height) > 0):
            raise ValueError(f"image size must be positive, got {self.width} x {self.height}")
        vals = self.params
        if not np.all(np.isfinite(vals)):
            raise ValueError(f"camera parameters must be finite, got {dict(zip(INTRINSIC_NAMES, vals))}")
        if self.xi <= -1 or self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"need xi > -1 and fx, fy > 0, got xi={self.xi}, fx={self.fx}, fy={self.fy}")

    @property
    def params(self) -> np.ndarray:
        """Intrinsics as a (12,) vector in INTRINSIC_NAMES order."""
        return np.array([getattr(self, n) for n in INTRINSIC_NAMES], dtype=float)

    @classmethod
    def from_params(cls, params, width: int, height: int) -> "SphereCamera":
        return cls(width=int(width), height=int(height),
                   **{n: float(v) for n, v in zip(INTRINSIC_NAMES, params)})

    def with_params(self, params) -> "SphereCamera":
        return SphereCamera.from_params(params, self.width, self.height)

    def replace(self, **changes) -> "SphereCamera":
        return replace(self, **changes)

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def K(self) -> np.ndarray:
        """A_p of eq. (1) with fx, fy and skew, (3, 3)."""
        return np.array([[self.fx, self.skew, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any(v != 0 for v in (self.k1, self.k2, self.p1, self.p2))

    def project(self, points_in_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame points (N, 3) -> pixels q+ (N, 2) and validity (N,)."""
        pr = project_in_cam(self.params, points_in_cam)
        return pr.pixels, pr.valid

    def project_both(self, points_in_cam: np.ndarray):
        """Both image points of the sphere model: (q_plus, valid_plus, q_minus, valid_minus)."""
        plus = project_in_cam(self.params, points_in_cam)
        minus = project_in_cam(self.params, points_in_cam, antipode=True)
        return plus.pixels, plus.valid, minus.pixels, minus.valid

    def project_world(self, points_in_world: np.ndarray, R_cam_from_world: np.ndarray,
                      t_cam_from_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) with cam_from_world -> pixels (N, 2) and validity (N,)."""
        X = check_points(points_in_world, 3, "points_in_world")
        return self.project(X @ np.asarray(R_cam_from_world).T + np.asarray(t_cam_from_world))

    def project_jacobians(self, points_in_cam: np.ndarray) -> Projection:
        """Pixels, validity and the Jacobians d pixel / d x_cam (N, 2, 3), d pixel / d params (N, 2, 12)."""
        return project_in_cam(self.params, points_in_cam, with_jacobians=True)

    def unproject(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) -> unit rays in the camera frame (N, 3) and validity (N,)."""
        return unproject_to_rays(self.params, pixels)

    def in_image(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Mask of pixels inside [-0.5 - margin, W - 0.5 + margin] x [..., H - 0.5 + margin]."""
        uv = check_points(pixels, 2, "pixels")
        return ((uv[:, 0] >= -0.5 - margin) & (uv[:, 0] <= self.width - 0.5 + margin)
                & (uv[:, 1] >= -0.5 - margin) & (uv[:, 1] <= self.height - 0.5 + margin))


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between row vectors (N, 3) of any length, degrees, accurate at small angles (atan2)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ni,ni->n", a, b)))


def ray_angles_deg(a: SphereCamera, b: SphereCamera, pixels: np.ndarray) -> np.ndarray:
    """How far two calibrations disagree: the angle (deg) between their rays at the same pixels
    (N, 2), for the pixels valid in both."""
    r1, ok1 = a.unproject(pixels)
    r2, ok2 = b.unproject(pixels)
    ok = ok1 & ok2
    return angle_between_deg(r1[ok], r2[ok])


def pose_jacobian(points_in_cam: np.ndarray, d_point: np.ndarray) -> np.ndarray:
    """d pixel / d pose (N, 2, 6) for the left perturbation of cam_from_world,
    x_cam -> exp([w]x) x_cam + tau, ordered (w, tau): d x_cam / d w = -[x_cam]x, d x_cam / d tau = I."""
    return np.concatenate([-d_point @ so3.skew(points_in_cam), d_point], axis=2)

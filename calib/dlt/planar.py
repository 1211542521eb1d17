"""Initialisation of the sphere model from planar boards (one plane per view).

The lifted DLT cannot use a single plane (one plane is a degenerate quadric, Puig et al. 2011, Sect. 4.1),
so planar views are initialised differently, with no user input:

1. Start from the para-catadioptric model xi = 1 with the principal point at the image centre
   and fx = fy = gamma (as Mei and Rives do; xi and gamma are strongly correlated, so fixing xi
   loses little at this stage).
2. For each candidate gamma on a logarithmic grid, lift every detected corner to a ray and
   estimate each view's pose from rays by a ray-based planar DLT: a board point q = (X, Y, 1)
   satisfies r ~ H q with H = [r_1 r_2 t] (columns of R and t), so [r]_x H q = 0 is linear in H.
   This works for rays behind the image plane too. H is scaled to unit rotation columns, its sign
   chosen so that the points lie in front along their rays, and R is the nearest rotation.
3. Keep the gamma with the lowest total reprojection error (a 1-D search, robust where a closed
   form is not); the caller then refines everything by maximum likelihood.
"""
from __future__ import annotations

import numpy as np

from calib.camera import so3
from calib.camera.sphere import SphereCamera


def plane_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For coplanar points (N, 3): 2D coordinates (N, 2) and (R_target_from_plane, origin) with
    X_target = R_target_from_plane @ (x, y, 0) + origin."""
    c = points.mean(axis=0)
    _, _, Vt = np.linalg.svd(points - c)
    R = Vt.T.copy()
    if np.linalg.det(R) < 0:
        R[:, 2] *= -1
    return (points - c) @ R[:, :2], R, c


def _cross_rows(rays: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(3N, 3k): the rows of [r]_x (M q) = 0, linear in the row-major entries of a 3 x k matrix M,
    for unit rays (N, 3) and homogeneous points q (N, k)."""
    r = rays
    zeros = np.zeros_like(q)
    return np.vstack([np.hstack([zeros, -r[:, 2:3] * q, r[:, 1:2] * q]),
                      np.hstack([r[:, 2:3] * q, zeros, -r[:, 0:1] * q]),
                      np.hstack([-r[:, 1:2] * q, r[:, 0:1] * q, zeros])])


def planar_pose_from_rays(rays: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """cam_from_plane (R, t) from unit rays (N, 3) and plane coordinates (N, 2), N >= 4."""
    if len(rays) < 4:
        return None
    s = np.sqrt(2) / max(np.sqrt(np.mean(np.sum((xy - xy.mean(0)) ** 2, axis=1))), 1e-12)
    N = np.array([[s, 0, -s * xy[:, 0].mean()], [0, s, -s * xy[:, 1].mean()], [0, 0, 1]])
    q = np.c_[xy, np.ones(len(xy))] @ N.T
    r = rays
    _, _, Vt = np.linalg.svd(_cross_rows(r, q), full_matrices=False)
    H = Vt[-1].reshape(3, 3) @ N
    scale = 0.5 * (np.linalg.norm(H[:, 0]) + np.linalg.norm(H[:, 1]))
    if not np.isfinite(scale) or scale <= 0:
        return None
    H /= scale
    if np.sum(np.einsum("ni,ni->n", r, np.c_[xy, np.ones(len(xy))] @ H.T) > 0) < len(r) / 2:
        H = -H
    R = so3.project_to_rotation(np.c_[H[:, 0], H[:, 1], np.cross(H[:, 0], H[:, 1])])
    return R, H[:, 2]


def pose_from_rays(rays: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """cam_from_target (R, t) from unit rays (N, 3) and points in general position (N, 3),
    N >= 6: the linear DLT on rays, [r]_x (R X + t) = 0 (linear in the 3x4 matrix [R | t], up to
    scale), with the rotation projected onto SO(3) and the sign chosen so that the points lie
    along their rays (rays with z < 0 included). None when the points do not determine it."""
    if len(rays) < 6:
        return None
    mu = points.mean(axis=0)
    s = np.sqrt(3) / max(np.sqrt(np.mean(np.sum((points - mu) ** 2, axis=1))), 1e-12)
    Q = np.c_[(points - mu) * s, np.ones(len(points))]
    r = rays
    _, sv, Vt = np.linalg.svd(_cross_rows(r, Q), full_matrices=False)
    if not sv[-2] > 1e-9 * sv[0]:
        return None
    P = Vt[-1].reshape(3, 4)
    M = P[:, :3]
    scale = np.cbrt(np.linalg.det(M))
    if not np.isfinite(scale) or abs(scale) < 1e-300:
        return None
    P = P / scale
    if np.sum(np.einsum("ni,ni->n", r, Q @ P.T) > 0) < len(r) / 2:
        return None  # det > 0 fixes the sign; points behind their rays: not a pose
    # P Q = s (R X + t) with Q = (s (X - mu), 1)
    R = so3.project_to_rotation(P[:, :3])
    t = P[:, 3] / s - R @ mu
    return R, t


def initialise_planar(views, width: int, height: int, n_grid: int = 40):
    """views: list of (points_in_target (N, 3) coplanar, pixels (N, 2)). Returns (camera, poses
    cam_from_target list, rms_px) for the best gamma, or None when no gamma gives valid poses."""
    frames = [plane_frame(P) for P, _ in views]
    best = None
    diag = np.hypot(width, height)
    for gamma in np.geomspace(0.05 * diag, 3.0 * diag, n_grid):
        cam = SphereCamera(width=width, height=height, xi=1.0, fx=gamma, fy=gamma, cx=(width - 1) / 2,
                           cy=(height - 1) / 2)
        total, count, poses = 0.0, 0, []
        for (P, px), (xy, R_tp, o) in zip(views, frames):
            rays, ok = cam.unproject(px)
            pose = planar_pose_from_rays(rays[ok], xy[ok]) if ok.sum() >= 4 else None
            if pose is None:
                break
            R_cp, t_cp = pose  # cam_from_plane; cam_from_target = cam_from_plane o plane_from_target
            R = R_cp @ R_tp.T
            t = t_cp - R @ o
            proj, valid = cam.project_world(P, R, t)
            if not valid.all():
                break
            total += float(np.sum((proj - px) ** 2))
            count += len(px)
            poses.append((R, t))
        else:
            rms = np.sqrt(total / count)
            if best is None or rms < best[2]:
                best = (cam, poses, rms)
    return best

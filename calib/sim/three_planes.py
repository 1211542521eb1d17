"""Simulated calibration data after Puig et al. 2011, Sect. 5 (Fig. 3).

The target: three mutually perpendicular 50 x 50 cm faces meeting at the origin (the planes
x = 0, y = 0 and z = 0 of the target frame, spanning [0, 0.5] m), each with 11 x 11 points at
5 cm, 363 points in all (points on the shared edges belong to two faces, as in Puig et al. 2011).

A camera is placed on the diagonal of the corner at `distance` metres from it, its optical axis
(z) pointing at the corner, then turned by `rotation_deg` away from the diagonal (about an axis
perpendicular to it, at `azimuth_deg`) and rolled by `roll_deg` about its own axis. Points that
project outside the image or outside the model's domain are dropped; Gaussian noise of `noise_px`
is added to the pixels.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.camera import so3
from calib.camera.sphere import SphereCamera
from calib.io.correspondences import Correspondences

FACES = ("x0", "y0", "z0")


def puig_target(size: float = 0.5, n: int = 11) -> tuple[np.ndarray, np.ndarray]:
    """Puig et al.'s three-plane target: points (3 n^2, 3) in metres and their face labels."""
    g = np.linspace(0.0, size, n)
    a, b = (m.ravel() for m in np.meshgrid(g, g))
    z = np.zeros_like(a)
    pts = np.vstack([np.c_[z, a, b], np.c_[a, z, b], np.c_[a, b, z]])
    labels = np.repeat(np.array(FACES, dtype=object), n * n)
    return pts, labels


def camera_pose(distance: float, rotation_deg: float = 0.0, azimuth_deg: float = 0.0, roll_deg: float = 0.0,
                corner=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """cam_from_world (R, t) for a camera on the corner's diagonal looking at the corner."""
    diag = np.ones(3) / np.sqrt(3)
    C = np.asarray(corner, float) + distance * diag
    z_axis = -diag
    x_axis = np.cross([0.0, 0.0, 1.0], z_axis)
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(z_axis, x_axis)
    R = np.vstack([x_axis, y_axis, z_axis])  # rows: camera axes in the world
    az = np.deg2rad(azimuth_deg)
    tilt_axis_cam = np.array([np.cos(az), np.sin(az), 0.0])
    R = so3.rot_z(np.deg2rad(roll_deg)) @ so3.exp(np.deg2rad(rotation_deg) * tilt_axis_cam) @ R
    return R, -R @ C


def look_at(center, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """cam_from_world (R, t) of a camera at `center` whose optical axis (z) points at `target`."""
    C = np.asarray(center, float)
    z = np.asarray(target, float) - C
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.vstack([x, np.cross(z, x), z])
    return R, -R @ C


@dataclass(frozen=True)
class Simulation:
    correspondences: Correspondences
    camera: SphereCamera
    poses: dict[str, tuple[np.ndarray, np.ndarray]]  # image -> (R_cam_from_world, t_cam_from_world)
    noise_px: float


def simulate(camera: SphereCamera, poses: dict[str, tuple[np.ndarray, np.ndarray]], noise_px: float,
             rng: np.random.Generator, points: np.ndarray | None = None, labels: np.ndarray | None = None) -> Simulation:
    """Project the target (default: puig_target()) into every pose and add Gaussian pixel noise."""
    if points is None:
        points, labels = puig_target()
    if labels is None:
        labels = np.full(len(points), "", dtype=object)
    img, pl, P, uv = [], [], [], []
    for name, (R, t) in poses.items():
        px, valid = camera.project_world(points, R, t)
        valid &= camera.in_image(px)
        px = px[valid] + rng.normal(scale=noise_px, size=(int(valid.sum()), 2))
        keep = camera.in_image(px)
        img += [name] * int(keep.sum())
        pl += list(labels[valid][keep])
        P.append(points[valid][keep])
        uv.append(px[keep])
    corr = Correspondences(np.array(img, dtype=object), np.array(pl, dtype=object), np.vstack(P), np.vstack(uv))
    return Simulation(corr, camera, dict(poses), noise_px)


def puig_setup(*, xi: float = 0.96, f: float = 360.0, distance: float = 0.45, noise_px: float = 1.0, n_images: int = 1,
               rotation_deg: float = 0.0, size: int = 1000, seed: int = 0, fy: float | None = None,
               **distortion) -> Simulation:
    """Puig et al.'s Sect. 5 setup: 1000 x 1000 image, c = (500, 500), one or more views.

    Extra views are at the same distance, turned by 10 degrees more each and rolled, so that they
    differ. `distortion` passes k1, k2, p1, p2, tilt_x, tilt_y to the camera."""
    rng = np.random.default_rng(seed)
    cam = SphereCamera(width=size, height=size, xi=xi, fx=f, fy=f if fy is None else fy, cx=size / 2, cy=size / 2,
                       **distortion)
    poses = {f"img{i:02d}": camera_pose(distance, rotation_deg + 10.0 * i, azimuth_deg=70.0 * i, roll_deg=25.0 * i)
             for i in range(n_images)}
    return simulate(cam, poses, noise_px, rng)

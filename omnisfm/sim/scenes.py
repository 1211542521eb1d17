"""Synthetic multi-view scenes for reconstruction and refinement tests and benchmarks.

Points lie all around the cameras (directions uniform on the sphere, distances in [near, far]
metres), so with a wide-angle sphere-model camera about half of the observations have z < 0.
Cameras sit near the origin (centres Gaussian with `spread` metres) with random orientations.
Observations: projection through the sphere model, Gaussian pixel noise, kept when inside the image
and the model's domain.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.camera import so3
from calib.camera.sphere import SphereCamera


@dataclass(frozen=True)
class Scene:
    camera: SphereCamera
    points_in_world: np.ndarray  # (P, 3)
    poses: dict[str, tuple[np.ndarray, np.ndarray]]  # image -> (R_cam_from_world, t_cam_from_world)
    obs_image: np.ndarray  # (M,) object str
    obs_point: np.ndarray  # (M,) int, index into points_in_world (also the track id)
    obs_pixels: np.ndarray  # (M, 2), noisy
    noise_px: float

    def tracks(self, outlier_fraction: float = 0.0, rng: np.random.Generator | None = None):
        """The observations as omnisfm Tracks (track id = point index); optionally replace a
        fraction of them by uniformly random pixels."""
        from omnisfm.sfm.tracks import Tracks

        px = self.obs_pixels.copy()
        if outlier_fraction > 0:
            rng = rng or np.random.default_rng(0)
            bad = rng.random(len(px)) < outlier_fraction
            px[bad] = rng.uniform([0, 0], [self.camera.width - 1, self.camera.height - 1], size=(int(bad.sum()), 2))
        return Tracks(self.obs_image.copy(), self.obs_point.copy(), px, np.full(len(px), "", dtype=object))


def perturb_rays(rays: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Rotate each unit ray (N, 3) by a Gaussian tangent vector, sigma radians per tangent axis."""
    a = np.eye(3)[np.argmin(np.abs(rays), axis=1)]
    b1 = np.cross(rays, a)
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    b2 = np.cross(rays, b1)
    n = rng.normal(scale=sigma, size=(len(rays), 2))
    th = np.linalg.norm(n, axis=1, keepdims=True)
    v = (n[:, :1] * b1 + n[:, 1:] * b2) / np.maximum(th, 1e-300)
    return np.cos(th) * rays + np.sin(th) * v


def default_camera(xi: float = 0.9, f: float = 300.0, size: int = 1000) -> SphereCamera:
    return SphereCamera(width=size, height=size, xi=xi, fx=f, fy=f, cx=size / 2, cy=size / 2)


def random_scene(camera: SphereCamera, *, n_points: int = 500, n_images: int = 5, near: float = 2.0,
                 far: float = 8.0, spread: float = 0.5, noise_px: float = 1.0, seed: int = 0,
                 rotation_sigma: float = 0.5) -> Scene:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n_points, 3))
    P = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(near, far, size=(n_points, 1))
    poses = {}
    for i in range(n_images):
        R = so3.exp(rng.normal(size=3) * rotation_sigma)
        C = rng.normal(size=3) * spread
        poses[f"im{i:02d}"] = (R, -R @ C)
    img, idx, uv = [], [], []
    for name, (R, t) in poses.items():
        px, ok = camera.project_world(P, R, t)
        ok &= camera.in_image(px)
        noisy = px + rng.normal(scale=noise_px, size=px.shape)
        ok &= camera.in_image(noisy)
        k = np.flatnonzero(ok)
        img += [name] * len(k)
        idx.append(k)
        uv.append(noisy[k])
    return Scene(camera, P, poses, np.array(img, dtype=object), np.concatenate(idx), np.vstack(uv), noise_px)


def behind_fraction(scene: Scene) -> float:
    """Share of the observations with z < 0 in the camera frame."""
    z = [(scene.points_in_world[scene.obs_point[scene.obs_image == n]] @ R.T + t)[:, 2]
         for n, (R, t) in scene.poses.items()]
    return float(np.mean(np.concatenate(z) < 0))

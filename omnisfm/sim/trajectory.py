"""A moving camera along a corridor: synthetic tracks of a video-like sequence, for the engines'
benchmark (scripts/bench_engines.py) and tests.

The corridor runs along world x, `width` x `height` metres in cross-section, its walls, floor and
ceiling covered by points (`density` per square metre, uniform). The camera centre moves along x
by `step` metres per image with a slow sideways and vertical sway; its optical axis points across
the corridor (world -y, so a catadioptric camera's blind spot and the antipode face the walls)
with a slow oscillating rotation. A point is observed when it projects inside the image and lies
within `max_range` metres (what a real camera's resolution allows to match). Observations carry
Gaussian pixel noise; `Scene.tracks(outlier_fraction)` replaces a fraction by random pixels.
"""
from __future__ import annotations

import numpy as np

from calib.camera import so3
from calib.camera.sphere import SphereCamera
from omnisfm.sim.scenes import Scene

__all__ = ["corridor_scene", "corridor_poses"]


def corridor_poses(n_images: int, step: float = 0.2) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """image name -> (R_cam_from_world, t_cam_from_world) along the corridor."""
    R_base = so3.exp(np.array([-np.pi / 2, 0.0, 0.0]))  # cam_from_world: camera z = world -y
    poses = {}
    for i in range(n_images):
        C = np.array([step * i, 0.3 * np.sin(i / 10), 0.1 * np.cos(i / 7)])
        R = so3.exp(np.array([0.05 * np.sin(i / 5), 0.05 * np.cos(i / 9), 0.1 * np.sin(i / 13)])) @ R_base
        poses[f"frame{i:05d}"] = (R, -R @ C)
    return poses


def corridor_scene(camera: SphereCamera, n_images: int, *, step: float = 0.2, width: float = 6.0,
                   height: float = 4.0, density: float = 4.0, max_range: float = 6.0, noise_px: float = 1.0,
                   seed: int = 0) -> Scene:
    rng = np.random.default_rng(seed)
    length = step * (n_images - 1) + 2 * max_range
    x0 = -max_range
    faces = []
    for wall, area in (("y", length * height), ("z", length * width)):
        for sign in (-1.0, 1.0):
            n = rng.poisson(density * area)
            x = rng.uniform(x0, x0 + length, n)
            if wall == "y":
                faces.append(np.column_stack([x, np.full(n, sign * width / 2), rng.uniform(-height / 2, height / 2, n)]))
            else:
                faces.append(np.column_stack([x, rng.uniform(-width / 2, width / 2, n), np.full(n, sign * height / 2)]))
    P = np.vstack(faces)
    poses = corridor_poses(n_images, step)
    img, idx, uv = [], [], []
    for name, (R, t) in poses.items():
        C = -R.T @ t
        near = np.flatnonzero(np.abs(P[:, 0] - C[0]) < max_range)
        near = near[np.linalg.norm(P[near] - C, axis=1) < max_range]
        px, ok = camera.project_world(P[near], R, t)
        ok &= camera.in_image(px)
        noisy = px + rng.normal(scale=noise_px, size=px.shape)
        ok &= camera.in_image(noisy)
        k = np.flatnonzero(ok)
        img += [name] * len(k)
        idx.append(near[k])
        uv.append(noisy[k])
    return Scene(camera, P, poses, np.array(img, dtype=object), np.concatenate(idx), np.vstack(uv), noise_px)

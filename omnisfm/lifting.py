"""Lifting: pixels of an image to unit rays in the camera frame with a calibration, and back.

A pixel is valid when it lies inside the image, inside the optional mask (e.g. the mirror disc of
a catadioptric image) and inside the model's domain (undistortion converges, a ray exists). Invalid
pixels get NaN rays and a False flag; they are never silently wrong.
"""
from __future__ import annotations

import numpy as np

from calib.camera import SphereCamera, angle_between_deg, check_points  # noqa: F401 (angle_between_deg re-exported)


def lift_pixels(camera: SphereCamera, pixels: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) -> unit rays_in_cam (N, 3) and validity (N,).

    mask: optional (H, W) bool image, True where the scene is visible.
    """
    px = check_points(pixels, 2, "pixels")
    rays, ok = camera.unproject(px)
    ok &= camera.in_image(px)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (camera.height, camera.width):
            raise ValueError(f"mask shape {mask.shape} does not match the {camera.width} x {camera.height} image")
        iu = np.clip(np.rint(px[:, 0]).astype(int), 0, camera.width - 1)
        iv = np.clip(np.rint(px[:, 1]).astype(int), 0, camera.height - 1)
        ok &= np.where(np.isfinite(px).all(axis=1), mask[iv, iu], False)
    rays[~ok] = np.nan
    return rays, ok


def project_rays(camera: SphereCamera, rays_in_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse: rays (N, 3) (any length) -> pixels (N, 2) and validity (in the model's domain
    and inside the image)."""
    px, ok = camera.project(check_points(rays_in_cam, 3, "rays_in_cam"))
    return px, ok & camera.in_image(px)

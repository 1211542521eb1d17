"""Lifting: pixels of an image to unit rays in the camera frame with a calibration, and back.

A pixel is valid when it lies inside the image, inside the optional mask (e.g. the mirror disc of
a catadioptric image) and inside the model's domain (undistortion converges, a ray exists). Invalid
pixels get NaN rays and a False flag; they are never silently wrong.
"""
from __future__ import annotations

import numpy as np

from calib.errors import InputError

from calib.camera.sphere import SphereCamera, angle_between_deg, check_points  # noqa: F401 (angle_between_deg re-exported)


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
            raise InputError(f"mask shape {mask.shape} does not match the {camera.width} x {camera.height} image")
        finite = np.nan_to_num(px, nan=0.0, posinf=0.0, neginf=0.0)
        iu = np.clip(np.rint(finite[:, 0]), 0, camera.width - 1).astype(int)
        iv = np.clip(np.rint(finite[:, 1]), 0, camera.height - 1).astype(int)
        ok &= np.where(np.isfinite(px).all(axis=1), mask[iv, iu], False)
    rays[~ok] = np.nan
    return rays, ok


def ray_covariances(camera: SphereCamera, rays_in_cam: np.ndarray, sigma_px: float = 1.0) -> np.ndarray:
    """Covariance (N, 3, 3) of unit rays (N, 3) lifted from pixels with isotropic Gaussian noise of
    sigma_px pixels, to first order (rad^2).

    With J = d pixel / d x (2 x 3) at x = the unit ray (J r = 0: moving along the ray does not
    move the pixel), the ray perturbation is J^+ d_pixel, J^+ = J^T (J J^T)^-1, so
    Sigma = sigma_px^2 J^T (J J^T)^-2 J, of rank 2 in the plane tangent to the ray. Near the
    centre of a catadioptric image one pixel spans (1 + xi) / f rad, at the rim several times
    less: these covariances let ray-based estimators weight their residuals as pixel noise does
    (see omnisfm.relative_pose.angular_sampson_errors). Rays outside the model's domain give NaN.
    """
    rays = check_points(rays_in_cam, 3, "rays_in_cam")
    pr = camera.project_jacobians(rays / np.linalg.norm(rays, axis=1, keepdims=True))
    J = pr.d_point
    with np.errstate(all="ignore"):
        inv = np.linalg.inv(np.where(pr.valid[:, None, None], J @ J.transpose(0, 2, 1), np.eye(2)))
        cov = sigma_px ** 2 * J.transpose(0, 2, 1) @ inv @ inv @ J
    cov[~pr.valid] = np.nan
    return cov


def project_rays(camera: SphereCamera, rays_in_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse: rays (N, 3) (any length) -> pixels (N, 2) and validity (in the model's domain
    and inside the image)."""
    px, ok = camera.project(check_points(rays_in_cam, 3, "rays_in_cam"))
    return px, ok & camera.in_image(px)

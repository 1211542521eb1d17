"""Unit rays <-> pixels of a virtual equirectangular camera: the bridge to COLMAP.

COLMAP's ``EQUIRECTANGULAR`` camera model is the one COLMAP model that holds the whole sphere of
rays (docs/conventions.md), so a ray lifted by the sphere model is stored in a COLMAP database as
the equirectangular pixel of that ray. With e = R_eq_from_cam s (s the unit ray in the camera
frame), COLMAP's model (src/colmap/sensor/models.h, EquirectangularCameraModel) is

    u = W (1/2 + atan2(e_x, e_z) / (2 pi)),    v = H (1/2 + asin(e_y) / pi)

so its poles (v = 0 and v = H, where one pixel of u spans no angle at all) lie on the e_y axis.
The fixed rotation R_eq_from_cam puts that axis where the camera sees least: for a catadioptric
camera the camera's own z axis (the blind spot at the image centre and its antipode beyond the
rim); for other cameras :func:`best_pole_axis` picks the camera axis with the fewest visible
rays near the poles.

Pixel units: W = H * 2 and W chosen so that one equirectangular pixel on the equator spans the
angle of one camera pixel at the image centre ((1 + xi) / f radians, the sphere model's
derivative there), so that COLMAP's pixel thresholds mean about what they mean in the original
images.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["EquirectMap", "pole_rotation", "best_pole_axis", "equirect_for_camera"]


def pole_rotation(axis: int) -> np.ndarray:
    """R_eq_from_cam (3, 3), a proper rotation taking the camera axis `axis` (0 x, 1 y, 2 z) to
    the equirectangular pole axis e_y (the other two cyclically to e_z, e_x)."""
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis}")
    R = np.zeros((3, 3))
    # rows of R are the camera-frame directions of e_x, e_y, e_z
    R[1, axis] = 1.0
    R[2, (axis + 1) % 3] = 1.0
    R[0, (axis + 2) % 3] = 1.0
    return R


def best_pole_axis(rays: np.ndarray, pole_angle_deg: float = 30.0) -> tuple[int, np.ndarray]:
    """The camera axis (0, 1, 2) that has the fewest of `rays` (N, 3) within pole_angle_deg of
    either of its ends, and the share of rays near the poles for each axis, (3,)."""
    r = np.asarray(rays, float)
    r = r / np.linalg.norm(r, axis=1, keepdims=True)
    near = np.abs(r) > np.cos(np.radians(pole_angle_deg))
    share = near.mean(axis=0)
    return int(np.argmin(share)), share


@dataclass(frozen=True, kw_only=True)
class EquirectMap:
    """A virtual equirectangular camera of width x height pixels seeing the unit rays of a camera
    through the fixed rotation R_eq_from_cam."""
    width: int
    height: int
    R_eq_from_cam: np.ndarray

    def pixels_from_rays(self, rays: np.ndarray) -> np.ndarray:
        """(N, 3) rays in the camera frame (any length > 0) -> (N, 2) equirectangular pixels."""
        e = np.asarray(rays, float) @ self.R_eq_from_cam.T
        e = e / np.linalg.norm(e, axis=1, keepdims=True)
        lon = np.arctan2(e[:, 0], e[:, 2])
        lat = np.arcsin(np.clip(e[:, 1], -1.0, 1.0))
        return np.column_stack([self.width * (0.5 + lon / (2 * np.pi)), self.height * (0.5 + lat / np.pi)])

    def rays_from_pixels(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) equirectangular pixels -> (N, 3) unit rays in the camera frame."""
        px = np.asarray(pixels, float).reshape(-1, 2)
        lon = (px[:, 0] / self.width - 0.5) * 2 * np.pi
        lat = (px[:, 1] / self.height - 0.5) * np.pi
        c = np.cos(lat)
        e = np.column_stack([c * np.sin(lon), np.sin(lat), c * np.cos(lon)])
        return e @ self.R_eq_from_cam

    def cam_from_eq(self, R_eq_from_world: np.ndarray, t_eq_from_world: np.ndarray):
        """The real camera's (R_cam_from_world, t_cam_from_world) from the virtual camera's pose."""
        return self.R_eq_from_cam.T @ R_eq_from_world, self.R_eq_from_cam.T @ t_eq_from_world

    def eq_from_cam_pose(self, R_cam_from_world: np.ndarray, t_cam_from_world: np.ndarray):
        """The virtual camera's pose from the real camera's."""
        return self.R_eq_from_cam @ R_cam_from_world, self.R_eq_from_cam @ t_cam_from_world

    def radians_per_pixel(self) -> float:
        """Angle of one pixel along the equator."""
        return 2 * np.pi / self.width


def equirect_for_camera(camera, mask: np.ndarray | None = None, step: int = 8) -> tuple[EquirectMap, np.ndarray]:
    """The virtual equirectangular camera for a sphere-model camera: poles on the axis that sees
    least (:func:`best_pole_axis` over the rays of every `step`-th pixel inside `mask` (H, W)
    bool, or inside the image), width 2 pi f / (1 + xi) rounded to an even number.
    Returns the map and the per-axis share of visible rays near the poles (3,)."""
    from calib.camera.rays import lift_pixels

    u, v = np.meshgrid(np.arange(0, camera.width, step, dtype=float), np.arange(0, camera.height, step, dtype=float))
    px = np.column_stack([u.ravel(), v.ravel()])
    rays, ok = lift_pixels(camera, px, mask)
    axis, share = best_pole_axis(rays[ok]) if ok.any() else (2, np.zeros(3))
    f = 0.5 * (camera.fx + camera.fy)
    h = max(8, int(round(np.pi * f / (1.0 + camera.xi))))
    return EquirectMap(width=2 * h, height=h, R_eq_from_cam=pole_rotation(axis)), share

"""Shared scene builders for the tests, as fixtures (the builders themselves live in
omnisfm.sim.scenes, so that scripts use the same scenes)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from omnisfm.sim.scenes import default_camera, observed_scene, perturb_rays, random_ray_views, random_scene


def _two_view(rng, n, dmin=2.0, dmax=8.0):
    """(R_cam2_from_cam1, t_cam2_from_cam1, rays1, rays2): camera 1 is the world frame, the
    baseline has unit length, rotation 0.3 rad per axis."""
    s = random_ray_views(rng, n, 2, near=dmin, far=dmax, first_at_origin=True, rotation_sigma=0.3, unit_baseline=True)
    return s.R_cams_from_world[1], s.t_cams_from_world[1], s.rays_in_cams[:, 0], s.rays_in_cams[:, 1]


def _multi_view(rng, n, v, dmin=2.0, dmax=5.0):
    """(R (V, 3, 3), t (V, 3), centres (V, 3), points (N, 3), rays (N, V, 3)): uniform rotations."""
    s = random_ray_views(rng, n, v, near=dmin, far=dmax)
    return s.R_cams_from_world, s.t_cams_from_world, s.centres_in_world, s.points_in_world, s.rays_in_cams


def _one_view(rng, n):
    """(R_cam_from_world, t_cam_from_world, rays (N, 3), points_in_world (N, 3)): points 2-8 m
    around the camera."""
    s = random_ray_views(rng, n, 1, around_first=True)
    return s.R_cams_from_world[0], s.t_cams_from_world[0], s.rays_in_cams[:, 0], s.points_in_world


def _normalize(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rot_err_deg(Ra, Rb):
    from scipy.spatial.transform import Rotation

    return float(np.rad2deg(Rotation.from_matrix(Ra @ Rb.T).magnitude()))


@pytest.fixture
def scenes():
    """Scene builders: two_view, multi_view, one_view (exact rays), random_scene and
    observed_scene (pixels through a sphere camera), default_camera, perturb_rays, and the helpers
    normalize and rot_err_deg."""
    return SimpleNamespace(two_view=_two_view, multi_view=_multi_view, one_view=_one_view, random_scene=random_scene,
                           observed_scene=observed_scene,
                           default_camera=default_camera, perturb_rays=perturb_rays, normalize=_normalize,
                           rot_err_deg=_rot_err_deg)

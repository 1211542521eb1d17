"""Rays <-> equirectangular pixels (the COLMAP bridge): round trip over the whole sphere, agreement
with pycolmap's EQUIRECTANGULAR camera, and the choice of the pole axis."""
import numpy as np
import pytest

from omnisfm.geometry.equirect import EquirectMap, best_pole_axis, equirect_for_camera, pole_rotation
from omnisfm.sim.scenes import default_camera


def _sphere(n, seed):
    r = np.random.default_rng(seed).normal(size=(n, 3))
    return r / np.linalg.norm(r, axis=1, keepdims=True)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_round_trip_whole_sphere(axis):
    eq = EquirectMap(width=1000, height=500, R_eq_from_cam=pole_rotation(axis))
    # seed 0; plus the six axis directions: the blind spot (+z), its antipode, and both poles
    rays = np.vstack([_sphere(20000, 0), np.eye(3), -np.eye(3)])
    px = eq.pixels_from_rays(rays)
    assert np.all((px[:, 0] >= 0) & (px[:, 0] <= 1000) & (px[:, 1] >= 0) & (px[:, 1] <= 500))
    back = eq.rays_from_pixels(px)
    assert np.abs(np.linalg.norm(back, axis=1) - 1).max() < 1e-12
    assert np.abs(back - rays).max() < 1e-9
    # the pole axis maps to the top and bottom rows
    pole = np.zeros(3)
    pole[axis] = 1
    assert eq.pixels_from_rays(np.array([pole, -pole]))[:, 1] == pytest.approx([500, 0])


def test_agrees_with_pycolmap():
    pycolmap = pytest.importorskip("pycolmap")
    eq = EquirectMap(width=992, height=496, R_eq_from_cam=pole_rotation(2))
    cam = pycolmap.Camera(model="EQUIRECTANGULAR", width=992, height=496, params=[992, 496])
    rays = _sphere(2000, 1)  # seed 1
    px = eq.pixels_from_rays(rays)
    assert np.abs(px - cam.img_from_cam(rays @ eq.R_eq_from_cam.T)).max() < 1e-9
    assert np.abs(cam.cam_ray_from_img(px) @ eq.R_eq_from_cam - rays).max() < 1e-9


def test_pole_rotation_is_proper():
    for axis in range(3):
        R = pole_rotation(axis)
        assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
        assert R[1, axis] == 1.0


def test_pole_axis_catadioptric_and_fisheye():
    # catadioptric (xi 0.9, f 300): blind spot at the image centre, the rim beyond 90 deg: poles on z
    eq, share = equirect_for_camera(default_camera(xi=0.9, f=300))
    assert np.argmax(np.abs(eq.R_eq_from_cam[1])) == 2 and share[2] < 0.5 * min(share[:2])
    # a fisheye seeing +z and little beyond 90 deg: not z
    eq, share = equirect_for_camera(default_camera(xi=0.0, f=250))
    assert np.argmax(np.abs(eq.R_eq_from_cam[1])) != 2 and share[2] > min(share[:2])
    axis, share = best_pole_axis(np.array([[1.0, 0, 0], [0, 1, 0], [0, 1, 0]]))
    assert axis == 2 and share[2] == 0

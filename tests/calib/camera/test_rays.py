"""Tests of omnisfm.lifting: pixels <-> unit rays, validity flags and ray covariances."""

import numpy as np
import pytest

from calib.camera.sphere import SphereCamera
from calib.camera.rays import lift_pixels, project_rays, ray_covariances

SEED = 20261213
CAM = SphereCamera(width=1000, height=1000, xi=0.9, fx=300.0, fy=305.0, cx=502.0, cy=497.0, k1=-0.05, k2=0.01,
                   p1=1e-3, p2=-5e-4)


def _pixels_on_disc(rng, n, radius=450.0):
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    return np.c_[CAM.cx + r * np.cos(a), CAM.cy + r * np.sin(a)]


def test_round_trip_and_unit_rays_including_z_negative():
    px = _pixels_on_disc(np.random.default_rng(SEED), 2000)
    rays, ok = lift_pixels(CAM, px)
    assert ok.all()
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    assert 0.1 < np.mean(rays[:, 2] < 0) < 0.9  # the outer part of the disc looks behind the image plane
    back, ok2 = project_rays(CAM, rays * 3.7)  # any length
    assert ok2.all()
    assert np.max(np.abs(back - px)) < 1e-8


def test_invalid_pixels_are_flagged_and_nan():
    px = np.array([[500.0, 500.0], [-5.0, 10.0], [np.nan, 3.0], [999.0, 999.0]])
    mask = np.ones((1000, 1000), bool)
    mask[990:, 990:] = False
    rays, ok = lift_pixels(CAM, px, mask)
    assert ok.tolist() == [True, False, False, False]
    assert np.isnan(rays[~ok]).all() and np.isfinite(rays[ok]).all()


def test_shape_errors_name_the_shapes():
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        lift_pixels(CAM, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="mask shape"):
        lift_pixels(CAM, np.zeros((3, 2)), np.ones((10, 10), bool))
    with pytest.raises(ValueError):
        ray_covariances(CAM, np.zeros((4, 2)))


def test_ray_covariances_match_monte_carlo():
    # seed SEED+1: 1 px noise at 5 pixels from the centre to the rim; the first-order covariance
    # agrees with the scatter of lifted noisy pixels (20000 samples: +-2 % sampling error).
    rng = np.random.default_rng(SEED + 1)
    px = np.array([[502.0, 497.0], [620.0, 430.0], [800.0, 520.0], [520.0, 910.0], [160.0, 250.0]])
    rays, _ = lift_pixels(CAM, px)
    cov = ray_covariances(CAM, rays, sigma_px=1.0)
    assert cov.shape == (5, 3, 3)
    assert np.allclose(np.einsum("nij,nj->ni", cov, rays), 0.0, atol=1e-15)  # tangent to the ray
    for k in range(len(px)):
        r, ok = lift_pixels(CAM, px[k] + rng.normal(size=(20000, 2)))
        d = r[ok] - rays[k]
        mc = d.T @ d / len(d)
        ev_mc, ev = np.linalg.eigvalsh(mc)[1:], np.linalg.eigvalsh(cov[k])[1:]
        assert np.allclose(ev_mc, ev, rtol=0.05), (k, ev_mc, ev)
        assert np.linalg.norm(mc - cov[k]) < 0.05 * np.linalg.norm(cov[k])
    # a pixel spans (1 + xi) / f rad near the centre (pinhole-like case: xi = 0 gives 1 / f)
    assert 0.97 < np.sqrt(np.linalg.eigvalsh(cov[0])[2]) / ((1 + CAM.xi) / CAM.fx) < 1.03
    # ... and several times less near the rim of a catadioptric image
    assert np.sqrt(np.trace(cov[4])) < 0.5 * np.sqrt(np.trace(cov[0]))
    # the covariance scales with sigma_px^2
    assert np.allclose(ray_covariances(CAM, rays, sigma_px=0.5), 0.25 * cov)


def test_ray_covariances_pinhole_special_case():
    # xi = 0, no distortion: at the principal point the ray covariance is (1/f^2) diag(1, 1, 0)
    cam = SphereCamera(width=640, height=480, xi=0.0, fx=500.0, fy=500.0, cx=320.0, cy=240.0)
    cov = ray_covariances(cam, np.array([[0.0, 0.0, 1.0]]))[0]
    assert np.allclose(cov, np.diag([1.0, 1.0, 0.0]) / 500.0 ** 2, atol=1e-15)


def test_ray_covariances_outside_domain_are_nan():
    cam = SphereCamera(width=1000, height=1000, xi=0.5, fx=300.0, fy=300.0, cx=500.0, cy=500.0)
    cov = ray_covariances(cam, np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]))  # z = -1 is beyond xi = 0.5
    assert np.isnan(cov[0]).all() and np.isfinite(cov[1]).all()

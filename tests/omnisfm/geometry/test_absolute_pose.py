"""Tests of omnisfm.geometry.absolute_pose.

Scenes: camera at a random centre ~N(0, 1) with a random orientation; points
with camera-frame directions uniform on the full sphere (about half with
z < 0) at distance 2..8.  Noise: Gaussian tangent perturbation of
SIGMA = 1/300 rad per axis (1 px at f = 300 px).  Seeds fixed.
"""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from omnisfm.sim.scenes import perturb_rays as perturb
from omnisfm.geometry.absolute_pose import AbsolutePoseOptions, absolute_angular_errors, estimate_absolute_pose, p3p

SEED = 4242
SIGMA = 1.0 / 300.0


def seeded(rng):
    """The estimator's default RANSAC options with the given generator."""
    return replace(AbsolutePoseOptions().ransac, seed=rng)


def normalize(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rot_err_deg(Ra, Rb):
    return float(np.rad2deg(Rotation.from_matrix(Ra @ Rb.T).magnitude()))


def test_p3p_noise_free(scenes):
    rng = np.random.default_rng(SEED)
    n_neg = 0
    for _ in range(200):
        R, t, rays, Xw = scenes.one_view(rng, 3)
        n_neg += int(np.sum(rays[:, 2] < 0))
        sols = p3p(rays, Xw)
        assert 1 <= len(sols) <= 4
        err = min(np.linalg.norm(Rs - R) + np.linalg.norm(ts - t) for Rs, ts in sols)
        assert err < 1e-8
        for Rs, ts in sols:  # every solution reprojects the 3 points exactly
            assert np.all(absolute_angular_errors(Rs, ts, rays, Xw) < 1e-6)
    assert n_neg > 200


def test_p3p_collinear_returns_empty():
    rays = normalize(np.array([[0.0, 0.1, -1.0], [0.2, 0.0, -1.0], [0.4, -0.1, -1.0]]))
    Xw = np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 2.0], [2.0, 2.0, 3.0]])
    assert p3p(rays, Xw) == []


def test_estimate_noise_free_exact(scenes):
    rng = np.random.default_rng(SEED + 1)
    R, t, rays, Xw = scenes.one_view(rng, 50)
    res = estimate_absolute_pose(rays, Xw, AbsolutePoseOptions(ransac=seeded(np.random.default_rng(0))))
    assert res.success, res.message
    assert rot_err_deg(res.R_cam_from_world, R) < 1e-7
    np.testing.assert_allclose(res.t_cam_from_world, t, atol=1e-8)
    assert res.n_inliers == 50 and np.all(res.residuals_deg < 1e-6)


def test_estimate_noisy_with_outliers(scenes):
    rng = np.random.default_rng(SEED + 2)
    n, n_out = 200, 60
    R, t, rays, Xw = scenes.one_view(rng, n)
    assert 0.35 < np.mean(rays[:, 2] < 0) < 0.65
    rays = perturb(rays, SIGMA, rng)
    out = rng.choice(n, n_out, replace=False)
    rays[out] = normalize(rng.normal(size=(n_out, 3)))
    is_out = np.zeros(n, dtype=bool)
    is_out[out] = True
    opts = AbsolutePoseOptions(max_angular_error_deg=1.0, ransac=seeded(np.random.default_rng(SEED)))
    res = estimate_absolute_pose(rays, Xw, opts)
    assert res.success, res.message
    # measured over 10 scenes: rotation 0.02-0.08 deg, centre 1-4 mm
    assert rot_err_deg(res.R_cam_from_world, R) < 0.15
    c_est = -res.R_cam_from_world.T @ res.t_cam_from_world
    assert np.linalg.norm(c_est - (-R.T @ t)) < 0.01
    assert np.count_nonzero(~res.inlier_mask & is_out) >= 58
    assert np.count_nonzero(res.inlier_mask & ~is_out) >= 135
    # two-sided: squared angle of an inlier is sigma^2 chi^2(2)
    ms = np.mean(np.deg2rad(res.residuals_deg[res.inlier_mask]) ** 2) / (2 * SIGMA**2)
    assert 0.8 < ms < 1.2


def _assert_failed(res):
    assert res.success is False and res.message
    assert np.all(np.isnan(res.R_cam_from_world))
    return res.message


def test_degenerate_cases(scenes):
    rng = np.random.default_rng(SEED + 3)
    R, t, rays, Xw = scenes.one_view(rng, 30)
    assert "too few points" in _assert_failed(estimate_absolute_pose(rays[:3], Xw[:3]))
    # collinear world points
    Xl = np.outer(rng.uniform(1, 5, 30), [1.0, 2.0, 0.5]) + np.array([0.0, 0.0, 3.0])
    rl = normalize(Xl @ R.T + t)
    assert "collinear" in _assert_failed(estimate_absolute_pose(rl, Xl))
    bad = rays.copy()
    bad[4, 2] = np.nan
    assert "NaN" in _assert_failed(estimate_absolute_pose(bad, Xw))
    # all outliers
    rr = normalize(rng.normal(size=(100, 3)))
    Xr = rng.normal(size=(100, 3)) * 3
    opts = AbsolutePoseOptions(ransac=seeded(np.random.default_rng(0)))
    assert "too few inliers" in _assert_failed(estimate_absolute_pose(rr, Xr, opts))


def test_antipodal_rays_not_accepted(scenes):
    # every ray flipped (points behind their rays): the point-reflected scene is
    # a mirror image, so no proper pose explains it and chirality along the
    # rays (P3P depths > 0, angular test) must reject it.
    rng = np.random.default_rng(SEED + 4)
    R, t, rays, Xw = scenes.one_view(rng, 40)
    res = estimate_absolute_pose(-rays, Xw, AbsolutePoseOptions(ransac=seeded(np.random.default_rng(0))))
    assert not res.success and "too few inliers" in res.message
    assert res.n_inliers <= 10
    # flipping only some rays: those are outliers, the pose is still exact
    flipped = rays.copy()
    flipped[:8] *= -1.0
    res = estimate_absolute_pose(flipped, Xw, AbsolutePoseOptions(ransac=seeded(np.random.default_rng(0))))
    assert res.success and not res.inlier_mask[:8].any() and res.inlier_mask[8:].all()
    assert rot_err_deg(res.R_cam_from_world, R) < 1e-7


def test_shape_errors():
    with pytest.raises(ValueError, match=r"\(5, 3\).*\(4, 3\)"):
        estimate_absolute_pose(np.ones((5, 3)), np.ones((4, 3)))
    with pytest.raises(ValueError, match=r"\(4, 3\)"):
        p3p(np.ones((4, 3)), np.ones((4, 3)))


def test_covariance_weighted_with_pixel_noise(scenes):
    # seeds SEED+50..: 1 px pixel noise through a catadioptric camera (xi 0.9, f 300), 30 %
    # random outliers; with the rays' covariances the pose is right and, over 10 scenes, at least
    # as accurate (RMS) as with equal angular weights.
    from calib.camera.sphere import SphereCamera
    from calib.camera.rays import lift_pixels, ray_covariances

    cam = SphereCamera(width=1000, height=1000, xi=0.9, fx=300.0, fy=300.0, cx=500.0, cy=500.0)
    ew, eu = [], []
    for k in range(10):
        rng = np.random.default_rng(SEED + 50 + k)
        R, t, rays, Xw = scenes.one_view(rng, 600)
        px, ok = cam.project(rays)
        ok &= cam.in_image(px, -2)
        px, Xw = px[ok][:200], Xw[ok][:200]
        noisy = px + rng.normal(size=px.shape)
        out = rng.random(len(px)) < 0.3
        noisy[out] = rng.uniform(100, 900, size=(out.sum(), 2))
        r, ok = lift_pixels(cam, noisy)
        r, Xw = r[ok], Xw[ok]
        opts = AbsolutePoseOptions(max_angular_error_deg=1.1, ransac=seeded(np.random.default_rng(SEED)))
        w = estimate_absolute_pose(r, Xw, opts, covariances=ray_covariances(cam, r))
        u = estimate_absolute_pose(r, Xw, opts)
        assert w.success and u.success
        ew.append(rot_err_deg(w.R_cam_from_world, R))
        eu.append(rot_err_deg(u.R_cam_from_world, R))
    assert max(ew) < 0.1  # measured: 0.011-0.056 deg
    assert np.sqrt(np.mean(np.square(ew))) < 1.02 * np.sqrt(np.mean(np.square(eu)))
    with pytest.raises(ValueError, match=r"\(5, 3, 3\)"):
        estimate_absolute_pose(r, Xw, covariances=np.zeros((5, 3, 3)))
    res = estimate_absolute_pose(r, Xw, covariances=np.full((len(r), 3, 3), np.nan))
    assert not res.success and "covariances" in res.message

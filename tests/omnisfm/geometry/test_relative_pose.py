"""Tests of omnisfm.geometry.relative_pose on synthetic omnidirectional scenes.

Scenes: points all around camera 1 (directions uniform on the full sphere,
so about half of the rays have z < 0), at distances 2..8 baselines; the
baseline is 1.  Noise: each ray is rotated by an isotropic Gaussian tangent
perturbation of SIGMA rad per tangent axis (SIGMA = 1/300 rad, i.e. 1 px at
f = 300 px, unless stated otherwise).  Seeds are fixed (np.random.default_rng).
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from omnisfm.sim.scenes import perturb_rays
from omnisfm.geometry.ransac import RansacOptions
from omnisfm.geometry.relative_pose import RelativePoseOptions, angular_sampson_errors, decompose_essential, essential_eight_point, essential_five_point, essential_from_pose, estimate_relative_pose

SEED = 20240611
SIGMA_1PX = 1.0 / 300.0  # rad per tangent axis: 1 px at f = 300 px


def normalize(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rot_err_deg(Ra, Rb):
    return float(np.rad2deg(Rotation.from_matrix(Ra @ Rb.T).magnitude()))


def dir_err_deg(a, b):
    return float(np.rad2deg(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def e_distance(E, Et):
    E = E / np.linalg.norm(E)
    Et = Et / np.linalg.norm(Et)
    return min(np.linalg.norm(E - Et), np.linalg.norm(E + Et))


def test_five_point_noise_free_matches_truth(scenes):
    rng = np.random.default_rng(SEED)
    n_neg = 0
    for _ in range(30):
        R, t, r1, r2 = scenes.two_view(rng, 5)
        n_neg += int(np.sum(r1[:, 2] < 0))
        Es = essential_five_point(r1, r2)
        assert 1 <= len(Es) <= 10
        Et = essential_from_pose(R, t)
        assert min(e_distance(E, Et) for E in Es) < 1e-8
        for E in Es:  # every candidate is an essential matrix fitting the sample
            assert abs(np.linalg.det(E)) < 1e-8
            assert np.max(np.abs(2 * E @ E.T @ E - np.trace(E @ E.T) * E)) < 1e-8
            assert np.max(np.abs(np.einsum("ij,jk,ik->i", r2, E, r1))) < 1e-8
    assert n_neg > 30  # about half of the 150 rays look backwards (z < 0)


def test_eight_point_noise_free_and_weights(scenes):
    rng = np.random.default_rng(SEED + 1)
    R, t, r1, r2 = scenes.two_view(rng, 50)
    Et = essential_from_pose(R, t)
    assert e_distance(essential_eight_point(r1, r2), Et) < 1e-10
    E = essential_eight_point(r1, r2, weights=rng.uniform(0.5, 2.0, 50))
    assert e_distance(E, Et) < 1e-10
    s = np.linalg.svd(E, compute_uv=False)
    np.testing.assert_allclose(s, [1.0, 1.0, 0.0], atol=1e-12)


def test_decompose_essential_chirality_along_rays(scenes):
    rng = np.random.default_rng(SEED + 2)
    R, t, r1, r2 = scenes.two_view(rng, 100)
    assert 0.3 < np.mean(r1[:, 2] < 0) < 0.7 and 0.3 < np.mean(r2[:, 2] < 0) < 0.7
    for sign in (1.0, -1.0):
        Rh, th, in_front, cands = decompose_essential(sign * essential_from_pose(R, t), r1, r2)
        assert len(cands) == 4
        assert rot_err_deg(Rh, R) < 1e-9
        assert dir_err_deg(th, t) < 1e-9
        assert np.all(in_front)
    # antipodal rays (points behind both cameras) are not in front of any
    _, _, in_front, _ = decompose_essential(essential_from_pose(R, t), r1, -r2)
    assert np.count_nonzero(in_front) < 100


def _outlier_scene(scenes, seed, sigma):
    rng = np.random.default_rng(seed)
    n, n_out = 200, 60  # 30 % outliers
    R, t, r1, r2 = scenes.two_view(rng, n)
    r1 = perturb_rays(r1, sigma, rng)
    r2 = perturb_rays(r2, sigma, rng)
    out = rng.choice(n, n_out, replace=False)
    r2[out] = normalize(rng.normal(size=(n_out, 3)))
    is_out = np.zeros(n, dtype=bool)
    is_out[out] = True
    return R, t, r1, r2, is_out


def test_estimate_relative_pose_1px_noise_30pct_outliers(scenes):
    # sigma = 1/300 rad per axis.  Note: with 140 inliers the statistical floor
    # (measured with a full two-view bundle adjustment on 20 scenes) is
    # median 0.06 deg rotation / 0.13 deg translation, max 0.13 / 0.43 deg;
    # the bounds below are set from the 40-scene maximum of this estimator.
    R, t, r1, r2, is_out = _outlier_scene(scenes, SEED + 3, SIGMA_1PX)
    assert 0.35 < np.mean(r1[:, 2] < 0) < 0.65
    opts = RelativePoseOptions(max_angular_error_deg=1.0, ransac=RansacOptions(seed=np.random.default_rng(SEED)))
    res = estimate_relative_pose(r1, r2, opts)
    assert res.success, res.message
    assert rot_err_deg(res.R_cam2_from_cam1, R) < 0.25
    assert dir_err_deg(res.t_cam2_from_cam1, t) < 0.6
    assert abs(np.linalg.norm(res.t_cam2_from_cam1) - 1.0) < 1e-12
    assert np.count_nonzero(~res.inlier_mask & is_out) >= 57  # outliers flagged
    assert np.count_nonzero(res.inlier_mask & ~is_out) >= 135  # inliers kept
    assert res.n_inliers == np.count_nonzero(res.inlier_mask)
    assert res.residuals_deg.shape == (200,)
    # two-sided: the angular Sampson residual of the inliers is N(0, sigma^2)
    E = essential_from_pose(res.R_cam2_from_cam1, res.t_cam2_from_cam1)
    s = angular_sampson_errors(E, r1[res.inlier_mask], r2[res.inlier_mask])
    assert 0.7 < np.mean(s**2) / SIGMA_1PX**2 < 1.3


def test_estimate_relative_pose_low_noise_tight_bounds(scenes):
    # sigma = 0.001 rad per axis (1 px at f = 1000 px): the brief's bounds
    # rotation < 0.05 deg and translation < 0.2 deg are met here.
    R, t, r1, r2, is_out = _outlier_scene(scenes, SEED + 4, 1e-3)
    opts = RelativePoseOptions(max_angular_error_deg=0.5, ransac=RansacOptions(seed=np.random.default_rng(SEED)))
    res = estimate_relative_pose(r1, r2, opts)
    assert res.success, res.message
    assert rot_err_deg(res.R_cam2_from_cam1, R) < 0.05
    assert dir_err_deg(res.t_cam2_from_cam1, t) < 0.2
    assert np.count_nonzero(~res.inlier_mask & is_out) >= 57
    assert np.count_nonzero(res.inlier_mask & ~is_out) >= 135


def test_estimate_relative_pose_noise_free_both_solvers(scenes):
    rng = np.random.default_rng(SEED + 5)
    R, t, r1, r2 = scenes.two_view(rng, 60)
    for solver in ("five_point", "eight_point"):
        res = estimate_relative_pose(
            r1, r2, RelativePoseOptions(minimal_solver=solver, ransac=RansacOptions(seed=np.random.default_rng(1)))
        )
        assert res.success, res.message
        assert rot_err_deg(res.R_cam2_from_cam1, R) < 1e-7
        assert dir_err_deg(res.t_cam2_from_cam1, t) < 1e-7
        assert res.n_inliers == 60


def test_reproducible_with_seed(scenes):
    R, t, r1, r2, _ = _outlier_scene(scenes, SEED + 6, SIGMA_1PX)
    a = estimate_relative_pose(r1, r2, RelativePoseOptions(max_angular_error_deg=1.0, ransac=RansacOptions(seed=7)))
    b = estimate_relative_pose(r1, r2, RelativePoseOptions(max_angular_error_deg=1.0, ransac=RansacOptions(seed=7)))
    np.testing.assert_array_equal(a.R_cam2_from_cam1, b.R_cam2_from_cam1)
    np.testing.assert_array_equal(a.inlier_mask, b.inlier_mask)
    assert a.iterations == b.iterations


def _assert_failed(res):
    assert res.success is False
    assert isinstance(res.message, str) and res.message
    assert np.all(np.isnan(res.R_cam2_from_cam1))
    return res.message


def test_degenerate_too_few_matches(scenes):
    rng = np.random.default_rng(SEED + 7)
    _, _, r1, r2 = scenes.two_view(rng, 7)
    msg = _assert_failed(estimate_relative_pose(r1[:4], r2[:4]))
    assert "too few matches" in msg
    msg = _assert_failed(estimate_relative_pose(r1, r2, RelativePoseOptions(minimal_solver="eight_point")))
    assert "too few matches" in msg
    _assert_failed(estimate_relative_pose(np.zeros((0, 3)), np.zeros((0, 3))))


def test_degenerate_zero_baseline():
    rng = np.random.default_rng(SEED + 8)
    R = Rotation.from_rotvec([0.1, -0.4, 0.2]).as_matrix()
    r1 = normalize(rng.normal(size=(200, 3)))
    r2 = perturb_rays(r1 @ R.T, SIGMA_1PX, rng)
    opts = RelativePoseOptions(max_angular_error_deg=1.0, ransac=RansacOptions(seed=np.random.default_rng(SEED)))
    msg = _assert_failed(estimate_relative_pose(perturb_rays(r1, SIGMA_1PX, rng), r2, opts))
    assert "pure rotation" in msg


def test_degenerate_points_on_line_through_centre():
    rng = np.random.default_rng(SEED + 9)
    R = Rotation.from_rotvec([0.1, 0.2, -0.3]).as_matrix()
    t = np.array([1.0, 0.0, 0.0])
    X1 = np.outer(rng.uniform(-5, 5, 100), normalize(np.array([0.3, -0.4, 0.5])))
    msg = _assert_failed(estimate_relative_pose(normalize(X1), normalize(X1 @ R.T + t)))
    assert "degenerate" in msg


def test_degenerate_all_outliers():
    rng = np.random.default_rng(SEED + 10)
    r1 = normalize(rng.normal(size=(200, 3)))
    r2 = normalize(rng.normal(size=(200, 3)))
    # 500 iterations keep the test fast; random data would run to the cap anyway
    opts = RelativePoseOptions(
        max_angular_error_deg=1.0, ransac=RansacOptions(max_iterations=500, seed=np.random.default_rng(SEED))
    )
    msg = _assert_failed(estimate_relative_pose(r1, r2, opts))
    assert "too few inliers" in msg


def test_degenerate_nan_input(scenes):
    rng = np.random.default_rng(SEED + 11)
    _, _, r1, r2 = scenes.two_view(rng, 50)
    r1[3, 1] = np.nan
    assert "NaN" in _assert_failed(estimate_relative_pose(r1, r2))


def test_shape_errors_raise_value_error_with_shapes():
    with pytest.raises(ValueError, match=r"\(10, 3\).*\(9, 3\)"):
        estimate_relative_pose(np.ones((10, 3)), np.ones((9, 3)))
    with pytest.raises(ValueError, match=r"\(10, 2\)"):
        essential_eight_point(np.ones((10, 2)), np.ones((10, 2)))
    with pytest.raises(ValueError, match=r"\(4, 3\)"):
        essential_five_point(np.ones((4, 3)), np.ones((4, 3)))


def test_antipodal_partner_rays_rejected_by_chirality(scenes):
    # r2 -> -r2 leaves the epipolar error at exactly zero; only chirality
    # along the rays (positive midpoint depths) can reject these matches.
    rng = np.random.default_rng(SEED + 12)
    R, t, r1, r2 = scenes.two_view(rng, 100)
    r2 = r2.copy()
    r2[:15] *= -1.0
    res = estimate_relative_pose(r1, r2, RelativePoseOptions(ransac=RansacOptions(seed=np.random.default_rng(0))))
    assert res.success, res.message
    assert not res.inlier_mask[:15].any() and res.inlier_mask[15:].all()
    assert np.all(res.residuals_deg[:15] < 1e-6)  # epipolar-consistent, yet outliers
    assert rot_err_deg(res.R_cam2_from_cam1, R) < 1e-7
    assert dir_err_deg(res.t_cam2_from_cam1, t) < 1e-7


def _pixel_noise_pair(seed, xi=1.0, n=200, outliers=0.3):
    """Points all around, 1 px pixel noise through a 1000 px sphere camera (xi = 1, f = 200: about
    40 % of the observations have z < 0), 30 % of the second view's pixels replaced by random ones."""
    from calib.camera.sphere import SphereCamera
    from calib.camera.rays import lift_pixels

    rng = np.random.default_rng(seed)
    cam = SphereCamera(width=1000, height=1000, xi=xi, fx=200.0, fy=200.0, cx=500.0, cy=500.0)
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
    t = -R @ normalize(rng.normal(size=3))
    X = normalize(rng.normal(size=(4 * n, 3))) * rng.uniform(2, 8, size=(4 * n, 1))
    p1, v1 = cam.project(X)
    p2, v2 = cam.project(X @ R.T + t)
    keep = np.flatnonzero(v1 & v2 & cam.in_image(p1, -2) & cam.in_image(p2, -2))[:n]
    px1 = p1[keep] + rng.normal(size=(n, 2))
    px2 = p2[keep] + rng.normal(size=(n, 2))
    out = rng.random(n) < outliers
    px2[out] = rng.uniform(0, 999, size=(out.sum(), 2))
    r1, ok1 = lift_pixels(cam, px1)
    r2, ok2 = lift_pixels(cam, px2)
    ok = ok1 & ok2
    return cam, R, t, r1[ok], r2[ok], out[ok], np.mean(X[keep, 2] < 0)


def test_covariance_weighted_refinement_pixel_noise():
    # seeds SEED+20..: with the rays' pixel-noise covariances the refinement is the first-order ML
    # estimate: its normalised Sampson residuals of the true inliers have unit variance, and over
    # 12 pairs its errors are no larger than the unweighted (angular) refinement's.
    from calib.camera.rays import ray_covariances

    err_w, err_u = [], []
    for k in range(12):
        cam, R, t, r1, r2, out, behind = _pixel_noise_pair(SEED + 20 + k)
        assert 0.3 < behind < 0.7
        covs = (ray_covariances(cam, r1), ray_covariances(cam, r2))
        opts = RelativePoseOptions(max_angular_error_deg=1.7, ransac=RansacOptions(seed=np.random.default_rng(SEED)))  # 3 px at the centre
        w = estimate_relative_pose(r1, r2, opts, covariances=covs)
        u = estimate_relative_pose(r1, r2, opts)
        assert w.success and u.success, (w.message, u.message)
        err_w.append([rot_err_deg(w.R_cam2_from_cam1, R), dir_err_deg(w.t_cam2_from_cam1, t)])
        err_u.append([rot_err_deg(u.R_cam2_from_cam1, R), dir_err_deg(u.t_cam2_from_cam1, t)])
        if k == 0:
            E = essential_from_pose(w.R_cam2_from_cam1, w.t_cam2_from_cam1)
            g = w.inlier_mask & ~out
            s = angular_sampson_errors(E, r1[g], r2[g], covs[0][g], covs[1][g])
            assert 0.7 < np.mean(s ** 2) < 1.3
    err_w, err_u = np.array(err_w), np.array(err_u)
    assert np.all(err_w[:, 0] < 0.35) and np.all(err_w[:, 1] < 0.8)
    rms_w, rms_u = np.sqrt(np.mean(err_w ** 2, axis=0)), np.sqrt(np.mean(err_u ** 2, axis=0))
    assert np.all(rms_w < 1.05 * rms_u), (rms_w, rms_u)


def test_covariances_checked():
    cam, R, t, r1, r2, out, _ = _pixel_noise_pair(SEED + 40, n=60)
    with pytest.raises(ValueError, match=r"\(N, 3, 3\)"):
        estimate_relative_pose(r1, r2, covariances=(np.zeros((3, 3, 3)), np.zeros((3, 3, 3))))
    bad = np.full((len(r1), 3, 3), np.nan)
    res = estimate_relative_pose(r1, r2, covariances=(bad, bad))
    assert not res.success and "covariances" in res.message

"""Tests of omnisfm.triangulation.

Scenes: V cameras with centres ~N(0, 1) and random orientations; points with
directions uniform on the full sphere around the origin at distance 2..5,
so about half of the camera-frame rays have z < 0.  Noise: Gaussian tangent
perturbation of SIGMA = 1/300 rad per axis (1 px at f = 300 px).
Seeds fixed with np.random.default_rng.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from omnisfm.geometry.triangulation import TriangulationOptions, angular_residuals, refine_point, tangent_basis, triangulate, triangulate_linear, triangulate_midpoint, triangulate_tracks

SEED = 777
SIGMA = 1.0 / 300.0


def normalize(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def perturb(rays, sigma, rng):
    B = tangent_basis(rays)
    n = rng.normal(scale=sigma, size=rays.shape[:-1] + (2,))
    th = np.linalg.norm(n, axis=-1, keepdims=True)
    v = np.einsum("...ij,...j->...i", B, n) / np.maximum(th, 1e-300)
    return np.cos(th) * rays + np.sin(th) * v


@pytest.mark.parametrize("v", [2, 3, 5])
def test_noise_free_exact_all_methods(scenes, v):
    rng = np.random.default_rng(SEED + v)
    R, t, C, X, rays = scenes.multi_view(rng, 300, v)
    assert 0.35 < np.mean(rays[..., 2] < 0) < 0.65  # rays behind the image plane
    for method in ("linear", "midpoint"):
        res = triangulate(rays, R, t, TriangulationOptions(method=method, min_angle_deg=0.5))
        ok = res.success
        assert np.all(ok | (res.reason == "small angle"))
        assert ok.sum() > 280
        np.testing.assert_allclose(res.points_in_world[ok], X[ok], atol=1e-9)
        assert np.all(res.rms_error_deg[ok] < 1e-8)
        assert np.all(res.depths[ok] > 0)
    np.testing.assert_allclose(triangulate_linear(rays, R, t), X, atol=1e-9)
    dirs_world = np.einsum("vji,nvj->nvi", R, rays)
    np.testing.assert_allclose(triangulate_midpoint(dirs_world, C), X, atol=1e-9)
    # single point API
    np.testing.assert_allclose(triangulate_midpoint(dirs_world[0], C), X[0], atol=1e-9)


def test_refine_point_converges_from_perturbed_start(scenes):
    rng = np.random.default_rng(SEED)
    R, t, C, X, rays = scenes.multi_view(rng, 20, 3)
    for i in range(20):
        X0 = X[i] + rng.normal(scale=0.1, size=3)
        Xr = refine_point(X0, rays[i], R, t)
        np.testing.assert_allclose(Xr, X[i], atol=1e-9)


def test_angular_residual_norm_is_the_angle():
    rng = np.random.default_rng(SEED)
    r = normalize(rng.normal(size=(100, 3)))
    p = normalize(rng.normal(size=(100, 3))) * 3.0
    f = angular_residuals(r, p)
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", r, normalize(p)), -1, 1))
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), ang, atol=1e-12)


def test_point_behind_a_ray_rejected(scenes):
    rng = np.random.default_rng(SEED + 10)
    R, t, C, X, rays = scenes.multi_view(rng, 50, 3)
    bad = rays.copy()
    bad[:25, 1] *= -1.0  # antipodal ray: same line, opposite direction
    res = triangulate(bad, R, t)
    assert np.all(res.reason[:25] == "behind a ray")
    assert not np.any(res.success[:25])
    assert np.all(res.success[25:])


def test_small_angle_rejected():
    rng = np.random.default_rng(SEED + 11)
    R = np.stack([np.eye(3), np.eye(3)])
    C = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])  # 1 cm baseline
    t = -np.einsum("vij,vj->vi", R, C)
    X = normalize(rng.normal(size=(40, 3))) * 10.0  # angle <= 0.06 deg
    rays = normalize(np.einsum("vij,nj->nvi", R, X) + t)
    res = triangulate(rays, R, t, TriangulationOptions(min_angle_deg=1.0))
    assert np.all(res.reason == "small angle")
    assert np.all(res.triangulation_angle_deg < 0.06)
    # with a threshold below the parallax the same points are accepted
    res = triangulate(rays, R, t, TriangulationOptions(min_angle_deg=0.0))
    assert np.all(res.success | (res.reason == "behind a ray"))


def test_large_error_rejected(scenes):
    rng = np.random.default_rng(SEED + 12)
    R, t, C, X, rays = scenes.multi_view(rng, 30, 3)
    rays = rays.copy()
    rays[:, 2] = perturb(rays[:, 2], np.deg2rad(3.0), rng)  # 3 deg noise in one view
    res = triangulate(rays, R, t, TriangulationOptions(max_error_deg=0.5))
    large = res.rms_error_deg > 0.5
    assert large.sum() > 20
    assert np.all(res.reason[large] == "large error")


@pytest.mark.parametrize("v", [2, 3])
def test_covariance_consistent_with_noise(scenes, v):
    rng = np.random.default_rng(SEED + 20 + v)
    R, t, C, X, rays = scenes.multi_view(rng, 500, v)
    noisy = perturb(rays, SIGMA, rng)
    opts = TriangulationOptions(sigma_rad=SIGMA, max_error_deg=1.0, min_angle_deg=2.0)
    res = triangulate(noisy, R, t, opts)
    ok = res.success
    assert ok.sum() > 450
    e = res.points_in_world[ok] - X[ok]
    m2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(res.covariance[ok]), e)
    assert 2.4 < m2.mean() < 3.6  # chi^2 with 3 dof
    # residual angular error: chi^2 with 2V - 3 dof per point
    dof = 2 * v - 3
    ms = np.mean(np.deg2rad(res.rms_error_deg[ok]) ** 2 * v) / SIGMA**2
    assert 0.8 * dof < ms < 1.2 * dof
    assert np.all(np.isfinite(res.covariance[ok]))


def test_tracks_of_varying_length_and_point_accessor(scenes):
    rng = np.random.default_rng(SEED + 30)
    R, t, C, X, rays = scenes.multi_view(rng, 10, 4)
    tracks = [(np.arange(2 + i % 3), rays[i, : 2 + i % 3]) for i in range(10)]
    tracks.append((np.array([1]), rays[0, 1:2]))  # single view
    res = triangulate_tracks(tracks, R, t)
    np.testing.assert_allclose(res.points_in_world[:10], X, atol=1e-9)
    assert res.reason[10] == "too few views"
    p = res.point(3)
    assert p.success and p.reason == "ok" and p.covariance.shape == (3, 3)


def test_non_finite_and_shape_errors(scenes):
    rng = np.random.default_rng(SEED + 31)
    R, t, C, X, rays = scenes.multi_view(rng, 5, 2)
    rays = rays.copy()
    rays[2, 0, 0] = np.nan
    res = triangulate(rays, R, t)
    assert res.reason[2] == "non-finite input" and not res.success[2]
    assert res.success[[0, 1, 3, 4]].all()
    with pytest.raises(ValueError, match=r"\(3, 3, 3\)"):
        triangulate(rays, np.zeros((3, 3, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"\(5, 2\)"):
        triangulate(np.zeros((5, 2)), R, t)


@pytest.mark.parametrize("v", [2, 3])
def test_covariance_from_pixel_noise(scenes, v):
    # seed SEED+40+v: 1 px pixel noise through a catadioptric camera (xi 0.9, f 300), where one
    # pixel spans 0.36 deg at the centre and ~0.1 deg at the rim. With the rays' covariances the
    # point covariances match the errors (Mahalanobis^2 ~ chi^2 with 3 dof) and the points are at
    # least as accurate as with equal angular weights; the centre's angular sigma for every ray
    # overstates the uncertainty.
    from calib.camera.sphere import SphereCamera
    from calib.camera.rays import lift_pixels, ray_covariances

    cam = SphereCamera(width=1000, height=1000, xi=0.9, fx=300.0, fy=300.0, cx=500.0, cy=500.0)
    rng = np.random.default_rng(SEED + 40 + v)
    R, t, C, X, _ = scenes.multi_view(rng, 1500, v)
    P = np.einsum("vij,nj->nvi", R, X) + t
    px, ok = cam.project(P.reshape(-1, 3))
    ok &= cam.in_image(px, -5)
    rays, ok2 = lift_pixels(cam, px + rng.normal(size=px.shape))
    keep = (ok & ok2).reshape(-1, v).all(axis=1)
    rays = rays.reshape(-1, v, 3)[keep]
    covs = ray_covariances(cam, rays.reshape(-1, 3)).reshape(-1, v, 3, 3)
    X = X[keep]
    sigma_centre = (1 + cam.xi) / cam.fx
    opts = TriangulationOptions(sigma_rad=sigma_centre, max_error_deg=2.0, min_angle_deg=2.0)
    w = triangulate(rays, R, t, opts, ray_covariances=covs)
    u = triangulate(rays, R, t, opts)
    good = w.success & u.success
    assert good.sum() > max(300, 0.9 * keep.sum())
    ew, eu = w.points_in_world[good] - X[good], u.points_in_world[good] - X[good]
    m2w = np.einsum("ni,nij,nj->n", ew, np.linalg.inv(w.covariance[good]), ew)
    m2u = np.einsum("ni,nij,nj->n", eu, np.linalg.inv(u.covariance[good]), eu)
    assert 2.6 < m2w.mean() < 3.4
    assert m2u.mean() < 2.0  # overstated
    assert np.sqrt(np.mean(ew ** 2)) < 1.02 * np.sqrt(np.mean(eu ** 2))
    with pytest.raises(ValueError, match="ray_covariances"):
        triangulate(rays, R, t, opts, ray_covariances=covs[:, :1])
    bad = covs.copy()
    bad[0, 0] = np.nan
    bad[1, 0] = 0.0
    res = triangulate(rays, R, t, opts, ray_covariances=bad)
    assert res.reason[0] == res.reason[1] == "non-finite input"

"""Calibration stage end to end on simulated data (seeded), options, uncertainty, solver check."""
import numpy as np
import pytest
from scipy.optimize import least_squares

from calib import calibrate as C
from calib.camera.sphere import ray_angles_deg
from calib.camera.mirror import mirror_from_sphere, psi_from_xi, real_focal_length, sphere_from_mirror
from calib.sim.three_planes import puig_setup


def _run(sim, **opts):
    return C.run(C.CalibrationOptions(width=sim.camera.width, height=sim.camera.height, **opts), sim.correspondences)


@pytest.mark.parametrize("xi,f", [(0.96, 360.0), (1.0, 360.0), (0.0, 300.0), (0.6, 210.0)])
def test_recovers_truth_within_uncertainty(xi, f):
    sim = puig_setup(xi=xi, f=f, noise_px=1.0, seed=3)
    res = _run(sim)
    cam = res.camera
    for name in ("xi", "fx", "fy", "cx", "cy"):
        err = getattr(cam, name) - getattr(sim.camera, name)
        assert abs(err) < 4 * res.std[name], (name, err, res.std[name])
        assert 0 < res.std[name] < {"xi": 0.01, "fx": 2, "fy": 2, "cx": 2, "cy": 2}[name]
    assert 1.2 < res.rms_px < 1.6  # sqrt(2) px expected for 1 px per coordinate
    hist = np.array(res.cost_history)
    assert np.all(np.diff(hist) <= 1e-9 * hist[0])


def test_noise_free_is_exact_and_pose_recovered():
    sim = puig_setup(xi=0.8, f=270, noise_px=0.0, n_images=2, rotation_deg=5)
    res = _run(sim)
    np.testing.assert_allclose(res.camera.params[:5], sim.camera.params[:5], rtol=1e-8, atol=1e-8)
    for name, (R, t) in sim.poses.items():
        np.testing.assert_allclose(res.images[name].R_cam_from_world, R, atol=1e-9)
        np.testing.assert_allclose(res.images[name].t_cam_from_world, t, atol=1e-9)
    assert res.rms_px < 1e-6


def test_lm_agrees_with_scipy_least_squares():
    sim = puig_setup(xi=0.9, f=330, noise_px=1.0, seed=5, n_images=2)
    views = C._views(sim.correspondences)
    inits = [C.initialise_view(v, 1000, 1000)[0] for v in views]
    free = C.CalibrationOptions(width=1000, height=1000).free_mask()
    poses = [(d.R_cam_from_world, d.t_cam_from_world) for d in inits]
    _, _, res, prob = C.refine(views, inits[0].camera, poses, free)
    ref = least_squares(prob.residuals, prob.pack(inits[0].camera, poses),
                        jac=lambda x: prob.residuals_and_jacobian(x)[1], method="lm", xtol=1e-15, ftol=1e-15)
    assert abs(res.cost - ref.cost) <= 1e-9 * ref.cost


@pytest.mark.parametrize("distortion,tilt", [(C.Distortion.RADTAN, False), (C.Distortion.RADIAL, True)])
def test_distortion_and_tilt_rays_match(distortion, tilt):
    extra = dict(k1=-0.05, k2=0.01, p1=1e-3, p2=-5e-4) if not tilt else dict(k1=-0.05, tilt_x=0.01, tilt_y=-0.02)
    sim = puig_setup(xi=0.9, f=330, noise_px=0.5, seed=8, n_images=3, **extra)
    res = _run(sim, distortion=distortion, tilt=tilt)
    plain = _run(sim)  # the same data without the distortion/tilt terms

    def ray_errors_deg(cam):
        # parameters trade off; compare back-projected rays over a grid covering the image instead
        # over the part of the image the data cover (the disc out to the farthest observation)
        u, v = np.meshgrid(np.linspace(0, 1000, 41), np.linspace(0, 1000, 41))
        grid = np.c_[u.ravel(), v.ravel()]
        reach = np.linalg.norm(sim.correspondences.pixels - 500, axis=1).max()
        grid = grid[np.linalg.norm(grid - 500, axis=1) <= reach]
        ang = ray_angles_deg(sim.camera, cam, grid)
        assert len(ang) > 0.9 * len(grid)
        return ang

    # Near the centre 1 px is (1 + xi) / f rad = 0.33 deg here, and the principal point is known to
    # about 0.2 px at 0.5 px noise: a median of a few hundredths of a degree is the noise floor.
    ang = ray_errors_deg(res.camera)
    assert np.median(ang) < 0.08 and ang.max() < 0.3
    ang_plain = ray_errors_deg(plain.camera)
    assert np.median(ang_plain) > 0.3  # the model terms are needed: without them the rays are off
    assert 0.6 < res.rms_px < 0.8 < 1.2 < plain.rms_px


def test_tilt_with_tangential_is_refused():
    with pytest.raises(ValueError, match="tilt and tangential"):
        C.CalibrationOptions(width=10, height=10, tilt=True, distortion=C.Distortion.RADTAN)


def test_robust_loss_resists_outliers():
    sim = puig_setup(xi=0.96, f=360, noise_px=1.0, seed=9)
    corr = sim.correspondences
    rng = np.random.default_rng(9)
    bad = rng.choice(len(corr), 15, replace=False)
    corr.pixels[bad] += rng.normal(scale=40, size=(15, 2))
    plain = C.run(C.CalibrationOptions(width=1000, height=1000), corr)
    robust = C.run(C.CalibrationOptions(width=1000, height=1000, loss=C.Loss.CAUCHY, loss_scale_px=2.0), corr)
    assert abs(robust.camera.xi - 0.96) < abs(plain.camera.xi - 0.96) or abs(robust.camera.xi - 0.96) < 0.003
    assert abs(robust.camera.fx - 360) < 1.5


def test_correlation_warning():
    sim = puig_setup(xi=0.9, f=330, noise_px=1.0, seed=2, k1=-0.05)
    res = _run(sim, distortion=C.Distortion.RADIAL)
    assert any("correlated" in w and "xi" in w for w in res.warnings)
    assert res.correlation.shape == (len(res.estimated),) * 2
    # the group gets a suggestion, and its RMS is that of the calibration re-run with it fixed
    (sug,) = res.suggestions
    assert sug.fix and set(sug.fix) <= set(sug.group) and sug.max_correlation <= C.CORRELATION_WARNING
    again = C.run(C.CalibrationOptions(width=sim.camera.width, height=sim.camera.height, distortion=C.Distortion.RADIAL,
                                       fixed=sug.fix, suggest_fixes=False), sim.correspondences, start=res)
    assert sug.rms_px == pytest.approx(again.rms_px, rel=1e-12)
    assert sug.rms_px >= res.rms_px * (1 - 1e-9)  # fewer parameters cannot fit better
    assert any("--fix" in w and "RMS becomes" in w for w in res.warnings)


def test_degenerate_image_named():
    sim = puig_setup(xi=0.9, f=330)
    corr = sim.correspondences
    keep = corr.plane != "z0"
    from calib.io.correspondences import Correspondences
    two = Correspondences(corr.image[keep], corr.plane[keep], corr.points[keep], corr.pixels[keep])
    with pytest.raises(ValueError, match="image img00: degenerate target"):
        C.run(C.CalibrationOptions(width=1000, height=1000), two)


def test_real_system_relations():
    xi, psi = sphere_from_mirror(0.1, 0.02)
    assert psi == pytest.approx(psi_from_xi(xi))
    assert mirror_from_sphere(xi, 0.1) == pytest.approx(0.02)
    assert real_focal_length(300.0, 0.6) == pytest.approx(375.0)
    assert real_focal_length(300.0, 1.0) == float("inf")
    assert real_focal_length(300.0, 0.0) == 300.0


def _board_views(cam, n_views, seed, noise=0.5):
    from calib.camera import so3

    rng = np.random.default_rng(seed)
    g = np.arange(9) * 0.04
    X, Y = np.meshgrid(g, np.arange(7) * 0.04)
    board = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    img, pts, px = [], [], []
    poses = {}
    while len(poses) < n_views:
        R = so3.exp(rng.normal(size=3) * 0.8)
        t = R @ (-board.mean(0)) + rng.normal(size=3) * 0.15
        p, v = cam.project_world(board, R, t)
        v &= cam.in_image(p)
        if v.sum() < 40:
            continue
        name = f"v{len(poses)}"
        poses[name] = (R, t)
        img += [name] * int(v.sum())
        pts.append(board[v])
        px.append(p[v] + rng.normal(scale=noise, size=(int(v.sum()), 2)))
    from calib.io.correspondences import Correspondences

    return Correspondences(np.array(img, dtype=object), np.full(len(img), "", dtype=object), np.vstack(pts),
                           np.vstack(px)), poses


@pytest.mark.parametrize("xi", [0.85, 1.0, 0.3])
def test_planar_boards_calibrate(xi):
    from calib.camera.sphere import SphereCamera

    cam = SphereCamera(width=1280, height=1024, xi=xi, fx=330, fy=332, cx=650, cy=500)
    corr, poses = _board_views(cam, 8, seed=12)
    res = C.run(C.CalibrationOptions(width=1280, height=1024), corr)
    for name in ("xi", "fx", "fy", "cx", "cy"):
        err = getattr(res.camera, name) - getattr(cam, name)
        assert abs(err) < 4 * res.std[name], (name, err, res.std[name])
    assert 0.6 < res.rms_px < 0.8
    for name, (R, t) in poses.items():
        assert np.linalg.norm(res.images[name].t_cam_from_world - t) < 0.01


def test_too_few_planar_views_refused():
    from calib.camera.sphere import SphereCamera

    cam = SphereCamera(width=1280, height=1024, xi=0.9, fx=330, fy=330, cx=640, cy=512)
    corr, _ = _board_views(cam, 2, seed=3)
    with pytest.raises(ValueError, match="one plane.*at least 3 images"):
        C.run(C.CalibrationOptions(width=1280, height=1024), corr)


def test_correlation_warnings_group_parameters():
    c = np.eye(4)
    c[0, 1] = c[1, 0] = 0.99
    c[1, 2] = c[2, 1] = -0.995
    (w,) = C.correlation_warnings(c, ("xi", "fx", "k1", "cx"))
    assert w.startswith("xi, fx, k1 are correlated") and "fx-k1 -0.995" in w
    c = np.eye(3)
    c[0, 1] = c[1, 0] = 0.985
    assert C.correlation_warnings(c, ("fx", "fy", "cx")) == [
        "fx and fy are correlated (+0.985): their individual values are poorly determined"]
    assert C.correlation_warnings(np.eye(3), ("a", "b", "c")) == []


def test_pose_from_rays_recovers_the_pose_with_rays_behind_the_image_plane():
    from calib.camera import so3
    from calib.dlt.planar import pose_from_rays

    rng = np.random.default_rng(41)  # seed 41: points all around the camera
    for _ in range(20):
        R, t = so3.exp(rng.normal(size=3)), rng.normal(size=3)
        X = rng.normal(size=(30, 3)) * 3
        xc = X @ R.T + t
        rays = xc / np.linalg.norm(xc, axis=1, keepdims=True)
        assert np.mean(rays[:, 2] < 0) > 0.1
        R2, t2 = pose_from_rays(rays, X)
        np.testing.assert_allclose(R2, R, atol=1e-9)
        np.testing.assert_allclose(t2, t, atol=1e-9)
    assert pose_from_rays(rays[:5], X[:5]) is None  # too few
    assert pose_from_rays(rays, np.zeros_like(X)) is None  # points do not determine it


def test_a_view_without_linear_initialisation_gets_its_pose_from_the_others(monkeypatch):
    # seed 3, three views at 1 px: the lifted DLT of the second view is made to fail
    sim = puig_setup(xi=0.9, f=300, noise_px=1.0, n_images=3, rotation_deg=5, seed=3)
    names = list(sim.poses)
    original = C.initialise_view

    def failing(view, width, height):
        if view.image == names[1]:
            raise ValueError("camera parameters must be finite")
        return original(view, width, height)

    monkeypatch.setattr(C, "initialise_view", failing)
    res = _run(sim)
    reference = C.run(C.CalibrationOptions(width=1000, height=1000), sim.correspondences)
    np.testing.assert_allclose(res.camera.params, reference.camera.params, rtol=1e-6, atol=1e-6)
    R, t = sim.poses[names[1]]
    assert np.degrees(np.arccos(np.clip((np.trace(res.images[names[1]].R_cam_from_world @ R.T) - 1) / 2, -1, 1))) < 0.5

    monkeypatch.setattr(C, "initialise_view", lambda *a: (_ for _ in ()).throw(ValueError("no")))
    from calib.errors import InputError

    with pytest.raises(InputError, match="linear initialisation failed"):
        _run(sim)


def test_fix_holds_the_value_and_the_rest_is_estimated():
    # seed 4: xi held at a wrong value is kept exactly, reported as fixed, not among the estimated
    sim = puig_setup(xi=0.96, f=360.0, noise_px=0.5, seed=4)
    res = _run(sim, fixed={"xi": 0.9, "k2": 0.0}, distortion=C.Distortion.RADIAL)
    assert res.camera.xi == 0.9 and res.camera.k2 == 0.0
    assert res.fixed == {"xi": 0.9, "k2": 0.0}
    assert "xi" not in res.estimated and "k2" not in res.estimated and "k1" in res.estimated
    assert res.covariance.shape == (len(res.estimated),) * 2
    with pytest.raises(C.InputError):
        C.CalibrationOptions(width=10, height=10, fixed={"focal": 1.0})


def test_sigma0_recovers_the_noise_level():
    # seed 6, 0.7 px per coordinate: sigma0 within 10 %, and the 1-sigma scale with it
    sim = puig_setup(xi=0.96, f=360.0, noise_px=0.7, n_images=2, seed=6)
    est = _run(sim)
    assert abs(est.sigma0_px / 0.7 - 1) < 0.1
    known = _run(sim, sigma_px=1.4, sigma_known=True)
    assert known.std["fx"] / est.std["fx"] == pytest.approx(1.4 / est.sigma0_px, rel=1e-6)

"""Tests of omnisfm.bundle (adjust.run and the sphere factor) on synthetic scenes with z < 0 observations.

Scenes: sphere cameras (xi 0.9, f 300 px, 1000 x 1000) near the origin with their optical axes
about world +Z, points all around them at elevations -32 .. +30 deg (4 - 8 m), so that 40 % or
more of the observations have z < 0 in the camera frame. Seeds are stated per test.
"""
from __future__ import annotations

import functools

import gtsam
import numpy as np
import pytest
from scipy.optimize import least_squares

from calib.camera import so3
from calib.camera.sphere import SphereCamera, project_in_cam
from calib.io.calibration import IntrinsicsCovariance
from calib.optim.robust import INVALID_RESIDUAL_PX
from omnisfm.bundle import adjust as bundle
from omnisfm.sim.scenes import observed_scene
from omnisfm.bundle import graph, schur
from omnisfm.bundle.factor import FactorLayout, SphereObservationCache, cam_from_world_from_pose3, pose3_from_cam_from_world

XI, F = 0.9, 300.0


scene = functools.lru_cache(maxsize=None)(observed_scene)


def noisy_problem(seed: int, n_images=5, n_points=300, noise=1.0):
    cam, poses, X, oi, op, uv, zneg = scene(seed, n_images, n_points)
    rng = np.random.default_rng(seed + 1000)
    uv = uv + rng.normal(0, noise, uv.shape)
    cam0 = cam.replace(xi=XI - 0.03, fx=F * 1.02, fy=F * 0.99, cx=504.0, cy=497.0)
    poses0 = [poses[0]] + [(so3.exp(rng.normal(0, 0.01, 3)) @ R, t + rng.normal(0, 0.02, 3)) for R, t in poses[1:]]
    X0 = X + rng.normal(0, 0.05, X.shape)
    prob = bundle.BundleProblem(cameras=[cam0], poses=poses0, image_camera=np.zeros(len(poses), int),
                                points_in_world=X0, obs_image=oi, obs_point=op, obs_pixels=uv)
    return prob, cam, poses, X


def test_scene_has_many_observations_behind_the_image_plane():
    *_, zneg = scene(0)
    assert zneg.mean() >= 0.4


def test_pose_conversion_round_trip():
    rng = np.random.default_rng(1)
    R, t = so3.exp(rng.normal(size=3)), rng.normal(size=3)
    pose = pose3_from_cam_from_world(R, t)
    X = rng.normal(size=3)
    np.testing.assert_allclose(pose.transformTo(X), R @ X + t, atol=1e-12)  # world -> cam
    R2, t2 = cam_from_world_from_pose3(pose)
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(t2, t, atol=1e-12)


def _cache_and_graph(seed, free_idx=(0, 1, 2, 3, 4), fixed_first=True, loss=None, sigma=1.0, pixels=None):
    """Cache, per-point factors, graph and Values at the true state; zneg in the cache's row order."""
    cam, poses, X, oi, op, uv, zneg = scene(seed)
    n = len(poses)
    layout = FactorLayout(np.array([not fixed_first] + [True] * (n - 1)), np.ones(len(X), bool),
                          (np.array(free_idx, int),))
    R = np.array([p[0] for p in poses])
    t = np.array([p[1] for p in poses])
    cache = SphereObservationCache(layout, np.zeros(n, int), cam.params[None], R, t, X, oi, op,
                                   uv if pixels is None else pixels, sigma=sigma, loss=loss)
    factors = cache.make_factors()
    graph = gtsam.NonlinearFactorGraph()
    for f in factors:
        graph.add(f)
    values = cache.values_of(cache.initial_state())
    return cache, factors, graph, values, zneg[cache.obs_index]


def test_factor_error_is_zero_at_the_truth():
    # seed 0
    cache, factors, graph, values, zneg = _cache_and_graph(0)
    assert len(factors) == len(np.unique(cache.obs_point)) < cache.M  # one factor per point
    assert graph.error(values) < 1e-18
    assert cache.valid.all()


def _numerical_jacobian(factor, values, eps=1e-6):
    blocks = []
    for key in factor.keys():
        ch = chr(gtsam.Symbol(key).chr())
        base = values.atPose3(key) if ch == "x" else values.atPoint3(key) if ch == "l" else values.atVector(key)
        dim = 6 if ch == "x" else len(base)
        J = np.zeros((len(factor.unwhitenedError(values)), dim))
        for d in range(dim):
            step = np.zeros(dim)
            step[d] = eps
            out = []
            for sgn in (1.0, -1.0):
                w = gtsam.Values(values)
                w.update(key, base.retract(sgn * step) if ch == "x" else base + sgn * step)
                out.append(factor.unwhitenedError(w))
            J[:, d] = (out[0] - out[1]) / (2 * eps)
        blocks.append(J)
    return np.hstack(blocks)


def test_jacobians_match_numerical_derivatives_in_front_of_and_behind_the_image_plane():
    # seed 0; intrinsics: all 12 free, the Pose3 blocks by central differences on the manifold;
    # per-point factors: keys (point, observing free poses, intrinsics)
    cache, factors, graph, values, zneg = _cache_and_graph(0, free_idx=range(12))
    lin = graph.linearize(values)
    moving = cache.obs_image > 0  # image 0 is a constant: no pose block
    fid = np.repeat(np.arange(cache.n_factors), np.diff(cache.factor_start))
    behind = np.unique(fid[zneg & moving])[:3].tolist()
    front = np.unique(fid[~zneg & moving])[:3].tolist()
    assert behind and front
    for f in behind + front:
        rows = slice(cache.factor_start[f], cache.factor_start[f + 1])
        n_pose = len(np.unique(cache.obs_image[rows][cache.obs_image[rows] > 0]))
        A = lin.at(f).jacobian()[0]
        N = _numerical_jacobian(factors[f], values)
        assert A.shape == (2 * (rows.stop - rows.start), 3 + 6 * n_pose + 12)
        np.testing.assert_allclose(A, N, rtol=1e-5, atol=1e-5 * np.abs(N).max())


def test_robust_loss_is_applied_per_observation_inside_the_point_factor():
    # seed 0, Huber (k = 2 px, sigma 0.5 px): one observation of a point moved by 30 px; the other
    # rows of that point keep weight 1 (a gtsam Robust model over the factor would down-weight all)
    from omnisfm.bundle.factor import RobustLoss

    cam, poses, X, oi, op, uv, zneg = scene(0)
    uv = uv.copy()
    k_bad = int(np.flatnonzero(op == 3)[0])
    uv[k_bad] += 30.0
    sigma, loss = 0.5, RobustLoss("huber", 2.0 / 0.5)
    cache, factors, graph, values, _ = _cache_and_graph(0, loss=loss, sigma=sigma, pixels=uv)
    lin = graph.linearize(values)  # evaluates the cache
    f = int(np.flatnonzero(cache.factor_point == 3)[0])
    rows = np.arange(cache.factor_start[f], cache.factor_start[f + 1])
    r = cache.res[rows]  # pixels
    e = np.linalg.norm(r, axis=1) / sigma
    w = np.where(e <= loss.k, 1.0, loss.k / np.maximum(e, 1e-300))
    assert (w < 1).sum() == 1 and w.max() == 1.0
    b = lin_b = lin.at(f).getb()
    np.testing.assert_allclose(lin_b, -(np.sqrt(w)[:, None] * r / sigma).ravel(), rtol=1e-12, atol=1e-12)
    rho = np.where(e <= loss.k, 0.5 * e**2, loss.k * e - 0.5 * loss.k**2)
    assert factors[f].error(values) == pytest.approx(rho.sum(), rel=1e-12)
    # the whole graph error is sum rho over all observations, also from the vectorised pass
    e_all = np.linalg.norm(cache.res, axis=1) / sigma
    rho_all = np.where(e_all <= loss.k, 0.5 * e_all**2, loss.k * e_all - 0.5 * loss.k**2)
    assert graph.error(values) == pytest.approx(rho_all.sum(), rel=1e-12)
    assert cache.cost() == pytest.approx(rho_all.sum(), rel=1e-12)
    assert len(b) == 2 * len(rows)


def test_cache_tracks_new_values_and_out_of_order_calls():
    # seed 0: the pass protocol (first factor or out-of-order call re-reads the Values)
    cache, factors, graph, values, zneg = _cache_and_graph(0)
    e0 = graph.error(values)
    moved = gtsam.Values(values)
    key = [q for q in factors[7].keys() if chr(gtsam.Symbol(q).chr()) == "l"][0]
    moved.update(key, values.atPoint3(key) + np.array([0.05, 0.0, 0.0]))
    single = factors[7].error(moved)
    assert single > 1e-6
    assert graph.error(moved) > e0
    assert factors[7].error(values) == pytest.approx(0.0, abs=1e-18)
    n = cache.n_evaluations
    graph.error(values)
    graph.error(values)
    assert cache.n_evaluations == n  # same Values, same variables: no new pass


def test_noisy_refinement_decreases_monotonically_and_intrinsics_within_three_sigma():
    # seed 3, 1 px noise
    prob, cam, poses, X = noisy_problem(3)
    seen = []
    res = bundle.run(bundle.BundleOptions(), prob, progress=lambda i, e: seen.append((i, e)))
    assert res.success, res.message
    hist = np.array(res.cost_history[0])
    assert np.all(np.diff(hist) <= 0)
    assert [e for _, e in seen] == list(hist)
    assert res.final_cost < 1e-2 * res.initial_cost
    assert 0.8 < res.final_rms_px < 1.6
    cov = res.intrinsics_covariances[0]
    for q in range(5):
        sd = np.sqrt(cov[q, q])
        assert sd > 0
        assert abs(res.cameras[0].params[q] - cam.params[q]) < 3 * sd
    # held intrinsics have zero covariance, the fixed pose too; points have 3x3 covariances
    assert np.all(cov[5:, :] == 0)
    assert np.all(res.pose_covariances[0] == 0) and np.all(np.linalg.eigvalsh(res.pose_covariances[1]) > 0)
    assert np.all(np.linalg.eigvalsh(res.point_covariances) > 0)


def _scipy_solution(prob: bundle.BundleProblem, scale_image: int, sigma_s: float):
    """The same problem with scipy.optimize.least_squares (MINPACK LM): image 0 constant, poses
    R = exp(w) R_init, t; points; (xi, fx, fy, cx, cy); the distance prior of run()."""
    cam0 = prob.cameras[0]
    R_init = np.array([p[0] for p in prob.poses])
    t_init = np.array([p[1] for p in prob.poses])
    n, P = prob.n_images, len(prob.points_in_world)
    C0 = -R_init[0].T @ t_init[0]
    Cb = -R_init[scale_image].T @ t_init[scale_image]
    d0 = np.linalg.norm(Cb - C0)
    oi, op, uv = prob.obs_image, prob.obs_point, prob.obs_pixels
    M = len(oi)

    def unpack(x):
        w = x[: 6 * (n - 1)].reshape(n - 1, 6)
        R, t = R_init.copy(), t_init.copy()
        for i in range(1, n):
            R[i] = so3.exp(w[i - 1, :3]) @ R_init[i]
            t[i] = w[i - 1, 3:]
        X = x[6 * (n - 1): 6 * (n - 1) + 3 * P].reshape(P, 3)
        params = cam0.params.copy()
        params[:5] = x[-5:]
        return R, t, X, params

    def fun_jac(x):
        R, t, X, params = unpack(x)
        xc = np.einsum("mij,mj->mi", R[oi], X[op]) + t[oi]
        pr = project_in_cam(params, xc, with_jacobians=True)
        r = np.concatenate([(pr.pixels - uv).ravel(), [0.0]])
        J = np.zeros((2 * M + 1, len(x)))
        rows = np.arange(M)
        for k in rows:
            i, j = oi[k], op[k]
            if i > 0:
                w = x[6 * (i - 1): 6 * (i - 1) + 3]
                J[2 * k: 2 * k + 2, 6 * (i - 1): 6 * (i - 1) + 3] = (
                    -pr.d_point[k] @ so3.skew(xc[k] - t[i]) @ so3.left_jacobian(w))
                J[2 * k: 2 * k + 2, 6 * (i - 1) + 3: 6 * i] = pr.d_point[k]
            c = 6 * (n - 1) + 3 * j
            J[2 * k: 2 * k + 2, c: c + 3] = pr.d_point[k] @ R[i]
            J[2 * k: 2 * k + 2, -5:] = pr.d_intrinsics[k][:, :5]
        b = scale_image
        Cb_ = -R[b].T @ t[b]
        u = (Cb_ - C0) / np.linalg.norm(Cb_ - C0)
        r[-1] = (np.linalg.norm(Cb_ - C0) - d0) / sigma_s
        # C_b = -R^T t with R = exp(w) R_init: dC/dt = -R^T, dC/dw = -R^T [t]x J_l(w)
        w = x[6 * (b - 1): 6 * (b - 1) + 3]
        J[-1, 6 * (b - 1): 6 * (b - 1) + 3] = -u @ R[b].T @ so3.skew(t[b]) @ so3.left_jacobian(w) / sigma_s
        J[-1, 6 * (b - 1) + 3: 6 * b] = -u @ R[b].T / sigma_s
        return r, J

    x0 = np.concatenate([np.concatenate([np.zeros((n - 1, 3)), t_init[1:]], 1).ravel(),
                         prob.points_in_world.ravel(), cam0.params[:5]])
    cache = {}

    def f(x):
        cache["rj"] = fun_jac(x)
        cache["x"] = x.copy()
        return cache["rj"][0]

    def jac(x):
        if "x" not in cache or not np.array_equal(cache["x"], x):
            f(x)
        return cache["rj"][1]

    sol = least_squares(f, x0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200)
    return sol


def test_agrees_with_scipy_least_squares_on_the_same_problem():
    # seed 5, 4 images, 60 points (small: the scipy reference uses a dense Jacobian)
    prob, *_ = noisy_problem(5, n_images=4, n_points=60)
    opts = bundle.BundleOptions(relative_tolerance=1e-14, compute_covariances=False)
    res = bundle.run(opts, prob)
    assert res.success and res.used.all()
    R = np.array([p[0] for p in prob.poses])
    t = np.array([p[1] for p in prob.poses])
    C = -np.einsum("nji,nj->ni", R, t)
    b = int(np.argmax(np.linalg.norm(C - C[0], axis=1)))
    d0 = np.linalg.norm(C[b] - C[0])
    sol = _scipy_solution(prob, b, opts.scale_sigma * d0)
    assert sol.success
    assert abs(res.final_cost - sol.cost) <= 1e-6 * sol.cost
    np.testing.assert_allclose(res.cameras[0].params[:5], sol.x[-5:], rtol=1e-5)


def test_gauge_first_pose_constant_and_scale_kept():
    # seed 3
    prob, *_ = noisy_problem(3)
    res = bundle.run(bundle.BundleOptions(compute_covariances=False), prob)
    np.testing.assert_array_equal(res.poses[0][0], prob.poses[0][0])
    np.testing.assert_array_equal(res.poses[0][1], prob.poses[0][1])

    def centres(poses):
        return np.array([-R.T @ t for R, t in poses])

    C0, C1 = centres(prob.poses), centres(res.poses)
    d0 = np.linalg.norm(C0 - C0[0], axis=1)
    b = int(np.argmax(d0))
    assert np.linalg.norm(C1[b] - C1[0]) == pytest.approx(d0[b], rel=1e-5)
    # explicit scale: a known distance between two points
    res2 = bundle.run(bundle.BundleOptions(compute_covariances=False, scale_gauge=bundle.ScaleGauge.POINT_DISTANCE,
                                           scale_points=(0, 1), scale_distance=2.0), prob)
    assert res2.success
    assert np.linalg.norm(res2.points_in_world[0] - res2.points_in_world[1]) == pytest.approx(2.0, rel=1e-5)
    assert res2.final_cost == pytest.approx(res.final_cost, rel=1e-6)  # the optimum is gauge free


def test_fixed_points_calibration_target():
    # seed 4: points are constants, every pose free, no gauge prior
    prob, cam, poses, X = noisy_problem(4)
    prob = bundle.BundleProblem(cameras=prob.cameras, poses=prob.poses, image_camera=prob.image_camera,
                                points_in_world=X, obs_image=prob.obs_image, obs_point=prob.obs_point,
                                obs_pixels=prob.obs_pixels)
    res = bundle.run(bundle.BundleOptions(fixed_points=True), prob)
    assert res.success
    np.testing.assert_array_equal(res.points_in_world, X)
    assert np.all(np.linalg.eigvalsh(res.pose_covariances[0]) > 0)
    assert abs(res.cameras[0].xi - XI) < 3 * np.sqrt(res.intrinsics_covariances[0][0, 0])


def test_degenerate_problem_is_reported():
    # seed 6: all cameras at one place: no parallax, points undetermined
    cam, poses, X, oi, op, uv, _ = scene(6)
    poses = [(R, np.zeros(3)) for R, _ in poses]
    uv = np.concatenate([project_in_cam(cam.params, X[op[oi == i]] @ poses[i][0].T).pixels
                         for i in range(len(poses))])
    prob = bundle.BundleProblem(cameras=[cam], poses=poses, image_camera=np.zeros(len(poses), int),
                                points_in_world=X, obs_image=oi, obs_point=op, obs_pixels=uv)
    res = bundle.run(bundle.BundleOptions(), prob)
    assert not res.success
    assert "degenerate" in res.message


@pytest.mark.parametrize("sparse", [False, True])
def test_undetermined_intrinsics_are_held_with_a_warning(sparse, monkeypatch):
    # seed 3: skew and tilt are free too, but k1, k2, p1, p2 with tilt: a camera that sees nothing
    # gives no information at all; a second, unobserved camera's intrinsics must be held.
    # sparse: the reduced system assembled and solved sparse (as above SPARSE_REDUCED_LIMIT columns)
    if sparse:
        monkeypatch.setattr(schur, "SPARSE_REDUCED_LIMIT", 0)
    prob, *_ = noisy_problem(3)
    cam2 = prob.cameras[0]
    prob2 = bundle.BundleProblem(cameras=[prob.cameras[0], cam2], poses=prob.poses + [prob.poses[1]],
                                 image_camera=np.r_[prob.image_camera, 1], points_in_world=prob.points_in_world,
                                 obs_image=prob.obs_image, obs_point=prob.obs_point, obs_pixels=prob.obs_pixels)
    res = bundle.run(bundle.BundleOptions(compute_covariances=False), prob2)
    assert any("camera 1" in w for w in res.warnings)
    assert res.cameras[1] == cam2
    # Narrow field of view (points within ~3 deg of the axis): xi is not separable from f.
    rng = np.random.default_rng(11)
    camn = SphereCamera(width=1000, height=1000, xi=0.9, fx=300, fy=300, cx=500, cy=500)
    poses = [(np.eye(3), np.array([0.3 * i, 0.0, 0.0])) for i in range(3)]
    Xn = np.column_stack([rng.uniform(-0.5, 0.5, 80), rng.uniform(-0.5, 0.5, 80), rng.uniform(9, 11, 80)])
    oi = np.repeat(np.arange(3), 80)
    op = np.tile(np.arange(80), 3)
    uv = np.concatenate([project_in_cam(camn.params, Xn @ R.T + t).pixels for R, t in poses])
    probn = bundle.BundleProblem(cameras=[camn], poses=poses, image_camera=np.zeros(3, int), points_in_world=Xn,
                                 obs_image=oi, obs_point=op, obs_pixels=uv + rng.normal(0, 0.5, uv.shape))
    resn = bundle.run(bundle.BundleOptions(compute_covariances=False), probn)
    assert "xi" in resn.fixed_intrinsics[0]
    assert resn.cameras[0].xi == 0.9
    assert any("cannot determine" in w for w in resn.warnings)


def test_outliers_are_removed_and_refined_again():
    # seed 3: 25 observations moved by 40 px
    prob, cam, poses, X = noisy_problem(3)
    rng = np.random.default_rng(33)
    uv = prob.obs_pixels.copy()
    bad = rng.choice(len(uv), 25, replace=False)
    uv[bad] += 40.0 * np.column_stack([np.cos(rng.uniform(0, 6.3, 25)), np.sin(rng.uniform(0, 6.3, 25))])
    prob = bundle.BundleProblem(cameras=prob.cameras, poses=prob.poses, image_camera=prob.image_camera,
                                points_in_world=prob.points_in_world, obs_image=prob.obs_image,
                                obs_point=prob.obs_point, obs_pixels=uv)
    res = bundle.run(bundle.BundleOptions(outlier_threshold_px=5.0, loss=bundle.Loss.HUBER, loss_scale_px=2.0,
                                          compute_covariances=False), prob)
    assert res.success
    # a 40 px error on a point seen only twice can be partly absorbed by the point: most, not all
    assert res.n_outliers_removed >= 20
    assert (~res.used[bad]).sum() >= 20
    assert len(res.cost_history) == 2
    assert res.final_rms_px < 1.6


def test_gtsam_optimizer_reaches_the_same_optimum():
    # seed 5, small problem (the gtsam optimiser pays a Values copy per Python callback)
    prob, *_ = noisy_problem(5, n_images=4, n_points=60)
    a = bundle.run(bundle.BundleOptions(compute_covariances=False, relative_tolerance=1e-13), prob)
    # GTSAM's diagonal damping includes the stiff scale prior and crawls: Levenberg damping here
    b = bundle.run(bundle.BundleOptions(compute_covariances=False, relative_tolerance=1e-13, diagonal_damping=False,
                                        optimizer=bundle.Optimizer.GTSAM_LM), prob)
    assert np.all(np.diff(b.cost_history[0]) <= 0)
    assert b.final_cost == pytest.approx(a.final_cost, rel=1e-8)


def test_shape_errors_name_the_shapes():
    cam = SphereCamera(width=10, height=10, xi=0.5, fx=5, fy=5, cx=5, cy=5)
    with pytest.raises(ValueError, match=r"\(7, 2\)|\(7, 3\)"):
        bundle.BundleProblem(cameras=[cam], poses=[(np.eye(3), np.zeros(3))], image_camera=np.zeros(1, int),
                             points_in_world=np.zeros((7, 2)), obs_image=np.zeros(0, int),
                             obs_point=np.zeros(0, int), obs_pixels=np.zeros((0, 2)))
    with pytest.raises(ValueError, match="unknown intrinsic"):
        prob, *_ = noisy_problem(3)
        bundle.run(bundle.BundleOptions(free_intrinsics=("focal",)), prob)


def _small(seed=5):
    prob, *_ = noisy_problem(seed, n_images=4, n_points=60)
    return prob


@pytest.mark.parametrize("gauge", ["camera", "points"])
def test_schur_solver_matches_gtsam_elimination(gauge, monkeypatch):
    # seed 5, Huber loss: the Schur-complement steps (dense and sparse coupling) and GTSAM's
    # linearize + multifrontal elimination of the same graph reach the same optimum. With the
    # camera gauge the iterates agree too; with the stiff point-distance prior GTSAM's elimination
    # reports small-lambda systems indeterminate, so LM raises lambda there and takes another path.
    prob = _small()
    kw = dict(compute_covariances=False, relative_tolerance=1e-13, loss=bundle.Loss.HUBER, loss_scale_px=1.5)
    if gauge == "points":
        kw.update(scale_gauge=bundle.ScaleGauge.POINT_DISTANCE, scale_points=(0, 1))
    a = bundle.run(bundle.BundleOptions(**kw), prob)
    g = bundle.run(bundle.BundleOptions(linear_solver=bundle.LinearSolver.GTSAM, max_iterations=300, **kw), prob)
    monkeypatch.setattr(schur, "DENSE_COUPLING_LIMIT", 0)
    s = bundle.run(bundle.BundleOptions(**kw), prob)
    assert a.success and g.success and s.success
    if gauge == "camera":
        n = min(len(a.cost_history[0]), len(g.cost_history[0]), 4)
        np.testing.assert_allclose(a.cost_history[0][:n], g.cost_history[0][:n], rtol=1e-6)
    # the stiff scale prior (sigma 1e-6 relative) makes the reduced system ill-conditioned: the
    # summation order of the sparse products shows at 1e-9
    assert s.final_cost == pytest.approx(a.final_cost, rel=1e-10)
    np.testing.assert_allclose(a.points_in_world, s.points_in_world, atol=1e-6)
    assert a.final_cost == pytest.approx(g.final_cost, rel=1e-8)
    assert a.final_cost <= g.final_cost * (1 + 1e-12)
    if gauge == "camera":
        np.testing.assert_allclose(a.points_in_world, g.points_in_world, atol=1e-6)


def test_vectorised_cost_equals_the_graph_error():
    # seed 5, Cauchy loss, a Values away from the optimum
    prob = _small()
    opts = bundle.BundleOptions(loss=bundle.Loss.CAUCHY, loss_scale_px=2.0, pixel_sigma=0.7,
                                intrinsics_priors={0: IntrinsicsCovariance(("xi", "fx"), prob.cameras[0].params[:2],
                                                                           np.diag([0.1, 5.0]) ** 2)})
    setup, rnd = _round_at(prob, opts, prob)
    for scale in (0.0, 0.03):
        vals = gtsam.Values(rnd.values)
        for key in list(vals.keys()):
            if chr(gtsam.Symbol(key).chr()) == "l":
                vals.update(key, vals.atVector(key) + scale * np.array([1.0, -0.5, 0.2]))
        assert rnd.error(setup.cache.read_state(vals)) == pytest.approx(rnd.graph.error(vals), rel=1e-12)


def _round_at(prob, opts, state_prob):
    """The round (graph, Values) run() would build for `prob` at the state of `state_prob`
    (image 0 fixed, every point free, camera-distance or point-distance gauge from prob)."""
    from omnisfm.bundle.factor import RobustLoss

    n, P = prob.n_images, len(prob.points_in_world)
    R = np.array([p[0] for p in state_prob.poses])
    t = np.array([p[1] for p in state_prob.poses])
    free_idx = np.array([bundle.INTRINSIC_NAMES.index(q) for q in bundle.INTRINSIC_NAMES
                         if q in opts.free_intrinsics])
    layout = FactorLayout(np.arange(n) != 0, np.ones(P, bool), (free_idx,))
    k = opts.loss_scale_px / opts.pixel_sigma
    cache = SphereObservationCache(layout, prob.image_camera, state_prob.cameras[0].params[None], R, t,
                                   state_prob.points_in_world, prob.obs_image, prob.obs_point, prob.obs_pixels,
                                   sigma=opts.pixel_sigma, loss=RobustLoss(opts.loss.value, k))
    R0 = np.array([p[0] for p in prob.poses])
    t0 = np.array([p[1] for p in prob.poses])
    if opts.scale_gauge is bundle.ScaleGauge.POINT_DISTANCE:
        a, b = opts.scale_points
        d = float(np.linalg.norm(prob.points_in_world[a] - prob.points_in_world[b]))
        gauge = ("point", a, b, d, opts.scale_sigma * d)
    else:
        C = -np.einsum("nji,nj->ni", R0, t0)
        dist = np.linalg.norm(C - C[0], axis=1)
        b = int(np.argmax(dist))
        gauge = ("pose", 0, b, float(dist[b]), opts.scale_sigma * float(dist[b]))
    setup = graph.Setup(layout, cache, np.ones(len(prob.obs_image), bool), gauge)
    params0 = np.array([c.params for c in prob.cameras])
    return setup, graph.build_round(setup, opts, params0)


@pytest.mark.parametrize("gauge", ["camera", "points"])
def test_schur_covariances_equal_the_inverse_information_and_gtsam_marginals(gauge, monkeypatch):
    # seed 5, Huber loss (IRLS weights in the information, as gtsam.Marginals of the graph has them):
    # the Schur-complement covariances equal the blocks of the inverse of the graph's full dense
    # information (GTSAM's linearize().hessian()) and, for the camera gauge, gtsam.Marginals (GTSAM
    # finds the stiff point-distance prior's system indeterminate)
    from omnisfm.bundle.factor import intrinsics_key, point_key, pose_key

    prob = _small()
    kw = dict(loss=bundle.Loss.HUBER, loss_scale_px=1.5, relative_tolerance=1e-13, sigma_known=True)
    if gauge == "points":
        kw.update(scale_gauge=bundle.ScaleGauge.POINT_DISTANCE, scale_points=(0, 1))
    opts = bundle.BundleOptions(**kw)
    res = bundle.run(opts, prob)
    assert res.success and res.used.all()
    monkeypatch.setattr(schur, "DENSE_COUPLING_LIMIT", 0)
    res_sparse = bundle.run(opts, prob)
    np.testing.assert_allclose(res_sparse.point_covariances, res.point_covariances, rtol=1e-5, atol=1e-12)
    setup, rnd = _round_at(prob, opts, res)
    P = len(prob.points_in_world)
    keys = [intrinsics_key(0)] + [pose_key(i) for i in range(1, prob.n_images)] + [point_key(j) for j in range(P)]
    dims = [5] + [6] * (prob.n_images - 1) + [3] * P
    order = gtsam.Ordering()
    for k in keys:
        order.push_back(k)
    H, _ = rnd.graph.linearize(rnd.values).hessian(order)
    cov = np.linalg.inv(H)
    off = np.r_[0, np.cumsum(dims)]

    def block(n):
        return cov[off[n]:off[n + 1], off[n]:off[n + 1]]

    def close(a, b):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7 * np.abs(b).max())

    close(res.intrinsics_covariances[0][:5, :5], block(0))
    for i in range(1, prob.n_images):
        close(res.pose_covariances[i], block(i))
    for j in range(P):
        close(res.point_covariances[j], block(prob.n_images + j))
    if gauge == "camera":
        marg = gtsam.Marginals(rnd.graph, rnd.values)
        close(res.intrinsics_covariances[0][:5, :5], marg.marginalCovariance(intrinsics_key(0)))
        close(res.pose_covariances[2], marg.marginalCovariance(pose_key(2)))
        for j in range(0, P, 7):
            close(res.point_covariances[j], marg.marginalCovariance(point_key(j)))


def test_one_robust_loss_and_one_sentinel_for_calibration_and_refinement():
    # the factor's per-observation loss is calib.optim.robust's in whitened units (GTSAM's
    # mEstimator form), and unprojectable observations get the one sentinel residual
    from calib.optim import robust
    from omnisfm.bundle import factor

    assert factor.INVALID_RESIDUAL_PX is robust.INVALID_RESIDUAL_PX
    e = np.linspace(0.0, 10.0, 41)
    for kind in ("huber", "cauchy", "none"):
        loss = factor.RobustLoss(kind, 2.5)
        np.testing.assert_allclose(loss.rho(e), robust.cost_terms(e, robust.as_loss(kind), 2.5), rtol=0, atol=0)
        np.testing.assert_allclose(loss.weight(e), robust.weights(e, robust.as_loss(kind), 2.5), rtol=0, atol=0)
    huber = factor.RobustLoss(bundle.Loss.HUBER, 2.5)
    np.testing.assert_allclose(huber.rho(e), np.where(e <= 2.5, 0.5 * e**2, 2.5 * e - 0.5 * 2.5**2), rtol=1e-12)
    with pytest.raises(ValueError, match="unknown robust loss"):
        factor.RobustLoss("tukey", 1.0)


def _narrow_problem(seed, noise=0.5, n_points=80):
    """Three views of points within ~12 degrees of the optical axis: there xi and f trade off
    almost perfectly (u ~ f / (1 + xi) x / z), so the scene does not constrain them."""
    cam = SphereCamera(width=1000, height=1000, xi=XI, fx=F, fy=F, cx=500.0, cy=500.0)
    rng = np.random.default_rng(seed)
    X = np.column_stack([rng.uniform(-0.8, 0.8, (n_points, 2)), rng.uniform(4.0, 6.0, n_points)])
    poses = [(np.eye(3), np.zeros(3))] + [(so3.exp(rng.normal(0, 0.02, 3)), np.array([0.4 * k, 0.05, 0.0]))
                                          for k in (1, 2)]
    oi, op, uv = [], [], []
    for i, (R, t) in enumerate(poses):
        px = project_in_cam(cam.params, X @ R.T + t).pixels
        oi += [i] * n_points
        op += list(range(n_points))
        uv.append(px + rng.normal(0, noise, px.shape))
    prob = bundle.BundleProblem(cameras=[cam], poses=poses, image_camera=np.zeros(3, int), points_in_world=X,
                                obs_image=np.array(oi), obs_point=np.array(op), obs_pixels=np.vstack(uv))
    return prob, cam


def test_prior_pulls_a_free_intrinsic_back_to_the_calibration():
    # seed 12: the calibration (the prior, sigma 0.01 on xi with the xi-f correlation of the valley)
    # is the truth; the refinement starts 0.2 along the valley. Free with the prior, the intrinsics
    # come back within 3 prior sigmas; without it they do not.
    prob, cam = _narrow_problem(12)
    start = cam.replace(xi=XI + 0.2, fx=F * (1 + XI + 0.2) / (1 + XI), fy=F * (1 + XI + 0.2) / (1 + XI))
    prob = bundle.BundleProblem(cameras=[start], poses=prob.poses, image_camera=prob.image_camera,
                                points_in_world=prob.points_in_world, obs_image=prob.obs_image,
                                obs_point=prob.obs_point, obs_pixels=prob.obs_pixels)
    names = ("xi", "fx", "fy", "cx", "cy")
    sd = np.array([0.01, 0.01 * F / (1 + XI), 0.01 * F / (1 + XI), 0.5, 0.5])
    corr = np.eye(5)
    corr[0, 1:3] = corr[1:3, 0] = 0.95
    corr[1, 2] = corr[2, 1] = 0.95
    prior = IntrinsicsCovariance(names, cam.params[:5], corr * np.outer(sd, sd))
    opts = dict(free_intrinsics=names, pixel_sigma=0.5, sigma_known=True, detect_undetermined=False)
    with_prior = bundle.run(bundle.BundleOptions(intrinsics_priors={0: prior}, **opts), prob)
    without = bundle.run(bundle.BundleOptions(**opts), prob)
    assert with_prior.success and without.success
    for q, name in enumerate(names):
        assert abs(getattr(with_prior.cameras[0], name) - cam.params[q]) < 3 * sd[q], name
    # without the prior fx and fy wander (x and y scale of a narrow view trade with the scene's shape)
    assert max(abs(without.cameras[0].fx - F), abs(without.cameras[0].fy - F)) > 5 * sd[1]


def test_sigma0_recovers_the_noise_level():
    # seed 7, 0.6 px per coordinate, pixel_sigma 1 assumed: sigma0 * pixel_sigma within 10 % of
    # 0.6 and the covariances scaled by sigma0^2 (sigma_known keeps them at pixel_sigma's)
    prob, *_ = noisy_problem(7, n_images=4, n_points=150, noise=0.6)
    est = bundle.run(bundle.BundleOptions(), prob)
    known = bundle.run(bundle.BundleOptions(sigma_known=True), prob)
    assert abs(est.sigma0 * est.pixel_sigma / 0.6 - 1) < 0.1
    assert est.covariance_scale == pytest.approx(est.sigma0 ** 2) and known.covariance_scale == 1.0
    np.testing.assert_allclose(est.point_covariances, est.sigma0 ** 2 * known.point_covariances, rtol=1e-6)


def test_unprojectable_observations_are_left_out_with_a_warning():
    # seed 3: a new point 5 cm straight behind image 0 (outside the sphere model's field of view:
    # s_z + xi < 0), observed by image 0 and by the images that can see it
    prob, *_ = noisy_problem(3)
    cam = prob.cameras[0]
    R0, t0 = prob.poses[0]
    P = -R0.T @ t0 + R0.T @ np.array([0.0, 0.0, -0.05])
    oi, uv = [0], [[500.0, 500.0]]
    for i, (R, t) in enumerate(prob.poses[1:], start=1):
        pr = project_in_cam(cam.params, (R @ P + t)[None])
        if pr.valid[0] and cam.in_image(pr.pixels)[0]:
            oi.append(i)
            uv.append(pr.pixels[0])
    assert len(oi) >= 3
    j = len(prob.points_in_world)
    prob = bundle.BundleProblem(cameras=prob.cameras, poses=prob.poses, image_camera=prob.image_camera,
                                points_in_world=np.vstack([prob.points_in_world, P]),
                                obs_image=np.r_[prob.obs_image, oi], obs_point=np.r_[prob.obs_point, [j] * len(oi)],
                                obs_pixels=np.vstack([prob.obs_pixels, uv]))
    k = len(prob.obs_image) - len(oi)  # the observation in image 0
    res = bundle.run(bundle.BundleOptions(compute_covariances=False), prob)
    assert res.success
    assert any(w.startswith("1 of") and "not projectable at the initial state" in w for w in res.warnings)
    assert not res.used[k] and np.isnan(res.residuals[k]).all()
    assert res.used[k + 1:].all() and np.isfinite(res.residuals[k + 1:]).all()
    assert res.final_rms_px < 1.5


def test_compiled_observation_kernel_equals_project_in_cam():
    # seed 21: two cameras with distortion, skew and tilt, 400 observations of points all around
    # (about half behind the image planes; 30 straight behind their camera, which camera 0 cannot
    # project): the cache's residuals, validity
    # and Jacobians (C kernel) against calib.camera.sphere.project_in_cam and the pose Jacobian's
    # formula (rows (d x x_cam, -d), d = d pixel / d x_cam)
    rng = np.random.default_rng(21)
    cams = [SphereCamera(width=1000, height=1000, xi=0.9, fx=300.0, fy=305.0, cx=500.0, cy=490.0, skew=0.4,
                         k1=-0.05, k2=0.01, p1=1e-3, p2=-2e-3, tilt_x=0.01, tilt_y=-0.02),
            SphereCamera(width=800, height=800, xi=1.3, fx=250.0, fy=251.0, cx=400.0, cy=410.0, k1=0.02)]
    n_img, n_pts, M = 4, 100, 400
    R = np.array([so3.exp(rng.normal(0, 0.3, 3)) for _ in range(n_img)])
    t = rng.normal(0, 0.5, (n_img, 3))
    X = rng.normal(0, 4.0, (n_pts, 3))
    oi, op = rng.integers(0, n_img, M), rng.integers(0, n_pts, M)
    # 30 observations of points straight behind their camera (outside the field of view)
    back = np.array([0.05, -0.02, -3.0])
    X = np.vstack([X, [R[i].T @ (back - t[i]) for i in oi[:30]]])
    op[:30] = n_pts + np.arange(30)
    n_pts += 30
    image_camera = np.array([0, 1, 0, 1])
    uv = rng.uniform(0, 800, (M, 2))
    layout = FactorLayout(free_image=np.ones(n_img, bool), free_point=np.ones(n_pts, bool),
                          free_index=[np.arange(12), np.arange(12)])
    params = np.array([c.params for c in cams])
    cache = SphereObservationCache(layout, image_camera, params, R, t, X, oi, op, uv)
    cache.evaluate(params, R, t, X, with_jacobians=True)
    o = cache.obs_index
    x_cam = np.einsum("mij,mj->mi", R[oi[o]], X[op[o]]) + t[oi[o]]
    checked = invalid = 0
    for c in range(2):
        rows = np.flatnonzero(image_camera[oi[o]] == c)
        pr = project_in_cam(params[c], x_cam[rows], with_jacobians=True)
        ok = pr.valid
        np.testing.assert_array_equal(cache.valid[rows], ok)
        np.testing.assert_allclose(cache.res[rows][ok], (pr.pixels - uv[o][rows])[ok], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(cache.J_intr_full[rows][ok], pr.d_intrinsics[ok], rtol=1e-10, atol=1e-9)
        d = pr.d_point[ok]
        np.testing.assert_allclose(cache.J_point[rows][ok], d @ R[oi[o][rows][ok]], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(cache.J_pose[rows][ok][:, :, 3:], -d, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(cache.J_pose[rows][ok][:, :, :3], np.cross(d, x_cam[rows][ok][:, None, :]),
                                   rtol=1e-10, atol=1e-9)
        assert np.all(cache.J_pose[rows][~ok] == 0) and np.all(cache.res[rows][~ok] == INVALID_RESIDUAL_PX)
        checked += ok.sum()
        invalid += (~ok).sum()
    assert checked > 150 and invalid >= 10  # those behind camera 0 (xi < 1); camera 1 (xi 1.3) sees all


def test_point_keys_at_once_equal_gtsam_symbols():
    from omnisfm.bundle.factor import point_key, point_keys

    js = np.array([0, 1, 7, 2232, 123456789, 2**55 - 1])
    assert point_keys(js) == [point_key(j) for j in js] == [gtsam.symbol("l", int(j)) for j in js]

"""The reduced camera system in bordered band storage (omnisfm.bundle.banded, compiled kernels)
against the dense reduction of omnisfm.bundle.schur on the linearisations the Schur stepper
builds: full and partial bands, free intrinsics of one and two cameras, rig variables, held poses,
gauge points in the border, diagonal and unit damping; the kernels' failure reports."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from omnisfm.bundle import _kernels, banded, optimise, schur
from omnisfm.bundle import adjust as bundle
from omnisfm.bundle.problem import BundleProblem, ScaleGauge
from omnisfm.bundle.rig import rig_constraints
from omnisfm.sim.scenes import observed_scene
from omnisfm.sim.sequences import catadioptric_camera, corridor_loop, corridor_rig, perturbed_rig_problem


def _linearisation(monkeypatch, prob, opts, run=bundle.run, **kw):
    """The NormalEquations of the first linearisation of a run."""
    seen = []
    orig = optimise.SchurStepper.linearise

    def linearise(self, values, which=None):
        out = orig(self, values, which)
        seen.append(self.ne)
        return out

    monkeypatch.setattr(optimise.SchurStepper, "linearise", linearise)
    run(replace(opts, max_iterations=1, compute_covariances=False), prob, **kw)
    return seen[0]


def _dense_step(ne, lam, diag_c=None, diag_x=None):
    S, rhs, Hinv, V, u = ne.reduce(lam, diag_c, diag_x)
    dc = -np.linalg.solve(S, rhs)
    return dc, -(u + (V @ dc).reshape(ne.Pe, 3))


def _check(ne, unit_damping=False):
    """The band step against the dense one: the backward error of d_c in the dense reduced system
    at rounding level, the forward errors of d_c and d_x within what the condition number allows."""
    bs = ne.banded()
    assert bs is not None, ne.cols.solver_plans["layout"].reason
    for lam in (1e-4, 3.0):
        args = (np.ones(ne.cols.D), np.ones((ne.Pe, 3))) if unit_damping else ()
        dc, dx = bs.solve(lam, *args)
        dc0, dx0 = _dense_step(ne, lam, *args)
        S, rhs = ne.reduce(lam, *args)[:2]
        assert np.abs(dc0).max() > 1e-6 and np.abs(dx0).max() > 1e-6
        backward = np.linalg.norm(S @ dc + rhs) / (np.linalg.norm(S, 2) * np.linalg.norm(dc) + np.linalg.norm(rhs))
        assert backward < 1e-13
        allowed = max(1e-9, 1e-14 * np.linalg.cond(S))
        assert np.linalg.norm(dc - dc0) <= allowed * np.linalg.norm(dc0)
        assert np.linalg.norm(dx - dx0) <= allowed * np.linalg.norm(dx0)
        # the predicted decrease from the normal equations against the linearised cost row by row
        by_rows = ne.L0 - ne.model(dc, dx)
        assert by_rows > 0
        assert abs(ne.predicted_decrease(lam, dc, dx, *args) - by_rows) <= 1e-9 * ne.L0 + 1e-9 * by_rows
    ne._assemble()  # the general path's damping diagonal
    np.testing.assert_allclose(bs.diag_columns(), ne._diag_c, rtol=1e-12)
    return bs


def _scene_problem(seed, n_images=6, n_points=150):
    cam, poses, X, oi, op, uv, _ = observed_scene(seed, n_images=n_images, n_points=n_points)
    rng = np.random.default_rng(seed)
    poses0 = [poses[0]] + [(R, t + rng.normal(0, 0.01, 3)) for R, t in poses[1:]]
    return BundleProblem(cameras=[cam], poses=poses0, image_camera=np.zeros(n_images, int),
                         points_in_world=X + rng.normal(0, 0.02, X.shape), obs_image=oi, obs_point=op,
                         obs_pixels=uv + rng.normal(0, 0.5, uv.shape))


def _corridor_problem(seed, n_images, shuffle, step=0.6):
    """A corridor loop, its images in a random order (the band order is then not the input's)."""
    sc = corridor_loop(n_images, seed=seed, noise_px=0.5, step=step)
    names = list(sc.poses)
    rng = np.random.default_rng(seed)
    if shuffle:
        names = [names[i] for i in rng.permutation(len(names))]
    index = {n: i for i, n in enumerate(names)}
    oi = np.array([index[n] for n in sc.obs_image], int)
    poses0 = [sc.poses[names[0]]] + [(R, t + rng.normal(0, 0.005, 3)) for R, t in (sc.poses[n] for n in names[1:])]
    X = sc.points_in_world + rng.normal(0, 0.01, sc.points_in_world.shape)
    return BundleProblem(cameras=[sc.camera], poses=poses0, image_camera=np.zeros(len(names), int),
                         points_in_world=X, obs_image=oi, obs_point=sc.obs_point, obs_pixels=sc.obs_pixels)


@pytest.mark.parametrize("unit_damping", [False, True])
def test_full_band_with_free_intrinsics_matches_the_dense_step(monkeypatch, unit_damping):
    # seed 11: 6 images, 150 points, about 40 % of the observations behind the image planes,
    # every intrinsic free, Huber weights
    opts = bundle.BundleOptions(free_intrinsics=("xi", "fx", "fy", "cx", "cy"), loss=bundle.Loss.HUBER,
                                loss_scale_px=1.5)
    ne = _linearisation(monkeypatch, _scene_problem(11), opts)
    bs = _check(ne, unit_damping)
    assert bs.layout.bw == bs.layout.n_pose - 1 and bs.layout.nb == 5


def test_partial_band_of_a_shuffled_sequence_matches_the_dense_step(monkeypatch):
    # seed 3: a 100-image corridor loop (60 m) in a shuffled image order: the band (reverse
    # Cuthill-McKee order) is narrower than the pose columns
    ne = _linearisation(monkeypatch, _corridor_problem(3, 100, shuffle=True),
                        bundle.BundleOptions(free_intrinsics=("fx", "fy", "cx", "cy")))
    bs = _check(ne)
    lay = bs.layout
    assert 6 <= lay.bw < lay.n_pose // 2
    assert not np.array_equal(lay.order, np.sort(lay.order))


def test_held_poses_and_a_point_gauge_match_the_dense_step(monkeypatch):
    # seed 13: images 0-2 held (run_local), the scale by two points' distance: those two points
    # stay in the reduced system (border columns, their rows outside the kernels)
    prob = _scene_problem(13)
    opts = bundle.BundleOptions(free_intrinsics=("fx", "cx"))
    free = np.array([False, False, False, True, True, True])
    ne = _linearisation(monkeypatch, prob, opts, run=bundle.run_local, free_image=free)
    _check(ne)
    opts = bundle.BundleOptions(free_intrinsics=("fx", "fy"), scale_gauge=ScaleGauge.POINT_DISTANCE,
                                scale_points=(3, 40))
    ne = _linearisation(monkeypatch, prob, opts)
    assert len(ne.cols.extra_rows) > 0
    _check(ne)


def test_two_cameras_and_a_rig_variable_match_the_dense_step(monkeypatch):
    # seed 4: a stereo rig of two cameras (each its free intrinsics: two border blocks) with
    # cam_from_rig a joint variable (border) and the frame-pair factors coupling the poses
    cam = catadioptric_camera()
    truth = {0: (np.eye(3), np.zeros(3)), 1: (np.eye(3), np.array([-0.3, 0.0, 0.01]))}
    rs = corridor_rig(8, {0: cam, 1: cam.replace(fx=cam.fx * 1.02)}, truth, seed=4)
    prob, names, frames = perturbed_rig_problem(rs, 104)
    members = [[(a, (np.eye(3), np.zeros(3))), (b, truth[1], 1)] for a, b in frames.values()]
    cons = rig_constraints(members, prob.poses, 1e-5, 1e-5)
    ne = _linearisation(monkeypatch, prob, bundle.BundleOptions(free_intrinsics=("fx", "fy", "cx", "cy")),
                        constraints=cons)
    bs = _check(ne)
    assert bs.layout.nb == 4 + 4 + 6


def test_pose_pairs_are_the_distinct_covisible_pairs():
    # seed 5: 40 points seen by random subsets of 12 pose blocks (some held: -1)
    rng = np.random.default_rng(5)
    blk, seg, truth = [], [0], set()
    for _ in range(40):
        b = rng.choice(np.r_[np.arange(12), -1], size=rng.integers(1, 7), replace=True)
        blk.extend(b)
        seg.append(len(blk))
        v = [int(x) for x in b if x >= 0]
        truth |= {(min(i, j), max(i, j)) for i in v for j in v if i != j}
    out = np.frombuffer(_kernels.pose_pairs(np.array(blk, np.int64), np.array(seg, np.int64), 12), np.int64)
    assert set(map(tuple, out.reshape(-1, 2).tolist())) == truth and len(out) == 2 * len(truth)


def test_kernel_failures_are_reported(monkeypatch):
    ne = _linearisation(monkeypatch, _scene_problem(11), bundle.BundleOptions(free_intrinsics=("fx",)))
    bs = ne.banded()
    bs.Hxx[0] = -1e30 * np.eye(3)  # a point block that is not positive definite
    with pytest.raises(np.linalg.LinAlgError, match="point block"):
        bs.solve(1e-3)
    lay = bs.layout
    with pytest.raises(ValueError, match="expected"):  # a wrongly sized output
        _kernels.camera_hessian(bs.A, bs.rw, lay.hcc_rows, lay.pos, lay.q, lay.nq, ne.cols.wc, lay.n_pose, lay.nb,
                                lay.bw, np.zeros(3), np.zeros(lay.n_pose * lay.nb), np.zeros(lay.nb ** 2),
                                np.zeros(lay.D))
    bad = lay.pos.copy()
    bad[0] = lay.n_pose  # a pose outside the system
    with pytest.raises(ValueError, match="outside the system"):
        _kernels.camera_hessian(bs.A, bs.rw, lay.hcc_rows, bad, lay.q, lay.nq, ne.cols.wc, lay.n_pose, lay.nb,
                                lay.bw, np.zeros((lay.bw + 1) * lay.n_pose), np.zeros(lay.n_pose * lay.nb),
                                np.zeros(lay.nb ** 2), np.zeros(lay.D))


def test_wide_bands_of_large_problems_are_declined(monkeypatch):
    # the same full band as above, counted as a large problem: the general sparse solvers take it
    ne = _linearisation(monkeypatch, _scene_problem(11), bundle.BundleOptions(free_intrinsics=("fx",)))
    lay = banded.BandLayout(ne.cols, ne.H_o, small_limit=0)
    assert not lay.usable and "wider than a third" in lay.reason


def test_intrinsics_information_through_the_band_matches_the_general_path(monkeypatch):
    # the determinability's marginal information of the free intrinsics (poses and points
    # eliminated) from the band storage and from the general reduced system, on the shuffled
    # corridor (seed 3) and with gauge points in the border (seed 13)
    from omnisfm.bundle import adjust, determinability

    compared = []
    orig = determinability.intrinsics_marginal_information

    def both(ne):
        band = orig(ne)
        lay = ne.cols.solver_plans.get("layout")
        assert isinstance(lay, banded.BandLayout) and lay.usable
        lay.usable = False  # the general path
        general = orig(ne)
        lay.usable = True
        np.testing.assert_allclose(band[0], general[0], rtol=1e-8, atol=1e-9 * np.abs(general[0]).max())
        np.testing.assert_allclose(band[1], general[1], rtol=1e-12)
        assert band[2] == general[2]
        compared.append(len(band[2]))
        return band

    for prob, opts in [(_corridor_problem(3, 100, shuffle=True), bundle.BundleOptions(free_intrinsics=("fx", "fy", "cx", "cy"))),
                       (_scene_problem(13), bundle.BundleOptions(free_intrinsics=("xi", "fx", "fy"),
                                                                 scale_gauge=ScaleGauge.POINT_DISTANCE, scale_points=(3, 40)))]:
        monkeypatch.setattr(adjust, "intrinsics_marginal_information", both)
        bundle.run(replace(opts, max_iterations=1, compute_covariances=False), prob)
    assert compared == [4, 3]


@pytest.mark.parametrize("threads", [2, 3])
def test_threads_write_the_same_system(monkeypatch, threads):
    # the shuffled corridor (seed 3): each thread writes its own range of pose rows, in the same
    # point order as one thread, so the step is the same to the last bit
    ne = _linearisation(monkeypatch, _corridor_problem(3, 100, shuffle=True),
                        bundle.BundleOptions(free_intrinsics=("fx", "fy", "cx", "cy")))
    bs = ne.banded()
    monkeypatch.setattr(banded, "THREAD_MIN_ROWS", 0)
    monkeypatch.setattr(banded, "KERNEL_THREADS", 1)
    one = bs.solve(1e-3)
    monkeypatch.setattr(banded, "KERNEL_THREADS", threads)
    many = bs.solve(1e-3)
    np.testing.assert_array_equal(many[0], one[0])
    np.testing.assert_array_equal(many[1], one[1])
    assert np.abs(one[0]).max() > 0


def test_whiten_rows_matches_numpy_and_checks_its_input():
    # seed 6: 7 rows of two cameras (free intrinsics (fx, fy, cx) and (xi,)), some poses held
    rng = np.random.default_rng(6)
    M = 7
    Jp, Jx, Ji = rng.normal(size=(M, 2, 6)), rng.normal(size=(M, 2, 3)), rng.normal(size=(M, 2, 12))
    s, free = rng.uniform(0.5, 2.0, M), (rng.random(M) < 0.6).astype(float)
    cam = rng.integers(0, 2, M).astype(np.int64)
    index = np.array([[1, 2, 3], [0, -1, -1]], np.int64)
    A, X = np.empty((M, 2, 9)), np.empty((M, 2, 3))
    _kernels.whiten_rows(Jp, Jx, Ji, s, free, cam, index, 9, A, X)
    np.testing.assert_array_equal(X, Jx * s[:, None, None])
    np.testing.assert_array_equal(A[:, :, :6], Jp * (s * free)[:, None, None])
    for m in range(M):
        idx = index[cam[m]][index[cam[m]] >= 0]
        np.testing.assert_array_equal(A[m, :, 6:6 + len(idx)], Ji[m][:, idx] * s[m])
        assert not A[m, :, 6 + len(idx):].any()
    with pytest.raises(ValueError, match="outside the 12"):
        _kernels.whiten_rows(Jp, Jx, Ji, s, free, cam, np.array([[1, 2, 12], [0, -1, -1]], np.int64), 9, A, X)
    with pytest.raises(ValueError, match="missing camera"):
        _kernels.whiten_rows(Jp, Jx, Ji, s, free, cam + 1, index, 9, A, X)
    with pytest.raises(ValueError, match="expected"):
        _kernels.whiten_rows(Jp, Jx, Ji, s, free, cam, index, 9, np.empty((M, 2, 8)), X)


def test_points_are_undetermined_by_their_eigenvalue_ratio():
    # seed 8: 3x3 informations with condition numbers from 1 to 1e16 and scales over 12 decades;
    # the det / trace^3 bound only spares the eigenvalues where it decides: the same answer
    from omnisfm.bundle.determinability import undetermined_points

    rng = np.random.default_rng(8)
    P = 5000
    Q = np.linalg.qr(rng.normal(size=(P, 3, 3)))[0]
    ev = np.stack([10 ** rng.uniform(-16, 0, P), 10 ** rng.uniform(-4, 0, P), np.ones(P)], 1)
    H = np.einsum("pij,pj,pkj->pik", Q, ev * 10 ** rng.uniform(-6, 6, P)[:, None], Q)
    H = 0.5 * (H + np.transpose(H, (0, 2, 1)))
    count = rng.integers(0, 5, P)
    lam = np.linalg.eigvalsh(H)
    expected = (count < 2) | ~(lam[:, 0] / lam[:, 2] > 1e-10)
    assert 0.2 < expected.mean() < 0.8
    np.testing.assert_array_equal(undetermined_points(H, count, 1e-10), expected)


@pytest.mark.parametrize("loss", [bundle.Loss.LINEAR, bundle.Loss.HUBER])
def test_the_determinability_shares_the_first_linearisation_when_every_weight_is_one(monkeypatch, loss):
    # seed 11: without a loss every weight is 1 and the LM's first linearisation is the
    # determinability's; with Huber at 0.3 px (noise 0.5 px) it is not, and the determinability
    # builds the unweighted one. Its information is the unweighted one either way.
    from omnisfm.bundle import adjust, determinability

    seen, first = [], []
    orig = determinability.intrinsics_marginal_information
    monkeypatch.setattr(adjust, "intrinsics_marginal_information", lambda ne: seen.append(ne) or orig(ne))
    orig_lin = optimise.SchurStepper.linearise

    def linearise(self, state, which=None):
        out = orig_lin(self, state, which)
        if not first:  # the unweighted normal equations at the same state
            ne, cache = self.ne, self.rnd.setup.cache
            first.append((ne, bool(np.all(cache.w == 1.0)),
                          schur.normal_equations(cache, ne.cols, (ne.H_o, ne.eta_o, ne.f_o), unit_weights=True)))
        return out

    monkeypatch.setattr(optimise.SchurStepper, "linearise", linearise)
    opts = bundle.BundleOptions(free_intrinsics=("fx", "fy", "cx"), loss=loss, loss_scale_px=0.3, max_iterations=1,
                                compute_covariances=False)
    bundle.run(opts, _scene_problem(11))
    ne, unit, unweighted = first[0]
    assert (ne is seen[0]) == unit == (loss is bundle.Loss.LINEAR)
    got, ref = orig(seen[0]), orig(unweighted)
    np.testing.assert_allclose(got[0], ref[0], rtol=1e-12, atol=1e-12 * np.abs(ref[0]).max())
    np.testing.assert_array_equal(got[1], ref[1])

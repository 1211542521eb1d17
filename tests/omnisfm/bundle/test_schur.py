"""The reduced camera system assembled and factored sparse (omnisfm.bundle.schur above
SPARSE_REDUCED_LIMIT columns) reaches the dense solver's optimum; the local adjustment
(bundle.adjust.run_local) moves only the free images."""
import numpy as np
import pytest
import scipy.sparse as sp

from omnisfm.bundle import adjust as bundle
from omnisfm.bundle import schur
from omnisfm.bundle.problem import BundleProblem
from omnisfm.sim.scenes import observed_scene


def _problem(seed, n_images=6, n_points=150, noise=0.5):
    cam, poses, X, oi, op, uv, _ = observed_scene(seed, n_images=n_images, n_points=n_points)
    rng = np.random.default_rng(seed)
    poses0 = [poses[0]] + [(R, t + rng.normal(0, 0.01, 3)) for R, t in poses[1:]]
    return BundleProblem(cameras=[cam], poses=poses0, image_camera=np.zeros(n_images, int),
                         points_in_world=X + rng.normal(0, 0.02, X.shape), obs_image=oi, obs_point=op,
                         obs_pixels=uv + rng.normal(0, noise, uv.shape)), poses


@pytest.mark.parametrize("free_intrinsics", [(), ("xi", "fx", "fy", "cx", "cy")])
def test_sparse_reduced_system_reaches_the_dense_optimum(free_intrinsics, monkeypatch):
    # seed 11: 6 images, 150 points, about 40 % of the observations with z < 0
    prob, _ = _problem(11)
    opts = bundle.BundleOptions(free_intrinsics=free_intrinsics, compute_covariances=False,
                                relative_tolerance=1e-13, loss=bundle.Loss.HUBER, loss_scale_px=1.5)
    dense = bundle.run(opts, prob)
    monkeypatch.setattr(schur, "SPARSE_REDUCED_LIMIT", 0)
    sparse = bundle.run(opts, prob)
    assert dense.success and sparse.success
    assert dense.final_cost < 0.5 * dense.initial_cost
    assert sparse.final_cost == pytest.approx(dense.final_cost, rel=1e-10)
    np.testing.assert_allclose(sparse.points_in_world, dense.points_in_world, atol=1e-6)


def test_local_adjustment_holds_the_other_images():
    # seed 13: images 0-2 held (their poses exact), 3-5 free and perturbed: the free ones come back
    # to the truth, the held ones do not move, and no scale prior is needed
    prob, truth = _problem(13)
    prob = BundleProblem(cameras=prob.cameras, poses=list(truth[:3]) + list(prob.poses[3:]),
                         image_camera=prob.image_camera, points_in_world=prob.points_in_world,
                         obs_image=prob.obs_image, obs_point=prob.obs_point, obs_pixels=prob.obs_pixels)
    free = np.array([False, False, False, True, True, True])
    res = bundle.run_local(bundle.BundleOptions(free_intrinsics=(), compute_covariances=False), prob, free)
    assert res.success
    for i in range(3):
        np.testing.assert_array_equal(res.poses[i][1], truth[i][1])
    for i in range(3, 6):
        C = -res.poses[i][0].T @ res.poses[i][1]
        C_true = -truth[i][0].T @ truth[i][1]
        assert 0 < np.linalg.norm(C - C_true) < 3e-3
        assert np.linalg.norm(-prob.poses[i][0].T @ prob.poses[i][1] - C_true) > 3e-3


def _chain_system(rng, n_images, border, loop=True):
    """An SPD reduced system of a sequence: image i couples with i+1, i+2 (and the last with the
    first: a loop closure), then `border` dense columns (intrinsics), images shuffled."""
    n = 6 * n_images + border
    A = np.zeros((n, n))
    order = rng.permutation(n_images)
    pairs = [(i, i + k) for i in range(n_images) for k in (1, 2) if i + k < n_images]
    if loop:
        pairs.append((0, n_images - 1))
    for i, j in pairs:
        a, b = 6 * order[i], 6 * order[j]
        blk = rng.normal(size=(6, 6))
        A[a:a + 6, b:b + 6] += blk
        A[b:b + 6, a:a + 6] += blk.T
    if border:
        Bm = rng.normal(size=(6 * n_images, border))
        A[:6 * n_images, 6 * n_images:] = Bm
        A[6 * n_images:, :6 * n_images] = Bm.T
    A += np.diag(np.abs(A).sum(axis=1) + 1.0)  # diagonally dominant: positive definite
    return A


@pytest.mark.parametrize("border", [0, 4])
def test_bordered_banded_solve_matches_the_dense_solution(border):
    # seed 5: a 40-image loop in shuffled order, with and without 4 intrinsics columns
    rng = np.random.default_rng(5)
    A = _chain_system(rng, 40, border)
    b = rng.normal(size=(len(A), 3))
    x = schur._bordered_banded_solve(sp.csr_matrix(A), b, 240)
    assert x is not None  # reverse Cuthill-McKee finds the narrow band of the shuffled chain
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(schur.sparse_spd_solve(sp.csc_matrix(A), b[:, 0], 240), np.linalg.solve(A, b[:, 0]),
                               rtol=1e-9, atol=1e-12)


def test_bordered_banded_solve_declines_wide_bands_and_reports_indefinite_systems():
    rng = np.random.default_rng(6)
    dense = np.eye(60) + np.full((60, 60), 0.01)  # every image coupled with every other: no band
    assert schur._bordered_banded_solve(sp.csr_matrix(dense), np.ones(60), 60) is None
    A = _chain_system(rng, 40, 0)
    A[7, 7] = -A[7, 7]
    with pytest.raises(np.linalg.LinAlgError):
        schur._bordered_banded_solve(sp.csr_matrix(A), np.ones(len(A)), 240)

"""Tests of omnisfm.geometry.ransac: the adaptive loop on lines and planes among outliers, the
iteration count log(1 - p) / log(1 - w^s), determinism under the seed, degenerate inputs, and the
refit-until-stable loop."""
import math

import numpy as np
import pytest

from omnisfm.geometry.ransac import (RansacOptions, RobustEstimate, adaptive_iterations, ransac,
                                     refine_until_stable)

SEED = 20261215


def line_scene(rng, n_in=60, n_out=40, noise=0.01):
    """Points on the line y = 0.5 x + 1 (x in [-5, 5], Gaussian noise) and uniform outliers."""
    x = rng.uniform(-5, 5, n_in)
    inl = np.stack([x, 0.5 * x + 1.0], axis=1) + rng.normal(scale=noise, size=(n_in, 2))
    out = rng.uniform(-5, 5, size=(n_out, 2))
    P = np.concatenate([inl, out])
    truth = np.arange(len(P)) < n_in
    perm = rng.permutation(len(P))
    return P[perm], truth[perm]


def line_through(P):
    """fit_minimal of a 2D line n . x = d (|n| = 1) through two sampled points."""
    def fit(idx):
        a, b = P[idx]
        d = b - a
        if np.linalg.norm(d) < 1e-12:
            return []
        n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        return [(n, float(n @ a))]
    return fit


def near_line(P, thr):
    return lambda line: np.abs(P @ line[0] - line[1]) < thr


def test_finds_a_line_among_40_percent_outliers():
    rng = np.random.default_rng(SEED)
    P, truth = line_scene(rng)
    res = ransac(2, len(P), line_through(P), near_line(P, 0.05), RansacOptions(seed=SEED))
    assert res.success, res.message
    n, d = res.model
    n = n * np.sign(n[1])
    assert np.allclose(n, np.array([-0.5, 1.0]) / np.hypot(0.5, 1.0), atol=0.01)
    assert abs(d * np.sign(res.model[0][1]) - 1.0 / np.hypot(0.5, 1.0)) < 0.02
    assert np.all(res.inlier_mask[truth])  # every point of the line (noise 0.01 << 0.05)
    assert np.count_nonzero(res.inlier_mask & ~truth) <= 3  # outliers near the line by chance
    assert res.n_inliers == np.count_nonzero(res.inlier_mask)


def test_finds_a_plane_among_outliers():
    rng = np.random.default_rng(SEED + 1)
    normal = np.array([1.0, -2.0, 2.0]) / 3.0
    B = np.linalg.svd(normal[None])[2][1:]  # (2, 3) basis of the plane
    inl = rng.uniform(-1, 1, size=(80, 2)) @ B + 0.4 * normal + rng.normal(scale=0.002, size=(80, 3))
    X = np.concatenate([inl, rng.uniform(-1, 1, size=(60, 3))])

    def plane_through(idx):
        s = X[idx]
        n = np.cross(s[1] - s[0], s[2] - s[0])
        return [(n / np.linalg.norm(n), s[0])] if np.linalg.norm(n) > 1e-12 else []

    res = ransac(3, len(X), plane_through, lambda p: np.abs((X - p[1]) @ p[0]) < 0.01, RansacOptions(seed=7))
    assert res.success, res.message
    assert abs(abs(res.model[0] @ normal) - 1.0) < 1e-3
    assert np.all(res.inlier_mask[:80])
    assert np.count_nonzero(res.inlier_mask[80:]) <= 2


def test_adaptive_iterations_is_the_formula():
    for w, s, p in [(0.5, 2, 0.99), (0.7, 5, 0.999), (0.3, 3, 0.95), (0.9, 8, 0.999)]:
        assert adaptive_iterations(w, s, p) == math.ceil(math.log(1 - p) / math.log(1 - w**s))
    assert adaptive_iterations(0.5, 2, 0.99) == 17  # log(0.01) / log(0.75) = 16.008
    assert adaptive_iterations(0.0, 3, 0.99) == math.inf
    assert adaptive_iterations(1.0, 3, 0.99) == 1


def test_the_loop_stops_at_the_adaptive_count():
    # exact points: the first all-inlier sample finds all 50 line points and nothing better exists,
    # so the loop runs ceil(log(1 - p) / log(1 - w^2)) iterations with w = 50 / 100
    rng = np.random.default_rng(SEED + 2)
    P, truth = line_scene(rng, n_in=50, n_out=50, noise=0.0)
    p = 0.99
    res = ransac(2, len(P), line_through(P), near_line(P, 1e-9),
                 RansacOptions(confidence=p, min_iterations=1, max_iterations=1000, seed=3))
    assert res.success and np.array_equal(res.inlier_mask, truth)
    assert res.iterations == math.ceil(math.log(1 - p) / math.log(1 - 0.5**2)) == 17
    # min_iterations and max_iterations bound the count
    res = ransac(2, len(P), line_through(P), near_line(P, 1e-9),
                 RansacOptions(confidence=p, min_iterations=40, max_iterations=1000, seed=3))
    assert res.iterations == 40
    res = ransac(2, len(P), line_through(P), near_line(P, 1e-9),
                 RansacOptions(confidence=0.999999, min_iterations=1, max_iterations=30, seed=3))
    assert res.iterations == 30


def test_deterministic_under_the_seed():
    rng = np.random.default_rng(SEED + 3)
    P, _ = line_scene(rng, noise=0.05)
    run = lambda seed: ransac(2, len(P), line_through(P), near_line(P, 0.1), RansacOptions(seed=seed))
    a, b = run(11), run(11)
    assert a.iterations == b.iterations and np.array_equal(a.inlier_mask, b.inlier_mask)
    assert np.array_equal(a.model[0], b.model[0]) and a.model[1] == b.model[1]
    # a Generator is used as it is: two calls sharing one stream equal the same two calls replayed
    g1, g2 = np.random.default_rng(5), np.random.default_rng(5)
    first = [run(g1), run(g1)]
    second = [run(g2), run(g2)]
    for x, y in zip(first, second):
        assert x.iterations == y.iterations and np.array_equal(x.model[0], y.model[0])
    assert g1.integers(1 << 30) == g2.integers(1 << 30)


def test_fewer_points_than_the_sample_fail_with_a_reason():
    P = np.array([[0.0, 0.0]])
    res = ransac(2, 1, line_through(P), near_line(P, 0.1), RansacOptions(seed=0))
    assert not res.success and res.model is None
    assert "too few data: 1 < 2" in res.message
    assert res.inlier_mask.shape == (1,) and res.n_inliers == 0 and res.iterations == 0


def test_no_model_from_any_sample_fails_with_a_reason():
    P = np.zeros((10, 2))  # coincident points: every sample is degenerate
    res = ransac(2, 10, line_through(P), near_line(P, 0.1), RansacOptions(max_iterations=25, seed=0))
    assert not res.success and "no minimal sample gave a model in 25 iterations" in res.message
    assert res.inlier_mask.shape == (10,) and not res.inlier_mask.any()


def test_upper_bound_skips_models_that_cannot_win():
    rng = np.random.default_rng(SEED + 4)
    P, _ = line_scene(rng)
    scored = []

    def score(line):
        scored.append(line)
        return near_line(P, 0.05)(line)

    res = ransac(2, len(P), line_through(P), score, RansacOptions(seed=1), upper_bound=lambda line: -1)
    assert not scored and not res.success  # nothing can beat the initial count


def test_refine_until_stable():
    rng = np.random.default_rng(SEED + 5)
    P, truth = line_scene(rng, noise=0.02)
    inliers = near_line(P, 0.08)

    def refit(line, mask):
        Q = P[mask]
        c = Q.mean(axis=0)
        n = np.linalg.svd(Q - c)[2][1]
        return n, float(n @ c)

    rough = (np.array([-0.5, 1.0]) / np.hypot(0.5, 1.0), 1.05 / np.hypot(0.5, 1.0))
    calls = []
    counted = lambda line, mask: calls.append(1) or refit(line, mask)
    # the rough line (offset 0.05 too high) misses one point of the line; the refit finds all
    assert np.count_nonzero(inliers(rough) != truth) == 1
    line, mask = refine_until_stable(rough, inliers(rough), counted, inliers, min_inliers=5)
    assert np.array_equal(mask, truth) and np.array_equal(inliers(line), mask)  # stable
    assert len(calls) == 2  # the second refit returned the same set
    assert abs(line[0] @ np.array([1.0, 0.5])) < 0.01  # normal of y = 0.5 x + 1
    # too few inliers to refit: nothing happens
    line2, mask2 = refine_until_stable(rough, np.zeros(len(P), bool), counted, inliers, min_inliers=5)
    assert line2 is rough and not mask2.any()


def test_failure_result():
    r = RobustEstimate.failure(4, "because", iterations=3)
    assert not r.success and r.message == "because" and r.iterations == 3 and r.n_inliers == 0
    assert r.inlier_mask.shape == (4,) and np.isnan(r.residuals_deg).all()
    mask = np.array([True, False, True, False])
    r = RobustEstimate.failure(4, "x", 1, np.zeros(4), mask)
    assert r.n_inliers == 2 and np.array_equal(r.residuals_deg, np.zeros(4))

"""Matching primitives: ratio/mutual descriptor matching and guided matching on rays (seeded)."""
import numpy as np

from omnisfm.sfm.features import _one_to_one, guided_matches, match_descriptors
from omnisfm.geometry.relative_pose import essential_from_pose

SEED = 23


def test_descriptor_matching_is_mutual_with_ratio():
    rng = np.random.default_rng(SEED)
    d1 = rng.normal(size=(200, 128)).astype(np.float32)
    perm = rng.permutation(200)
    d2 = d1[perm] + rng.normal(scale=0.05, size=(200, 128)).astype(np.float32)
    m = match_descriptors(d1, d2)
    assert len(m) == 200 and np.all(perm[m[:, 1]] == m[:, 0])
    assert len(match_descriptors(d1[:1], d2)) == 0


def test_guided_matches_recover_true_pairs_behind_the_image_plane(scenes):
    rng = np.random.default_rng(SEED)
    R, t, r1, r2 = scenes.two_view(rng, 300, 2.0, 6.0)
    d = rng.normal(size=(len(r1), 128)).astype(np.float32)
    assert (r1[:, 2] < 0).mean() > 0.3
    perm = rng.permutation(len(r2))
    d2 = d[perm] + rng.normal(scale=0.3, size=d.shape).astype(np.float32)
    m = guided_matches(r1, r2[perm], d, d2, essential_from_pose(R, t), max_angle_deg=0.2)
    assert len(m) > 0.95 * len(r1)
    assert np.all(perm[m[:, 1]] == m[:, 0])  # every guided match is a true one


def test_one_to_one_keeps_first():
    m = np.array([[0, 1], [0, 2], [3, 1], [4, 5]])
    np.testing.assert_array_equal(_one_to_one(m), [[0, 1], [4, 5]])

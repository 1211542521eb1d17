"""Image retrieval by a bag of visual words (omnisfm.sfm.retrieval)."""
import numpy as np
import pytest

from omnisfm.sfm.retrieval import RetrievalOptions, image_vectors, retrieval_pairs


def _places(seed, n_places=6, per_place=4, prototypes=240, per_place_words=30, seen=200, clutter=60):
    """Images of n_places places. Descriptors cluster around `prototypes` patterns (as SIFT's do);
    each place shows its own `per_place_words` of them, an image `seen` descriptors of its place's
    patterns (noise 6 per component) and `clutter` of any pattern; the images of the places are
    interleaved (unordered)."""
    rng = np.random.default_rng(seed)
    proto = rng.uniform(0, 255, (prototypes, 128))
    words = rng.permutation(prototypes)[:n_places * per_place_words].reshape(n_places, per_place_words)
    images, place = [], []
    for p in range(n_places):
        for _ in range(per_place):
            own = proto[rng.choice(words[p], seen)]
            other = proto[rng.integers(0, prototypes, clutter)]
            d = np.vstack([own, other]) + rng.normal(0, 6.0, (seen + clutter, 128))
            images.append(d.astype(np.float32))
            place.append(p)
    order = rng.permutation(len(images))
    return [images[k] for k in order], np.array(place)[order]


def test_retrieval_pairs_the_images_of_one_place():
    # seed 3: 6 places x 4 images, shuffled; each image's 3 nearest are the other images of its place
    desc, place = _places(3)
    pairs = retrieval_pairs(desc, RetrievalOptions(neighbours=3, n_words=256, train_descriptors=6000, seed=1))
    assert pairs and all(i < j for i, j in pairs)
    same = sum(place[i] == place[j] for i, j in pairs)
    assert same == len(pairs)  # precision 1
    assert same == 6 * 6  # recall 1: every pair within a place (6 per place)


def test_vectors_are_unit_and_images_without_descriptors_get_none():
    desc, _ = _places(4, n_places=3, per_place=2)
    desc.append(np.zeros((0, 128), np.float32))
    V = image_vectors(desc, RetrievalOptions(neighbours=2, n_words=32, train_descriptors=2000))
    np.testing.assert_allclose(np.linalg.norm(V[:-1], axis=1), 1.0, rtol=1e-12)
    assert not V[-1].any()
    pairs = retrieval_pairs(desc, RetrievalOptions(neighbours=2, n_words=32, train_descriptors=2000))
    assert all(len(desc) - 1 not in p for p in pairs)


def test_options_are_checked():
    with pytest.raises(ValueError):
        RetrievalOptions(neighbours=0)

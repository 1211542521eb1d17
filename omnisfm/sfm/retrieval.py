"""Image retrieval for matching: which image pairs to match in a large or unordered set.

COLMAP's own answer is its vocabulary-tree matcher (and the loop detection of its sequential
matcher), which needs a trained vocabulary file that COLMAP downloads at run time; pycolmap cannot
train one. Offline, this module ranks the pairs by a bag of visual words trained on the set's own
SIFT descriptors (Sivic and Zisserman 2003; Nister and Stewenius 2006 for the tf-idf scoring):

1. words: k-means (scipy.cluster.vq.kmeans2, `n_words` centres started at random descriptors, 10
   iterations) of at most `train_descriptors`
   descriptors sampled uniformly from all images (seeded);
2. each descriptor's word is its nearest centre; image i's vector v_i[w] = n_iw / n_i idf_w with
   idf_w = log(1 + N / N_w) (N images, N_w those holding word w; the 1 keeps a word that every
   image holds, as in a small set, from vanishing), normalised to unit length;
3. the similarity of images i and j is v_i . v_j; each image is paired with its `neighbours` most
   similar ones (a pair is kept once).

`retrieval_pairs(descriptors, options)` -> [(i, j), ...] with i < j, indices into the list of
per-image descriptor arrays ((n_i, 128), any dtype; images without descriptors get no pair).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

__all__ = ["RetrievalOptions", "retrieval_pairs", "image_vectors"]


@dataclass(frozen=True, kw_only=True)
class RetrievalOptions:
    """neighbours: pairs per image; n_words: the vocabulary's size; train_descriptors: how many
    descriptors train it; seed: of the sampling and of k-means."""
    neighbours: int = 20
    n_words: int = 512
    train_descriptors: int = 100_000
    seed: int = 0

    def __post_init__(self):
        if self.neighbours < 1 or self.n_words < 2 or self.train_descriptors < self.n_words:
            raise ValueError("neighbours >= 1, n_words >= 2 and train_descriptors >= n_words are required")


def _nearest(X: np.ndarray, centres: np.ndarray, chunk: int = 65536) -> np.ndarray:
    """Index of the nearest centre of every row of X (squared distances by one matrix product)."""
    c2 = np.einsum("ij,ij->i", centres, centres)
    out = np.empty(len(X), int)
    for a in range(0, len(X), chunk):
        x = X[a:a + chunk]
        out[a:a + chunk] = np.argmin(c2[None, :] - 2.0 * (x @ centres.T), axis=1)
    return out


def image_vectors(descriptors: list[np.ndarray], options: RetrievalOptions = RetrievalOptions()) -> np.ndarray:
    """(N, n_words) unit tf-idf vectors of the images (module docstring, steps 1-2); zero rows for
    images without descriptors."""
    from scipy.cluster.vq import kmeans2

    D = [np.asarray(d, np.float32).reshape(-1, 128) for d in descriptors]
    counts = np.array([len(d) for d in D])
    N = len(D)
    V = np.zeros((N, options.n_words))
    if counts.sum() < options.n_words:
        return V
    rng = np.random.default_rng(options.seed)
    allX = np.concatenate([d for d in D if len(d)])
    take = rng.choice(len(allX), min(options.train_descriptors, len(allX)), replace=False)
    with warnings.catch_warnings():  # an empty cluster only leaves a word unused
        warnings.simplefilter("ignore", UserWarning)
        centres, _ = kmeans2(allX[take].astype(np.float64), options.n_words, iter=10, minit="points",
                             seed=options.seed)
    centres = centres.astype(np.float32)
    words = _nearest(allX, centres)
    owner = np.repeat(np.flatnonzero(counts), counts[counts > 0])
    np.add.at(V, (owner, words), 1.0)
    df = np.count_nonzero(V, axis=0)
    idf = np.log1p(N / np.maximum(df, 1))
    V = V / np.maximum(counts, 1)[:, None] * idf[None, :]
    norm = np.linalg.norm(V, axis=1)
    return V / np.where(norm > 0, norm, 1.0)[:, None]


def retrieval_pairs(descriptors: list[np.ndarray], options: RetrievalOptions = RetrievalOptions()) -> list[tuple[int, int]]:
    """Each image with its `neighbours` most similar ones (module docstring), as (i, j), i < j."""
    V = image_vectors(descriptors, options)
    N = len(V)
    if N < 2:
        return []
    sim = V @ V.T
    np.fill_diagonal(sim, -np.inf)
    k = min(options.neighbours, N - 1)
    nearest = np.argpartition(-sim, k - 1, axis=1)[:, :k]
    pairs = set()
    has = np.linalg.norm(V, axis=1) > 0
    for i in np.flatnonzero(has):
        for j in nearest[i]:
            if has[j] and sim[i, j] > 0:
                pairs.add((min(i, int(j)), max(i, int(j))))
    return sorted(pairs)

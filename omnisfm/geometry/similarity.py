"""Similarity alignment of point sets (Umeyama 1991)."""
from __future__ import annotations

import numpy as np

__all__ = ["similarity_align"]


def similarity_align(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Umeyama: (s, R, t) minimising |dst - (s R src + t)|^2 over (N, 3) point sets."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    A, B = src - mu_s, dst - mu_d
    U, S, Vt = np.linalg.svd(B.T @ A / len(src))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / np.mean(np.sum(A * A, axis=1)))
    return s, R, mu_d - s * R @ mu_s

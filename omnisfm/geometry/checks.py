"""Input checks shared by the geometry estimators."""
from __future__ import annotations

import numpy as np

__all__ = ["paired_rows"]


def paired_rows(a, b, name_a: str, name_b: str) -> tuple[np.ndarray, np.ndarray]:
    """``a`` and ``b`` as float arrays of one shape (N, 3); ValueError naming both otherwise."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
        raise ValueError(f"{name_a} and {name_b} must both have shape (N, 3); got {a.shape} and {b.shape}")
    return a, b

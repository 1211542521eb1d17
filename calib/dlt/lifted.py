"""Lifted coordinates (Puig et al. 2011, Sect. 2.3-2.4): the Veronese map, the S and D matrices and lifted
matrices.

For q in P^(n-1), lift(q) = v_sym(q q^T), the lower triangle of q q^T taken row by row (eq. 4):
n = 3: (q1^2, q1 q2, q2^2, q1 q3, q2 q3, q3^2)                                 (eq. 2)
n = 4: (X^2, XY, Y^2, XZ, YZ, Z^2, XW, YW, ZW, W^2)
For A (m x n), the lifted matrix A_hat = D_m^-1 S_m (A kron A) S_n^T satisfies
A_hat lift(q) = lift(A q) (eq. 7), and more generally A_hat v_sym(U) = v_sym(A U A^T).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np


def sym_size(n: int) -> int:
    return n * (n + 1) // 2


@lru_cache(maxsize=None)
def _pairs(n: int) -> tuple[tuple[int, int], ...]:
    """(i, j) with i >= j in v_sym order: row by row through the lower triangle."""
    return tuple((i, j) for i in range(n) for j in range(i + 1))


@lru_cache(maxsize=None)
def _S(n: int) -> np.ndarray:
    S = np.zeros((sym_size(n), n * n))
    for k, (i, j) in enumerate(_pairs(n)):
        # v() stacks columns: element (r, c) sits at c * n + r.
        S[k, j * n + i] = 1.0
        S[k, i * n + j] = 1.0
    S.setflags(write=False)
    return S


def S_matrix(n: int) -> np.ndarray:
    """S of eq. (3), (n(n+1)/2, n^2): adds the repeated elements of v(U) for symmetric U."""
    return _S(n).copy()


def D_matrix(n: int) -> np.ndarray:
    """D of eq. (3), diagonal with D_ii = sum_j S_ij; for n = 3, diag(1, 2, 1, 2, 2, 1)."""
    return np.diag(_S(n).sum(axis=1))


def lift(points: np.ndarray) -> np.ndarray:
    """Veronese lifting of homogeneous vectors: (N, n) -> (N, n(n+1)/2), or (n,) -> (n(n+1)/2,)."""
    q = np.asarray(points, dtype=float)
    single = q.ndim == 1
    q2 = np.atleast_2d(q)
    idx = np.array(_pairs(q2.shape[1]))
    out = q2[:, idx[:, 0]] * q2[:, idx[:, 1]]
    return out[0] if single else out


def v_sym(U: np.ndarray) -> np.ndarray:
    """Row-wise vectorisation of the lower triangle of a symmetric (n, n) matrix (eq. 4)."""
    U = np.asarray(U, dtype=float)
    idx = np.array(_pairs(U.shape[0]))
    return U[idx[:, 0], idx[:, 1]]


def unv_sym(v: np.ndarray, n: int) -> np.ndarray:
    """Inverse of v_sym: the symmetric (n, n) matrix with the given lower triangle."""
    U = np.zeros((n, n))
    for k, (i, j) in enumerate(_pairs(n)):
        U[i, j] = U[j, i] = v[k]
    return U


def lift_matrix(A: np.ndarray) -> np.ndarray:
    """Lifted matrix A_hat = D_m^-1 S_m (A kron A) S_n^T of eq. (7) for any (m, n) A."""
    A = np.asarray(A, dtype=float)
    m, n = A.shape
    Sm = _S(m)
    return (Sm @ np.kron(A, A) @ _S(n).T) / Sm.sum(axis=1)[:, None]


def lift_matrices(A: np.ndarray) -> np.ndarray:
    """Vectorised lift_matrix over a stack (N, m, n) -> (N, m(m+1)/2, n(n+1)/2).

    Row (i, j) and column (k, l) of A_hat is A_ik A_jl + A_il A_jk for k != l and A_ik A_jk for
    k == l, which is what D^-1 S (A kron A) S^T works out to.
    """
    A = np.asarray(A, dtype=float)
    m, n = A.shape[-2:]
    rows, cols = np.array(_pairs(m)), np.array(_pairs(n))
    i, j = rows[:, 0][:, None], rows[:, 1][:, None]
    k, l = cols[:, 0][None, :], cols[:, 1][None, :]
    out = A[..., i, k] * A[..., j, l] + A[..., i, l] * A[..., j, k]
    return np.where(k == l, 0.5 * out, out)


def lifted_skew(q: np.ndarray) -> np.ndarray:
    """The lifted skew matrix of a 3-vector, lift_matrix([q]_x), (6, 6); for (N, 3), (N, 6, 6).

    It annihilates v_sym of every dual conic that contains q (eq. 14), the conic of a point pair
    q q'^T + q' q^T in particular.
    """
    from calib.camera.so3 import skew

    return lift_matrices(skew(q))

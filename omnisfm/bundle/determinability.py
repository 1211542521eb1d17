"""Which variables the data determine, at the initial linearisation point (numpy).

Points: a free point whose 3x3 information sum_k J_k^T J_k / sigma^2 has a ratio of smallest to
largest eigenvalue below a tolerance (rays without parallax), or that has fewer than two valid
observations, is undetermined.

Intrinsics: the marginal information of the free intrinsics (poses and points eliminated, no
robust weights) is normalised by their direct information (everything else known),
A = D^-1/2 M D^-1/2, and a greedy pivoted Cholesky of A keeps parameters while their remaining
diagonal is above the tolerance; the others are held at their initial values.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from omnisfm.bundle import kernels as _kernels
from omnisfm.bundle.factor import SphereObservationCache
from omnisfm.bundle.schur import NormalEquations, sparse_spd_solve

__all__ = ["KEEP_PRIORITY", "point_information", "undetermined_points", "intrinsics_marginal_information",
           "pivoted_selection"]

#: Which intrinsics to keep free first when the data cannot determine all of them.
KEEP_PRIORITY = ("fx", "fy", "cx", "cy", "xi", "k1", "k2", "p1", "p2", "skew", "tilt_x", "tilt_y")


def point_information(cache: SphereObservationCache, n_points: int, sigma: float):
    """Per point 3x3 information sum_k J_point^T J_point / sigma^2 and the valid count."""
    v = cache.valid
    J = cache.J_point * (v / sigma)[:, None, None]
    H = np.zeros((n_points, 3, 3))
    count = np.bincount(cache.obs_point[v], minlength=n_points)
    if cache.M:
        Hf, gf = np.empty((cache.n_factors, 3, 3)), np.empty((cache.n_factors, 3))
        _kernels.point_blocks(J, np.zeros((cache.M, 2)), cache.factor_start.astype(np.int64), Hf, gf)
        H[cache.factor_point] = Hf
    return H, count


def undetermined_points(H: np.ndarray, count: np.ndarray, tol: float) -> np.ndarray:
    """(P,) bool: fewer than two observations, or the ratio of the smallest to the largest
    eigenvalue of the point's information H (P, 3, 3) not above tol. The eigenvalues are computed
    only where the bound lambda_min / lambda_max >= det H / tr(H)^3 (H positive semi-definite:
    lambda_max <= tr H, lambda_min >= det H / lambda_max^2) does not already decide it."""
    und = count < 2
    with np.errstate(all="ignore"):
        tr = np.einsum("pii->p", H)
        a, b, c = H[:, 0, 0], H[:, 0, 1], H[:, 0, 2]
        e, f, i = H[:, 1, 1], H[:, 1, 2], H[:, 2, 2]
        det = a * (e * i - f * f) - b * (b * i - f * c) + c * (b * f - e * c)  # symmetric H
        sure = det / tr**3 > tol
    check = np.flatnonzero(~sure & ~und)
    if len(check):
        ev = np.linalg.eigvalsh(H[check])
        with np.errstate(all="ignore"):
            und[check] = ~(ev[:, 0] / ev[:, 2] > tol)
    return und


def intrinsics_marginal_information(ne: NormalEquations):
    """Marginal information of all free intrinsics (poses, points eliminated) and the direct
    information diag(H) of the same parameters (gauge and priors included), from the normal
    equations `ne` whose matrices are the information without robust weights
    (schur.normal_equations with unit_weights, or the LM's own when every weight is 1). Returns
    (M, direct, labels) with labels (camera, parameter index) per row; None if no intrinsics are
    free."""
    cols = ne.cols
    labels, icols = [], []
    for c, idx in enumerate(cols.free_index):
        if len(idx) and cols.intr_col[c] >= 0:
            labels += [(c, int(q)) for q in idx]
            icols += list(range(cols.intr_col[c], cols.intr_col[c] + len(idx)))
    if not labels:
        return None
    icols = np.array(icols)
    is_i = np.zeros(cols.D, bool)
    is_i[icols] = True
    ocols = np.flatnonzero(~is_i)
    bs = ne.banded()
    Mb = None
    if bs is not None:  # the poses in band storage: their elimination leaves the border's information
        try:
            Mb = bs.border_information()
        except np.linalg.LinAlgError:
            pass
    if Mb is not None:
        n = bs.layout.n_pose  # the border columns (intrinsics first) follow the poses in column order
        direct = np.diag(bs.C0.reshape(bs.layout.nb, bs.layout.nb))[icols - n].copy()
        ii, oo, n_pose = icols - n, ocols[ocols >= n] - n, 0
        S_ii, S_oi, S_oo = Mb[np.ix_(ii, ii)], Mb[np.ix_(oo, ii)], Mb[np.ix_(oo, oo)]
    elif cols.sparse_reduced:
        S = ne.reduce_sparse(0.0)[0]
        direct, oo, n_pose = ne.Hcc_sparse.diagonal()[icols].copy(), ocols, cols.D_pose
        S_ii, S_oi = S[icols][:, icols].toarray(), S[ocols][:, icols].toarray()
        S_oo = S[ocols][:, ocols]
    else:
        S = ne.reduce(0.0)[0]
        direct, oo, n_pose = np.diag(ne.Hcc)[icols].copy(), ocols, cols.D_pose
        S_ii, S_oi, S_oo = S[np.ix_(icols, icols)], S[np.ix_(ocols, icols)], S[np.ix_(ocols, ocols)]
    Minfo = S_ii - S_oi.T @ _solve_psd(S_oo, S_oi, n_pose) if len(oo) else S_ii
    return 0.5 * (Minfo + Minfo.T), direct, labels


def _solve_psd(S, B: np.ndarray, n_pose: int) -> np.ndarray:
    """S^+ B for the symmetric positive semi-definite S (dense or scipy.sparse): Cholesky (dense)
    or the sparse solver of omnisfm.bundle.schur (its first n_pose columns poses) when S is
    positive definite, else the minimum-norm least-squares solution (rank-deficient S: the gauge
    or poses the data leave free)."""
    try:
        if sp.issparse(S):
            return sparse_spd_solve(S, B, n_pose)
        return scipy.linalg.cho_solve(scipy.linalg.cho_factor(S, check_finite=True), B)
    except (np.linalg.LinAlgError, ValueError):
        pass
    Sd = S.toarray() if sp.issparse(S) else S
    return np.linalg.lstsq(Sd, B, rcond=1e-14)[0]


def pivoted_selection(Minfo: np.ndarray, direct: np.ndarray, names: list[str], tol: float):
    """Greedy pivoted Cholesky of the normalised information; returns the indices to hold fixed.

    A = D^-1/2 M D^-1/2 with D = direct information. At each step the parameter with the largest
    remaining diagonal (within a factor 10, the one first in KEEP_PRIORITY) is kept and
    marginalised out of A; parameters whose remaining diagonal falls below tol are held."""
    n = len(direct)
    ok = direct > 0
    scale = np.where(ok, 1.0 / np.sqrt(np.where(ok, direct, 1.0)), 0.0)
    A = Minfo * np.outer(scale, scale)
    remaining = [q for q in range(n) if ok[q]]
    while remaining:
        diag = np.array([A[q, q] for q in remaining])
        mx = diag.max()
        if not mx > tol:
            break
        cand = [q for q, d in zip(remaining, diag) if d >= 0.1 * mx]
        q = min(cand, key=lambda r: KEEP_PRIORITY.index(names[r]))
        remaining.remove(q)
        A = A - np.outer(A[:, q], A[q, :]) / A[q, q]
    return sorted(set(remaining) | {q for q in range(n) if not ok[q]})

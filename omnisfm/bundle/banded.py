"""The reduced camera system in bordered band storage, assembled by compiled kernels.

With the poses' 6x6 blocks in reverse Cuthill-McKee order of their coupling graph (two images
couple when they see a common point, or through a gauge or prior factor), the reduced system of
omnisfm.bundle.schur is

    S = [[A, B], [B^T, C]]     A (n_pose, n_pose) banded, half-bandwidth bw (scalar columns),
                               B (n_pose, nb), C (nb, nb) the border (intrinsics, rig variables,
                               gauge points)

and is factored by LAPACK's banded Cholesky of A and the dense Cholesky of the border's Schur
complement C - B^T A^-1 B (George and Liu 1981, Ch. 4). A sequence's band is narrow (an image
couples with its neighbours along the path and the loop closures). Up to SMALL_BAND_BLOCKS poses
the band is full in the input order; a problem of at most schur.SPARSE_REDUCED_LIMIT columns is
held in band storage whatever its bandwidth, a larger one only when the band is at most a third of
its pose columns (else schur's general sparse solvers take it).

`BandLayout` is the symbolic part of one round: the order, the band and where each observation
row's columns go. `BandedSystem` is one linearisation: S and g assembled straight into band
storage by omnisfm/bundle/_kernels.c (the camera side sum A_m^T A_m over the observation rows,
then per damping lambda the Schur complement of the points,
S = H_cc + lambda D_c - sum_p W_p^T (H_pp + lambda D_p)^-1 W_p, Triggs et al. 2000, Sect. 6.1),
never a scalar sparse matrix; the step of the points by back-substitution in the same kernels.
The equations are schur.NormalEquations' and are tested against its dense reduction.
"""
from __future__ import annotations

import os

import numpy as np
import scipy.linalg.lapack as _lapack
import scipy.sparse as sp

from omnisfm.bundle import kernels as _kernels

__all__ = ["BandLayout", "BandedSystem", "banded_cholesky_solve", "band_order"]

#: Threads of the Schur-complement kernel (each writes the entries of its own range of pose rows).
#: The band factorisation stays on one BLAS thread: OpenBLAS's threads spin for a while after a
#: call and would take the second core from the kernel's next call (measured: the kernel 21 ms
#: after a one-thread factorisation, 36 ms after a two-thread one, at 400 images).
KERNEL_THREADS = max(1, min(4, os.cpu_count() or 1))
#: Below this many eliminated rows the kernel runs on one thread (starting threads costs more).
THREAD_MIN_ROWS = 20_000
#: Up to this many poses the band is full in the input order (ordering them would not pay).
SMALL_BAND_BLOCKS = 16
#: The kernels' limits: pose blocks (the pair bitmap has n^2 bits) and cameras with free
#: intrinsics (the Schur kernel sums a point's border per camera).
MAX_POSE_BLOCKS, MAX_BORDER_BLOCKS = _kernels.MAX_POSE_BLOCKS, _kernels.MAX_BORDER_BLOCKS


def band_order(rows: np.ndarray, cols: np.ndarray, n_blk: int):
    """Reverse Cuthill-McKee order of the symmetric block graph with edges (rows[k], cols[k]):
    (order (n_blk,) block of each band rank, rank (n_blk,) inverse, bw the scalar half-bandwidth
    of 6x6 blocks in that order)."""
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    graph = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_blk, n_blk))
    graph = graph + graph.T + sp.identity(n_blk, format="csr")
    order = reverse_cuthill_mckee(graph.tocsr(), symmetric_mode=True)
    rank = np.empty(n_blk, int)
    rank[order] = np.arange(n_blk)
    d = np.abs(rank[rows] - rank[cols]) if len(rows) else np.zeros(0, int)
    bw = 6 * int(d.max()) + 5 if len(d) and d.max() > 0 else 5
    return order, rank, bw


class BandLayout:
    """The symbolic part of one round (module docstring), or `usable` False with `reason` when the
    band would not pay (wider than a third of the pose columns of a large problem) or the
    problem is outside the kernels' limits.

    Band vector positions: pose column c (< n_pose) goes to 6 rank[c // 6] + c % 6, border column c
    (>= n_pose) stays at c. Per observation row m: pos[m] its pose block's first position (-1:
    held), q[m] its intrinsics' first position (-1: none) and nq[m] their number.
    """

    def __init__(self, cols, H_other, small_limit: int):
        self.usable, self.reason = False, ""
        D, n_pose = cols.D, cols.D_pose
        self.D, self.n_pose, self.nb = D, n_pose, D - n_pose
        n_blk = n_pose // 6
        cams = len([c for c, _ in cols.cam_groups if len(cols.free_index[c])])
        if n_blk < 2:
            self.reason = "fewer than two free poses"
            return
        if n_blk > MAX_POSE_BLOCKS or cams > MAX_BORDER_BLOCKS:
            self.reason = "outside the kernels' limits"
            return
        C = cols.C
        pc = C[:, 0]
        blk = np.where(pc < D, pc // 6, -1)
        er = cols.elim_rows
        seg = cols.elim_bounds
        if n_blk <= SMALL_BAND_BLOCKS:  # a full band in the given order: no ordering to gain
            self.order, self.rank, self.bw = np.arange(n_blk), np.arange(n_blk), n_pose - 1
        else:
            pairs = np.frombuffer(_kernels.pose_pairs(np.ascontiguousarray(blk[er], dtype=np.int64), seg, n_blk),
                                  dtype=np.int64).reshape(-1, 2)
            ro, co = _pose_pattern(H_other, n_pose)
            self.order, self.rank, self.bw = band_order(np.r_[pairs[:, 0], ro], np.r_[pairs[:, 1], co], n_blk)
        if 3 * self.bw > n_pose and D > small_limit:
            self.reason = f"band {self.bw} wider than a third of {n_pose} pose columns"
            return
        self.bw = min(self.bw, n_pose - 1)
        self.bpos = np.r_[(6 * self.rank[:, None] + np.arange(6)).ravel(), np.arange(n_pose, D)]  # column -> position
        self.pos = np.where(blk >= 0, 6 * self.rank[np.maximum(blk, 0)], -1).astype(np.int64)
        qc = C[:, 6] if cols.wc > 6 else np.full(len(C), D)
        self.q = np.where(qc < D, qc, -1).astype(np.int64)
        self.nq = np.sum(C[:, 6:] < D, axis=1).astype(np.int64)
        not_extra = np.ones(len(C), bool)
        not_extra[cols.extra_rows] = False
        self.hcc_rows = np.flatnonzero(not_extra).astype(np.int64)
        self.elim_rows = er.astype(np.int64)
        self.seg = seg
        # points by the first band position they see (the kernel's order: cache locality)
        first = np.minimum.reduceat(np.where(self.pos[er] >= 0, self.pos[er], n_pose), seg[:-1]) if len(er) else np.zeros(0, int)
        self.point_order = np.argsort(first, kind="stable").astype(np.int64)
        self.usable = True

    def scatter(self, ab, B, Cm, r, c, v) -> None:
        """Add the entries S[r_k, c_k] += v_k (columns) of a symmetric contribution given with both
        triangles: the stored ones (upper pose band, B, C) are kept."""
        n, bw, nb = self.n_pose, self.bw, self.nb
        rb, cb = self.bpos[r], self.bpos[c]
        m = (rb < n) & (cb < n) & (rb <= cb)
        if np.any(cb[m] - rb[m] > bw):
            raise RuntimeError("entry outside the band layout")
        np.add.at(ab, cb[m] * (bw + 1) + bw + rb[m] - cb[m], v[m])
        m = (rb < n) & (cb >= n)
        np.add.at(B, rb[m] * nb + (cb[m] - n), v[m])
        m = (rb >= n) & (cb >= n)
        np.add.at(Cm, (rb[m] - n) * nb + (cb[m] - n), v[m])


def _entries(H):
    """(rows, cols, values) of the stored nonzero entries of H (dense or scipy.sparse)."""
    if sp.issparse(H):
        Hc = sp.coo_matrix(H)
        return Hc.row, Hc.col, Hc.data
    used = np.flatnonzero(H.any(axis=0))  # the few columns the other factors touch
    sub = H[np.ix_(used, used)]
    r, c = np.nonzero(sub)
    return used[r], used[c], sub[r, c]


def _pose_pattern(H, n_pose: int):
    """The pose-block pairs (i < j) coupled by the other factors' Hessian H (dense or sparse)."""
    r, c, _ = _entries(H)
    m = (r < n_pose) & (c < n_pose) & (r // 6 != c // 6)
    return (r[m] // 6).astype(np.int64), (c[m] // 6).astype(np.int64)


class BandedSystem:
    """One linearisation in band storage (module docstring): the undamped camera side
    (ab0, B0, C0, g0, in band positions) and the points' blocks, from schur.NormalEquations' rows."""

    def __init__(self, layout: BandLayout, ne):
        cols = ne.cols
        self.layout, self.ne = layout, ne
        n, nb, bw, wc = layout.n_pose, layout.nb, layout.bw, cols.wc
        ab, B, Cm, g = np.zeros((bw + 1) * n), np.zeros(n * nb), np.zeros(nb * nb), np.zeros(n + nb)
        self.A = np.ascontiguousarray(ne.A)
        self.rw = np.ascontiguousarray(ne.rw, dtype=float)
        _kernels.camera_hessian(self.A, self.rw, layout.hcc_rows, layout.pos, layout.q, layout.nq, wc, n, nb, bw, ab, B,
                                Cm, g)
        if len(cols.extra_rows):  # the gauge points' rows: their point columns are camera-side
            Cx, Hx, gx = ne.extra_blocks
            keep = (np.broadcast_to(Cx[:, :, None], Hx.shape) < cols.D) & (np.broadcast_to(Cx[:, None, :], Hx.shape) < cols.D)
            layout.scatter(ab, B, Cm, np.broadcast_to(Cx[:, :, None], Hx.shape)[keep],
                           np.broadcast_to(Cx[:, None, :], Hx.shape)[keep], Hx[keep])
            k = Cx < cols.D
            np.add.at(g, layout.bpos[Cx[k]], gx[k])
        self.diag = np.clip(np.concatenate((ab[bw::bw + 1], Cm[::nb + 1])), 1e-6, 1e32)  # band positions
        r, c, v = _entries(ne.H_o)
        if len(r):
            layout.scatter(ab, B, Cm, r, c, v)
        g[layout.bpos] -= ne.eta_o
        self.ab0, self.B0, self.C0, self.g0 = ab, B, Cm, g
        self.Jx = np.ascontiguousarray(ne.Jx)
        self.Hxx = np.ascontiguousarray(ne.Hxx)
        self.gx = np.ascontiguousarray(ne.gx)

    def diag_columns(self) -> np.ndarray:
        """The damping diagonal (clamped diagonal of the observation factors' information) in
        column order."""
        return self.diag[self.layout.bpos]

    def _reduced_system(self, lam: float, diag_c=None, diag_x=None):
        """(ab, B, C, g, Hinv, u): the damped reduced system in band storage (module docstring)."""
        lay, ne = self.layout, self.ne
        n, nb, bw, wc = lay.n_pose, lay.nb, lay.bw, ne.cols.wc
        if diag_c is None:
            d = self.diag
        else:
            d = np.empty(lay.D)
            d[lay.bpos] = diag_c
        dx_diag = ne.diag_x if diag_x is None else diag_x
        ab, B, Cm, g = self.ab0.copy(), self.B0.copy(), self.C0.copy(), self.g0.copy()
        if lam:
            ab[bw::bw + 1] += lam * d[:n]
            Cm[::nb + 1] += lam * d[n:]
        Pe = ne.Pe
        Hinv, u = np.empty(9 * Pe), np.empty(3 * Pe)
        status = _kernels.schur(self.A, self.Jx, lay.elim_rows, lay.seg, lay.point_order, self.Hxx, np.ascontiguousarray(dx_diag, float),
                                float(lam), self.gx, lay.pos, lay.q, lay.nq, wc, n, nb, bw,
                                KERNEL_THREADS if len(lay.elim_rows) >= THREAD_MIN_ROWS else 1, ab, B, Cm, g, Hinv, u)
        if status == 1:
            raise np.linalg.LinAlgError("a damped point block is not positive definite")
        if status:
            raise RuntimeError(f"reduced-system kernel failed ({status})")
        return ab.reshape(n, bw + 1).T, B.reshape(n, nb), Cm.reshape(nb, nb), g, Hinv, u

    def border_information(self) -> np.ndarray:
        """The border's marginal information C - B^T A^-1 B (nb, nb) of the undamped reduced
        system (the poses and points eliminated); raises LinAlgError when A is not positive
        definite."""
        ab, B, Cm = self._reduced_system(0.0)[:3]
        if B.shape[1] == 0:
            return np.zeros((0, 0))
        X = banded_cholesky_solve(ab, np.zeros((ab.shape[1], 0)), np.zeros((0, 0)), B)
        M = Cm - B.T @ X
        return 0.5 * (M + M.T)

    def solve(self, lam: float, diag_c=None, diag_x=None):
        """The damped step (d_c (D,) in column order, d_x (Pe, 3)); raises LinAlgError when a
        damped point block or the reduced system is not positive definite."""
        lay, Pe, wc = self.layout, self.ne.Pe, self.ne.cols.wc
        ab, B, Cm, g, Hinv, u = self._reduced_system(lam, diag_c, diag_x)
        z = -banded_cholesky_solve(ab, B, Cm, g)
        dx = np.empty(3 * Pe)
        _kernels.back_substitute(self.A, self.Jx, lay.elim_rows, lay.seg, Hinv, u, lay.pos, lay.q, lay.nq, wc, z, dx)
        return z[lay.bpos], dx.reshape(Pe, 3)


def banded_cholesky_solve(ab: np.ndarray, B: np.ndarray, Cm: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x of [[A, B], [B^T, C]] x = b, A (n, n) in LAPACK's upper band storage ab (bw + 1, n), B (n,
    nb), C (nb, nb), b (n + nb,) or (n + nb, k), all in band order; raises LinAlgError when the
    system is not positive definite or the solution is not finite. LAPACK's dpbtrf / dpbtrs for
    A and dpotrf / dpotrs for the border's Schur complement C - B^T A^-1 B, called directly (the
    scipy.linalg wrappers' checks cost more than the factorisation of a small system)."""
    n = ab.shape[1]
    factor, info = _lapack.dpbtrf(ab, lower=0)
    if info:
        raise np.linalg.LinAlgError(f"reduced system not positive definite: dpbtrf info {info}")

    def solve_a(y):
        x, info = _lapack.dpbtrs(factor, y, lower=0)
        if info:
            raise ValueError(f"dpbtrs: illegal argument {-info}")
        return x

    b = np.asarray(b, float)
    if B.shape[1] == 0:
        x = solve_a(b)
    else:
        AiB, Aib = solve_a(B), solve_a(b[:n])
        Sc = Cm - B.T @ AiB
        if not np.all(np.isfinite(Sc)):
            raise np.linalg.LinAlgError("singular reduced system")
        cf, info = _lapack.dpotrf(Sc, lower=0, clean=0)
        if info:
            raise np.linalg.LinAlgError(f"reduced system's border not positive definite: dpotrf info {info}")
        xc, info = _lapack.dpotrs(cf, b[n:] - B.T @ Aib, lower=0)
        x = np.concatenate([Aib - AiB @ xc, xc])
    if not np.all(np.isfinite(x)):
        raise np.linalg.LinAlgError("singular reduced system")
    return x

"""The damped normal equations of one round with the points eliminated in closed form.

Observation k contributes the whitened rows s_k r_k and Jacobian rows s_k J_k (s_k = sqrt(w_k) /
sigma, the IRLS whitening of omnisfm.bundle.factor); the gauge and prior factors come from GTSAM's
own linearize(). Ordering the camera-side variables c (free poses, free intrinsics, the points the
gauge factor uses) first and the other free points x last, the Gauss-Newton system is

    [ H_cc  W^T ] [d_c]     [g_c]
    [ W     H_xx] [d_x] = - [g_x]          (H_xx block diagonal, one 3x3 block per point)

and the Schur complement eliminates the points: with the damped blocks Hxx_d = H_xx + lambda D_x
and H_cc,d = H_cc + lambda D_c (D the diagonal of the observation factors' information, clamped
to [1e-6, 1e32] as GTSAM's LM does, or I),

    S = H_cc,d - W^T Hxx_d^-1 W,   S d_c = -(g_c - W^T Hxx_d^-1 g_x),
    d_x = -Hxx_d^-1 (g_x + W d_c)

(Triggs et al. 2000, Sect. 6.1). The 3x3 blocks are inverted in one batched numpy call. S is
block-sparse: two images couple only when they see a common point. Up to SPARSE_REDUCED_LIMIT
columns it is solved by dense Cholesky; above, it is assembled sparse (scipy.sparse, never a dense
D x D array) and solved as a bordered band matrix when the poses, in reverse Cuthill-McKee order,
form a narrow band (sequences: banded Cholesky of the poses, the intrinsics by their Schur
complement), else by sparse Cholesky (CHOLMOD through scikit-sparse when it is installed, else
SuperLU with a minimum-degree ordering of S), and above PCG_LIMIT columns by conjugate gradients
preconditioned with the inverse 6x6 / 3x3 diagonal blocks (Agarwal et al. 2010, "Bundle
adjustment in the large", Sect. 4). The same reduction without damping gives the covariances
(omnisfm.bundle.covariance) and the intrinsics' marginal information
(omnisfm.bundle.determinability).
"""
from __future__ import annotations

import functools

import gtsam
import numpy as np
import scipy.linalg
import scipy.sparse as sp

from omnisfm.bundle import kernels as _kernels
from omnisfm.bundle.banded import BandedSystem, BandLayout, band_order, banded_cholesky_solve
from omnisfm.bundle.factor import (
    FactorLayout, RoundState, SphereObservationCache, intrinsics_key, point_key, point_keys, pose_key,
)

__all__ = ["DENSE_COUPLING_LIMIT", "SPARSE_REDUCED_LIMIT", "PCG_LIMIT", "Columns", "NormalEquations",
           "normal_equations", "other_hessian", "sparse_spd_solve"]

#: Above this many entries of the dense point-camera coupling W (3 P x D) it is kept sparse.
DENSE_COUPLING_LIMIT = 4_000_000
#: Above this many columns the reduced camera system S is assembled and factored sparse.
SPARSE_REDUCED_LIMIT = 1500
#: Above this many columns S is solved by preconditioned conjugate gradients.
PCG_LIMIT = 60_000

try:  # optional: CHOLMOD's supernodal sparse Cholesky
    from sksparse.cholmod import cholesky as _cholmod  # type: ignore
except ImportError:  # pragma: no cover - depends on the environment
    _cholmod = None


class Columns:
    """Column layout of the reduced ("camera") system and the row maps of one cache.

    Columns, in order: the free poses (6 each, image order), the free intrinsics (camera order),
    the extra variables `extra_keys` ((key, dim) pairs: variables only the other factors use, e.g. the
    cam_from_rig variables of omnisfm.bundle.rig), then the free points the gauge factor uses (3
    each): they are coupled by that factor, so they are kept in the reduced system. Every other
    free point is eliminated (3x3 blocks).
    """

    def __init__(self, layout: FactorLayout, gauge, cache: SphereObservationCache, extra_keys: tuple = ()):
        n_img, P = len(layout.free_image), len(layout.free_point)
        extra = np.zeros(P, bool)
        if gauge is not None and gauge[0] == "point":
            extra[[gauge[1], gauge[2]]] = True
        extra &= layout.free_point
        self.keys, self.dims = [], []
        self.pose_col = -np.ones(n_img, int)
        self.intr_col = -np.ones(len(layout.free_index), int)
        self.extra_col = -np.ones(P, int)
        off = 0
        for i in np.flatnonzero(layout.free_image):
            self.pose_col[i] = off
            self.keys.append(pose_key(i))
            self.dims.append(6)
            off += 6
        self.D_pose = off  # columns [0, D_pose): the free poses, 6 each
        self.pose_images = np.flatnonzero(layout.free_image).astype(np.int64)
        for c, idx in enumerate(layout.free_index):
            if len(idx):
                self.intr_col[c] = off
                self.keys.append(intrinsics_key(c))
                self.dims.append(len(idx))
                off += len(idx)
        self.extra_keys = [int(key) for key, _ in extra_keys]
        for key, dim in extra_keys:
            self.keys.append(key)
            self.dims.append(int(dim))
            off += int(dim)
        self.D_cam = off
        for j in np.flatnonzero(extra):
            self.extra_col[j] = off
            self.keys.append(point_key(j))
            self.dims.append(3)
            off += 3
        self.D = off
        dims = np.asarray(self.dims, dtype=int)
        self.offsets = np.cumsum(dims) - dims
        self.key_col = dict(zip(self.keys, self.offsets.tolist()))
        self.free_index = layout.free_index
        self.elim = layout.free_point & ~extra
        self.elim_points = np.flatnonzero(self.elim)
        self.elim_index = -np.ones(P, int)
        self.elim_index[self.elim_points] = np.arange(len(self.elim_points))
        self.elim_keys = point_keys(self.elim_points)
        self.extra_points = np.flatnonzero(extra)
        # Row maps of the cache (its row order).
        oi, op = cache.obs_image, cache.obs_point
        D = self.D
        self.n_max = max([len(ix) for ix in layout.free_index] + [0])
        wc = 6 + self.n_max
        C = np.empty((cache.M, wc), dtype=int)  # column D: a dummy, dropped
        C[:, 6:] = D
        pc = self.pose_col[oi]
        np.add(pc[:, None], np.arange(6), out=C[:, :6])
        C[pc < 0, :6] = D
        for c, idx in enumerate(layout.free_index):
            rows = cache._cam_groups[c]
            if len(idx) and len(rows):
                C[rows, 6:6 + len(idx)] = self.intr_col[c] + np.arange(len(idx))
        self.C = C
        self.wc = wc
        # per camera its free intrinsics (indices into the 12) in columns 6.. of the rows, -1 padded
        self.intr_table = np.full((len(layout.free_index), self.n_max), -1, dtype=np.int64)
        for c, idx in enumerate(layout.free_index):
            self.intr_table[c, :len(idx)] = idx
        self.cam_groups = [(c, rows) for c, rows in enumerate(cache._cam_groups) if len(rows)]
        x_row = self.extra_col[op] >= 0
        self.extra_rows = np.flatnonzero(x_row)
        self.elim_rows = np.flatnonzero(self.elim[op])
        self.elim_pt = self.elim_index[op[self.elim_rows]]
        self._oi, self._n_img = oi, n_img
        self.sparse_reduced = D > SPARSE_REDUCED_LIMIT
        self.solver_plans: dict = {}  # symbolic factorisation data reused across the round's solves
        self.dense = 3 * len(self.elim_points) * (D + 1) <= DENSE_COUPLING_LIMIT and not self.sparse_reduced
        self.pose_free_row = (pc >= 0).astype(float)
        self.all_rows_elim = len(self.elim_rows) == cache.M
        ept = self.elim_pt
        self.elim_seg = np.flatnonzero(np.concatenate(([True], ept[1:] != ept[:-1]))) if len(ept) else np.zeros(0, int)
        self.elim_bounds = np.append(self.elim_seg, len(ept)).astype(np.int64)  # the points' row segments
        if len(self.elim_seg) != len(self.elim_points):
            raise ValueError("every free point needs an observation")

    @functools.cached_property
    def image_groups(self) -> list:
        """Per image with camera-side columns: (its rows, not of gauge points; their common columns),
        for the matrix assembly of NormalEquations (one sort, not a scan per image)."""
        C, D, oi = self.C, self.D, self._oi
        not_extra = np.ones(len(C), bool)
        not_extra[self.extra_rows] = False
        cand = np.flatnonzero(not_extra)
        order = cand[np.argsort(oi[cand], kind="stable")]
        bounds = np.searchsorted(oi[order], np.arange(self._n_img + 1))
        groups = []
        for i in range(self._n_img):
            rows = order[bounds[i]:bounds[i + 1]]
            if len(rows) and np.any(C[rows[0]] < D):
                groups.append((rows, C[rows[0]]))
        return groups

    @functools.cached_property
    def coupling_index(self) -> tuple:
        """Where the eliminated rows' entries of W (3 Pe, D) go: (flat,) indices into the dense
        (3 Pe, D + 1) array (Columns.dense), else (keep, rows, cols) of its sparse entries."""
        D, ept = self.D, self.elim_pt
        Ce = self.C[self.elim_rows]
        flat = ((ept * 3)[:, None, None] + np.arange(3)[None, :, None]) * (D + 1) + Ce[:, None, :]
        if self.dense:
            return (flat.ravel(),)
        keep = (np.broadcast_to(Ce[:, None, :], flat.shape) < D).ravel()
        return keep, (flat.ravel() // (D + 1))[keep], (flat.ravel() % (D + 1))[keep]

    def retract(self, state: RoundState, dc: np.ndarray, dx: np.ndarray) -> RoundState:
        """The state moved by the step (d_c (D,) in column order, d_x (Pe, 3)) as gtsam.Values.
        retract would move it: a free pose by the right perturbation of world_from_cam T_wc' =
        T_wc Exp(xi), xi = (omega, v), with the SE(3) exponential R_e = exp(omega), t_e =
        J_l(omega) v (GTSAM's Pose3 retract, compiled: kernels.retract_poses), so cam_from_world
        becomes (R_e^T R, R_e^T (t - t_e)); points and intrinsics by addition; the extra Pose3
        variables by GTSAM's own retract."""
        params, R, t, points = state.params, state.R, state.t, state.points
        if self.D_pose:
            R, t = R.copy(), t.copy()
            _kernels.retract_poses(R, t, np.ascontiguousarray(dc[:self.D_pose]), self.pose_images)
        if np.any(self.intr_col >= 0):
            params = params.copy()
            for c in np.flatnonzero(self.intr_col >= 0):
                o, idx = self.intr_col[c], self.free_index[c]
                params[c, idx] += dc[o:o + len(idx)]
        if len(self.elim_points) or len(self.extra_points):
            points = points.copy()
            points[self.elim_points] += dx
            for j in self.extra_points:
                points[j] += dc[self.extra_col[j]:self.extra_col[j] + 3]
        extra = state.extra
        if self.extra_keys:
            vv = gtsam.VectorValues()
            for key in self.extra_keys:
                o = self.key_col[key]
                vv.insert(key, dc[o:o + 6])
            extra = extra.retract(vv)
        return RoundState(params, R, t, points, extra)


def other_hessian(other: gtsam.NonlinearFactorGraph, values: gtsam.Values, cols: Columns,
                  sparse: bool | None = None):
    """GTSAM's linearisation of the gauge and prior factors as (H (D, D), eta (D,), f) with the
    linearised cost 1/2 d^T H d - eta^T d + 1/2 f; sparse: H as a scipy.sparse CSR matrix (the
    factors touch a few columns), by default when the reduced system is (Columns.sparse_reduced)."""
    D = cols.D
    if sparse is None:
        sparse = cols.sparse_reduced
    eta, f = np.zeros(D), 0.0
    if other.size() == 0:
        return (sp.csr_matrix((D, D)) if sparse else np.zeros((D, D))), eta, f
    lin = other.linearize(values)
    present = set(lin.keyVector())
    keys = [k for k in cols.keys if k in present]
    order = gtsam.Ordering()
    idx = []
    for k in keys:
        order.push_back(k)
        o = cols.key_col[k]
        idx.append(np.arange(o, o + cols.dims[cols.keys.index(k)]))
    idx = np.concatenate(idx)
    aug = lin.augmentedHessian(order)
    n = len(idx)
    eta[idx] = aug[:n, n]
    if sparse:
        H = sp.csr_matrix((aug[:n, :n].ravel(), (np.repeat(idx, n), np.tile(idx, n))), shape=(D, D))
    else:
        H = np.zeros((D, D))
        H[np.ix_(idx, idx)] = aug[:n, :n]
    return H, eta, float(aug[n, n])


class NormalEquations:
    """The linearisation of the graph at the cache's state, points eliminable in closed form.

    Rows: observation k gives the whitened rows r_k' = s_k r_k and the Jacobian s_k J_k (s_k =
    sqrt(w_k) / sigma, see SphereObservationCache.whitened), as the point factors' linearize().
    The Gauss-Newton system is

        [ H_cc  W^T ] [d_c]     [g_c]
        [ W     H_xx] [d_x] = - [g_x]      (H_xx block diagonal, 3x3 per eliminated point)

    with the gauge and prior factors in H_cc, g_c (GTSAM's linearize of them).
    """

    def __init__(self, cache: SphereObservationCache, cols: Columns, s: np.ndarray, rw: np.ndarray,
                 other: tuple):
        wc = cols.wc
        self.cols, self.rw = cols, rw
        M = cache.M
        # camera-side Jacobian rows A (M, 2, wc) in columns cols.C, point Jacobian rows
        A, Jall = np.empty((M, 2, wc)), np.empty((M, 2, 3))
        _kernels.whiten_rows(cache.J_pose, cache.J_point, cache.J_intr_full, np.ascontiguousarray(s, dtype=float),
                             cols.pose_free_row, cache.obs_camera, cols.intr_table, wc, A, Jall)
        self.A = A
        # rows of the gauge points: their point columns are camera-side too
        xr = cols.extra_rows
        self._Jx_extra = Jall[xr]
        self._extra_point_cols = cols.extra_col[cache.obs_point[xr]][:, None] + np.arange(3)
        self.H_o, self.eta_o, self.f_o = other
        # eliminated points (the cache is sorted by point: their rows are contiguous segments)
        er = cols.elim_rows
        self.Pe = Pe = len(cols.elim_points)
        self.Jx = Jx = Jall if cols.all_rows_elim else Jall[er]
        rwe = rw[er] if not cols.all_rows_elim else rw
        self.Hxx, self.gx = np.empty((Pe, 3, 3)), np.empty((Pe, 3))
        _kernels.point_blocks(Jx, np.ascontiguousarray(rwe, dtype=float), cols.elim_bounds, self.Hxx, self.gx)
        self.diag_x = np.clip(np.diagonal(self.Hxx, axis1=1, axis2=2), 1e-6, 1e32)
        self.L0 = 0.5 * float(np.sum(rw * rw)) + 0.5 * self.f_o
        self._assembled = False
        self._banded = None

    @functools.cached_property
    def extra_blocks(self) -> tuple:
        """The gauge points' rows (their point columns are camera-side too): (Cx (X, wc + 3) their
        columns, column D for none; Hx (X, wc + 3, wc + 3) = A_x^T A_x; gx (X, wc + 3) = A_x^T r_x)
        with A_x the rows' camera-side and point Jacobians side by side."""
        xr = self.cols.extra_rows
        Ax = np.concatenate([self.A[xr], self._Jx_extra], axis=2)
        Cx = np.concatenate([self.cols.C[xr], self._extra_point_cols], axis=1)
        return Cx, np.einsum("mri,mrj->mij", Ax, Ax), np.einsum("mri,mr->mi", Ax, self.rw[xr])

    def _assemble(self) -> None:
        """The camera-side block H_cc, g_c and the coupling W as matrices (the dense and general
        sparse paths, the covariances and the determinability)."""
        if self._assembled:
            return
        cols, A, rw = self.cols, self.A, self.rw
        D, wc = cols.D, cols.wc
        sparse_S = cols.sparse_reduced
        if sparse_S:
            blocks, bc = [], []
            for rows, cc in cols.image_groups:
                Ai = A[rows].reshape(-1, wc)
                blocks.append(Ai.T @ Ai)
                bc.append(cc)
            rr = [np.repeat(cc, wc) for cc in bc]
            ccs = [np.tile(cc, wc) for cc in bc]
            ent_r = np.concatenate(rr) if rr else np.zeros(0, int)
            ent_c = np.concatenate(ccs) if ccs else np.zeros(0, int)
            ent_v = np.concatenate([b.ravel() for b in blocks]) if blocks else np.zeros(0)
        else:
            Hcc = np.zeros((D + 1, D + 1))
            for rows, cc in cols.image_groups:
                Ai = A[rows].reshape(-1, wc)
                Hcc[np.ix_(cc, cc)] += Ai.T @ Ai
        Ar = A[:, 0] * rw[:, 0:1] + A[:, 1] * rw[:, 1:2]  # A^T r per row (M, wc)
        gc = np.bincount(cols.C.ravel(), Ar.ravel(), minlength=D + 1)
        # rows of the gauge points: their point columns are camera-side too
        if len(cols.extra_rows):
            Cx, Hx, gxa = self.extra_blocks
            if sparse_S:
                ent_r = np.r_[ent_r, np.broadcast_to(Cx[:, :, None], Hx.shape).ravel()]
                ent_c = np.r_[ent_c, np.broadcast_to(Cx[:, None, :], Hx.shape).ravel()]
                ent_v = np.r_[ent_v, Hx.ravel()]
            else:
                np.add.at(Hcc, (Cx[:, :, None], Cx[:, None, :]), Hx)
            gc += np.bincount(Cx[:, wc:].ravel(), gxa[:, wc:].ravel(), minlength=D + 1)  # A's part is in Ar
        H_o, eta_o = self.H_o, self.eta_o
        if sparse_S:
            keep = (ent_r < D) & (ent_c < D)
            Hs = sp.csr_matrix((ent_v[keep], (ent_r[keep], ent_c[keep])), shape=(D, D))
            self._diag_c = np.clip(Hs.diagonal(), 1e-6, 1e32)
            self.Hcc_sparse = (Hs + sp.csr_matrix(H_o)).tocsr()
            self._Hcc_dense = None
        else:
            self._diag_c = np.clip(np.diag(Hcc)[:D], 1e-6, 1e32)
            self._Hcc_dense = Hcc[:D, :D] + H_o
        self.gc = gc[:D] - eta_o
        Pe = self.Pe
        Jx, Ae = self.Jx, (A[cols.elim_rows] if not cols.all_rows_elim else A)
        J0, J1 = Jx[:, 0], Jx[:, 1]
        G = J0[:, :, None] * Ae[:, 0, None, :] + J1[:, :, None] * Ae[:, 1, None, :]  # (n_e, 3, wc)
        if cols.dense:
            flat, = cols.coupling_index
            W = np.bincount(flat, G.ravel(), minlength=3 * Pe * (D + 1)).reshape(3 * Pe, D + 1)
            self._W = np.ascontiguousarray(W[:, :D])
        else:
            keep, w_rows, w_cols = cols.coupling_index
            self._W = sp.csr_matrix((G.ravel()[keep], (w_rows, w_cols)), shape=(3 * Pe, D))
        self._assembled = True

    @property
    def W(self):
        """The point-camera coupling W (3 Pe, D), dense or scipy.sparse CSR (Columns.dense)."""
        self._assemble()
        return self._W

    @property
    def diag_c(self) -> np.ndarray:
        """The damping diagonal of the camera-side columns: the observation factors' information's
        diagonal clamped to [1e-6, 1e32]."""
        if self._banded is not None:
            return self._banded.diag_columns()
        self._assemble()
        return self._diag_c

    @property
    def Hcc(self) -> np.ndarray:
        """The camera-side block H_cc (D, D), dense (assembled from the sparse one on demand)."""
        self._assemble()
        if self._Hcc_dense is None:
            self._Hcc_dense = self.Hcc_sparse.toarray()
        return self._Hcc_dense

    def banded(self):
        """The linearisation in bordered band storage (omnisfm.bundle.banded.BandedSystem), or None
        when the round's layout does not use it (BandLayout.usable)."""
        plans = self.cols.solver_plans
        layout = plans.get("layout")
        if layout is None:
            layout = plans["layout"] = BandLayout(self.cols, self.H_o, SPARSE_REDUCED_LIMIT)
        if not layout.usable:
            return None
        if self._banded is None:
            self._banded = BandedSystem(layout, self)
        return self._banded

    def reduce(self, lam: float, diag_c=None, diag_x=None):
        """Damped reduced system: (S (D, D), rhs (D,), Hinv (Pe, 3, 3), V, u) with
        S = H_cc + lam diag_c - W^T Hxx_d^-1 W, rhs = g_c - W^T Hxx_d^-1 g_x, V = Hxx_d^-1 W,
        u = Hxx_d^-1 g_x (Hxx_d = Hxx + lam diag_x)."""
        D, Pe = self.cols.D, self.Pe
        self._assemble()
        S = self.Hcc.copy()
        Hd = self.Hxx
        if lam:
            S[np.diag_indices(D)] += lam * (self.diag_c if diag_c is None else diag_c)
            Hd = Hd.copy()
            Hd[:, np.arange(3), np.arange(3)] += lam * (self.diag_x if diag_x is None else diag_x)
        Hinv = np.linalg.inv(Hd) if Pe else Hd
        u = np.einsum("pij,pj->pi", Hinv, self.gx)
        rhs = self.gc.copy()
        if self.cols.dense:
            V = (Hinv @ self.W.reshape(Pe, 3, D)).reshape(3 * Pe, D)
            S -= self.W.T @ V
            rhs -= self.W.T @ u.ravel()
        elif Pe:
            P, V = _schur_product(self.W, Hinv, D)
            S -= P.toarray()
            rhs -= self.W.T @ u.ravel()
        else:
            V = sp.csr_matrix((0, D))
        return 0.5 * (S + S.T), rhs, Hinv, V, u

    def reduce_sparse(self, lam: float, diag_c=None, diag_x=None):
        """`reduce` with S as a scipy.sparse CSR matrix (the sparse path: no D x D array) and V an
        operator (V @ d only)."""
        D, Pe = self.cols.D, self.Pe
        self._assemble()
        Hd = self.Hxx
        S = self.Hcc_sparse
        if lam:
            S = S + sp.diags(lam * (self.diag_c if diag_c is None else diag_c))
            Hd = Hd.copy()
            Hd[:, np.arange(3), np.arange(3)] += lam * (self.diag_x if diag_x is None else diag_x)
        Hinv = np.linalg.inv(Hd) if Pe else Hd
        u = np.einsum("pij,pj->pi", Hinv, self.gx)
        W = self.W  # sparse on this path (Columns.dense excludes sparse_reduced)
        rhs = self.gc - W.T @ u.ravel()
        if not Pe:
            return sp.csr_matrix(S), rhs, Hinv, sp.csr_matrix((0, D)), u
        P, V = _schur_product(W, Hinv, D, v_operator=True)
        return (S - P).tocsr(), rhs, Hinv, V, u

    def solve(self, lam: float, diag_c=None, diag_x=None):
        """The damped Gauss-Newton step (d_c (D,), d_x (Pe, 3)); raises LinAlgError when the
        reduced system is not positive definite (dense Cholesky, CHOLMOD) or singular (SuperLU)."""
        if not self.cols.D:
            S, rhs, Hinv, V, u = self.reduce(lam, diag_c, diag_x)
            dc = np.zeros(0)
        elif self.banded() is not None:
            return self._banded.solve(lam, diag_c, diag_x)
        elif self.cols.sparse_reduced:
            S, rhs, Hinv, V, u = self.reduce_sparse(lam, diag_c, diag_x)
            dc = -sparse_spd_solve(S, rhs, self.cols.D_pose, self.cols.solver_plans)
        else:
            S, rhs, Hinv, V, u = self.reduce(lam, diag_c, diag_x)
            dc = -scipy.linalg.cho_solve(scipy.linalg.cho_factor(S, check_finite=True), rhs)
        dx = -(u + (V @ dc).reshape(self.Pe, 3))
        return dc, dx

    def predicted_decrease(self, lam: float, dc: np.ndarray, dx: np.ndarray, diag_c=None, diag_x=None) -> float:
        """L(0) - L(d) of the step d = (dc, dx) that `solve` returned for (lam, diag_c, diag_x). On
        the band path from the damped normal equations (H + lam D) d = -g: L(0) - L(d) =
        1/2 (lam d^T D d - g^T d) (Madsen et al. 2004, eq. 3.9); else row by row (`model`)."""
        if self._banded is None:
            return self.L0 - self.model(dc, dx)
        bs = self._banded
        Dc = bs.diag_columns() if diag_c is None else diag_c
        Dx = self.diag_x if diag_x is None else diag_x
        gc = bs.g0[bs.layout.bpos]
        quad = float(dc @ (Dc * dc)) + float(np.sum(dx * Dx * dx))
        return 0.5 * (lam * quad - float(gc @ dc) - float(np.sum(self.gx * dx)))

    def model(self, dc: np.ndarray, dx: np.ndarray) -> float:
        """The linearised cost L(d) (L(0) = self.L0), evaluated row by row."""
        cols = self.cols
        dce = np.r_[dc, 0.0]
        r = self.rw + np.einsum("mri,mi->mr", self.A, dce[cols.C])
        er = cols.elim_rows
        r[er] += np.einsum("mri,mi->mr", self.Jx, dx[cols.elim_pt])
        xr = cols.extra_rows
        if len(xr):
            cache_pts = self._extra_point_cols
            r[xr] += np.einsum("mri,mi->mr", self._Jx_extra, dce[cache_pts])
        quad = 0.5 * dc @ self.H_o @ dc - self.eta_o @ dc if cols.D else 0.0
        return 0.5 * float(np.sum(r * r)) + float(quad) + 0.5 * self.f_o


def _schur_product(W: sp.csr_matrix, Hinv: np.ndarray, D: int, v_operator: bool = False):
    """(W^T Hxx_d^-1 W (D, D) CSR, V = Hxx_d^-1 W) for the sparse coupling W (3 Pe, D) whose rows
    3j..3j+2 are point j's: the product with 3 x 6 blocks (one per point and pose; the other
    columns padded to a multiple of 6), as block sparse products are several times faster than
    scalar ones. V is a CSR matrix, or with v_operator an operator that only multiplies (V @ d)."""
    Pe = len(Hinv)
    Dp = 6 * -(-D // 6)
    Wb = sp.csr_matrix((W.data, W.indices, W.indptr), shape=(3 * Pe, Dp)).tobsr(blocksize=(3, 6))
    block_row = np.repeat(np.arange(Pe), np.diff(Wb.indptr))
    Vb = sp.bsr_matrix((np.matmul(Hinv[block_row], Wb.data), Wb.indices, Wb.indptr), shape=Wb.shape)
    P = (Wb.T @ Vb).tocsr()
    if Dp != D:
        P = P[:D, :D]
    if v_operator:
        return P, _PaddedProduct(Vb, D)
    return P, (Vb.tocsr()[:, :D] if Dp != D else Vb.tocsr())


class _PaddedProduct:
    """V @ d for V held with padded columns (3 Pe, Dp): d (D,) is padded with zeros."""

    def __init__(self, Vb: sp.bsr_matrix, D: int):
        self.Vb, self.D = Vb, D

    def __matmul__(self, d: np.ndarray) -> np.ndarray:
        return self.Vb @ np.concatenate([d, np.zeros(self.Vb.shape[1] - self.D)])


def sparse_spd_solve(S: sp.spmatrix, b: np.ndarray, n_pose: int = 0, plans: dict | None = None) -> np.ndarray:
    """Solve S x = b, b (n,) or (n, k), for a sparse symmetric positive definite S (module
    docstring), one factorisation for all k right-hand sides; raises LinAlgError when S is not
    finite, not positive definite or singular, or the solution is not finite.

    n_pose: the first n_pose columns are poses (6 each). When their 6x6 block graph, in reverse
    Cuthill-McKee order, has a bandwidth of at most a third of them (sequences: an image couples
    only with its neighbours along the path, and the loop closures), S is solved as a bordered
    band matrix (`_bordered_banded_solve`: LAPACK's banded Cholesky of the poses, the other columns
    by their Schur complement); else by CHOLMOD, SuperLU, or block-Jacobi PCG above PCG_LIMIT.
    plans: a dict the caller keeps across solves of one sparsity pattern (BandPlan)."""
    import scipy.sparse.linalg as spla

    if not np.all(np.isfinite(S.data)) or not np.all(np.isfinite(b)):
        raise np.linalg.LinAlgError("non-finite reduced system")
    n = S.shape[0]
    if n_pose >= 12:
        x = _bordered_banded_solve(S, b, n_pose, plans)
        if x is not None:
            return x
    if n > PCG_LIMIT:
        blocks = []
        for o in range(0, n, 6):
            k = min(6, n - o)
            blocks.append(np.linalg.pinv(S[o:o + k, o:o + k].toarray()))
        Minv = sp.block_diag(blocks, format="csr")
        cols = []
        for rhs in (b.T if b.ndim == 2 else [b]):
            x, info = spla.cg(S, rhs, M=Minv, rtol=1e-10, maxiter=2000)
            if info < 0:
                raise np.linalg.LinAlgError(f"conjugate gradients failed ({info})")
            cols.append(x)
        x = np.column_stack(cols) if b.ndim == 2 else cols[0]
    elif _cholmod is not None:
        try:
            x = _cholmod(sp.csc_matrix(S))(b)
        except Exception as exc:  # CholmodNotPositiveDefiniteError and friends
            raise np.linalg.LinAlgError(str(exc)) from None
    else:
        try:
            x = spla.splu(sp.csc_matrix(S), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                          options={"SymmetricMode": True}).solve(b)
        except RuntimeError as exc:  # "Factor is exactly singular"
            raise np.linalg.LinAlgError(str(exc)) from None
    if not np.all(np.isfinite(x)):
        raise np.linalg.LinAlgError("singular reduced system")
    return x


class BandPlan:
    """The symbolic part of `_bordered_banded_solve` for one sparsity pattern of S (CSR, sorted):
    the reverse Cuthill-McKee order of the poses' 6x6 block graph, the bandwidth and where each
    stored entry of S goes (band, border B, border C). Reused while the pattern is unchanged (the
    iterations of one round)."""

    def __init__(self, S: sp.csr_matrix, n_pose: int):
        self.indptr, self.indices, self.n_pose = S.indptr.copy(), S.indices.copy(), n_pose
        n = S.shape[0]
        rows = np.repeat(np.arange(n), np.diff(S.indptr))
        cols = S.indices
        in_a = (rows < n_pose) & (cols < n_pose)
        nblk = n_pose // 6
        ra, ca = rows[in_a], cols[in_a]
        order, rank, _ = band_order(ra // 6, ca // 6, nblk)  # the exact scalar bandwidth below
        r = 6 * rank[ra // 6] + ra % 6
        c = 6 * rank[ca // 6] + ca % 6
        upper = r <= c
        self.bw = int(np.max(c[upper] - r[upper])) if upper.any() else 0
        self.banded = 3 * self.bw <= n_pose
        self.perm = (6 * order[:, None] + np.arange(6)).ravel()  # banded index -> column
        a_idx = np.flatnonzero(in_a)
        self.a_data = a_idx[upper]
        self.a_pos = (self.bw + r[upper] - c[upper]) * n_pose + c[upper]
        nb = n - n_pose
        in_b = (rows < n_pose) & (cols >= n_pose)
        self.b_data = np.flatnonzero(in_b)
        self.b_pos = rows[in_b] * nb + (cols[in_b] - n_pose)
        in_c = (rows >= n_pose) & (cols >= n_pose)
        self.c_data = np.flatnonzero(in_c)
        self.c_pos = (rows[in_c] - n_pose) * nb + (cols[in_c] - n_pose)

    def matches(self, S: sp.csr_matrix, n_pose: int) -> bool:
        return (n_pose == self.n_pose and np.array_equal(S.indptr, self.indptr)
                and np.array_equal(S.indices, self.indices))


def _bordered_banded_solve(S, b: np.ndarray, n_pose: int, plans: dict | None = None):
    """S x = b with S = [[A, B], [B^T, C]], A the n_pose pose columns: A in reverse Cuthill-McKee
    order of its 6x6 block graph as a band matrix (scipy.linalg.cholesky_banded), then the
    border's Schur complement C - B^T A^-1 B by dense Cholesky (George and Liu 1981, Ch. 4).
    Returns None when the band is wider than a third of n_pose (no gain over the general solvers);
    raises LinAlgError when S is not positive definite. plans: a dict kept by the caller across
    solves with the same pattern (BandPlan under the key "band")."""
    S = sp.csr_matrix(S)
    S.sum_duplicates()
    S.sort_indices()
    plan = None if plans is None else plans.get("band")
    if plan is None or not plan.matches(S, n_pose):
        plan = BandPlan(S, n_pose)
        if plans is not None:
            plans["band"] = plan
    if not plan.banded:
        return None
    bw, n = plan.bw, S.shape[0]
    ab = np.zeros((bw + 1) * n_pose)
    ab[plan.a_pos] = S.data[plan.a_data]
    perm, nb = plan.perm, n - n_pose
    Bm = np.zeros(n_pose * nb)
    Bm[plan.b_pos] = S.data[plan.b_data]
    Cm = np.zeros(nb * nb)
    Cm[plan.c_pos] = S.data[plan.c_data]
    b = np.asarray(b, float)
    xb = banded_cholesky_solve(ab.reshape(bw + 1, n_pose), Bm.reshape(n_pose, nb)[perm], Cm.reshape(nb, nb),
                               np.concatenate([b[:n_pose][perm], b[n_pose:]]))
    x = np.empty_like(xb)
    x[perm] = xb[:n_pose]
    x[n_pose:] = xb[n_pose:]
    return x


def normal_equations(cache: SphereObservationCache, cols: Columns, other: tuple,
                     unit_weights: bool = False) -> NormalEquations:
    """The normal equations at the cache's (evaluated, with Jacobians) state; unit_weights: no
    robust weights (s = 1 / sigma) and zero residuals (for information analyses)."""
    if unit_weights:
        s = np.where(cache.valid, 1.0 / cache.sigma, 0.0)
        rw = np.zeros((cache.M, 2))
    else:
        s, rw = cache.whitened()
    return NormalEquations(cache, cols, s, rw, other)

"""Covariances of the refined variables (Gauss-Newton approximation at the optimum, relative to
the gauge).

The information matrix of the graph's linearisation (with the IRLS weights, as gtsam.Marginals
has it) is reduced over the points by the Schur complement S (omnisfm.bundle.schur);
Cov_c = S^-1 is the joint covariance of poses, intrinsics (and gauge points), and a point's
covariance is Cov(X_j) = H_jj^-1 + H_jj^-1 W_j Cov_c W_j^T H_jj^-1 with H_jj its 3x3 information
and W_j its coupling to the camera variables (equal to gtsam.Marginals, tested):

- intrinsics: (12, 12) per camera in INTRINSIC_NAMES order, zero rows/columns for held parameters;
- poses: (6, 6) per image in GTSAM's tangent of world_from_cam, xi = (omega [rad], v [m]) with
  T_wc = T_wc_hat Exp(xi) (right perturbation, rotation first); zero for the fixed image;
- points: (3, 3) per point in world coordinates (m^2); zero for points that are not variables.

These are the covariances for the noise pixel_sigma. The a-posteriori variance factor (Foerstner
and Wrobel 2016, Sect. 4.2.3) estimates the actual noise from the observations' residuals:

    sigma0^2 = 2 F_obs / r,   r = n_rows - tr(H_obs Cov) = n_rows - n_par + tr(H_other Cov_c)

with F_obs the observations' cost (whitened by pixel_sigma), n_rows = 2 x the valid observations,
n_par the number of free variables (cameras and points) and H_other the information of the gauge
and prior factors, so that a prior (or the stiff scale gauge) takes up the share of the
redundancy it determines (`variance_factor`).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from calib.camera.sphere import N_INTRINSICS
from omnisfm.bundle.factor import RoundState
from omnisfm.bundle.graph import Round
from omnisfm.bundle.problem import BundleOptions
from omnisfm.bundle.schur import normal_equations, other_hessian

__all__ = ["JointPointCovariance", "covariances", "variance_factor", "reconstruction_sigma0"]


@dataclass(frozen=True)
class JointPointCovariance:
    """The joint covariance of all points, Cov(X_i, X_j) = delta_ij H_ii^-1 + V_i Cov_c V_j^T
    (module docstring), kept factored: row_of (P,) the row of each point in Hinv / V (-1: not an
    eliminated point), Hinv (Pe, 3, 3), V (3 Pe, D) (dense or scipy sparse), Cov_c (D, D),
    extra_col (P,) the column of a gauge point in Cov_c (-1: none), scale the factor applied
    (sigma0^2 unless the noise is known). `variance(G)` is g^T Cov(X) g for a gradient G (P, 3)."""
    row_of: np.ndarray
    Hinv: np.ndarray
    V: object
    cov_c: np.ndarray
    extra_col: np.ndarray
    scale: float = 1.0

    def variance(self, G: np.ndarray) -> float:
        G = np.asarray(G, float)
        sel = self.row_of >= 0
        ge = np.zeros((len(self.Hinv), 3))
        ge[self.row_of[sel]] = G[sel]
        v = float(np.einsum("pi,pij,pj->", ge, self.Hinv, ge))
        w = np.asarray(self.V.T @ ge.ravel()).ravel() if len(ge) else np.zeros(len(self.cov_c))
        for j in np.flatnonzero(self.extra_col >= 0):
            o = self.extra_col[j]
            w[o:o + 3] += G[j]
        return self.scale * (v + float(w @ self.cov_c @ w))

    def take(self, keep: np.ndarray) -> "JointPointCovariance":
        """The same for the points keep (P,) bool, in their order."""
        return replace(self, row_of=self.row_of[keep], extra_col=self.extra_col[keep])

    def scaled(self, factor: float) -> "JointPointCovariance":
        return replace(self, scale=self.scale * float(factor))


def covariances(rnd: Round, state: RoundState, options: BundleOptions, n_cams: int, n_img: int, P: int):
    """(intrinsics [(12, 12)] * n_cams, poses (n_img, 6, 6), points (P, 3, 3) or None without
    options.point_covariances) at `state`: Cov_c = S^-1, Cov(X_j) = H_jj^-1 + V_j Cov_c V_j^T
    with V_j = H_jj^-1 W_j (module docstring), and tr(H_other Cov_c) (for variance_factor).
    Raises LinAlgError when S is not positive definite."""
    setup = rnd.setup
    cache, cols, layout = setup.cache, setup.cols, setup.layout
    cache.ensure(*state.arrays, with_jacobians=True)
    H_other = other_hessian(rnd.other, rnd.other_values(state), cols)
    ne = normal_equations(cache, cols, H_other)
    S, _, Hinv, V, _ = ne.reduce(0.0)
    D = cols.D
    if D:
        cf = scipy.linalg.cho_factor(S)
        cov_c = scipy.linalg.cho_solve(cf, np.eye(D))
        cov_c = 0.5 * (cov_c + cov_c.T)
    else:
        cov_c = np.zeros((0, 0))
    cov_int = []
    for c in range(n_cams):
        full = np.zeros((N_INTRINSICS, N_INTRINSICS))
        idx = layout.free_index[c]
        if len(idx) and cols.intr_col[c] >= 0:
            o = cols.intr_col[c]
            full[np.ix_(idx, idx)] = cov_c[o:o + len(idx), o:o + len(idx)]
        cov_int.append(full)
    cov_pose = np.zeros((n_img, 6, 6))
    for i in np.flatnonzero(cols.pose_col >= 0):
        o = cols.pose_col[i]
        cov_pose[i] = cov_c[o:o + 6, o:o + 6]
    cov_pt = None
    if options.point_covariances:
        cov_pt = np.zeros((P, 3, 3))
        for j in cols.extra_points:
            o = cols.extra_col[j]
            cov_pt[j] = cov_c[o:o + 3, o:o + 3]
        Pe = ne.Pe
        if Pe:
            out = Hinv.copy()
            chunk = max(1, 2_000_000 // max(3 * D, 1))
            for a in range(0, Pe, chunk):
                b = min(Pe, a + chunk)
                Vb = V[3 * a:3 * b]
                Vb = Vb.toarray() if sp.issparse(Vb) else Vb
                Vb = np.asarray(Vb).reshape(b - a, 3, D)
                U = (Vb.reshape(-1, D) @ cov_c).reshape(b - a, 3, D)
                out[a:b] += np.einsum("pid,pjd->pij", U, Vb)
            cov_pt[cols.elim_points] = out
    tr_other = float(np.sum(H_other[0] * cov_c)) if D else 0.0
    joint = None
    if options.joint_point_covariance:
        row_of = -np.ones(P, int)
        row_of[cols.elim_points] = np.arange(ne.Pe)
        joint = JointPointCovariance(row_of, np.asarray(Hinv), V, cov_c, np.asarray(cols.extra_col).copy())
    return cov_int, cov_pose, cov_pt, tr_other, joint


def variance_factor(rnd: Round, state: RoundState, tr_other: float | None) -> tuple[float, float]:
    """(sigma0, r) at `state` (module docstring). Without covariances (tr_other None) every row of
    the gauge and prior factors is counted as determining one parameter."""
    setup = rnd.setup
    cache, cols = setup.cache, setup.cols
    cache.ensure(*state.arrays, with_jacobians=False)
    n_rows = 2 * int(np.count_nonzero(cache.valid))
    n_par = cols.D + 3 * len(cols.elim_points)
    if tr_other is None:
        tr_other = float(sum(rnd.other.at(k).dim() for k in range(rnd.other.size())))
    r = n_rows - n_par + tr_other
    if not r > 0.5:
        return float("nan"), float(r)
    return float(np.sqrt(2.0 * cache.cost() / r)), float(r)


def reconstruction_sigma0(recon) -> tuple[float, float]:
    """(sigma0 in pixels per coordinate, redundancy r) from the reprojection residuals of a
    reconstruction (omnisfm.io.reconstruction.Reconstruction), intrinsics known:
    sigma0^2 = sum |r_k|^2 / r with r = 2 M - 3 P - (6 n_images - 7) (M valid observations, P
    points, the poses up to a similarity). NaN when r < 1."""
    index = recon.point_index()
    sq, m = 0.0, 0
    for name, im in recon.images.items():
        sel = np.flatnonzero(recon.obs_image == name)
        idx = [index.get(int(t), -1) for t in recon.obs_track[sel]]
        ok = np.array(idx) >= 0 if len(idx) else np.zeros(0, bool)
        if not ok.any():
            continue
        px, valid = recon.cameras[im.camera].project_world(recon.points_in_world[np.array(idx)[ok]],
                                                            im.R_cam_from_world, im.t_cam_from_world)
        d = px[valid] - recon.obs_pixels[sel[ok]][valid]
        sq += float(np.sum(d * d))
        m += int(valid.sum())
    r = 2 * m - 3 * len(recon.track_ids) - max(6 * len(recon.images) - 7, 0)
    if r < 1:
        return float("nan"), float(r)
    return float(np.sqrt(sq / r)), float(r)

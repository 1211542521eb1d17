"""Generic calibration of CENTRAL cameras (Ramalingam and Sturm 2017, Sect. 3).

Input: object points ``points`` (n, V, d): sample (pixel) i seen in view v at the object point
points[i, v], in view v's object frame (metres). The reference frame is view 0's object frame.
Output: ``GenericCalibration`` (calib.generic.result) with the motions R_obj_from_ref[v],
t_obj_from_ref[v] (x_obj_v = R_obj_from_ref[v] x_ref + t_obj_from_ref[v]; view 0 the identity),
the optical centre ``centre`` and one ray per sample (origin = the centre, unit direction) in the
reference frame, and the tensor fits (singular values, null-space dimension, algebraic residual).

In the paper's notation a view's motion maps its points to the reference frame:
Q_ref = R' Q' + t', i.e. R' = R_ref_from_obj = R_obj_from_ref^T and t' = t_ref_from_obj.

Algorithms (each: normalise the data, estimate the tensor linearly by the SVD of the stacked,
column-scaled coefficient matrix, extract the motion, orthonormalise the rotation, then the rays):

- ``calibrate_central_2d``: 2D camera, two views of a 2D object (Sect. 3.1, Table 4: 7 coupled
  variables from det[O, Q, R'Q' + t'Q'_3] = 0). V > 2 views: each view v >= 1 is paired with view 0
  and the centres of the pairs are averaged.
- ``calibrate_central_3d``: 3D camera, two views of a 3D object (Sect. 3.2, Table 5: the first two
  of the four 3x3 minors of [O, Q, R'Q' + t'Q'_4], i.e. rows 2-4 (tensor V) and rows 1, 3, 4 (W),
  12 coefficients each). V > 2: pairs with view 0 as above.
- ``calibrate_central_planar``: 3D camera, V >= 3 views of a planar object Z = 0 (Sect. 3.3, eq. 7:
  the 4x4 matrix [O, Q, Q', Q''] has rank < 3). The minors containing O, Q and Q^(v) say that
  q_0 ~ H_v q_v for a plane homography H_v = G_0^-1 G_v, G_0 = [e1 e2 -O],
  G_v = [r1_v r2_v t_v - O]; H_v is estimated linearly (9 coefficients, two rows per sample), and
  the orthonormality of r1_v, r2_v gives two equations per view LINEAR in (O_1, O_2, |O|^2). The
  derivation is in docs/generic_central_planar.md. The solution is defined up to the mirror
  symmetry in the reference plane (O_3 -> -O_3); ``CentralOptions.centre_side`` chooses it.

Half-rays: the sign of each motion (lambda in Sects. 3.1-3.2, the scale of G_v in 3.3) is chosen
so that the object points of a sample lie on the same side of the centre (a camera ray is a
half-line from the centre), then checked against the tensor.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from calib.optim.blas import single_threaded_blas
from calib.errors import InputError
from calib.generic.result import (DEFAULT_REL_TOL, GenericCalibration, TensorFit,
                                   fit_tensor, point_ray_distances, points_to_ref)
from calib.camera.so3 import project_to_rotation

__all__ = [
    "CentralOptions",
    "calibrate_central_2d",
    "calibrate_central_3d",
    "calibrate_central_planar",
    "central_2d_rows",
    "central_2d_tensor",
    "central_3d_rows",
    "central_3d_tensors",
    "homography_rows",
    "rays_through_centre",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class CentralOptions:
    """rel_tol: relative singular-value threshold for the null-space dimension (fit_tensor).
    normalise: centre each view's points and scale them to unit RMS norm before estimation.
    centre_side: planar algorithm only, +1 to put the centre in the half-space Z > 0 of the
    reference object's frame (the object's Z axis pointing towards the camera), -1 for Z < 0.
    max_rms_distance: if set (metres), a result whose RMS point-ray distance exceeds it is
    returned with ok False (the data do not fit a central camera at that noise level). None: no
    check; the linear algorithms cannot tell noise from a wrong camera model by themselves -- the
    result's rms_distance and the fits' smallest singular values show how well the model fits."""

    rel_tol: float = DEFAULT_REL_TOL
    normalise: bool = True
    centre_side: int = 1
    max_rms_distance: float | None = None


# ----------------------------------------------------------------------------- input checks

def _check_points(points, d: int, min_views: int, where: str) -> np.ndarray:
    P = np.asarray(points, dtype=float)
    if P.ndim != 3 or P.shape[2] != d or P.shape[1] < min_views:
        raise InputError(f"{where}: points must have shape (n, V>={min_views}, {d}), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise InputError(f"{where}: points {P.shape} contain non-finite values")
    return P


def _normalisation(P: np.ndarray, normalise: bool, planar: bool = False):
    """Per-view centroids m (V, d) and one common scale s: x_norm = (x - m_v) / s."""
    V, d = P.shape[1], P.shape[2]
    if not normalise:
        return np.zeros((V, d)), 1.0
    m = P.mean(axis=0)
    if planar:
        m[:, 2] = 0.0
    rms = float(np.sqrt(np.mean(np.sum((P - m) ** 2, axis=2))))
    s = rms / np.sqrt(d - 1 if planar else d) if rms > 0 else 1.0
    return m, s


def _denormalise(R_ref_from_v, t_ref_from_v_n, O_n, m, s, v):
    """Undo x_n = (x - m_v)/s for the motion of view v and the centre (reference frame)."""
    t = s * t_ref_from_v_n + m[0] - R_ref_from_v @ m[v]
    O = s * O_n + m[0]
    return t, O


def rays_through_centre(points_in_ref: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Unit direction (n, d) of the best line through ``centre`` (d,) and each sample's points
    (n, V, d) (least squares on the orthogonal distances: the principal eigenvector of
    sum_v (P_v - O)(P_v - O)^T), oriented towards the points (a half-ray from the centre)."""
    X = np.asarray(points_in_ref, float) - np.asarray(centre, float)[None, None, :]
    S = np.einsum("nvi,nvj->nij", X, X)
    _, vec = np.linalg.eigh(S)
    u = vec[:, :, -1]
    sign = np.where(np.einsum("ni,ni->n", u, X.sum(axis=1)) < 0, -1.0, 1.0)
    return u * sign[:, None]


def _finish(kind, P, R_ref_from_v, t_ref_from_v, centre, fits, options):
    """Build the result from motions in the paper's direction (ref_from_obj)."""
    R_ref_from_v = np.asarray(R_ref_from_v)
    t_ref_from_v = np.asarray(t_ref_from_v)
    R_obj_from_ref = np.transpose(R_ref_from_v, (0, 2, 1))
    t_obj_from_ref = -np.einsum("vij,vj->vi", R_obj_from_ref, t_ref_from_v)
    Pr = points_to_ref(P, R_obj_from_ref, t_obj_from_ref)
    dirs = rays_through_centre(Pr, centre)
    origins = np.tile(centre, (len(P), 1))
    rms = float(np.sqrt(np.mean(point_ray_distances(Pr, origins, dirs) ** 2)))
    if options.max_rms_distance is not None and not rms <= options.max_rms_distance:
        return GenericCalibration.failure(
            f"RMS point-ray distance {rms:.3g} m exceeds max_rms_distance {options.max_rms_distance:.3g} m "
            f"(not a central camera, or more noise)", kind, dim=P.shape[2], fits=tuple(fits))
    return GenericCalibration(ok=True, reason="", kind="central", R_obj_from_ref=R_obj_from_ref,
                              t_obj_from_ref=t_obj_from_ref, origins=origins, directions=dirs,
                              fits=tuple(fits), centre=np.asarray(centre, float), rms_distance=rms)


def _side_fraction(P0, Pv, centre) -> float:
    """Fraction of samples whose two object points lie on the same side of the centre."""
    a = P0 - centre
    b = Pv - centre
    return float(np.mean(np.einsum("ni,ni->n", a, b) > 0))


# ----------------------------------------------------------------------------- 2D (Sect. 3.1)

def central_2d_rows(Q: np.ndarray, Qp: np.ndarray) -> np.ndarray:
    """Coefficient rows C_i of Table 4 (Ramalingam and Sturm 2017), (n, 7), for 2D points Q (n, 2)
    of the reference view and Q' (n, 2) of the other view (homogeneous coordinate 1):
    C = (Q1Q'1 + Q2Q'2, Q1Q'2 - Q2Q'1, Q1, Q2, Q'1, Q'2, 1); sum_i C_i V_i = 0."""
    q1, q2 = Q[:, 0], Q[:, 1]
    p1, p2 = Qp[:, 0], Qp[:, 1]
    one = np.ones_like(q1)
    return np.stack([q1 * p1 + q2 * p2, q1 * p2 - q2 * p1, q1, q2, p1, p2, one], axis=1)


def central_2d_tensor(R_ref_from_v: np.ndarray, t_ref_from_v: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The 7 coupled variables V_i of Table 4 for the motion Q_ref = R' Q' + t' and centre O."""
    R, t, O = np.asarray(R_ref_from_v), np.asarray(t_ref_from_v), np.asarray(centre)
    r11, r21 = R[0, 0], R[1, 0]
    return np.array([r21, r11, t[1] - O[1], O[0] - t[0], -O[0] * r21 + O[1] * r11,
                     -O[0] * r11 - O[1] * r21, -O[0] * t[1] + O[1] * t[0]])


def _extract_2d(Vp: np.ndarray):
    """Motion and centre from V' = lambda V (Sect. 3.1 steps 1-4); both signs of lambda are
    returned as (R, t, O, tensor_misfit) candidates."""
    lam = np.hypot(Vp[0], Vp[1])
    out = []
    for sgn in (1.0, -1.0):
        V = Vp / (sgn * lam)
        c, s = V[1], V[0]
        nrm = np.hypot(c, s)
        c, s = c / nrm, s / nrm
        R = np.array([[c, -s], [s, c]])
        # (V5, V6) = [[-V1, V2], [-V2, -V1]] (O1, O2)
        A = np.array([[-s, c], [-c, -s]])
        O = np.linalg.solve(A, V[4:6])
        t = np.array([O[0] - V[3], V[2] + O[1]])
        misfit = float(np.linalg.norm(central_2d_tensor(R, t, O) - V))
        out.append((R, t, O, misfit))
    return out


@single_threaded_blas
def _unique_fit(rows: np.ndarray, rel_tol: float, fits: list, v: int, what: str, **failure_kw):
    """Fit the tensor of view v (appended to `fits`); with it a failed result when the null space
    is not one-dimensional (the tensor is not determined), else None."""
    fit = fit_tensor(rows, rel_tol)
    fits.append(fit)
    if fit.null_dim > 1:
        return fit, GenericCalibration.failure(
            f"view {v}: {what} is not unique (null space of dimension {fit.null_dim})", "central",
            fits=tuple(fits), **failure_kw)
    return fit, None


def calibrate_central_2d(points: np.ndarray, options: CentralOptions = CentralOptions()) -> GenericCalibration:
    """Central 2D camera from V >= 2 views of a 2D object (Sect. 3.1, Table 4).

    points (n, V, 2) in each view's object frame (metres). For each view v >= 1 the 7 coupled
    variables are estimated from the pair (0, v), needing n >= 6 samples, then
    lambda = +-sqrt(V'_1^2 + V'_2^2), R' = [[V2, -V1], [V1, V2]], O and t' from V3..V6, and the sign
    of lambda kept that makes the object points lie on the same half-ray and best reproduces the
    tensor (V7 included). The centre is the mean of the pairs' centres.
    """
    P = _check_points(points, 2, 2, "calibrate_central_2d")
    n, V, _ = P.shape
    if n < 6:
        return GenericCalibration.failure(f"need at least 6 samples for the 7 coupled variables, got {n}",
                                          "central", dim=2)
    m, s = _normalisation(P, options.normalise)
    Pn = (P - m[None]) / s
    fits, Rs, ts_n, Os_n = [], [np.eye(2)], [np.zeros(2)], []
    for v in range(1, V):
        fit, failed = _unique_fit(central_2d_rows(Pn[:, 0], Pn[:, v]), options.rel_tol, fits, v,
                                  "the central 2D tensor", dim=2)
        if failed:
            return failed
        if np.hypot(fit.coefficients[0], fit.coefficients[1]) < 1e-9:
            return GenericCalibration.failure(f"view {v}: rotation coefficients of the tensor vanish",
                                              "central", dim=2, fits=tuple(fits))
        best = None
        for R, t, O, misfit in _extract_2d(fit.coefficients):
            side = _side_fraction(Pn[:, 0], Pn[:, v] @ R.T + t, O)
            key = (-(side > 0.5), misfit)
            if best is None or key < best[0]:
                best = (key, R, t, O)
        _, R, t, O = best
        Rs.append(R)
        ts_n.append(t)
        Os_n.append(O)
    O_n = np.mean(Os_n, axis=0)
    ts = [np.zeros(2)]
    for v in range(1, V):
        t, _ = _denormalise(Rs[v], ts_n[v], O_n, m, s, v)
        ts.append(t)
    O = s * O_n + m[0]
    return _finish("central", P, np.array(Rs), np.array(ts), O, fits, options)


# ----------------------------------------------------------------------------- 3D (Sect. 3.2)

# Column order of the 12 non-zero coefficients of each tensor (pairs (i, j) of Q_i Q'_j, 1-based).
_V_MONOMIALS = [(2, 1), (2, 2), (2, 3), (2, 4), (3, 1), (3, 2), (3, 3), (3, 4),
                (4, 1), (4, 2), (4, 3), (4, 4)]
_W_MONOMIALS = [(1, 1), (1, 2), (1, 3), (1, 4), (3, 1), (3, 2), (3, 3), (3, 4),
                (4, 1), (4, 2), (4, 3), (4, 4)]


def central_3d_rows(Q: np.ndarray, Qp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coefficient rows (n, 12) of the two tensors V and W of Table 5 (Ramalingam and Sturm 2017)
    for 3D points Q (n, 3) of the reference view and Q' (n, 3) of the other view (Q_4 = Q'_4 = 1).

    V (the minor without row 1) has the monomials Q_iQ'_j, i in (2, 3, 4), j in (1..4) — Table 5's
    V_5..V_16; W (the minor without row 2) has i in (1, 3, 4) — Table 5's W_1..W_4, W_9..W_16.
    """
    Qh = np.concatenate([Q, np.ones((len(Q), 1))], axis=1)
    Qph = np.concatenate([Qp, np.ones((len(Qp), 1))], axis=1)
    AV = np.stack([Qh[:, i - 1] * Qph[:, j - 1] for i, j in _V_MONOMIALS], axis=1)
    AW = np.stack([Qh[:, i - 1] * Qph[:, j - 1] for i, j in _W_MONOMIALS], axis=1)
    return AV, AW


def central_3d_tensors(R_ref_from_v, t_ref_from_v, centre) -> tuple[np.ndarray, np.ndarray]:
    """The 12 + 12 coupled variables of Table 5, in the column order of central_3d_rows:
    V = (R'_3j, -O3 + t'3, -R'_2j, O2 - t'2, -O2 R'_3j + O3 R'_2j, -O2 t'3 + O3 t'2),
    W = (R'_3j, -O3 + t'3, -R'_1j, O1 - t'1, -O1 R'_3j + O3 R'_1j, -O1 t'3 + O3 t'1), j = 1..3."""
    R, t, O = (np.asarray(a, float) for a in (R_ref_from_v, t_ref_from_v, centre))
    Vt = np.concatenate([R[2], [t[2] - O[2]], -R[1], [O[1] - t[1]],
                         -O[1] * R[2] + O[2] * R[1], [-O[1] * t[2] + O[2] * t[1]]])
    Wt = np.concatenate([R[2], [t[2] - O[2]], -R[0], [O[0] - t[0]],
                         -O[0] * R[2] + O[2] * R[0], [-O[0] * t[2] + O[2] * t[0]]])
    return Vt, Wt


def _extract_3d(Vp: np.ndarray, Wp: np.ndarray):
    """Motion and centre from V' = lambda V, W' = lambda' W (Sect. 3.2).

    Scale: |R'_3.|^2 + |R'_2.|^2 = 2 fixes |lambda| for V; W is scaled to agree with V on the shared
    R'_3. (least squares), then R' = [-W_(9..11); -V_(9..11); V_(5..7)] (Table 5 numbering), the
    shared row averaged; the sign is flipped if det < 0; R' is orthonormalised. O and t' by linear
    least squares from the ten equations linear in them (V8, V12, V13-15, W4, W12, W13-15)."""
    V = Vp / np.sqrt((Vp[0:3] @ Vp[0:3] + Vp[4:7] @ Vp[4:7]) / 2.0)
    mu = float(Wp[0:3] @ V[0:3]) / float(Wp[0:3] @ Wp[0:3])
    W = mu * Wp
    row3 = 0.5 * (V[0:3] + W[0:3])
    M = np.stack([-W[4:7], -V[4:7], row3])
    if np.linalg.det(M) < 0:
        V, W, M = -V, -W, -M
    R = project_to_rotation(M)
    # unknowns x = (O1, O2, O3, t1, t2, t3)
    A = np.zeros((10, 6))
    b = np.zeros(10)
    A[0, [2, 5]] = [-1, 1]; b[0] = V[3]          # V8  = -O3 + t3
    A[1, [1, 4]] = [1, -1]; b[1] = V[7]          # V12 = O2 - t2
    for j in range(3):                           # V13..15 = -O2 R3j + O3 R2j
        A[2 + j, 1] = -R[2, j]; A[2 + j, 2] = R[1, j]; b[2 + j] = V[8 + j]
    A[5, [2, 5]] = [-1, 1]; b[5] = W[3]          # W4  = -O3 + t3
    A[6, [0, 3]] = [1, -1]; b[6] = W[7]          # W12 = O1 - t1
    for j in range(3):                           # W13..15 = -O1 R3j + O3 R1j
        A[7 + j, 0] = -R[2, j]; A[7 + j, 2] = R[0, j]; b[7 + j] = W[8 + j]
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    O, t = x[:3], x[3:]
    Vm, Wm = central_3d_tensors(R, t, O)
    misfit = float(np.linalg.norm(Vm - V) + np.linalg.norm(Wm - W))
    return R, t, O, misfit


@single_threaded_blas
def calibrate_central_3d(points: np.ndarray, options: CentralOptions = CentralOptions()) -> GenericCalibration:
    """Central 3D camera from V >= 2 views of a 3D object (Sect. 3.2, Table 5, the first two
    constraints). points (n, V, 3), metres, in each view's object frame; n >= 11 samples.

    For each view v >= 1 the tensors V and W (12 coefficients each) are estimated separately from
    the pair (0, v); their null spaces must be one-dimensional. The motion and the centre follow
    from _extract_3d; with V > 2 the centre is the mean of the pairs' centres.
    """
    P = _check_points(points, 3, 2, "calibrate_central_3d")
    n, V, _ = P.shape
    if n < 11:
        return GenericCalibration.failure(f"need at least 11 samples for the 12 coupled variables, got {n}",
                                          "central")
    m, s = _normalisation(P, options.normalise)
    Pn = (P - m[None]) / s
    fits, Rs, ts_n, Os_n = [], [np.eye(3)], [np.zeros(3)], []
    for v in range(1, V):
        AV, AW = central_3d_rows(Pn[:, 0], Pn[:, v])
        fV = fit_tensor(AV, options.rel_tol)
        fW = fit_tensor(AW, options.rel_tol)
        fits += [fV, fW]
        if fV.null_dim > 1 or fW.null_dim > 1:
            return GenericCalibration.failure(
                f"view {v}: the central 3D tensors are not unique (null spaces of dimension "
                f"{fV.null_dim} and {fW.null_dim})", "central", fits=tuple(fits))
        Vp, Wp = fV.coefficients, fW.coefficients
        if (Vp[0:3] @ Vp[0:3] + Vp[4:7] @ Vp[4:7]) < 1e-12 or Wp[0:3] @ Wp[0:3] < 1e-12:
            return GenericCalibration.failure(f"view {v}: rotation coefficients of the tensors vanish",
                                              "central", fits=tuple(fits))
        R, t, O, misfit = _extract_3d(Vp, Wp)
        side = _side_fraction(Pn[:, 0], Pn[:, v] @ R.T + t, O)
        if side < 0.5:
            log.info("central 3D, view %d: only %.0f %% of the samples on one half-ray", v, 100 * side)
        Rs.append(R)
        ts_n.append(t)
        Os_n.append(O)
    O_n = np.mean(Os_n, axis=0)
    ts = [np.zeros(3)] + [_denormalise(Rs[v], ts_n[v], O_n, m, s, v)[0] for v in range(1, V)]
    O = s * O_n + m[0]
    return _finish("central", P, np.array(Rs), np.array(ts), O, fits, options)


# ----------------------------------------------------------------------------- planar (Sect. 3.3)

def homography_rows(q_ref: np.ndarray, q_v: np.ndarray) -> np.ndarray:
    """DLT rows (2n, 9) for q_ref ~ H q_v (row-major h = H.ravel()), plane points (n, 2) with
    homogeneous coordinate 1: the first two components of q_ref x (H q_v) = 0, which are the minors
    of eq. 7's matrix [O, Q, Q^(v)] that contain the centre (docs/generic_central_planar.md)."""
    n = len(q_ref)
    x, y = q_ref[:, 0], q_ref[:, 1]
    qh = np.concatenate([q_v, np.ones((n, 1))], axis=1)
    A = np.zeros((2 * n, 9))
    # row 1: y (h3 . q) - (h2 . q) = 0 ; row 2: (h1 . q) - x (h3 . q) = 0
    A[0::2, 3:6] = -qh
    A[0::2, 6:9] = y[:, None] * qh
    A[1::2, 0:3] = qh
    A[1::2, 6:9] = -x[:, None] * qh
    return A


def _centre_rows(H: np.ndarray) -> np.ndarray:
    """Two rows (2, 4) of the homogeneous linear system in (O1, O2, w = |O|^2, 1): with
    g_j = (H_1j - O1 H_3j, H_2j - O2 H_3j, -O3 H_3j), g_1 . g_2 = 0 and |g_1|^2 - |g_2|^2 = 0."""
    def gg(j, k):
        return np.array([-(H[0, j] * H[2, k] + H[2, j] * H[0, k]),
                         -(H[1, j] * H[2, k] + H[2, j] * H[1, k]),
                         H[2, j] * H[2, k],
                         H[0, j] * H[0, k] + H[1, j] * H[1, k]])
    return np.stack([gg(0, 1), gg(0, 0) - gg(1, 1)])


@single_threaded_blas
def calibrate_central_planar(points: np.ndarray, options: CentralOptions = CentralOptions()) -> GenericCalibration:
    """Central 3D camera from V >= 3 views of a planar object (Sect. 3.3, eq. 7; derivation in
    docs/generic_central_planar.md). points (n, V, 3) with column 2 (Z) zero, metres; n >= 4.

    1. For each view v >= 1, the homography q_0 ~ H_v q_v by DLT (homography_rows, fit_tensor).
    2. The centre: two equations per view, linear in (O1, O2, |O|^2) (_centre_rows), solved in least
       squares over the V - 1 views (needs V >= 3); O3 = centre_side * sqrt(|O|^2 - O1^2 - O2^2).
    3. Each motion: [r1 r2 t_v - O] = s_v [e1 e2 -O] H_v, |s_v| from |r1| = |r2| = 1, its sign from
       the half-ray condition; r3 = r1 x r2; R orthonormalised.
    4. The rays through O.
    """
    P = _check_points(points, 3, 3, "calibrate_central_planar")
    n, V, _ = P.shape
    scale = max(1.0, float(np.abs(P).max()))
    if np.any(np.abs(P[:, :, 2]) > 1e-9 * scale):
        raise InputError(f"calibrate_central_planar: planar object points (n, V, 3) = {P.shape} must "
                         f"have Z = 0, max |Z| = {np.abs(P[:, :, 2]).max():.3g}")
    if n < 4:
        return GenericCalibration.failure(f"need at least 4 samples for the plane homographies, got {n}",
                                          "central")
    m, s = _normalisation(P, options.normalise, planar=True)
    Pn = (P - m[None]) / s
    q = Pn[:, :, :2]
    fits, Hs = [], []
    for v in range(1, V):
        fit, failed = _unique_fit(homography_rows(q[:, 0], q[:, v]), options.rel_tol, fits, v,
                                  "the plane homography")
        if failed:
            return failed
        H = fit.coefficients.reshape(3, 3)
        if abs(np.linalg.det(H)) < 1e-12 * np.linalg.norm(H) ** 3:
            return GenericCalibration.failure(f"view {v}: the plane homography is singular", "central",
                                              fits=tuple(fits))
        Hs.append(H / np.cbrt(np.linalg.det(H)))
    A = np.concatenate([_centre_rows(H) for H in Hs])
    M, b = A[:, :3], -A[:, 3]
    sv = np.linalg.svd(M, compute_uv=False)
    if sv[-1] <= 1e-9 * sv[0]:
        return GenericCalibration.failure(
            "the centre is not determined by the homographies (degenerate poses, e.g. parallel planes)",
            "central", fits=tuple(fits))
    (O1, O2, w), *_ = np.linalg.lstsq(M, b, rcond=None)
    O3sq = w - O1 * O1 - O2 * O2
    if not O3sq > 0:
        return GenericCalibration.failure(
            f"no real centre: |O|^2 - O1^2 - O2^2 = {O3sq:.3g} <= 0 (noise or not a central camera)",
            "central", fits=tuple(fits))
    side = 1.0 if options.centre_side >= 0 else -1.0
    O_n = np.array([O1, O2, side * np.sqrt(O3sq)])
    G0 = np.array([[1.0, 0, -O_n[0]], [0, 1.0, -O_n[1]], [0, 0, -O_n[2]]])
    Rs, ts = [np.eye(3)], [np.zeros(3)]
    X0 = np.concatenate([q[:, 0], np.zeros((n, 1))], axis=1)
    for v, H in enumerate(Hs, start=1):
        G = G0 @ H
        sc = 1.0 / np.sqrt(0.5 * (G[:, 0] @ G[:, 0] + G[:, 1] @ G[:, 1]))
        Xv_dir = np.concatenate([q[:, v], np.ones((n, 1))], axis=1) @ G.T  # X_v - O up to s_v
        if np.mean(np.einsum("ni,ni->n", Xv_dir, X0 - O_n) > 0) < 0.5:
            sc = -sc
        G = sc * G
        R = project_to_rotation(np.stack([G[:, 0], G[:, 1], np.cross(G[:, 0], G[:, 1])], axis=1))
        t_n = G[:, 2] + O_n
        Rs.append(R)
        ts.append(_denormalise(R, t_n, O_n, m, s, v)[0])
    O = s * O_n + m[0]
    return _finish("central", P, np.array(Rs), np.array(ts), O, fits, options)

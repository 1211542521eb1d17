"""The generic catadioptric projection matrix P_cata and its lifted DLT (Puig et al. 2011, Sect. 3).

P_cata (6 x 10) maps the lifted target point lift(Q) (Q = (X, Y, Z, 1)) to v_sym of the dual
conic of the two image points q+ q-^T + q- q+^T (eqs. 9-13):

    P_cata = K_hat X_xi R_hat (I_6  T_6x4) = lift(K) X_xi lift([R | t])

where (I_6 T_6x4) is exactly the lifting of [I | -C] with C the camera centre in target
coordinates, so R_hat (I T) = lift([R | -R C]) = lift([R | t]) with x_cam = R X + t (docs/conventions.md).

Estimation (eqs. 14-15): each correspondence gives lift([q]_x) P_cata lift(Q) = 0, six equations
of rank 3 in the 60 entries; >= 20 points on >= 3 planes (no quadric through all of them) are
needed. Normalisation: 3D points are centred on their centroid and scaled to RMS distance sqrt(3),
image points centred on their centroid and scaled to RMS distance sqrt(2) (Hartley's choice, done
before lifting); the estimate is mapped back with the lifted normalisations,
P = lift(N2)^-1 P_n lift(N3).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from calib.errors import DegenerateTargetError

from calib.dlt import lifted
from calib.camera import so3
from calib.camera.sphere import SphereCamera, check_points

log = logging.getLogger(__name__)

MIN_POINTS = 20


def X_xi(xi: float) -> np.ndarray:
    """X_xi of eq. (11), (6, 6); singular at xi = 1."""
    X = np.eye(6)
    X[5] = [-xi * xi, 0, -xi * xi, 0, 0, 1 - xi * xi]
    return X


def compose_pcata(camera: SphereCamera, R_cam_from_world: np.ndarray, t_cam_from_world: np.ndarray) -> np.ndarray:
    """P_cata = lift(K) X_xi lift([R | t]) of eq. (13), (6, 10); K = A_p R_p (tilt included),
    distortion is not representable and ignored."""
    from calib.camera.sphere import tilt_matrix

    K = camera.K @ tilt_matrix(camera.tilt_x, camera.tilt_y)
    Rt = np.hstack([np.asarray(R_cam_from_world, float), np.asarray(t_cam_from_world, float).reshape(3, 1)])
    return lifted.lift_matrix(K) @ X_xi(camera.xi) @ lifted.lift_matrix(Rt)


def _similarity_normaliser(points: np.ndarray) -> np.ndarray:
    """(d+1, d+1) matrix moving the centroid to 0 and the RMS distance to sqrt(d)."""
    d = points.shape[1]
    c = points.mean(axis=0)
    rms = np.sqrt(np.mean(np.sum((points - c) ** 2, axis=1)))
    s = np.sqrt(d) / rms if rms > 0 else 1.0
    N = np.eye(d + 1)
    N[:d, :d] *= s
    N[:d, d] = -s * c
    return N


def check_target_geometry(points_in_target: np.ndarray, rel_tol: float = 1e-7) -> None:
    """Refuse targets whose lifted points (N x 10) have a numerical null vector (Sect. 4.1).

    Such points lie on one quadric (a single plane, two planes, a sphere, ...), which leaves P_cata
    undetermined. Raises DegenerateTargetError with a message that names the case.
    """
    X = check_points(points_in_target, 3, "points_in_target")
    Xn = np.hstack([X, np.ones((len(X), 1))]) @ _similarity_normaliser(X).T
    sv = np.linalg.svd(lifted.lift(Xn), compute_uv=False)
    if len(sv) < 10 or sv[-1] <= rel_tol * sv[0]:
        sv4 = np.linalg.svd(Xn, compute_uv=False)
        if len(sv4) < 4 or sv4[-1] <= 1e-9 * sv4[0]:
            what = "all target points lie on one plane"
        else:
            what = ("the target points lie on one quadric (for example two planes); "
                    "points on at least three planes are needed")
        raise DegenerateTargetError(f"degenerate target: {what} (Puig et al. 2011, Sect. 4.1), so the lifted DLT cannot be solved")


@dataclass(frozen=True)
class DLTResult:
    P_cata: np.ndarray  # (6, 10), unit Frobenius norm, in the original (unnormalised) coordinates
    singular_values: np.ndarray  # of the normalised 6N x 60 system, ascending


def estimate_pcata(points_in_target: np.ndarray, pixels: np.ndarray) -> DLTResult:
    """Linear estimate of P_cata from N >= 20 correspondences (eqs. 14-15), with normalisation.

    points_in_target (N, 3) in metres, pixels (N, 2). Raises ValueError for too few points and
    DegenerateTargetError for targets on one quadric.
    """
    X = check_points(points_in_target, 3, "points_in_target")
    uv = check_points(pixels, 2, "pixels")
    if len(X) != len(uv):
        raise ValueError(f"points_in_target {X.shape} and pixels {uv.shape} differ in length")
    if len(X) < MIN_POINTS:
        raise ValueError(f"the lifted DLT needs at least {MIN_POINTS} correspondences, got {len(X)}")
    check_target_geometry(X)
    N3 = _similarity_normaliser(X)
    N2 = _similarity_normaliser(uv)
    Qn = np.hstack([X, np.ones((len(X), 1))]) @ N3.T
    qn = np.hstack([uv, np.ones((len(uv), 1))]) @ N2.T
    Qhat = lifted.lift(Qn)  # (N, 10)
    L = lifted.lifted_skew(qn)  # (N, 6, 6)
    # Rows (Qhat^T kron L) vec(P) with vec stacking columns: entry [j, k*6 + r] = Qhat_k L_jr.
    # Their normal matrix is sum_n (Qhat Qhat^T) kron (L^T L), formed without building A:
    # entry [(k, r), (l, s)] = sum_n Qhat_nk Qhat_nl (L^T L)_nrs. After normalisation it is well
    # conditioned, and its eigenvectors are the right singular vectors of A.
    n = len(X)
    QQ = (Qhat[:, :, None] * Qhat[:, None, :]).reshape(n, 100)
    LL = np.einsum("njr,njs->nrs", L, L).reshape(n, 36)
    AtA = (QQ.T @ LL).reshape(10, 10, 6, 6).transpose(0, 2, 1, 3).reshape(60, 60)
    evals, evecs = np.linalg.eigh(AtA)
    sv = np.sqrt(np.clip(evals[::-1], 0, None))
    Pn = evecs[:, 0].reshape(10, 6).T
    P = np.linalg.solve(lifted.lift_matrix(N2), Pn @ lifted.lift_matrix(N3))
    P /= np.linalg.norm(P)
    return DLTResult(P, sv[::-1])


@dataclass(frozen=True)
class Decomposition:
    camera: SphereCamera
    R_cam_from_world: np.ndarray
    t_cam_from_world: np.ndarray


def _sym4(row: np.ndarray) -> np.ndarray:
    """Symmetric 4x4 H with row = the lifted-matrix row of (a b^T + b a^T) / 2: off-diagonal
    entries of the row carry 2 H_kl, diagonal ones H_kk."""
    H = lifted.unv_sym(row, 4)
    off = ~np.eye(4, dtype=bool)
    H[off] *= 0.5
    return H


def _solve_partner(H: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Least-squares a with (a b^T + b a^T) / 2 = H (4x4), given b (4,)."""
    # Unknown a enters linearly: (a b^T + b a^T)_kl / 2 = (a_k b_l + b_k a_l) / 2.
    A = np.zeros((16, 4))
    for k in range(4):
        for l in range(4):
            A[4 * k + l, k] += 0.5 * b[l]
            A[4 * k + l, l] += 0.5 * b[k]
    return np.linalg.lstsq(A, H.reshape(16), rcond=None)[0]


def decompose_pcata(P_cata: np.ndarray, width: int, height: int) -> Decomposition:
    """Intrinsics (xi, fx, fy, cx, cy) in closed form and the pose from P_cata (Sect. 3.2).

    Intrinsics from M = P_s D^-1 P_s^T ~ K_hat X_xi D^-1 X_xi^T K_hat^T (eq. 17) with the corrected
    entries of docs/conventions.md (w = 2 xi^4 + (1 - xi^2)^2):
        M16 = lam (cx^2 w - fx^2 xi^2), M44 = lam (fx^2/2 + cx^2 w), M46 = lam cx w,
        M56 = lam cy w, M55 = lam (fy^2/2 + cy^2 w), M36 = lam (cy^2 w - fy^2 xi^2), M66 = lam w,
    cx = M46/M66, cy = M56/M66, xi^2 = (M16/M66 - cx^2) / (-2 (M44/M66 - cx^2)) (averaged with the
    same from M36, M55), fx^2 = 2 w (M44/M66 - cx^2), fy^2 = 2 w (M55/M66 - cy^2).

    Extrinsics: instead of inverting K_hat X_xi (singular at xi = 1, eq. 18) and extracting Euler
    angles entry by entry, we use that the first five rows of X_xi are the identity: the first five
    rows of lift(K)^-1 P_cata are lam * rows (00, 10, 11, 20, 21) of lift([R | t]), each the v_sym of
    (a_i a_j^T + a_j a_i^T) / 2 for rows a_i of [R | t]. a_0 comes from the rank-one H_00, a_1 and
    a_2 linearly from H_10, H_20 and H_21; the global sign is fixed by det(R) = +1 and R is the
    nearest rotation. This works for every xi in [0, 1], xi = 1 included, whatever the sign of
    P_cata.
    """
    P = np.asarray(P_cata, dtype=float)
    if P.shape != (6, 10):
        raise ValueError(f"P_cata must be (6, 10), got {P.shape}")
    Ps = P[:, :6]
    M = Ps @ np.linalg.inv(lifted.D_matrix(3)) @ Ps.T
    M = M / M[5, 5]
    cx, cy = M[3, 5], M[4, 5]
    ax, ay = M[3, 3] - cx * cx, M[4, 4] - cy * cy
    if not (np.isfinite(ax) and np.isfinite(ay) and ax > 0 and ay > 0):  # f^2 / (2 w) for a valid P_cata
        raise ValueError(f"P_cata does not decompose (M44 - cx^2 = {ax:.3g} and M55 - cy^2 = {ay:.3g} must be "
                         "positive): a view too noisy or too degenerate for the linear method")
    xi2_x = (M[0, 5] - cx * cx) / (-2 * ax)
    xi2_y = (M[2, 5] - cy * cy) / (-2 * ay)
    xi = float(np.sqrt(np.clip(0.5 * (xi2_x + xi2_y), 0.0, None)))
    w = 2 * xi**4 + (1 - xi * xi) ** 2
    fx = float(np.sqrt(max(2 * w * ax, 1e-12)))
    fy = float(np.sqrt(max(2 * w * ay, 1e-12)))
    camera = SphereCamera(width=width, height=height, xi=xi, fx=fx, fy=fy, cx=float(cx), cy=float(cy))

    T = np.linalg.solve(lifted.lift_matrix(camera.K), P)  # lam * X_xi lift([R|t])
    H00, H10, H11, H20, H21 = (_sym4(T[i]) for i in range(5))
    evals, evecs = np.linalg.eigh(H00)
    k = int(np.argmax(np.abs(evals)))
    sign = np.sign(evals[k])
    H00, H10, H11, H20, H21 = (sign * H for H in (H00, H10, H11, H20, H21))
    a0 = np.sqrt(abs(evals[k])) * evecs[:, k]
    a1 = _solve_partner(H10, a0)
    # a2 from H20 (partner a0) and H21 (partner a1) jointly.
    A = np.zeros((32, 4))
    rhs = np.concatenate([H20.reshape(16), H21.reshape(16)])
    for blk, b in enumerate((a0, a1)):
        for r in range(4):
            for c in range(4):
                A[16 * blk + 4 * r + c, r] += 0.5 * b[c]
                A[16 * blk + 4 * r + c, c] += 0.5 * b[r]
    a2 = np.linalg.lstsq(A, rhs, rcond=None)[0]
    B = np.vstack([a0, a1, a2])
    if np.linalg.det(B[:, :3]) < 0:
        B = -B
    sv = np.linalg.svd(B[:, :3], compute_uv=False)
    R = so3.project_to_rotation(B[:, :3])
    t = B[:, 3] / sv.mean()
    return Decomposition(camera, R, t)

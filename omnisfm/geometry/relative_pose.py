"""Two-view relative pose from unit bearing vectors (rays).

Everything in this module works on unit bearing vectors of a *central*
camera, so rays may point anywhere on the sphere (``z < 0`` is perfectly
valid for omnidirectional cameras).  Nothing here uses ``x/z`` normalised
coordinates or ``z > 0`` as a chirality test; chirality is decided along the
rays by requiring positive depths of the triangulated point.

Conventions
-----------
``x_cam2 = R_cam2_from_cam1 @ x_cam1 + t_cam2_from_cam1`` and the essential
matrix is ``E = [t_cam2_from_cam1]_x @ R_cam2_from_cam1`` so that, for a
correct match, ``rays_in_cam2[i] @ E @ rays_in_cam1[i] == 0``.
The translation is only known up to scale and is returned with unit norm.

Angular epipolar error
----------------------
For a match (r1, r2) the epipolar plane of r1 seen in camera 2 has normal
``n2 = E r1``; the angle between r2 and that plane is
``asin(|r2 . n2| / |n2|)``.  Symmetrically ``n1 = E^T r2`` in camera 1.
The per-match error reported in ``residuals_deg`` is the larger of the two
angles, in degrees.

Estimation
----------
:func:`estimate_relative_pose`: adaptive RANSAC (:mod:`omnisfm.geometry.ransac`)
over the five-point solver (Nister 2004; Stewenius, Engels and Nister 2006)
or the linear eight-point solver (Longuet-Higgins 1981) on rays, then
refinement of the Sampson error (Sampson 1982) of the epipolar constraint
(:func:`angular_sampson_errors`), optionally weighted by the rays'
covariances, until the inlier set is stable.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from omnisfm.geometry.checks import paired_rows
from omnisfm.geometry.ransac import RansacOptions, RobustEstimate, nan_array, ransac, refine_until_stable

logger = logging.getLogger(__name__)

# Cauchy loss scale of the covariance-weighted refinement, in noise sigmas: about 95 % asymptotic
# efficiency on Gaussian inliers (Holland and Welsch 1977) while outliers that pass the (angular)
# inlier test weigh little.
ROBUST_SCALE_SIGMA = 2.4

__all__ = [
    "RelativePoseOptions",
    "RelativePoseResult",
    "essential_eight_point",
    "essential_five_point",
    "essential_from_pose",
    "decompose_essential",
    "epipolar_angular_errors",
    "angular_sampson_errors",
    "estimate_relative_pose",
    "rotation_only_fit",
]


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]_x`` of a 3-vector, so ``[v]_x a = v x a``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _check_rays(rays1: np.ndarray, rays2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return paired_rows(rays1, rays2, "rays1", "rays2")


def _normalize_rows(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def essential_from_pose(R_cam2_from_cam1: np.ndarray, t_cam2_from_cam1: np.ndarray) -> np.ndarray:
    """Essential matrix ``E = [t]_x R`` (3, 3) for ``x2 = R x1 + t``."""
    R = np.asarray(R_cam2_from_cam1, dtype=float)
    t = np.asarray(t_cam2_from_cam1, dtype=float).reshape(3)
    if R.shape != (3, 3):
        raise ValueError(f"R_cam2_from_cam1 must have shape (3, 3); got {R.shape}")
    return _skew(t) @ R


def _project_to_essential(F: np.ndarray) -> np.ndarray:
    """Closest essential matrix (Frobenius), singular values (1, 1, 0)."""
    U, _, Vt = np.linalg.svd(F)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt


def epipolar_angular_errors(E: np.ndarray, rays1: np.ndarray, rays2: np.ndarray) -> np.ndarray:
    """Angular distance (radians) of each ray to its partner's epipolar plane.

    Returns an (N, 2) array: column 0 is ``asin(|r1 . E^T r2| / |E^T r2|)``
    (error in camera 1), column 1 is ``asin(|r2 . E r1| / |E r1|)`` (error in
    camera 2).  ``rays1`` / ``rays2`` are (N, 3) unit rays in cam1 / cam2.
    """
    n2 = rays1 @ E.T  # E r1, (N, 3), normal of epipolar plane in cam2
    n1 = rays2 @ E  # E^T r2, (N, 3), normal of epipolar plane in cam1
    alg = np.einsum("ij,ij->i", rays2, n2)  # r2^T E r1
    with np.errstate(invalid="ignore", divide="ignore"):
        s1 = np.abs(alg) / np.linalg.norm(n1, axis=1)
        s2 = np.abs(alg) / np.linalg.norm(n2, axis=1)
    # a ray coinciding with an epipole has an undefined plane: error 0 is
    # the honest value (the constraint is satisfied by every plane).
    s1 = np.where(np.isfinite(s1), s1, 0.0)
    s2 = np.where(np.isfinite(s2), s2, 0.0)
    return np.arcsin(np.clip(np.stack([s1, s2], axis=1), 0.0, 1.0))


def angular_sampson_errors(E: np.ndarray, rays1: np.ndarray, rays2: np.ndarray,
                           cov1: np.ndarray | None = None, cov2: np.ndarray | None = None) -> np.ndarray:
    """Signed Sampson error (N,) of the epipolar constraint on bearing vectors.

    ``e = r2^T E r1`` divided by its first-order standard deviation
    ``sqrt(n1^T S1 n1 + n2^T S2 n2)`` with ``n1 = E^T r2``, ``n2 = E r1`` and
    ``Sk`` the covariance of ray k:
      * without covariances ``Sk = Pk = I - rk rk^T`` (isotropic unit angular
        noise): the error is in radians, to first order the smallest total
        angle ``sqrt(d1^2 + d2^2)`` by which both rays must turn to satisfy
        the constraint;
      * with ``cov1``, ``cov2`` (N, 3, 3), e.g. from
        :func:`calib.camera.rays.ray_covariances`, it is in units of the noise,
        the first-order maximum-likelihood residual for that (pixel) noise.
    """
    n2 = rays1 @ E.T  # E r1
    n1 = rays2 @ E  # E^T r2
    alg = np.einsum("ij,ij->i", rays2, n2)
    if cov1 is None or cov2 is None:
        g1 = n1 - np.einsum("ij,ij->i", n1, rays1)[:, None] * rays1
        g2 = n2 - np.einsum("ij,ij->i", n2, rays2)[:, None] * rays2
        var = np.einsum("ij,ij->i", g1, g1) + np.einsum("ij,ij->i", g2, g2)
    else:
        var = np.einsum("ni,nij,nj->n", n1, cov1, n1) + np.einsum("ni,nij,nj->n", n2, cov2, n2)
    return alg / np.sqrt(np.maximum(var, 1e-24))


# ---------------------------------------------------------------------------
# linear eight-point
# ---------------------------------------------------------------------------


def essential_eight_point(
    rays1: np.ndarray, rays2: np.ndarray, weights: np.ndarray | None = None
) -> np.ndarray:
    """Linear eight-point essential matrix from bearing vectors.

    Solves ``rays2[i]^T E rays1[i] = 0`` in the least-squares sense (each row
    optionally weighted by ``weights[i]``), then projects onto the essential
    manifold (singular values (1, 1, 0)).  Unit bearing vectors already have
    entries of order one, so no further Hartley normalisation is needed.

    Parameters
    ----------
    rays1, rays2 : (N, 3) unit rays in cam1 and cam2, N >= 8.
    weights : optional (N,) non-negative weights.

    Returns
    -------
    E : (3, 3) with ``E = [t]_x R`` up to sign/scale, R = R_cam2_from_cam1.

    Raises
    ------
    ValueError on bad shapes or fewer than 8 matches.
    """
    rays1, rays2 = _check_rays(rays1, rays2)
    if rays1.shape[0] < 8:
        raise ValueError(f"eight-point needs at least 8 matches; got rays of shape {rays1.shape}")
    r1 = _normalize_rows(rays1)
    r2 = _normalize_rows(rays2)
    A = np.einsum("ni,nj->nij", r2, r1).reshape(-1, 9)
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        if w.shape != (rays1.shape[0],):
            raise ValueError(f"weights must have shape ({rays1.shape[0]},); got {w.shape}")
        A = A * w[:, None]
    _, _, Vt = np.linalg.svd(A, full_matrices=True)
    F = Vt[-1].reshape(3, 3)
    return _project_to_essential(F)


# ---------------------------------------------------------------------------
# minimal five-point solver (Groebner basis / action matrix, Stewenius et al. 2006)
# ---------------------------------------------------------------------------

# Monomials in (x, y, z) of degree <= 3.  The 10 cubic monomials come first,
# then the 10 monomials of degree <= 2, which form the standard basis of the
# quotient ring (the system has 10 solutions in general).
_CUBIC = [(3, 0, 0), (2, 1, 0), (2, 0, 1), (1, 2, 0), (1, 1, 1), (1, 0, 2),
          (0, 3, 0), (0, 2, 1), (0, 1, 2), (0, 0, 3)]
_BASIS = [(2, 0, 0), (1, 1, 0), (1, 0, 1), (0, 2, 0), (0, 1, 1), (0, 0, 2),
          (1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)]
_MONOMIALS = _CUBIC + _BASIS
_MONO_INDEX = {m: i for i, m in enumerate(_MONOMIALS)}


def _build_triple_map() -> np.ndarray:
    """(64, 20) 0/1 matrix: product v_a v_b v_c of v=(x,y,z,1) -> monomial."""
    P = np.zeros((64, 20))
    for a in range(4):
        for b in range(4):
            for c in range(4):
                e = [0, 0, 0]
                for k in (a, b, c):
                    if k < 3:
                        e[k] += 1
                P[a * 16 + b * 4 + c, _MONO_INDEX[tuple(e)]] = 1.0
    return P


_TRIPLE_MAP = _build_triple_map()
_LEVI_CIVITA = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _LEVI_CIVITA[_i, _j, _k] = 1.0
    _LEVI_CIVITA[_i, _k, _j] = -1.0

# Multiplication by x maps basis monomial b_i to x*b_i; for the first six
# basis monomials the product is cubic (reduced through the Groebner basis),
# for the last four it is again a basis monomial.
_X_TIMES_BASIS = [_MONO_INDEX[(m[0] + 1, m[1], m[2])] for m in _BASIS]


def essential_five_point(rays1: np.ndarray, rays2: np.ndarray) -> list[np.ndarray]:
    """Minimal five-point essential matrix solver on bearing vectors.

    Formulation of Nister 2004 and Stewenius, Engels and Nister 2006: E lies
    in the 4-dimensional null space of
    the epipolar constraints ``rays2[i]^T E rays1[i] = 0``,
    ``E = x X + y Y + z Z + W``.  The ten cubic constraints
    ``det(E) = 0`` and ``2 E E^T E - trace(E E^T) E = 0`` are reduced by
    Gauss-Jordan elimination of the 10x20 coefficient matrix (cubic monomials
    first, grevlex-like order); the action matrix of multiplication by ``x``
    on the quotient basis ``{x^2, xy, xz, y^2, yz, z^2, x, y, z, 1}`` is then
    10x10 and its real eigenvectors give the solutions.

    Parameters
    ----------
    rays1, rays2 : (N, 3) rays in cam1 / cam2 with N >= 5 (N > 5 uses the
        least-squares null space).

    Returns
    -------
    list of up to 10 essential matrices (3, 3), each with unit Frobenius norm.
    Returns an empty list for degenerate samples.
    """
    rays1, rays2 = _check_rays(rays1, rays2)
    if rays1.shape[0] < 5:
        raise ValueError(f"five-point needs at least 5 matches; got rays of shape {rays1.shape}")
    A = np.einsum("ni,nj->nij", rays2, rays1).reshape(-1, 9)
    _, sv, Vt = np.linalg.svd(A, full_matrices=True)
    if sv[4 if A.shape[0] > 4 else -1] < 1e-12 * max(sv[0], 1e-300):
        return []
    basis = Vt[5:9]  # (4, 9): X, Y, Z, W
    # E as a (3, 3, 4) array of linear polynomials in v = (x, y, z, 1)
    Ep = basis.T.reshape(3, 3, 4)
    # det(E): sum eps_ijk E_0i E_1j E_2k
    det_t = np.einsum("ijk,ia,jb,kc->abc", _LEVI_CIVITA, Ep[0], Ep[1], Ep[2])
    # 2 E E^T E - trace(E E^T) E
    eet_e = np.einsum("ika,lkb,ljc->ijabc", Ep, Ep, Ep)
    tr_e = np.einsum("kla,klb,ijc->ijabc", Ep, Ep, Ep)
    trace_t = 2.0 * eet_e - tr_e
    M = np.empty((10, 20))
    M[0] = det_t.reshape(64) @ _TRIPLE_MAP
    M[1:] = trace_t.reshape(9, 64) @ _TRIPLE_MAP
    C = M[:, :10]
    if np.linalg.cond(C) > 1e12:
        logger.debug("five-point: ill-conditioned elimination template")
        return []
    B = np.linalg.solve(C, M[:, 10:])  # cubic_j = -B[j] . basis
    Ax = np.zeros((10, 10))
    for i, col in enumerate(_X_TIMES_BASIS):
        if col < 10:
            Ax[i] = -B[col]
        else:
            Ax[i, col - 10] = 1.0
    eigval, eigvec = np.linalg.eig(Ax)
    sols = []
    for k in range(10):
        v = eigvec[:, k]
        if abs(v[9]) < 1e-12:
            continue
        v = v / v[9]
        if np.max(np.abs(v[6:9].imag)) > 1e-6 * max(1.0, np.max(np.abs(v[6:9].real))):
            continue
        x, y, z = v[6:9].real
        E = (x * basis[0] + y * basis[1] + z * basis[2] + basis[3]).reshape(3, 3)
        nrm = np.linalg.norm(E)
        if nrm > 0 and np.isfinite(nrm):
            sols.append(E / nrm)
    return sols


# ---------------------------------------------------------------------------
# decomposition and chirality along the rays
# ---------------------------------------------------------------------------


def _two_view_depths(
    R: np.ndarray, t: np.ndarray, rays1: np.ndarray, rays2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Midpoint depths along the rays for ``x2 = R x1 + t``.

    In the cam1 frame, ray 1 is ``lambda1 * r1`` (centre at 0), ray 2 is
    ``c2 + lambda2 * R^T r2`` with ``c2 = -R^T t``.  Returns
    ``(lambda1, lambda2, cos_parallax)`` each (N,), where cos_parallax is the
    cosine of the angle between r1 and R^T r2 (1 for a point at infinity).
    """
    d1 = rays1
    d2 = rays2 @ R  # (R^T r2)^T
    c2 = -R.T @ t
    b = np.einsum("ij,ij->i", d1, d2)
    d = d1 @ c2
    e = d2 @ c2
    den = 1.0 - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        lam1 = (d - b * e) / den
        lam2 = (b * d - e) / den
    return lam1, lam2, b


def _in_front(
    R: np.ndarray, t: np.ndarray, rays1: np.ndarray, rays2: np.ndarray, parallel_cos: float
) -> np.ndarray:
    """Boolean (N,): the match triangulates with positive depth along both rays.

    Nearly parallel ray pairs (points near infinity, where the depth sign is
    dominated by noise) are accepted when ``R r1`` and ``r2`` agree in
    direction (cosine above ``parallel_cos``); antipodal pairs are rejected.
    """
    lam1, lam2, b = _two_view_depths(R, t, rays1, rays2)
    front = (lam1 > 0) & (lam2 > 0)
    near_inf = b > parallel_cos
    return np.where(near_inf, True, front) & np.isfinite(b)


def decompose_essential(
    E: np.ndarray, rays1: np.ndarray, rays2: np.ndarray, parallel_cos: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """Decompose ``E = [t]_x R`` and resolve the four-fold ambiguity by chirality.

    The four candidates are ``(U W V^T, +-u3)`` and ``(U W^T V^T, +-u3)``.
    Chirality is tested ALONG THE RAYS: each match is triangulated by the
    midpoint method and counted as in front when both depths are positive,
    ``X_cam1 = lambda1 * r1`` and ``X_cam2 = lambda2 * r2`` with
    ``lambda1, lambda2 > 0`` (z is irrelevant).

    Parameters
    ----------
    E : (3, 3) essential matrix.
    rays1, rays2 : (N, 3) unit rays in cam1 / cam2 used for the test.
    parallel_cos : cosine above which a ray pair counts as a point at
        infinity (see :func:`_in_front`); default cos(0.1 deg).

    Returns
    -------
    R_cam2_from_cam1 (3, 3), t_cam2_from_cam1 (3,) unit norm,
    in_front (N,) bool mask of the chosen candidate,
    candidates: list of the four (R, t) pairs.
    """
    E = np.asarray(E, dtype=float)
    if E.shape != (3, 3):
        raise ValueError(f"E must have shape (3, 3); got {E.shape}")
    rays1, rays2 = _check_rays(rays1, rays2)
    if parallel_cos is None:
        parallel_cos = float(np.cos(np.deg2rad(0.1)))
    U, _, Vt = np.linalg.svd(E)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t = U[:, 2]
    candidates = [
        (U @ W @ Vt, t),
        (U @ W @ Vt, -t),
        (U @ W.T @ Vt, t),
        (U @ W.T @ Vt, -t),
    ]
    best = None
    for R, tc in candidates:
        mask = _in_front(R, tc, rays1, rays2, parallel_cos)
        # tie-break on the strict positive depth count
        lam1, lam2, _ = _two_view_depths(R, tc, rays1, rays2)
        strict = int(np.count_nonzero((lam1 > 0) & (lam2 > 0)))
        score = (int(np.count_nonzero(mask)), strict)
        if best is None or score > best[0]:
            best = (score, R, tc, mask)
    assert best is not None
    return best[1], best[2], best[3], candidates


# ---------------------------------------------------------------------------
# rotation-only model (zero baseline)
# ---------------------------------------------------------------------------


def rotation_only_fit(rays1: np.ndarray, rays2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best rotation ``r2 ~ R r1`` by SVD on unit rays (Kabsch 1976).

    Returns ``(R_cam2_from_cam1 (3, 3), residuals (N,) in radians)`` where the
    residual is the angle between ``R r1`` and ``r2``.
    """
    rays1, rays2 = _check_rays(rays1, rays2)
    H = rays2.T @ rays1
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    return R, _ray_angles(rays1 @ R.T, rays2)


def _ray_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) between rows of a and b, accurate for tiny angles."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))


# ---------------------------------------------------------------------------
# RANSAC + refinement
# ---------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class RelativePoseOptions:
    """Options of :func:`estimate_relative_pose`.

    max_angular_error_deg : inlier threshold on the angular epipolar error
        (degrees, max over both images).
    ransac : :class:`~omnisfm.geometry.ransac.RansacOptions` (iteration
        bounds, confidence, seed) of the sampling loop.
    min_inliers : minimum number of inliers for success.
    refine : run nonlinear refinement of the Sampson error.
    minimal_solver : ``"five_point"`` (default) or ``"eight_point"``.
    pure_rotation_ratio : if at least this fraction of the inliers is also
        explained by a rotation-only model within the threshold, the baseline
        is considered zero and estimation fails.
    min_ray_spread : minimum ratio of the second to the first singular value
        of the ray scatter (both images); below it all rays are on one line
        through the centre and the problem is degenerate.
    max_normalized_error : with ray covariances, an inlier's Sampson error
        must also be within this many noise sigmas (besides the angular
        threshold).
    """

    max_angular_error_deg: float = 0.5
    ransac: RansacOptions = RansacOptions(max_iterations=2000, min_iterations=20)
    min_inliers: int = 15
    refine: bool = True
    minimal_solver: str = "five_point"
    pure_rotation_ratio: float = 0.9
    min_ray_spread: float = 1e-3
    max_normalized_error: float = 4.0


@dataclass(frozen=True)
class RelativePoseResult(RobustEstimate):
    """Result of :func:`estimate_relative_pose`.

    ``x_cam2 = R_cam2_from_cam1 @ x_cam1 + t_cam2_from_cam1`` with
    ``|t_cam2_from_cam1| = 1`` (scale unobservable).  ``residuals_deg`` (N,)
    is the angular epipolar error of every match (degrees), ``inlier_mask``
    (N,) the final inliers (error below threshold and in front of both
    cameras); the other fields are those of
    :class:`~omnisfm.geometry.ransac.RobustEstimate`.  When ``success`` is
    False the pose fields are NaN and ``message`` explains why.
    """

    estimate_name: ClassVar[str] = "relative pose"

    R_cam2_from_cam1: np.ndarray = field(repr=False, default_factory=nan_array(3, 3))
    t_cam2_from_cam1: np.ndarray = field(repr=False, default_factory=nan_array(3))


_fail = RelativePoseResult.failure


def _ray_spread(rays: np.ndarray) -> float:
    """sigma2 / sigma1 of the ray scatter matrix: ~0 when all rays are +-d."""
    s = np.linalg.svd(rays, compute_uv=False)
    return float(s[1] / s[0]) if s[0] > 0 else 0.0


def _score(
    E: np.ndarray, rays1: np.ndarray, rays2: np.ndarray, thr: float, parallel_cos: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Inliers of E: angular epipolar error <= thr and chirality along rays."""
    err = epipolar_angular_errors(E, rays1, rays2).max(axis=1)
    epi = err <= thr
    if np.count_nonzero(epi) < 1:
        R, t, _, _ = decompose_essential(E, rays1[:1], rays2[:1], parallel_cos)
        return epi, err, R, t
    R, t, front, _ = decompose_essential(E, rays1[epi], rays2[epi], parallel_cos)
    mask = epi.copy()
    mask[epi] = front
    return mask, err, R, t


def _refine(R0: np.ndarray, t0: np.ndarray, rays1: np.ndarray, rays2: np.ndarray, f_scale: float,
            cov1: np.ndarray | None = None, cov2: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Minimise the Sampson errors of :func:`angular_sampson_errors` over R (3 dof) and unit t
    (2 dof), Cauchy loss with scale f_scale (in the residuals' units).

    ``R = exp([w]_x) R0`` and ``t = normalize(t0 + a b1 + b b2)`` with (b1, b2)
    a tangent basis at t0.
    """
    t0 = t0 / np.linalg.norm(t0)
    # tangent basis of the unit sphere at t0
    a = np.eye(3)[np.argmin(np.abs(t0))]
    b1 = np.cross(t0, a)
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(t0, b1)

    def unpack(p):
        R = Rotation.from_rotvec(p[:3]).as_matrix() @ R0
        t = t0 + p[3] * b1 + p[4] * b2
        return R, t / np.linalg.norm(t)

    def fun(p):
        R, t = unpack(p)
        return angular_sampson_errors(_skew(t) @ R, rays1, rays2, cov1, cov2)

    # Cauchy loss: ~L2 for noise-level residuals, down-weights borderline outliers
    sol = least_squares(fun, np.zeros(5), method="trf", loss="cauchy", f_scale=f_scale)
    return unpack(sol.x)


def estimate_relative_pose(
    rays_in_cam1: np.ndarray,
    rays_in_cam2: np.ndarray,
    options: RelativePoseOptions | None = None,
    *,
    covariances: tuple[np.ndarray, np.ndarray] | None = None,
) -> RelativePoseResult:
    """Robust relative pose from matched bearing vectors.

    RANSAC over the minimal five-point solver (or linear eight-point), with
    inliers defined by the angular epipolar error (max over both images)
    below ``options.max_angular_error_deg`` *and* positive depth along both
    rays.  The best model is refined (``scipy.optimize.least_squares``,
    rotation-vector increment and 2-dof unit translation, Cauchy loss) on its
    inliers by minimising the Sampson error (:func:`angular_sampson_errors`);
    inliers are recomputed and the refinement repeated until the inlier set
    is stable.

    Parameters
    ----------
    rays_in_cam1, rays_in_cam2 : (N, 3) matched rays (normalised internally).
    options : :class:`RelativePoseOptions`.
    covariances : optional ``(cov1, cov2)``, each (N, 3, 3), the rays' noise
        covariances (:func:`calib.camera.rays.ray_covariances` with the
        pixel sigma of the image noise). The refinement then weights each
        match by its pixel noise (Cauchy scale ``ROBUST_SCALE_SIGMA`` noise
        sigmas) instead of treating all rays as equally noisy in angle
        (Cauchy scale half the inlier threshold), and inliers must also lie
        within ``options.max_normalized_error`` sigmas; RANSAC stays
        angular.

    Returns
    -------
    :class:`RelativePoseResult`.  Degenerate inputs (too few matches, NaN,
    zero baseline, rays on a line through the centre, too few inliers) give
    ``success=False`` with an explanatory ``message``.

    Raises
    ------
    ValueError only for malformed array shapes.
    """
    rays1, rays2 = _check_rays(rays_in_cam1, rays_in_cam2)
    opt = options or RelativePoseOptions()
    n = rays1.shape[0]
    cov1 = cov2 = None
    if covariances is not None:
        cov1, cov2 = (np.asarray(c, dtype=float) for c in covariances)
        if cov1.shape != (n, 3, 3) or cov2.shape != (n, 3, 3):
            raise ValueError(f"covariances must be two (N, 3, 3) arrays with N = {n}, got {cov1.shape} and {cov2.shape}")
        if not (np.isfinite(cov1).all() and np.isfinite(cov2).all()):
            return _fail(n, "ray covariances contain NaN or inf (rays outside the camera model's domain?)")
    if opt.minimal_solver not in ("five_point", "eight_point"):
        raise ValueError(f"unknown minimal_solver {opt.minimal_solver!r}")
    sample_size = 5 if opt.minimal_solver == "five_point" else 8
    if not (np.all(np.isfinite(rays1)) and np.all(np.isfinite(rays2))):
        return _fail(n, "input rays contain NaN or inf")
    if n < sample_size:
        return _fail(n, f"too few matches: {n} < {sample_size} required by {opt.minimal_solver}")
    norms1 = np.linalg.norm(rays1, axis=1)
    norms2 = np.linalg.norm(rays2, axis=1)
    if np.any(norms1 < 1e-12) or np.any(norms2 < 1e-12):
        return _fail(n, "input rays contain zero vectors")
    rays1 = rays1 / norms1[:, None]
    rays2 = rays2 / norms2[:, None]
    spread = min(_ray_spread(rays1), _ray_spread(rays2))
    if spread < opt.min_ray_spread:
        return _fail(
            n,
            f"degenerate: all rays lie on one line through a camera centre "
            f"(ray spread {spread:.2e} < {opt.min_ray_spread:.1e})",
        )

    thr = np.deg2rad(opt.max_angular_error_deg)
    parallel_cos = float(np.cos(2.0 * thr))

    def fit_minimal(idx):
        if sample_size == 5:
            return essential_five_point(rays1[idx], rays2[idx])
        return [essential_eight_point(rays1[idx], rays2[idx])]

    def epipolar_count(E):
        """Upper bound of the inlier count: chirality can only remove inliers."""
        return int(np.count_nonzero(epipolar_angular_errors(E, rays1, rays2).max(axis=1) <= thr))

    found = ransac(sample_size, n, fit_minimal, lambda E: _score(E, rays1, rays2, thr, parallel_cos)[0], opt.ransac,
                   upper_bound=epipolar_count)
    it = found.iterations
    if not found.success or found.n_inliers < sample_size:
        return _fail(n, f"RANSAC found no model with at least {sample_size} inliers", it)
    best_mask, _, best_R, best_t = _score(found.model, rays1, rays2, thr, parallel_cos)

    def inliers(R, t):
        """Angular error within the threshold, in front along both rays and, with covariances,
        a normalised Sampson error within max_normalized_error sigmas (near the rim of a
        catadioptric image the angular threshold spans many noise sigmas: an outlier lying within
        it but far off in sigmas would otherwise pull the refinement)."""
        E = _skew(t) @ R
        ok = (epipolar_angular_errors(E, rays1, rays2).max(axis=1) <= thr) & _in_front(R, t, rays1, rays2, parallel_cos)
        if cov1 is not None:
            ok &= np.abs(angular_sampson_errors(E, rays1, rays2, cov1, cov2)) <= opt.max_normalized_error
        return ok

    def refit(pose, mask):
        if cov1 is None:
            return _refine(*pose, rays1[mask], rays2[mask], 0.5 * thr)
        return _refine(*pose, rays1[mask], rays2[mask], ROBUST_SCALE_SIGMA, cov1[mask], cov2[mask])

    R, t = best_R, best_t
    mask = best_mask if cov1 is None else inliers(R, t)
    if opt.refine:
        (R, t), mask = refine_until_stable((R, t), mask, refit, lambda pose: inliers(*pose), min_inliers=5)
    E = _skew(t) @ R
    residuals = np.rad2deg(epipolar_angular_errors(E, rays1, rays2).max(axis=1))
    mask = inliers(R, t)
    n_in = int(np.count_nonzero(mask))

    # chance level: a random ray pair is within thr of an epipolar plane with
    # probability about sin(thr); demand clearly more than that.
    chance = n * np.sin(thr)
    need = max(opt.min_inliers, int(np.ceil(3.0 * chance)) + sample_size)
    if n_in < need:
        return _fail(
            n,
            f"too few inliers: {n_in} of {n} (need {need}; chance level {chance:.1f})",
            it,
            residuals,
            mask,
        )
    spread_in = min(_ray_spread(rays1[mask]), _ray_spread(rays2[mask]))
    if spread_in < opt.min_ray_spread:
        return _fail(n, f"degenerate: inlier rays lie on one line through a centre (spread {spread_in:.2e})",
                     it, residuals, mask)

    # zero baseline / pure rotation: does a rotation explain the inliers?
    Rrot, rres = rotation_only_fit(rays1[mask], rays2[mask])
    for _ in range(3):
        sel = rres <= thr
        if np.count_nonzero(sel) < 3:
            break
        Rrot, _ = rotation_only_fit(rays1[mask][sel], rays2[mask][sel])
        rres = _ray_angles(rays1[mask] @ Rrot.T, rays2[mask])
    rot_ratio = float(np.count_nonzero(rres <= thr)) / n_in
    if rot_ratio >= opt.pure_rotation_ratio:
        return _fail(
            n,
            f"zero baseline / pure rotation: a rotation-only model explains {100 * rot_ratio:.0f}% "
            f"of the {n_in} inliers within {opt.max_angular_error_deg} deg; translation unobservable",
            it,
            residuals,
            mask,
        )

    logger.debug("relative pose: %d/%d inliers after %d iterations", n_in, n, it)
    return RelativePoseResult(
        success=True,
        message=f"ok: {n_in}/{n} inliers",
        R_cam2_from_cam1=R,
        t_cam2_from_cam1=t / np.linalg.norm(t),
        inlier_mask=mask,
        n_inliers=n_in,
        residuals_deg=residuals,
        iterations=it,
    )

"""Shared result types and linear-algebra helpers of the generic calibration (Ramalingam and
Sturm 2017, "A Unifying Model for Camera Calibration").

Frames and naming: the reference frame ``ref`` is the object's frame in the FIRST view (the
paper's "first object's coordinate system"). A view v's pose is ``R_obj_from_ref[v]``,
``t_obj_from_ref[v]``: x_obj_v = R_obj_from_ref[v] @ x_ref + t_obj_from_ref[v]; view 0 is the
identity. Rays are (origin, unit direction) pairs in the reference frame. 3D cameras use
(V, 3, 3) / (V, 3) motions and (n, 3) rays; 2D cameras (V, 2, 2) / (V, 2) and (n, 2).

- ``TensorFit``: one linear tensor estimate ``A c = 0`` (Sects. 2-6: every calibration tensor is
  estimated this way), with the singular values of the column-scaled coefficient matrix and the
  dimension of the null space used (``null_dim``; the paper's Table 6 reports it as ``r/n``
  with n = number of coefficients = ``len(coefficients)``).
- ``GenericCalibration``: the result of any generic calibration algorithm.
- ``fit_tensor(A, rel_tol)``: the null space of a stacked coefficient matrix.
- ``rays_from_points(points_in_ref)``: the best line through each sample's points (Sect. 2.1.1:
  once the motions are known, a ray joins the sample's object points).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from calib.errors import InputError

__all__ = [
    "TensorFit",
    "GenericCalibration",
    "fit_tensor",
    "rays_from_points",
    "points_to_ref",
    "point_ray_distances",
    "DEFAULT_REL_TOL",
]

log = logging.getLogger(__name__)

#: Default relative threshold on singular values (relative to the largest) below which a
#: singular value counts as zero, for the column-scaled coefficient matrix.
DEFAULT_REL_TOL = 1e-9


@dataclass(frozen=True)
class TensorFit:
    """A linear tensor estimate: the unit vector ``coefficients`` (m,) minimising |A c| (the last
    right singular vector of the column-scaled A, mapped back to the unscaled columns and
    normalised), ``singular_values`` (m,) of the column-scaled matrix in decreasing order (padded
    with zeros when A has fewer rows than columns), ``null_dim`` the number of them at or below
    ``rel_tol * singular_values[0]``, ``residual`` the RMS over rows of A @ coefficients (the
    algebraic residual, in the units of A's entries), and ``null_basis`` (m, max(null_dim, 1)) the
    right singular vectors of the smallest singular values, mapped back to the unscaled columns
    (not orthonormal after unscaling; column 0 equals ``coefficients``)."""

    coefficients: np.ndarray
    singular_values: np.ndarray
    null_dim: int
    residual: float
    null_basis: np.ndarray | None = None

    @property
    def n_coefficients(self) -> int:
        return int(len(self.coefficients))


@dataclass(frozen=True)
class GenericCalibration:
    """Result of a generic calibration.

    ok / reason: success flag and, on failure, a one-line reason (all arrays may then be empty).
    kind: "central" | "axial" | "non-central".
    R_obj_from_ref (V, d, d), t_obj_from_ref (V, d): the motions, view 0 the identity (d = 3, or
    2 for 2D cameras). origins (n, d), directions (n, d) unit: the rays in the reference frame.
    fits: the tensor estimates used. centre (d,): the optical centre of a central camera (in the
    reference frame), else None. axis_point (3,), axis_dir (3,) unit: the camera axis of an axial
    camera, else None. rms_distance: RMS distance (metres) of the object points, mapped to the
    reference frame with the estimated motions, to their rays (NaN if not computed).
    """

    ok: bool
    reason: str
    kind: str
    R_obj_from_ref: np.ndarray
    t_obj_from_ref: np.ndarray
    origins: np.ndarray
    directions: np.ndarray
    fits: tuple[TensorFit, ...] = ()
    centre: np.ndarray | None = None
    axis_point: np.ndarray | None = None
    axis_dir: np.ndarray | None = None
    rms_distance: float = float("nan")

    @classmethod
    def failure(cls, reason: str, kind: str, dim: int = 3,
                fits: tuple[TensorFit, ...] = ()) -> "GenericCalibration":
        """A result with ok False, the given one-line reason and empty arrays."""
        log.info("generic calibration (%s) failed: %s", kind, reason)
        return cls(ok=False, reason=reason, kind=kind,
                   R_obj_from_ref=np.zeros((0, dim, dim)), t_obj_from_ref=np.zeros((0, dim)),
                   origins=np.zeros((0, dim)), directions=np.zeros((0, dim)), fits=tuple(fits))


def fit_tensor(A: np.ndarray, rel_tol: float = DEFAULT_REL_TOL) -> TensorFit:
    """Least-squares null vector of the stacked coefficient matrix A (k, m): minimise |A c| over
    |c| = 1, via the SVD of A D with D = diag(1 / column norms) (columns that are zero keep
    scale 1). The returned coefficients are D y / |D y| for the last right singular vector y.

    The column scaling equalises the coefficients' units (monomials of different degree in the
    point coordinates); callers should also normalise their point coordinates (scale to about
    unit size) so that the scaling is well conditioned.
    """
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[1] < 1:
        raise InputError(f"fit_tensor: A must have shape (k, m) with m >= 1, got {A.shape}")
    if not np.all(np.isfinite(A)):
        raise InputError(f"fit_tensor: A {A.shape} has non-finite entries")
    k, m = A.shape
    norms = np.linalg.norm(A, axis=0)
    scale = np.where(norms > 0, 1.0 / np.where(norms > 0, norms, 1.0), 1.0)
    As = A * scale
    if k < m:
        As_sq = np.vstack([As, np.zeros((m - k, m))])
    else:
        As_sq = As
    _, s, Vt = np.linalg.svd(As_sq, full_matrices=False)
    s_full = np.zeros(m)
    s_full[: len(s)] = s
    smax = s_full[0] if m else 0.0
    null_dim = int(np.count_nonzero(s_full <= rel_tol * smax)) if smax > 0 else m
    nb = max(null_dim, 1)
    basis = (Vt[m - nb:][::-1] * scale).T  # (m, nb), smallest singular value first
    c = basis[:, 0] / np.linalg.norm(basis[:, 0])
    basis = basis / np.linalg.norm(basis, axis=0)
    residual = float(np.sqrt(np.mean((A @ c) ** 2))) if k else 0.0
    return TensorFit(coefficients=c, singular_values=s_full, null_dim=null_dim, residual=residual,
                     null_basis=basis)


def points_to_ref(points: np.ndarray, R_obj_from_ref: np.ndarray,
                  t_obj_from_ref: np.ndarray) -> np.ndarray:
    """Map object points (n, V, d) of each view to the reference frame:
    x_ref = R_obj_from_ref[v]^T (x_obj_v - t_obj_from_ref[v]); returns (n, V, d)."""
    P = np.asarray(points, dtype=float)
    R = np.asarray(R_obj_from_ref, dtype=float)
    t = np.asarray(t_obj_from_ref, dtype=float)
    if P.ndim != 3 or R.shape != (P.shape[1], P.shape[2], P.shape[2]) or t.shape != P.shape[1:]:
        raise InputError(f"points_to_ref: need points (n, V, d), R (V, d, d), t (V, d), got "
                         f"{P.shape}, {R.shape}, {t.shape}")
    return np.einsum("vji,nvj->nvi", R, P - t[None])


def rays_from_points(points_in_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best line (least squares, orthogonal distances) through each sample's points.

    points_in_ref (n, V, d), V >= 2, d = 2 or 3 -> origins (n, d) (the centroid of the sample's
    points) and unit directions (n, d) (the principal axis by SVD), oriented so that the last
    view's point lies ahead of the first one's. A sample whose points all coincide gets NaN
    directions.
    """
    P = np.asarray(points_in_ref, dtype=float)
    if P.ndim != 3 or P.shape[1] < 2 or P.shape[2] not in (2, 3):
        raise InputError(f"rays_from_points: points_in_ref must have shape (n, V>=2, 2|3), got {P.shape}")
    origins = P.mean(axis=1)
    X = P - origins[:, None, :]
    _, s, Vt = np.linalg.svd(X, full_matrices=False)
    d = Vt[:, 0, :].copy()
    span = P[:, -1] - P[:, 0]
    sign = np.where(np.einsum("ni,ni->n", d, span) < 0, -1.0, 1.0)
    d *= sign[:, None]
    scale = np.maximum(np.abs(P).max(axis=(1, 2)), 1.0)
    d[s[:, 0] <= 1e-14 * scale] = np.nan
    return origins, d


def point_ray_distances(points_in_ref: np.ndarray, origins: np.ndarray,
                        directions: np.ndarray) -> np.ndarray:
    """Distances (n, V) from points (n, V, d) to the rays (origins (n, d), unit directions (n, d))
    (the full lines, not half-lines)."""
    P = np.asarray(points_in_ref, dtype=float)
    o = np.asarray(origins, dtype=float)
    u = np.asarray(directions, dtype=float)
    X = P - o[:, None, :]
    along = np.einsum("nvi,ni->nv", X, u)
    perp = X - along[..., None] * u[:, None, :]
    return np.linalg.norm(perp, axis=2)

"""Generic calibration of NON-CENTRAL cameras from three views of a calibration object of unknown
pose (Ramalingam and Sturm 2017, "A Unifying Model for Camera Calibration", Sect. 2).

Every algorithm here rests on one fact: the three object points Q, Q', Q'' that one sample (pixel)
sees in three views lie on that sample's ray, so once mapped to a common frame they are collinear.
With the motions x_ref = R' x' + t' and x_ref = R'' x'' + t'' of views 2 and 3 into view 1's object
frame (the reference frame ``ref``), and homogeneous points, the matrix [Q, M'Q', M''Q''] (columns;
M = [[R, t], [0, 1]]) has rank <= 2:

- 2D cameras (Sect. 2.1.2, eq. 1): the 3x3 matrix is singular; its determinant is trilinear in the
  points, sum_ijk T_ijk Q_i Q'_j Q''_k = 0, with 27 coefficients of which 8 are always zero and
  6 pairs coincide up to sign: the 13 coefficients of Table 1 (``TABLE1_2D``).
- 2D cameras, linear object Y = 0 (Sect. 2.2): the same determinant with Q_2 = Q'_2 = Q''_2 = 0: 8
  coefficients, 1 always zero: Table 2 (``TABLE2_2D_LINEAR``).
- 3D cameras, 3D object (Sect. 2.3, eq. 3): the 4x3 matrix has rank <= 2, so its four 3x3 minors
  vanish. The paper's tensor V is the minor WITHOUT ROW 1 (rows 2, 3, 4), W the minor WITHOUT
  ROW 2 (rows 1, 3, 4); each has 64 coefficients of which 34 are always zero (``TABLE3_V``,
  ``TABLE3_W``; Table 3 numbers the 37 coefficients of their union, ``TABLE3_TRIPLES``).
- 3D cameras, planar object Z = 0 (Sect. 2.4): the same two minors with Q_3 = Q'_3 = Q''_3 = 0; of
  the 37 coefficients of Table 3, 19 remain; V and W have 14 each (``PLANAR_V``, ``PLANAR_W``).

The coefficient lists were derived symbolically (scripts/derive_generic_tensors.py, sympy); the
test suite re-derives them. A coefficient T_ijk is the minor of [e_i, M' e_j, M'' e_k] (the
determinant is linear in each column), which is how ``tensor_from_motions`` evaluates them.

Each tensor is estimated linearly (``fit_tensor``: null vector of the stacked coefficient matrix,
one row per sample), then the motions are extracted in closed form as in the paper, then each
sample's ray is the best line through its three points mapped to the reference frame
(Sect. 2.1.1). Point coordinates are first centred per view and scaled by one common factor (a
similarity that keeps the motions rigid; undone afterwards), see ``NonCentralOptions.normalise``.

Frames and units: input ``points`` (n, 3, d), sample i seen in view v at object point
points[i, v] in view v's object frame (metres), d = 2 for 2D cameras, 3 for 3D cameras. Outputs
(``GenericCalibration``): R_obj_from_ref (3, d, d), t_obj_from_ref (3, d) with view 0 the
identity (x_obj_v = R_obj_from_ref[v] x_ref + t_obj_from_ref[v]; the paper's R' is
R_obj_from_ref[1]^T), rays (origins, unit directions) in the reference frame.

Ambiguities (both exact, i.e. every solution listed reproduces the tensors and the collinearity
of every sample exactly):
- Planar object (Sect. 2.4): the sign of the scale lambda cannot be recovered; the two solutions
  are mirror images in the plane of the first object. ``calibrate_noncentral_planar`` returns the
  one whose point nearest to all rays lies on the side of the first object given by
  ``NonCentralOptions.camera_side``; ``mirror_solution`` gives the other one.
- Linear object (Sect. 2.2; the paper omits its algorithm): the rotations follow in closed form up
  to the mirror in the first line (sign of lambda), and the four translation coordinates obey
  three linear equations and one bilinear one, which has two roots; both reproduce the tensor
  exactly. ``calibrate_noncentral_2d_linear`` returns all (up to 4) candidates.

For camera-type detection (Table 6, "r/n": null-space dimension r of a linear system with n
coefficients), every ``TensorFit`` carries the singular values and the null-space dimension;
``noncentral_tensor_fits`` computes them without attempting the motion extraction.
"""
from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass

import numpy as np

from calib.errors import InputError
from calib.generic.result import (DEFAULT_REL_TOL, GenericCalibration, TensorFit,
                                   fit_tensor, point_ray_distances, points_to_ref, rays_from_points)

__all__ = [
    "NonCentralOptions",
    "TensorSpec",
    "TABLE1_2D",
    "TABLE2_2D_LINEAR",
    "TABLE3_TRIPLES",
    "TABLE3_V",
    "TABLE3_W",
    "PLANAR_V",
    "PLANAR_W",
    "coefficient_matrix",
    "tensor_from_motions",
    "noncentral_tensor_fits",
    "calibrate_noncentral_2d",
    "calibrate_noncentral_2d_linear",
    "calibrate_noncentral_3d",
    "calibrate_noncentral_planar",
    "mirror_solution",
]

log = logging.getLogger(__name__)

KIND = "non-central"


@dataclass(frozen=True, kw_only=True)
class NonCentralOptions:
    """Options of the non-central algorithms.

    rel_tol: singular values at or below rel_tol * largest count as zero (null-space dimension
      of the column-scaled coefficient matrix, ``fit_tensor``); the tensor must be unique up to
      scale (null-space dimension 1, or 0 with noisy data), else the result has ok False. With
      noisy data of a central or axial camera the extra null vectors show only as small
      singular values (see ``TensorFit.singular_values``), not as a null-space dimension.
    normalise: centre each view's points and scale all by one common factor before building the
      coefficient matrices (conditioning; the motions are mapped back afterwards).
    camera_side: +1 or -1, the side of the FIRST object (its +Z half-space for a planar object)
      on which the camera lies; selects between the two mirror solutions of the planar case
      (Sect. 2.4). The point nearest (least squares) to all rays stands for the camera.
    """

    rel_tol: float = DEFAULT_REL_TOL
    normalise: bool = True
    camera_side: int = 1

    def __post_init__(self):
        if not (self.rel_tol > 0 and np.isfinite(self.rel_tol)):
            raise InputError(f"NonCentralOptions: rel_tol must be > 0, got {self.rel_tol}")
        if self.camera_side not in (1, -1):
            raise InputError(f"NonCentralOptions: camera_side must be +1 or -1, got {self.camera_side}")


@dataclass(frozen=True)
class TensorSpec:
    """A trifocal calibration tensor: the 3x3 minor on ``rows`` (0-based rows of the (dim x 3)
    matrix [Q, M'Q', M''Q''] of homogeneous points, dim = 3 in 2D, 4 in 3D), restricted to its
    coefficients that are not always zero. ``groups[g]`` lists the index triples (i, j, k)
    (0-based; the coefficient of Q_i Q'_j Q''_k) sharing the g-th coefficient value, with their
    signs (the first has sign +1): the equation is sum_g V_g sum_(ijk, s) s Q_i Q'_j Q''_k = 0.
    ``numbers[g]`` is the coefficient's number in the paper's table."""

    name: str
    dim: int
    rows: tuple[int, ...]
    groups: tuple[tuple[tuple[tuple[int, int, int], int], ...], ...]
    numbers: tuple[int, ...]

    @property
    def n_coefficients(self) -> int:
        return len(self.groups)

    @property
    def triples(self) -> tuple[tuple[int, int, int], ...]:
        """The first index triple of each coefficient."""
        return tuple(g[0][0] for g in self.groups)


def _singletons(name, dim, rows, triples, numbers):
    return TensorSpec(name, dim, rows, tuple(((t, 1),) for t in triples), tuple(numbers))


#: Table 1 (Sect. 2.1.2), in the paper's order: det [Q, M'Q', M''Q''] of the 2D camera. Values
#: (R = [[R11, -R21], [R21, R11]]): 1 R'21, 2 R'11, 3 -R''21, 4 -R''11,
#: 5 R'11 R''21 - R'21 R''11, 6 R'11 R''11 + R'21 R''21, 7 t'2 - t''2, 8 t''1 - t'1,
#: 9 R'11 t''2 - R'21 t''1, 10 -R'11 t''1 - R'21 t''2, 11 R''21 t'1 - R''11 t'2,
#: 12 R''11 t'1 + R''21 t'2, 13 t'1 t''2 - t'2 t''1. The 8 always-zero coefficients are those with
#: no index 3 (homogeneous) at all.
TABLE1_2D = TensorSpec(
    "2D non-central (Table 1)", 3, (0, 1, 2),
    (
        (((0, 0, 2), 1), ((1, 1, 2), 1)),
        (((0, 1, 2), 1), ((1, 0, 2), -1)),
        (((0, 2, 0), 1), ((1, 2, 1), 1)),
        (((0, 2, 1), 1), ((1, 2, 0), -1)),
        (((2, 0, 0), 1), ((2, 1, 1), 1)),
        (((2, 0, 1), 1), ((2, 1, 0), -1)),
        (((0, 2, 2), 1),),
        (((1, 2, 2), 1),),
        (((2, 0, 2), 1),),
        (((2, 1, 2), 1),),
        (((2, 2, 0), 1),),
        (((2, 2, 1), 1),),
        (((2, 2, 2), 1),),
    ),
    tuple(range(1, 14)),
)

#: Table 2 (Sect. 2.2): the same determinant for a linear object Y = 0 (indices 1 and 3 only).
#: Values: 1 R'21, 2 -R''21, 3 t'2 - t''2, 4 R'11 R''21 - R'21 R''11, 5 R'11 t''2 - R'21 t''1,
#: 6 R''21 t'1 - R''11 t'2, 7 t'1 t''2 - t'2 t''1; Q1 Q'1 Q''1 is always zero.
TABLE2_2D_LINEAR = _singletons(
    "2D non-central, linear object (Table 2)", 3, (0, 1, 2),
    [(0, 0, 2), (0, 2, 0), (0, 2, 2), (2, 0, 0), (2, 0, 2), (2, 2, 0), (2, 2, 2)], range(1, 8))

#: The 37 coefficients of Table 3 (Sect. 2.3) in the paper's numbering (lexicographic (i, j, k),
#: 0-based here): the union of the non-zero coefficients of V and W, i.e. the triples with index
#: 4 (homogeneous, 3 here) in Q, or in Q' or Q''.
TABLE3_TRIPLES = tuple(t for t in itertools.product(range(4), repeat=3)
                       if t[0] == 3 or t[1] == 3 or t[2] == 3)


def _table3(row_dropped, planar):
    keep = [(n, t) for n, t in enumerate(TABLE3_TRIPLES, 1)
            if t[0] != row_dropped and not (planar and 2 in t)]
    rows = tuple(r for r in range(4) if r != row_dropped)
    which = "V (minor without row 1)" if row_dropped == 0 else "W (minor without row 2)"
    name = f"3D non-central{', planar object' if planar else ''}, {which}"
    return _singletons(name, 4, rows, [t for _, t in keep], [n for n, _ in keep])


#: Table 3's V: the minor of rows 2, 3, 4 (30 non-zero coefficients, numbers 8..37). Among them
#: V8..V10 = R'_3j, V11..V13 = -R''_3k, V15..V17 = -R'_2j, V18..V20 = R''_2k (Q_3 Q'_j Q''_4 and
#: Q_3 Q'_4 Q''_k), V14 = t'_3 - t''_3, the Q_4 ... ones bilinear in the motions.
TABLE3_V = _table3(0, False)
#: Table 3's W: the minor of rows 1, 3, 4 (30 non-zero coefficients, numbers 1..7 and 15..37):
#: W1..W3 = R'_3j, W4..W6 = -R''_3k, W7 = t'_3 - t''_3, W15..W17 = -R'_1j, W18..W20 = R''_1k.
TABLE3_W = _table3(1, False)
#: Sect. 2.4: V restricted to triples without index 3 (planar object): 14 coefficients.
PLANAR_V = _table3(0, True)
#: Sect. 2.4: W restricted to triples without index 3 (planar object): 14 coefficients.
PLANAR_W = _table3(1, True)

_SPECS = {
    "2d": (TABLE1_2D,),
    "2d-linear": (TABLE2_2D_LINEAR,),
    "3d": (TABLE3_V, TABLE3_W),
    "planar": (PLANAR_V, PLANAR_W),
}


# ----------------------------------------------------------------------------------------------
# input checks, normalisation, coefficient matrices, tensors from motions


def _check_points(points, d: int, where: str) -> np.ndarray:
    P = np.asarray(points, dtype=float)
    if P.ndim != 3 or P.shape[1] != 3 or P.shape[2] != d:
        raise InputError(f"{where}: points must have shape (n, 3, {d}) (three views), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise InputError(f"{where}: points {P.shape} have non-finite entries")
    return P


def _check_flat(P: np.ndarray, axis: int, where: str, what: str):
    scale = max(1.0, float(np.abs(P).max(initial=0.0)))
    off = float(np.abs(P[..., axis]).max(initial=0.0))
    if off > 1e-9 * scale:
        raise InputError(f"{where}: points {P.shape} must have column {axis} equal to 0 ({what}), "
                         f"max |value| {off:.3g}")


def _normaliser(P: np.ndarray, normalise: bool):
    """Per-view centroids c (3, d) and one common scale s: P_norm = s (P - c_v)."""
    d = P.shape[2]
    if not normalise or len(P) == 0:
        return np.zeros((3, d)), 1.0
    c = P.mean(axis=0)
    r = float(np.sqrt(np.mean(np.sum((P - c[None]) ** 2, axis=2))))
    s = 1.0 / r if r > 0 else 1.0
    return c, s


def _flat_normalised(points, dim: int, axis: int, where: str, what: str, normalise: bool):
    """Checked points of a flat object (column `axis` zero: a line or a plane) and their
    normalised copy with that column exactly 0: (P, Pn, c, s) with Pn = s (P - c_v)."""
    P = _check_points(points, dim, where)
    _check_flat(P, axis, where, what)
    c, s = _normaliser(P, normalise)
    Pn = s * (P - c[None])
    Pn[..., axis] = 0.0
    return P, Pn, c, s


def _homogeneous(P: np.ndarray) -> np.ndarray:
    return np.concatenate([P, np.ones(P.shape[:-1] + (1,))], axis=-1)


def coefficient_matrix(spec: TensorSpec, points: np.ndarray) -> np.ndarray:
    """The linear system of one tensor (Sects. 2.1-2.4): row i holds, for each coefficient g of
    ``spec``, sum_(ijk, s) s Q_i Q'_j Q''_k for sample i (homogeneous points, last coordinate 1).

    points (n, 3, dim - 1), object frames of the three views, as given (no normalisation).
    Returns (n, spec.n_coefficients); A @ V = 0 for the true tensor V.
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 3 or P.shape[1] != 3 or P.shape[2] != spec.dim - 1:
        raise InputError(f"coefficient_matrix: points must be (n, 3, {spec.dim - 1}) for "
                         f"{spec.name}, got {P.shape}")
    H = _homogeneous(P)
    A = np.zeros((len(P), spec.n_coefficients))
    for g, members in enumerate(spec.groups):
        for (i, j, k), s in members:
            A[:, g] += s * H[:, 0, i] * H[:, 1, j] * H[:, 2, k]
    return A


def _values(spec: TensorSpec, M1: np.ndarray, M2: np.ndarray) -> np.ndarray:
    """Tensor coefficients from the homogeneous motions M1, M2 (dim, dim) (ref_from_obj of views
    2 and 3): coefficient g = minor on spec.rows of [e_i, M1 e_j, M2 e_k] for its first triple."""
    E = np.eye(spec.dim)
    T = np.array(spec.triples)
    cols = np.stack([E[:, T[:, 0]].T, M1[:, T[:, 1]].T, M2[:, T[:, 2]].T], axis=2)
    return np.linalg.det(cols[:, list(spec.rows), :])


def _hom(R, t):
    d = len(t)
    M = np.eye(d + 1)
    M[:d, :d] = R
    M[:d, d] = t
    return M


def tensor_from_motions(spec: TensorSpec, R_obj_from_ref: np.ndarray,
                        t_obj_from_ref: np.ndarray) -> np.ndarray:
    """The (unscaled) tensor coefficients of ``spec`` for given motions: R_obj_from_ref (3, d, d),
    t_obj_from_ref (3, d) with view 0 the identity (d = spec.dim - 1). Returns (n_coefficients,)."""
    R = np.asarray(R_obj_from_ref, dtype=float)
    t = np.asarray(t_obj_from_ref, dtype=float)
    d = spec.dim - 1
    if R.shape != (3, d, d) or t.shape != (3, d):
        raise InputError(f"tensor_from_motions: need R (3, {d}, {d}), t (3, {d}), got {R.shape}, {t.shape}")
    M = [_hom(R[v].T, -R[v].T @ t[v]) for v in (1, 2)]
    return _values(spec, M[0], M[1])


def _translation_system(spec: TensorSpec, R1, R2, values):
    """Linear equations A (t', t'') = b from the coefficients affine in the translations, for
    fixed rotations (ref_from_obj R1, R2): those with the homogeneous index in Q' or Q'' but not
    in all three (that one, t' x t'', is bilinear), and that depend on the translations at all.
    A is exact (the coefficients are affine in t), obtained by evaluating them at t = 0 and at
    unit translations."""
    d = spec.dim - 1
    h = spec.dim - 1
    T = np.array(spec.triples)
    sel = ((T[:, 1] == h) | (T[:, 2] == h)) & ~((T[:, 0] == h) & (T[:, 1] == h) & (T[:, 2] == h))
    z = np.zeros(d)
    v0 = _values(spec, _hom(R1, z), _hom(R2, z))
    cols = []
    for m in range(2 * d):
        e = np.zeros(2 * d)
        e[m] = 1.0
        cols.append(_values(spec, _hom(R1, e[:d]), _hom(R2, e[d:])) - v0)
    A = np.stack(cols, axis=1)
    sel &= np.abs(A).max(axis=1) > 1e-12  # drop the rotation-only ones, e.g. (i, h, k < h)
    return A[sel], (values - v0)[sel]


def _fits_for(specs, Pn, rel_tol):
    return tuple(fit_tensor(coefficient_matrix(s, Pn), rel_tol) for s in specs)


def _planar_joint_matrix(Pn):
    """Joint system of PLANAR_V and PLANAR_W with their 5 shared coefficients identified
    (V(2,j,4) = W(1,j,4) = R'_3j, V(2,4,k) = W(1,4,k) = -R''_3k, V(2,4,4) = W(1,4,4) =
    t'_3 - t''_3): unknowns [V (14), W's 9 others], rows: the V equations, then the W equations.
    Returns (A (2n, 23), index of each W coefficient in the unknowns)."""
    Av = coefficient_matrix(PLANAR_V, Pn)
    Aw = coefficient_matrix(PLANAR_W, Pn)
    vt = PLANAR_V.triples
    w_idx = []
    extra = 0
    for t in PLANAR_W.triples:
        if t[0] == 0:  # W(1, x, y) shares V(2, x, y)
            w_idx.append(vt.index((1, t[1], t[2])))
        else:
            w_idx.append(len(vt) + extra)
            extra += 1
    n = len(Pn)
    A = np.zeros((2 * n, len(vt) + extra))
    A[:n, : len(vt)] = Av
    for col, idx in enumerate(w_idx):
        A[n:, idx] += Aw[:, col]
    return A, np.array(w_idx)


def noncentral_tensor_fits(points: np.ndarray, algorithm: str,
                           options: NonCentralOptions | None = None) -> tuple[TensorFit, ...]:
    """The tensor estimates of a non-central algorithm, without motion extraction: for camera-type
    detection (Table 6 reads each as r/n = null_dim / n_coefficients).

    algorithm: "2d" (Table 1; points (n, 3, 2)), "2d-linear" (Table 2; points (n, 3, 2), Y = 0),
    "3d" (Table 3's V and W; points (n, 3, 3)), "planar" (Sect. 2.4: V and W with 14 coefficients
    each, then their joint system with 23 unknowns; points (n, 3, 3), Z = 0). Points are
    normalised as in the algorithms (the null-space dimension does not depend on it: a similarity
    of the frames maps the tensor space onto itself). Returns the fits in that order.
    """
    opts = options or NonCentralOptions()
    if algorithm not in _SPECS:
        raise InputError(f"noncentral_tensor_fits: algorithm must be one of {tuple(_SPECS)}, got {algorithm!r}")
    d = 2 if algorithm.startswith("2d") else 3
    P = _check_points(points, d, "noncentral_tensor_fits")
    if algorithm == "2d-linear":
        _check_flat(P, 1, "noncentral_tensor_fits", "linear object Y = 0")
        P = P.copy()
    if algorithm == "planar":
        _check_flat(P, 2, "noncentral_tensor_fits", "planar object Z = 0")
    c, s = _normaliser(P, opts.normalise)
    Pn = s * (P - c[None])
    if algorithm == "2d-linear":
        Pn[..., 1] = 0.0
    if algorithm == "planar":
        Pn[..., 2] = 0.0
    fits = _fits_for(_SPECS[algorithm], Pn, opts.rel_tol)
    if algorithm == "planar":
        fits = fits + (fit_tensor(_planar_joint_matrix(Pn)[0], opts.rel_tol),)
    return fits


# ----------------------------------------------------------------------------------------------
# common finishing step


def _nearest_rotation(A: np.ndarray) -> np.ndarray:
    """The rotation closest to A in the Frobenius norm (U V^T of its SVD, Sect. 2.3 step 3)."""
    U, _, Vt = np.linalg.svd(A)
    return U @ Vt


def _finish(P, R_ref, t_ref, c, s, fits, kind=KIND):
    """Map motions found in normalised frames (x~ = s (x - c_v)) back, express them as
    obj_from_ref, and compute the rays. R_ref, t_ref: ref_from_obj of views 2 and 3 (normalised)."""
    d = P.shape[2]
    R_ofr = np.zeros((3, d, d))
    t_ofr = np.zeros((3, d))
    R_ofr[0] = np.eye(d)
    for v, (R, tn) in enumerate(zip(R_ref, t_ref), 1):
        t = c[0] - R @ c[v] + tn / s  # x_ref = R x_v + t in metres
        R_ofr[v] = R.T
        t_ofr[v] = -R.T @ t
    Pref = points_to_ref(P, R_ofr, t_ofr)
    origins, dirs = rays_from_points(Pref)
    bad = ~np.all(np.isfinite(dirs), axis=1)
    if np.any(bad):
        return GenericCalibration.failure(
            f"{int(bad.sum())} of {len(P)} samples have coincident points in the reference frame "
            f"(ray undefined)", kind, d, fits)
    rms = float(np.sqrt(np.mean(point_ray_distances(Pref, origins, dirs) ** 2)))
    return GenericCalibration(ok=True, reason="", kind=kind, R_obj_from_ref=R_ofr,
                              t_obj_from_ref=t_ofr, origins=origins, directions=dirs,
                              fits=tuple(fits), rms_distance=rms)


def _unique_or_reason(fits, min_rows: int, n: int, what: str):
    if n < min_rows:
        return f"{what}: need at least {min_rows} samples, got {n}"
    for f in fits:
        if f.null_dim > 1:
            return (f"{what}: the tensor is not unique up to scale (null-space dimension "
                    f"{f.null_dim} of {f.n_coefficients}); central or axial camera, or degenerate "
                    f"data (e.g. coincident points)")
    return ""


# ----------------------------------------------------------------------------------------------
# 2D camera, three views of a 2D object (Sect. 2.1.2, Table 1)


def calibrate_noncentral_2d(points: np.ndarray,
                            options: NonCentralOptions | None = None) -> GenericCalibration:
    """2D non-central camera from three views of a 2D calibration object (Sect. 2.1.2, eq. 1,
    Table 1, ``TABLE1_2D``).

    points (n, 3, 2): sample i seen at points[i, v] in view v's object frame (metres); n >= 12.
    Steps (the paper's): the 13 coefficients V' = lambda V by linear least squares;
    lambda = +-sqrt(V'_1^2 + V'_2^2) (orthonormality of R'); R' from V_1 = R'_21, V_2 = R'_11;
    R'' from V_3 = -R''_21, V_4 = -R''_11 (each (cos, sin) pair normalised to unit length,
    the nearest rotation); t', t'' by linear least squares from V_7..V_12 (the 6x4 system M of
    Sect. 2.1.2); the sign of lambda is the one whose motions reproduce all 13 coefficients best.
    Returns a GenericCalibration (kind "non-central", 2D arrays; fits: the Table 1 fit).
    """
    opts = options or NonCentralOptions()
    P = _check_points(points, 2, "calibrate_noncentral_2d")
    c, s = _normaliser(P, opts.normalise)
    Pn = s * (P - c[None])
    fits = _fits_for((TABLE1_2D,), Pn, opts.rel_tol) if len(P) else ()
    reason = _unique_or_reason(fits, 12, len(P), "calibrate_noncentral_2d")
    if reason:
        return GenericCalibration.failure(reason, KIND, 2, fits)
    Vp = fits[0].coefficients
    lam = float(np.hypot(Vp[0], Vp[1]))
    if lam <= 1e-12 * np.abs(Vp).max():
        return GenericCalibration.failure("calibrate_noncentral_2d: R' coefficients vanish", KIND, 2, fits)
    best = None
    for sign in (1.0, -1.0):
        V = Vp / (sign * lam)
        a1 = np.array([V[1], V[0]])
        a2 = np.array([-V[3], -V[2]])
        if np.linalg.norm(a2) < 1e-12:
            continue
        a1 /= np.linalg.norm(a1)
        a2 /= np.linalg.norm(a2)
        R1 = np.array([[a1[0], -a1[1]], [a1[1], a1[0]]])
        R2 = np.array([[a2[0], -a2[1]], [a2[1], a2[0]]])
        A, b = _translation_system(TABLE1_2D, R1, R2, V)
        t = np.linalg.lstsq(A, b, rcond=None)[0]
        res = float(np.linalg.norm(_values(TABLE1_2D, _hom(R1, t[:2]), _hom(R2, t[2:])) - V))
        if best is None or res < best[0]:
            best = (res, R1, R2, t)
    if best is None:
        return GenericCalibration.failure("calibrate_noncentral_2d: R'' coefficients vanish", KIND, 2, fits)
    _, R1, R2, t = best
    return _finish(P, (R1, R2), (t[:2], t[2:]), c, s, fits)


# ----------------------------------------------------------------------------------------------
# 2D camera, linear calibration object (Sect. 2.2, Table 2)


def calibrate_noncentral_2d_linear(points: np.ndarray, options: NonCentralOptions | None = None
                                   ) -> tuple[GenericCalibration, ...]:
    """2D non-central camera from three views of a LINEAR calibration object, the line Y = 0 of
    its frame (Sect. 2.2, Table 2, ``TABLE2_2D_LINEAR``). The paper omits the motion extraction;
    the one here is derived from Table 2's values.

    points (n, 3, 2) with points[..., 1] == 0; n >= 6. With V' = lambda V, a = V'_1 = lambda R'_21,
    b = V'_2 = -lambda R''_21, e = V'_4 = lambda (R'_11 R''_21 - R'_21 R''_11) = -(b R'_11 + a R''_11):
    squaring gives R'_11 = (a^2 - b^2 - e^2) / (2 e b), R''_11 = (b^2 - a^2 - e^2) / (2 e a) (scale
    free), then lambda^2 = (a^2 + b^2) / (2 - R'_11^2 - R''_11^2). The sign of lambda is the mirror
    in the first line (both signs returned). With the rotations known, V_3, V_5, V_6 are linear in
    (t', t'') (a one-parameter family t0 + mu n) and V_7 = t'_1 t''_2 - t'_2 t''_1 is quadratic in
    mu: its two roots both reproduce the tensor exactly (verified numerically), so the data of
    three views of a line do not determine the motion uniquely.

    Returns a tuple of candidates (GenericCalibration, each ok, up to 4: the two mirror signs times
    the two roots; a complex pair of roots, from noise, gives its real part once), ordered by the
    residual of the recomputed tensor against the estimate; or a 1-tuple with an ok-False result.
    Needs lines 2 and 3 not parallel to each other nor to line 1 (e, a, b non-zero).
    """
    opts = options or NonCentralOptions()
    where = "calibrate_noncentral_2d_linear"
    P, Pn, c, s = _flat_normalised(points, 2, 1, where, "linear object Y = 0", opts.normalise)
    fits = _fits_for((TABLE2_2D_LINEAR,), Pn, opts.rel_tol) if len(P) else ()
    reason = _unique_or_reason(fits, 6, len(P), where)
    if reason:
        return (GenericCalibration.failure(reason, KIND, 2, fits),)
    Vp = fits[0].coefficients
    a, b, e = Vp[0], Vp[1], Vp[3]
    tiny = 1e-10 * np.abs(Vp).max()
    if min(abs(a), abs(b), abs(e)) <= tiny:
        return (GenericCalibration.failure(
            f"{where}: two of the three lines are parallel (Table 2 coefficients 1, 2 or 4 vanish)",
            KIND, 2, fits),)
    c1 = (a * a - b * b - e * e) / (2 * e * b)
    c2 = (b * b - a * a - e * e) / (2 * e * a)
    if abs(c1) > 1 + 1e-6 or abs(c2) > 1 + 1e-6 or 2 - c1 * c1 - c2 * c2 <= 0:
        return (GenericCalibration.failure(
            f"{where}: no real rotation fits the tensor (cosines {c1:.3g}, {c2:.3g}; a line nearly "
            f"parallel to another, with noise)", KIND, 2, fits),)
    c1, c2 = float(np.clip(c1, -1, 1)), float(np.clip(c2, -1, 1))
    lam = float(np.sqrt((a * a + b * b) / (2 - c1 * c1 - c2 * c2)))
    cands = []
    for sign in (1.0, -1.0):
        V = Vp / (sign * lam)
        s1, s2 = V[0], -V[1]
        u1 = np.array([c1, s1]) / np.hypot(c1, s1)
        u2 = np.array([c2, s2]) / np.hypot(c2, s2)
        R1 = np.array([[u1[0], -u1[1]], [u1[1], u1[0]]])
        R2 = np.array([[u2[0], -u2[1]], [u2[1], u2[0]]])
        A, bb = _translation_system(TABLE2_2D_LINEAR, R1, R2, V)  # V3, V5, V6
        U, sv, Wt = np.linalg.svd(A)
        t0 = Wt[:3].T @ ((U.T @ bb)[:3] / sv[:3])
        nv = Wt[3]

        def bil(x, y):
            return x[0] * y[3] - x[1] * y[2]

        q2 = bil(nv, nv)
        q1 = bil(t0, nv) + bil(nv, t0)
        q0 = bil(t0, t0) - V[6]
        roots = np.roots([q2, q1, q0]) if abs(q2) > 1e-14 else np.array([-q0 / q1])
        if np.iscomplexobj(roots) and np.any(np.abs(roots.imag) > 0):
            roots = np.array([roots[0].real])
        for mu in np.real(roots):
            t = t0 + mu * nv
            res = float(np.linalg.norm(_values(TABLE2_2D_LINEAR, _hom(R1, t[:2]), _hom(R2, t[2:])) - V))
            cands.append((res, R1, R2, t))
    cands.sort(key=lambda x: x[0])
    return tuple(_finish(P, (R1, R2), (t[:2], t[2:]), c, s, fits) for _, R1, R2, t in cands)


# ----------------------------------------------------------------------------------------------
# 3D camera, 3D object (Sect. 2.3, Table 3)


def calibrate_noncentral_3d(points: np.ndarray,
                            options: NonCentralOptions | None = None) -> GenericCalibration:
    """3D non-central camera from three views of a 3D calibration object (Sect. 2.3, eq. 3,
    Table 3: V is the minor without row 1, W the minor without row 2, ``TABLE3_V``, ``TABLE3_W``).

    points (n, 3, 3), object points in general position; n >= 29. Steps (the paper's, in Table 3's
    numbering): V' = lambda V and W' = mu W by linear least squares, separately;
    1) lambda = |(V'_8, V'_9, V'_10)|, mu = |(W'_1, W'_2, W'_3)| (both are the row R'_3.);
    2) V = V' / lambda, W = W' / mu, and W = -W if V_8 W_1 + V_9 W_2 + V_10 W_3 < 0;
    3) R' = [-W_15..17; -V_15..17; V_8..10], R'' = [W_18..20; V_18..20; -V_11..13] (rows); if
       det R' < 0, V and W change sign; both matrices are replaced by the nearest rotation (SVD);
    4) t', t'' by linear least squares from all coefficients affine in the translations (the
       paper's 15 equations V14, V21, W21, V25, W25, ..., V36, W36, plus W7, the second copy of
       t'_3 - t''_3).
    Returns a GenericCalibration (fits: V, W). ok False if either tensor is not unique up to
    scale, or if det R'' < 0 after the sign step (inconsistent tensors).
    """
    opts = options or NonCentralOptions()
    where = "calibrate_noncentral_3d"
    P = _check_points(points, 3, where)
    c, s = _normaliser(P, opts.normalise)
    Pn = s * (P - c[None])
    fits = _fits_for((TABLE3_V, TABLE3_W), Pn, opts.rel_tol) if len(P) else ()
    reason = _unique_or_reason(fits, 29, len(P), where)
    if reason:
        return GenericCalibration.failure(reason, KIND, 3, fits)
    vn = {n: x for n, x in zip(TABLE3_V.numbers, fits[0].coefficients)}
    wn = {n: x for n, x in zip(TABLE3_W.numbers, fits[1].coefficients)}
    lam = np.linalg.norm([vn[8], vn[9], vn[10]])
    mu = np.linalg.norm([wn[1], wn[2], wn[3]])
    if lam <= 1e-12 or mu <= 1e-12:
        return GenericCalibration.failure(f"{where}: the R'_3. coefficients vanish", KIND, 3, fits)
    V = {n: x / lam for n, x in vn.items()}
    W = {n: x / mu for n, x in wn.items()}
    if V[8] * W[1] + V[9] * W[2] + V[10] * W[3] < 0:
        W = {n: -x for n, x in W.items()}

    def rotations(V, W):
        R1 = np.array([[-W[15], -W[16], -W[17]], [-V[15], -V[16], -V[17]], [V[8], V[9], V[10]]])
        R2 = np.array([[W[18], W[19], W[20]], [V[18], V[19], V[20]], [-V[11], -V[12], -V[13]]])
        return R1, R2

    R1, R2 = rotations(V, W)
    if np.linalg.det(R1) < 0:
        V = {n: -x for n, x in V.items()}
        W = {n: -x for n, x in W.items()}
        R1, R2 = rotations(V, W)
    if np.linalg.det(R2) <= 0:
        return GenericCalibration.failure(
            f"{where}: det R'' = {np.linalg.det(R2):.3g} after the sign step (inconsistent tensors)",
            KIND, 3, fits)
    R1, R2 = _nearest_rotation(R1), _nearest_rotation(R2)
    Av, bv = _translation_system(TABLE3_V, R1, R2, np.array([V[n] for n in TABLE3_V.numbers]))
    Aw, bw = _translation_system(TABLE3_W, R1, R2, np.array([W[n] for n in TABLE3_W.numbers]))
    t = np.linalg.lstsq(np.vstack([Av, Aw]), np.concatenate([bv, bw]), rcond=None)[0]
    return _finish(P, (R1, R2), (t[:3], t[3:]), c, s, fits)


# ----------------------------------------------------------------------------------------------
# 3D camera, planar object (Sect. 2.4)


def _closest_point_to_lines(o: np.ndarray, u: np.ndarray):
    """Least-squares point nearest to lines (o (n, 3), unit u (n, 3)); None if ill-conditioned."""
    Pm = np.eye(3)[None] - u[:, :, None] * u[:, None, :]
    A = Pm.sum(axis=0)
    b = np.einsum("nij,nj->i", Pm, o)
    w = np.linalg.eigvalsh(A)
    if w[0] <= 1e-9 * w[-1]:
        return None
    return np.linalg.solve(A, b)


def mirror_solution(cal: GenericCalibration) -> GenericCalibration:
    """The mirror image of a planar-object solution in the plane Z = 0 of the first object
    (Sect. 2.4: the other sign of lambda). With D = S = diag(1, 1, -1): R_obj_from_ref[v] ->
    S R_obj_from_ref[v] D, t_obj_from_ref[v] -> S t_obj_from_ref[v] (object points with Z = 0 map
    to D x_ref), rays (o, u) -> (D o, D u). Fits and residuals are unchanged."""
    if not cal.ok:
        return cal
    if cal.R_obj_from_ref.shape[1:] != (3, 3):
        raise InputError(f"mirror_solution: needs a 3D result, got R {cal.R_obj_from_ref.shape}")
    D = np.diag([1.0, 1.0, -1.0])
    R = np.einsum("ij,vjk,kl->vil", D, cal.R_obj_from_ref, D)
    t = cal.t_obj_from_ref @ D
    return GenericCalibration(ok=True, reason=cal.reason, kind=cal.kind, R_obj_from_ref=R,
                              t_obj_from_ref=t, origins=cal.origins @ D,
                              directions=cal.directions @ D, fits=cal.fits,
                              rms_distance=cal.rms_distance)


def calibrate_noncentral_planar(points: np.ndarray,
                                options: NonCentralOptions | None = None) -> GenericCalibration:
    """3D non-central camera from three views of a PLANAR calibration object Z = 0 (Sect. 2.4).

    points (n, 3, 3) with points[..., 2] == 0; n >= 13 (so that V and W alone, 14 coefficients
    each, are determined up to scale). Steps:
    - V and W (Table 3's minors without rows 1 and 2, restricted to the 19 coefficients free of
      index 3: ``PLANAR_V``, ``PLANAR_W``) up to ONE common scale lambda, by one linear system in
      which their 5 shared coefficients (R'_31, R'_32, -R''_31, -R''_32, t'_3 - t''_3) are single
      unknowns (23 unknowns, two rows per sample);
    - eq. 4: lambda R'_3j = V'_8, V'_9 and lambda R''_3k = -V'_11, -V'_12 (Table 3 numbers);
    - eqs. 5, 6: the rank-3 system M x = (V'_22, V'_23, V'_26, V'_27), and the same M with W',
      gives (R'_21, R'_22, R''_21, R''_22) = a_1..4 + l_1 n and (R'_11, R'_12, R''_11, R''_12) =
      a_5..8 + l_2 n, n = (V'_8, V'_9, -V'_11, -V'_12) (a: minimum-norm solutions);
    - the orthonormality of the first two columns of R' and R'' (6 equations, linear in
      l_1, l_2 and l_1^2 + l_2^2 + 1/lambda^2), by least squares; lambda up to sign;
    - third columns as cross products, nearest rotations (SVD); t', t'' by linear least squares
      from the coefficients affine in the translations (V14, V25, V29, V34, V35 and the W ones,
      Table 3 numbers, with W7 = V14);
    - the two signs of lambda are the two mirror solutions (exact, both); returned is the one whose
      point nearest to all rays lies on the ``options.camera_side`` side of the first object's
      plane (+1: Z > 0); ``mirror_solution`` gives the other. If that point is undetermined (rays
      nearly parallel) or lies in the plane, lambda > 0 is returned and a warning logged;
    - the rays are oriented from the camera towards the objects: the camera lies on the chosen side
      of the first plane, so each ray crosses it towards the other side (direction Z component of
      sign -camera_side). (The other algorithms cannot orient their rays: three points on a line
      do not tell where the camera is; they orient each ray from its first view's point towards
      its last view's, ``rays_from_points``.)
    Returns a GenericCalibration (fits: V alone, W alone (14 coefficients each, Table 6's
    NC-2D row reads V as r/14), then the joint system used).
    """
    opts = options or NonCentralOptions()
    where = "calibrate_noncentral_planar"
    P, Pn, c, s = _flat_normalised(points, 3, 2, where, "planar object Z = 0", opts.normalise)
    if len(P) == 0:
        return GenericCalibration.failure(f"{where}: need at least 13 samples, got 0", KIND, 3)
    A, w_idx = _planar_joint_matrix(Pn)
    fits = _fits_for((PLANAR_V, PLANAR_W), Pn, opts.rel_tol) + (fit_tensor(A, opts.rel_tol),)
    reason = _unique_or_reason(fits[2:], 13, len(P), where)
    if reason:
        return GenericCalibration.failure(reason, KIND, 3, fits)
    x = fits[2].coefficients
    Vp = dict(zip(PLANAR_V.numbers, x[: PLANAR_V.n_coefficients]))
    Wp = dict(zip(PLANAR_W.numbers, x[w_idx]))
    v = np.array([Vp[8], Vp[9]])           # lambda R'_3j
    w = np.array([-Vp[11], -Vp[12]])       # lambda R''_3k
    nvec = np.concatenate([v, w])
    if np.linalg.norm(v) < 1e-12 or np.linalg.norm(w) < 1e-12:
        return GenericCalibration.failure(
            f"{where}: R'_3. or R''_3. vanishes (an object plane parallel to the first one)",
            KIND, 3, fits)
    # M x = b: V'(4,j,k) = R'_2j (lambda R''_3k) - (lambda R'_3j) R''_2k, x = (R'_21, R'_22, R''_21, R''_22)
    M = np.zeros((4, 4))
    for r, (j, k) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
        M[r, j] = w[k]
        M[r, 2 + k] = -v[j]
    bV = np.array([Vp[22], Vp[23], Vp[26], Vp[27]])
    bW = np.array([Wp[22], Wp[23], Wp[26], Wp[27]])
    U, sv, Wt = np.linalg.svd(M)
    pinv3 = Wt[:3].T @ np.diag(1.0 / sv[:3]) @ U[:, :3].T
    aV, aW = pinv3 @ bV, pinv3 @ bW  # rows 2 and rows 1 of the first two columns
    rowsL, rhs = [], []
    for p, q, u in ((aV[:2], aW[:2], v), (aV[2:], aW[2:], w)):
        for j in (0, 1):
            rowsL.append([2 * p[j] * u[j], 2 * q[j] * u[j], u[j] ** 2])
            rhs.append(1 - p[j] ** 2 - q[j] ** 2)
        rowsL.append([p[0] * u[1] + p[1] * u[0], q[0] * u[1] + q[1] * u[0], u[0] * u[1]])
        rhs.append(-(p[0] * p[1] + q[0] * q[1]))
    l1, l2, L = np.linalg.lstsq(np.array(rowsL), np.array(rhs), rcond=None)[0]
    inv_lam2 = L - l1 * l1 - l2 * l2
    if not inv_lam2 > 0:
        return GenericCalibration.failure(
            f"{where}: no real scale (1/lambda^2 = {inv_lam2:.3g} from the orthonormality system)",
            KIND, 3, fits)
    lam = 1.0 / np.sqrt(inv_lam2)
    rows2 = aV + l1 * nvec
    rows1 = aW + l2 * nvec
    sols = []
    for sign in (1.0, -1.0):
        ls = sign * lam
        Rs = []
        for off, u in ((0, v), (2, w)):
            c1 = np.array([rows1[off], rows2[off], u[0] / ls])
            c2 = np.array([rows1[off + 1], rows2[off + 1], u[1] / ls])
            Rs.append(_nearest_rotation(np.column_stack([c1, c2, np.cross(c1, c2)])))
        Vn = np.array([Vp[n] for n in PLANAR_V.numbers]) / ls
        Wn = np.array([Wp[n] for n in PLANAR_W.numbers]) / ls
        Av, bv = _translation_system(PLANAR_V, Rs[0], Rs[1], Vn)
        Aw, bw = _translation_system(PLANAR_W, Rs[0], Rs[1], Wn)
        t = np.linalg.lstsq(np.vstack([Av, Aw]), np.concatenate([bv, bw]), rcond=None)[0]
        sols.append(_finish(P, Rs, (t[:3], t[3:]), c, s, fits))
    if not sols[0].ok:
        return sols[0]
    cpt = _closest_point_to_lines(sols[0].origins, sols[0].directions)
    scale = max(1.0, float(np.abs(P).max()))
    if cpt is None or abs(cpt[2]) <= 1e-9 * scale:
        log.warning("%s: camera side undetermined (rays nearly parallel or camera in the first "
                    "plane); returning lambda > 0", where)
        return sols[0]
    # the mirror maps the nearest point z -> -z, so the one returned has it on camera_side
    return _orient_planar(sols[0] if np.sign(cpt[2]) == opts.camera_side else sols[1],
                          opts.camera_side)


def _orient_planar(cal: GenericCalibration, side: int) -> GenericCalibration:
    """Orient the rays from the camera towards the first object: with the camera on the ``side``
    (+1: Z > 0) of the first object's plane, every ray meets that plane going towards -side Z."""
    flip = np.sign(cal.directions[:, 2]) == side
    if not np.any(flip):
        return cal
    dirs = np.where(flip[:, None], -cal.directions, cal.directions)
    return GenericCalibration(ok=cal.ok, reason=cal.reason, kind=cal.kind,
                              R_obj_from_ref=cal.R_obj_from_ref, t_obj_from_ref=cal.t_obj_from_ref,
                              origins=cal.origins, directions=dirs, fits=cal.fits,
                              rms_distance=cal.rms_distance)

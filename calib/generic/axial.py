"""Generic calibration of axial cameras (Ramalingam and Sturm 2017, Sects. 4, 5 and 6).

An axial camera's rays all meet one line, the camera axis (Sect. 4): stereo pairs, aligned
multi-camera rigs, a central camera on the axis of a mirror of revolution.

Frames. ``ref`` is the object's frame in the first view (the paper's first object coordinate
system); a view v's object pose is x_obj_v = R_obj_from_ref[v] x_ref + t_obj_from_ref[v]. The
paper's (R', t') of the second object map its points into the first object's frame:
R' = R_obj_from_ref[1]^T, t' = -R' t_obj_from_ref[1]. As in Sect. 5.1, the algorithms work in
an *axis frame* of each object, in which the camera axis is the Z axis: its origin is the axis
point closest to the object frame's origin, its Z axis the axis direction, its X axis the unit
vector perpendicular to the axis closest to the object frame's X axis (or Y axis, when X is
nearly parallel to the axis); see ``axis_frame``. All results are reported in ``ref``.

Lines. A line is the Pluecker pair (d, m): unit direction d and moment m = p x d for any point p
of it (``PlueckerLine``). Its 4x4 Pluecker matrix (Sect. 4) is
K = [[ [d]_x, m ], [ -m^T, 0 ]]: for homogeneous points Q, P, Q^T K P = 0 iff the line QP meets
(is coplanar with) the line; the paper's [L]_x equals K up to sign, with A = d, B = -m
(scripts/derive_axial_tensors.py checks this and everything below symbolically).

Algorithms.
- ``axial_two_view`` (Sect. 5.1, 3D object, two views): the 4x4 matching tensor
  F ~ K [[R', t'], [0, 1]] (eq. 8), linear in the 16 products Q_i Q'_j, estimated linearly.
  It gives the camera axis in both object frames (the left and right null spaces of F, rank 2)
  and the rotation R' up to a 2-fold ambiguity (theta and theta + pi about the axis, because F
  is known up to sign); the translation of the second object along the axis cannot be
  recovered (F does not depend on it). A complete calibration is not possible from two views.
- ``calibrate_axial`` (Sect. 5.2, 3D object, three or more views): the pairs (1, v) give the
  axis and each rotation up to theta / theta + pi; the collinearity of Q, Q', Q'' (the 3x3
  minors of the 4x3 matrix M of Sect. 5.2, in the first object's axis frame) selects the sign
  combination and gives t'_3, t''_3 by linear least squares; the rays are then fitted to the
  aligned points, constrained to meet the axis.
- ``axial_planar_two_view`` (Sect. 6.1, planar objects, two views): the 3x3 tensor of eq. 9,
  a rank-2 matrix (a fundamental matrix whose epipoles are where the camera axis pierces the
  two planes). It gives only the intersections of the axis with both object planes (its left
  and right null vectors); the axis direction and the pose are not determined (7 degrees of
  freedom against 10 unknowns). The paper refers the extraction of R' (2 to 4 solutions) and the
  three-view planar calibration to another work; they are not implemented here.
- ``axial_rank`` (Table 6): the coefficient matrix of the two-view axial tensor (eq. 8, or
  eq. 9 for planar objects) on any correspondences, its singular values and null-space
  dimension: 1 for exact axial data; larger for central data (more lines meet all rays), 0 for
  non-central data (no consistent axis). Derived null-space dimensions (checked in the tests):
  eq. 8 on 3D data 1 (axial) / 3 (central: the lines through the centre) / 0 (non-central),
  on planar data 8 / 10 / 7 (the 7 monomials with Q_3 or Q'_3 vanish); eq. 9 on planar data
  1 / 3 / 0. Table 6's row for the axial algorithm reads r/10: a system of 10 coefficients
  that this paper does not spell out (neither the 16 of eq. 8 nor the 9 of eq. 9), so its
  entries are not reproduced here.

Note on Sect. 5.2's sign test: the minor of M without its third row vanishes not for one but
for four of the 16 sign combinations: those where Q'_1, Q'_2 share a sign and Q''_1, Q''_2 share
a sign (all rays' projections along the axis are lines through the axis, so a rotation by pi
about the axis keeps them collinear). This minor thus only rejects the 12 combinations that are
reflections; the remaining four (theta or theta + pi for each of the second and third objects)
are decided here by the residual of the least squares for t'_3, t''_3, which vanishes only for
the right one (derive_axial_tensors.py, check 5). It stays ambiguous when all rays are
perpendicular to the axis.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from calib.errors import InputError
from calib.generic.result import (DEFAULT_REL_TOL, GenericCalibration, TensorFit,
                                   fit_tensor, point_ray_distances, points_to_ref)

__all__ = [
    "PlueckerLine",
    "AxialOptions",
    "AxialTwoView",
    "AxialPlanarTwoView",
    "pluecker_matrix",
    "axis_frame",
    "axial_coefficient_matrix",
    "axial_rank",
    "axial_two_view",
    "axial_planar_two_view",
    "calibrate_axial",
]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------------
# Pluecker lines (Sect. 4)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def pluecker_matrix(direction: np.ndarray, moment: np.ndarray) -> np.ndarray:
    """The 4x4 Pluecker matrix K = [[ [d]_x, m ], [ -m^T, 0 ]] of the line (d, m) (Sect. 4, the
    paper's [L]_x up to sign): Q^T K P = 0 iff the line through the homogeneous points Q, P
    meets the line; K X = 0 for the points X of the line; K Q is the plane spanned by the line
    and Q (up to sign)."""
    d = np.asarray(direction, dtype=float)
    m = np.asarray(moment, dtype=float)
    if d.shape != (3,) or m.shape != (3,):
        raise InputError(f"pluecker_matrix: need direction (3,) and moment (3,), got {d.shape}, {m.shape}")
    K = np.zeros((4, 4))
    K[:3, :3] = _skew(d)
    K[:3, 3] = m
    K[3, :3] = -m
    return K


def _as_lines(origins, directions, where: str):
    o = np.asarray(origins, dtype=float)
    u = np.asarray(directions, dtype=float)
    if o.shape != u.shape or o.ndim < 1 or o.shape[-1] != 3:
        raise InputError(f"{where}: origins and directions must both be (..., 3), got {o.shape}, {u.shape}")
    nrm = np.linalg.norm(u, axis=-1, keepdims=True)
    if np.any(nrm <= 0):
        raise InputError(f"{where}: directions {u.shape} include a zero vector")
    return o, u / nrm


@dataclass(frozen=True)
class PlueckerLine:
    """A 3D line (the camera axis of Sect. 4) as unit ``direction`` (3,) and ``moment`` (3,) =
    p x direction for any point p of the line (metres). Frame: whatever frame the caller uses.

    ``from_point_direction`` / ``from_points`` build one; ``point`` is the line's point closest
    to the frame origin; ``distance(points)``, ``line_distance(origins, directions)`` and
    ``meets(origins, directions, tol)`` are vectorised over points / lines; ``transformed``
    maps the line to another frame."""

    direction: np.ndarray
    moment: np.ndarray

    def __post_init__(self):
        d = np.asarray(self.direction, dtype=float)
        m = np.asarray(self.moment, dtype=float)
        if d.shape != (3,) or m.shape != (3,):
            raise InputError(f"PlueckerLine: need direction (3,) and moment (3,), got {d.shape}, {m.shape}")
        n = np.linalg.norm(d)
        if not np.isfinite(n) or n <= 0 or not np.all(np.isfinite(m)):
            raise InputError("PlueckerLine: direction must be finite and non-zero, moment finite")
        d = d / n
        m = m / n
        # enforce the Pluecker constraint d . m = 0
        m = m - d * (d @ m)
        object.__setattr__(self, "direction", d)
        object.__setattr__(self, "moment", m)

    @classmethod
    def from_point_direction(cls, point, direction) -> "PlueckerLine":
        p = np.asarray(point, dtype=float)
        d = np.asarray(direction, dtype=float)
        if p.shape != (3,) or d.shape != (3,):
            raise InputError(f"PlueckerLine.from_point_direction: need (3,) and (3,), got {p.shape}, {d.shape}")
        nd = np.linalg.norm(d)
        if nd <= 0:
            raise InputError("PlueckerLine.from_point_direction: zero direction")
        d = d / nd
        return cls(d, np.cross(p, d))

    @classmethod
    def from_points(cls, X1, X2) -> "PlueckerLine":
        """The line through two homogeneous points X1, X2 (4,) (at most one of them at
        infinity): direction w1 x2 - w2 x1, moment x1 x x2 (then normalised)."""
        X1 = np.asarray(X1, dtype=float)
        X2 = np.asarray(X2, dtype=float)
        if X1.shape != (4,) or X2.shape != (4,):
            raise InputError(f"PlueckerLine.from_points: need two (4,) points, got {X1.shape}, {X2.shape}")
        d = X1[3] * X2[:3] - X2[3] * X1[:3]
        m = np.cross(X1[:3], X2[:3])
        return cls(d, m)

    @property
    def point(self) -> np.ndarray:
        """The line's point closest to the frame origin, d x m (3,)."""
        return np.cross(self.direction, self.moment)

    def matrix(self) -> np.ndarray:
        """The 4x4 Pluecker matrix (``pluecker_matrix``)."""
        return pluecker_matrix(self.direction, self.moment)

    def distance(self, points) -> np.ndarray:
        """Distances (...) of points (..., 3) to the line: |x x d - m|."""
        X = np.asarray(points, dtype=float)
        if X.ndim < 1 or X.shape[-1] != 3:
            raise InputError(f"PlueckerLine.distance: points must be (..., 3), got {X.shape}")
        return np.linalg.norm(np.cross(X, self.direction) - self.moment, axis=-1)

    def line_distance(self, origins, directions) -> np.ndarray:
        """Shortest distances (...) between this line and the lines through origins (..., 3)
        along directions (..., 3): |d . m2 + d2 . m| / |d x d2| (the reciprocal product), or the
        point distance for parallel lines."""
        o, u = _as_lines(origins, directions, "PlueckerLine.line_distance")
        m2 = np.cross(o, u)
        cr = np.linalg.norm(np.cross(self.direction, u), axis=-1)
        recip = np.abs(m2 @ self.direction + u @ self.moment)
        par = self.distance(o)
        with np.errstate(divide="ignore", invalid="ignore"):
            gen = recip / cr
        return np.where(cr > 1e-12, gen, par)

    def meets(self, origins, directions, tol: float = 1e-9) -> np.ndarray:
        """True (...) where the lines (origins, directions) pass within tol (metres) of this
        line (they meet it, or are parallel to it within tol)."""
        return self.line_distance(origins, directions) <= tol

    def transformed(self, R_b_from_a, t_b_from_a) -> "PlueckerLine":
        """This line (in frame a) expressed in frame b: d_b = R d, m_b = R m + t x (R d)."""
        R = np.asarray(R_b_from_a, dtype=float)
        t = np.asarray(t_b_from_a, dtype=float)
        if R.shape != (3, 3) or t.shape != (3,):
            raise InputError(f"PlueckerLine.transformed: need R (3,3), t (3,), got {R.shape}, {t.shape}")
        d = R @ self.direction
        return PlueckerLine(d, R @ self.moment + np.cross(t, d))


def axis_frame(axis: PlueckerLine) -> tuple[np.ndarray, np.ndarray]:
    """The axis frame of Sect. 5.1 for a line given in some frame a: (R_axis_from_a (3, 3),
    t_axis_from_a (3,)) such that the line is the Z axis of the new frame, oriented along
    axis.direction, with origin at the line's point closest to a's origin and X axis the unit
    vector perpendicular to the line closest to a's X axis (a's Y axis if X is within about
    8 degrees of the line)."""
    d = axis.direction
    e = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.99 else np.array([0.0, 1.0, 0.0])
    x = e - d * (d @ e)
    x /= np.linalg.norm(x)
    y = np.cross(d, x)
    S = np.stack([x, y, d])
    return S, -S @ axis.point


# --------------------------------------------------------------------------------------------
# options and results


@dataclass(frozen=True, kw_only=True)
class AxialOptions:
    """Options of the axial algorithms.

    rel_tol: singular values of the (column-scaled) coefficient matrix at or below
    rel_tol * largest count as zero (``fit_tensor``); more than one zero means the tensor is not
    unique and the algorithm fails.
    normalize: apply a similarity per view (centroid to 0, RMS distance sqrt(3), or sqrt(2) in
    the plane) to the object points before estimating a tensor (Hartley-style conditioning).
    ambiguity_ratio: Sect. 5.2's sign combination is accepted only if its residual is below
    ambiguity_ratio times that of the next best combination.
    constrain_rays: fit the rays constrained to meet the estimated axis (Sect. 4: "camera rays
    will be constrained to cut the camera axis"); False: the unconstrained best line through
    each sample's aligned points, its origin the point of the line closest to the axis.
    max_null_ratio: the data are accepted as axial only if the smallest singular value of a
    tensor's coefficient matrix is at most max_null_ratio times the second smallest (a distinct
    least-squares solution; Table 6's 'NS', no solution, shows as a ratio near 1: non-central
    data, or noise too large to tell).
    max_rms_distance: if set (metres), fail when the RMS distance of the aligned object points
    to their rays exceeds it.
    """

    rel_tol: float = DEFAULT_REL_TOL
    normalize: bool = True
    ambiguity_ratio: float = 0.5
    constrain_rays: bool = True
    max_null_ratio: float = 0.5
    max_rms_distance: float | None = None

    def __post_init__(self):
        if not (0 < self.rel_tol < 1):
            raise InputError(f"AxialOptions: rel_tol must be in (0, 1), got {self.rel_tol}")
        if not (0 < self.ambiguity_ratio <= 1):
            raise InputError(f"AxialOptions: ambiguity_ratio must be in (0, 1], got {self.ambiguity_ratio}")
        if not (self.max_null_ratio > 0):
            raise InputError(f"AxialOptions: max_null_ratio must be > 0, got {self.max_null_ratio}")
        if self.max_rms_distance is not None and not (self.max_rms_distance > 0):
            raise InputError(f"AxialOptions: max_rms_distance must be > 0 or None, got {self.max_rms_distance}")


@dataclass(frozen=True)
class AxialTwoView:
    """What two views of a 3D object give for an axial camera (Sect. 5.1).

    ok / reason: success flag and the reason of a failure. fit: the TensorFit of eq. 8 (16
    coefficients Q_i Q'_j, row-major F). F (4, 4): the tensor in the unnormalised object
    coordinates, unit Frobenius norm (x_ref^T F x_obj2 = 0 for homogeneous points).
    axis_ref: the camera axis in the first object's frame; axis_obj: in the second object's
    frame (oriented so that R_obj_from_ref maps axis_ref.direction onto it).
    R_obj_from_ref (2, 3, 3), t_obj_from_ref (2, 3): the two candidate poses of the second object
    (rotations theta and theta + pi about the axis), each with its translation along the axis set
    so that the axis point closest to the first frame's origin maps to the axis point closest to
    the second frame's origin. The true translation is t_obj_from_ref[k] + z axis_obj.direction
    for an unknown z (metres): two views do not determine it.
    structure_residual: |F_c - its 2x2 block| / |F_c| in the axis frames (0 for exact data).
    """

    ok: bool
    reason: str
    fit: TensorFit | None = None
    F: np.ndarray | None = None
    axis_ref: PlueckerLine | None = None
    axis_obj: PlueckerLine | None = None
    R_obj_from_ref: np.ndarray | None = None
    t_obj_from_ref: np.ndarray | None = None
    structure_residual: float = float("nan")


@dataclass(frozen=True)
class AxialPlanarTwoView:
    """What two views of a planar object give for an axial camera (Sect. 6.1).

    ok / reason: as usual. fit: the TensorFit of eq. 9 (9 coefficients q_i q'_j with
    q = (X, Y, 1), row-major F). F (3, 3): the rank-2 tensor (rank enforced), unit norm, in
    plane coordinates: q_ref^T F q_obj2 = 0.
    pierce_ref (3,): where the camera axis meets the first object's plane Z = 0 (first object
    frame, metres; the left null vector of F); pierce_obj (3,): where it meets the second
    object's plane (second object frame; the right null vector). NaN when the axis is parallel
    to that plane (the null vector is then at infinity; see the homogeneous ``null_left``,
    ``null_right`` (3,)). F's other 3 degrees of freedom (the correspondence between the pencils
    of lines through the two pierce points, traces of the planes through the axis) constrain the
    axis direction, R' and t' without determining them; they are not extracted here.
    """

    ok: bool
    reason: str
    fit: TensorFit | None = None
    F: np.ndarray | None = None
    pierce_ref: np.ndarray | None = None
    pierce_obj: np.ndarray | None = None
    null_left: np.ndarray | None = None
    null_right: np.ndarray | None = None


# --------------------------------------------------------------------------------------------
# input checks, normalisation, coefficient matrices


def _check_points(points, where: str, min_views: int) -> np.ndarray:
    P = np.asarray(points, dtype=float)
    if P.ndim != 3 or P.shape[2] != 3 or P.shape[1] < min_views or P.shape[0] < 1:
        raise InputError(f"{where}: points must have shape (n >= 1, V >= {min_views}, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise InputError(f"{where}: points {P.shape} have non-finite entries")
    return P


def _check_options(options) -> AxialOptions:
    if options is None:
        return AxialOptions()
    if not isinstance(options, AxialOptions):
        raise InputError(f"axial: options must be AxialOptions, got {type(options).__name__}")
    return options


def _similarity(X: np.ndarray, enabled: bool) -> np.ndarray:
    """Normalising similarity N ((k+1) x (k+1)) of points X (n, k): N @ (x, 1) has centroid 0
    and RMS norm sqrt(k)."""
    k = X.shape[1]
    N = np.eye(k + 1)
    if not enabled:
        return N
    c = X.mean(axis=0)
    rms = float(np.sqrt(np.mean(np.sum((X - c) ** 2, axis=1))))
    s = np.sqrt(k) / rms if rms > 0 else 1.0
    N[:k, :k] *= s
    N[:k, k] = -s * c
    return N


def _hom(X: np.ndarray) -> np.ndarray:
    return np.concatenate([X, np.ones(X.shape[:-1] + (1,))], axis=-1)


def axial_coefficient_matrix(points_a, points_b, *, planar: bool = False) -> np.ndarray:
    """Coefficient matrix of the two-view axial tensor.

    planar False (eq. 8): points_a, points_b (n, 3) (first and second object frames) ->
    A (n, 16) with rows kron((Q, 1), (Q', 1)), so that A @ F.ravel() = 0 for the row-major 4x4
    tensor F. planar True (eq. 9): the points' Z coordinate is ignored (it is 0 on a planar
    object) -> A (n, 9) with rows kron((X, Y, 1), (X', Y', 1)) for the 3x3 tensor.
    """
    a = np.asarray(points_a, dtype=float)
    b = np.asarray(points_b, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3 or b.shape != a.shape:
        raise InputError(f"axial_coefficient_matrix: need two (n, 3) point arrays, got {a.shape}, {b.shape}")
    if planar:
        a, b = a[:, :2], b[:, :2]
    Qa, Qb = _hom(a), _hom(b)
    return np.einsum("ni,nj->nij", Qa, Qb).reshape(len(a), -1)


def _fit_pair(Pa: np.ndarray, Pb: np.ndarray, planar: bool, opts: AxialOptions):
    """Normalised estimate of the two-view tensor: (TensorFit, F_normalised, Na, Nb) with
    F = Na^T F_normalised Nb in the original coordinates."""
    if planar:
        Pa, Pb = Pa[:, :2], Pb[:, :2]
    Na = _similarity(Pa, opts.normalize)
    Nb = _similarity(Pb, opts.normalize)
    k = Pa.shape[1]
    xa = _hom(Pa) @ Na.T
    xb = _hom(Pb) @ Nb.T
    A = np.einsum("ni,nj->nij", xa, xb).reshape(len(xa), -1)
    fit = fit_tensor(A, opts.rel_tol)
    Fn = fit.coefficients.reshape(k + 1, k + 1)
    return fit, Fn, Na, Nb


def axial_rank(points, *, planar: bool = False, views: tuple[int, int] = (0, 1),
               options: AxialOptions | None = None) -> TensorFit:
    """Table 6 of Ramalingam and Sturm 2017: the linear system of the two-view axial tensor
    (eq. 8, 16 coefficients; planar True: eq. 9, 9 coefficients, Z ignored) built from views
    ``views`` of points (n, V, 3), normalised as in the algorithms, and its TensorFit
    (singular values of the column-scaled matrix, ``null_dim`` = number of them at or below
    options.rel_tol times the largest, out of ``n_coefficients``). Exact axial data give
    null_dim 1 (when n is large enough); central data more, non-central data 0."""
    opts = _check_options(options)
    P = _check_points(points, "axial_rank", 2)
    i, j = (int(v) for v in views)
    if not (0 <= i < P.shape[1] and 0 <= j < P.shape[1]) or i == j:
        raise InputError(f"axial_rank: views {views} invalid for points {P.shape}")
    fit, _, _, _ = _fit_pair(P[:, i], P[:, j], bool(planar), opts)
    return fit


# --------------------------------------------------------------------------------------------
# Sect. 5.1: two views of a 3D object


def _rz(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rigid4(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    G = np.eye(4)
    G[:3, :3] = R
    G[:3, 3] = t
    return G


def _line_from_null(Nullv: np.ndarray, N: np.ndarray, where: str):
    """Line through the two homogeneous points (columns of Nullv (4, 2), normalised
    coordinates) mapped back with N^-1; None if it is at infinity or undefined."""
    X = np.linalg.solve(N, Nullv)
    X = X / np.linalg.norm(X, axis=0)
    d = X[3, 0] * X[:3, 1] - X[3, 1] * X[:3, 0]
    m = np.cross(X[:3, 0], X[:3, 1])
    if np.linalg.norm(d) <= 1e-12 * max(np.linalg.norm(m), 1.0):
        log.info("%s: camera axis at infinity", where)
        return None
    return PlueckerLine(d, m)


@dataclass(frozen=True)
class _PairGeometry:
    F: np.ndarray             # (4, 4) unit norm, original coordinates
    axis_obj: PlueckerLine    # in the second object's frame, oriented consistently
    S_obj: np.ndarray         # R_axisobj_from_obj
    theta: float              # rotation about Z, axis frame of obj -> axis frame of ref
    structure_residual: float


def _pair_geometry(F: np.ndarray, Vn_right: np.ndarray, Nb: np.ndarray, S_ref: np.ndarray,
                   t_ref: np.ndarray, where: str):
    """From F (original coordinates), the right null space (normalised, (4, 2)) and the
    reference axis frame: the second object's axis frame (oriented so the rotation between
    axis frames is about +Z) and theta (Sect. 5.1). Returns _PairGeometry or a failure string."""
    axis_obj = _line_from_null(Vn_right, Nb, where)
    if axis_obj is None:
        return "the camera axis (right null space of F) is at infinity"
    G_ref = _rigid4(S_ref, t_ref)
    for flip in (False, True):
        ax = PlueckerLine(-axis_obj.direction, -axis_obj.moment) if flip else axis_obj
        S_obj, t_obj = axis_frame(ax)
        G_obj = _rigid4(S_obj, t_obj)
        Fc = np.linalg.solve(G_ref.T, F) @ np.linalg.inv(G_obj)  # G_ref^-T F G_obj^-1
        B = Fc[:2, :2]
        rot = np.array([(B[0, 0] + B[1, 1]) / 2, (B[1, 0] - B[0, 1]) / 2])
        refl = np.array([(B[0, 0] - B[1, 1]) / 2, (B[0, 1] + B[1, 0]) / 2])
        if np.linalg.norm(rot) >= np.linalg.norm(refl):
            break
    else:  # pragma: no cover - one of the two orientations always has rot >= refl
        return "no consistent axis orientation"
    nrm = np.linalg.norm(Fc)
    if np.linalg.norm(rot) <= 1e-12 * nrm:
        return "the rotation block of F in the axis frames vanishes"
    rest = Fc.copy()
    rest[:2, :2] = 0.0
    # B ~ lambda [[-s, -c], [c, -s]]  ->  rot = lambda (-s, c)
    theta = float(np.arctan2(-rot[0], rot[1]))
    return _PairGeometry(F=F, axis_obj=ax, S_obj=S_obj, theta=theta,
                         structure_residual=float(np.linalg.norm(rest) / nrm))


def _pose_from_axis_frames(S_ref, p_ref, S_obj, p_obj, theta, z):
    """R', t' (object -> ref) for rotation theta about the axis and translation z along it:
    x_ref = S_ref^T (Rz(theta) S_obj (x_obj - p_obj) + z e3) + p_ref. Returns R_obj_from_ref,
    t_obj_from_ref."""
    Rp = S_ref.T @ _rz(theta) @ S_obj
    tp = p_ref + z * S_ref[2] - Rp @ p_obj
    return Rp.T, -Rp.T @ tp


def _pair_tensor_failure(fit: TensorFit, Fn: np.ndarray, opts: AxialOptions, what: str, n_coefficients: int,
                         not_unique: str) -> str | None:
    """Why a two-view tensor cannot be used (not unique, no distinct solution, rank below 2), or
    None."""
    if fit.null_dim > 1:
        return f"{what} is not unique (null space dimension {fit.null_dim} of {n_coefficients}): {not_unique}"
    gap = _gap_failure(fit, opts, what)
    if gap:
        return gap
    sv = np.linalg.svd(Fn, compute_uv=False)
    if sv[1] <= 1e-9 * sv[0]:
        return f"{what} has rank < 2"
    return None


def _gap_failure(fit: TensorFit, opts: AxialOptions, what: str) -> str | None:
    """Reason of failure when the tensor's least-squares solution is not distinct (the smallest
    singular value not clearly below the next one), else None."""
    s = fit.singular_values
    if s[-1] > opts.max_null_ratio * s[-2]:
        return (f"no axial solution stands out for {what} (smallest singular values "
                f"{s[-1]:.3g}, {s[-2]:.3g}; ratio above {opts.max_null_ratio}): the data are not "
                "axial, or too noisy")
    return None


def _min_samples(planar: bool) -> int:
    return 8 if planar else 15


def axial_two_view(points, options: AxialOptions | None = None) -> AxialTwoView:
    """Sect. 5.1 of Ramalingam and Sturm 2017: what two views of a 3D calibration object give
    for an axial camera.

    points (n, V >= 2, 3): object points seen by sample i in views 0 and 1 (further views are
    ignored), in each view's object frame (metres). Estimates the 4x4 tensor
    F ~ K(axis) [[R', t'], [0, 1]] (eq. 8) linearly (n >= 15 samples), then extracts the axis in
    both object frames (the left / right null spaces of F) and, in the axis frames, the rotation
    angle theta from F_c = [[-s, -c], [c, -s]] up to theta + pi. The translation along the axis
    stays unknown (see AxialTwoView).
    """
    opts = _check_options(options)
    P = _check_points(points, "axial_two_view", 2)
    n = P.shape[0]
    if n < _min_samples(False):
        return AxialTwoView(ok=False, reason=f"need at least 15 samples for the 16 coefficients of eq. 8, got {n}")
    fit, Fn, Na, Nb = _fit_pair(P[:, 0], P[:, 1], False, opts)
    why = _pair_tensor_failure(fit, Fn, opts, "the tensor of eq. 8", 16,
                               "more than one line meets all rays (a central camera; rays all parallel to one "
                               "plane), a planar object, or too few distinct samples")
    if why:
        return AxialTwoView(ok=False, fit=fit, reason=why)
    U, s, Vt = np.linalg.svd(Fn)
    F = Na.T @ Fn @ Nb
    F /= np.linalg.norm(F)
    axis_ref = _line_from_null(U[:, 2:], Na, "axial_two_view")
    if axis_ref is None:
        return AxialTwoView(ok=False, fit=fit, reason="the camera axis (left null space of F) is at infinity")
    S_ref, t_ref = axis_frame(axis_ref)
    g = _pair_geometry(F, Vt[2:].T, Nb, S_ref, t_ref, "axial_two_view")
    if isinstance(g, str):
        return AxialTwoView(ok=False, fit=fit, reason=g)
    Rs, ts = [], []
    for th in (g.theta, g.theta + np.pi):
        R, t = _pose_from_axis_frames(S_ref, axis_ref.point, g.S_obj, g.axis_obj.point, th, 0.0)
        Rs.append(R)
        ts.append(t)
    return AxialTwoView(ok=True, reason="", fit=fit, F=F, axis_ref=axis_ref, axis_obj=g.axis_obj,
                        R_obj_from_ref=np.array(Rs), t_obj_from_ref=np.array(ts),
                        structure_residual=g.structure_residual)


# --------------------------------------------------------------------------------------------
# Sect. 5.2: three (or more) views of a 3D object


def _minor_rows(A: np.ndarray, B: np.ndarray, C: np.ndarray):
    """Sect. 5.2: for homogeneous points A, B, C (n, 4) in the first object's axis frame (B, C
    rotated about Z, not yet translated along it), the three minors of M with its third row kept,
    as linear equations [c', c''] (t'_3, t''_3) = -k0: returns (coef (3n, 2), rhs (3n,)).
    Coefficients derived in scripts/derive_axial_tensors.py (check 4)."""
    rows = []
    rhs = []
    for i, j in ((0, 1), (0, 3), (1, 3)):
        ca = B[:, 3] * (A[:, j] * C[:, i] - A[:, i] * C[:, j])
        cb = C[:, 3] * (A[:, i] * B[:, j] - A[:, j] * B[:, i])
        k0 = (A[:, 2] * (B[:, i] * C[:, j] - B[:, j] * C[:, i])
              - B[:, 2] * (A[:, i] * C[:, j] - A[:, j] * C[:, i])
              + C[:, 2] * (A[:, i] * B[:, j] - A[:, j] * B[:, i]))
        rows.append(np.stack([ca, cb], axis=1))
        rhs.append(-k0)
    return np.concatenate(rows), np.concatenate(rhs)


def _minor_no_row3(A, B, C) -> np.ndarray:
    """The minor of M without its third row (rows 1, 2, 4), per sample (n,)."""
    M = np.stack([A[:, [0, 1, 3]], B[:, [0, 1, 3]], C[:, [0, 1, 3]]], axis=2)
    return np.linalg.det(M)


def _solve_signs_t3(A, B0, C0):
    """Try the 16 sign combinations of (Q'_1, Q'_2, Q''_1, Q''_2) (Sect. 5.2). Returns a list of
    (score, signs, (t'_3, t''_3)) sorted by score: the RMS of the row-3-free minor and of the
    least-squares residual of the t_3 equations (dimensionless, the inputs being normalised)."""
    out = []
    for code in range(16):
        sg = [1.0 if (code >> k) & 1 == 0 else -1.0 for k in range(4)]
        B = B0.copy()
        C = C0.copy()
        B[:, 0] *= sg[0]
        B[:, 1] *= sg[1]
        C[:, 0] *= sg[2]
        C[:, 1] *= sg[3]
        m4 = _minor_no_row3(A, B, C)
        coef, rhs = _minor_rows(A, B, C)
        sol, *_ = np.linalg.lstsq(coef, rhs, rcond=None)
        res = coef @ sol - rhs
        score = float(np.sqrt(np.mean(m4 ** 2) + np.mean(res ** 2)))
        out.append((score, tuple(sg), sol))
    out.sort(key=lambda r: r[0])
    return out


def _fit_rays_axial(Pc: np.ndarray, constrain: bool):
    """Rays through the aligned points Pc (n, V, 3) given in the first object's axis frame (axis
    = Z axis). constrain: lines meeting the Z axis (the XY projection through the origin by an
    uncentred SVD, then a total-least-squares line in the (s, Z) plane); else the best 3D line.
    Origins: the point where the line meets the axis (the closest one when it does not, the
    centroid when it is parallel to it). Directions point from the origin towards the points."""
    if constrain:
        xy = Pc[:, :, :2]
        _, _, Vt = np.linalg.svd(xy, full_matrices=False)
        u = Vt[:, 0, :]                                  # (n, 2)
        s = np.einsum("nvi,ni->nv", xy, u)
        z = Pc[:, :, 2]
        sz = np.stack([s, z], axis=2)
        c = sz.mean(axis=1)
        _, _, Wt = np.linalg.svd(sz - c[:, None], full_matrices=False)
        ab = Wt[:, 0, :]                                 # (n, 2): (ds, dz)
        dirs = np.concatenate([ab[:, :1] * u, ab[:, 1:]], axis=1)
        cen = np.concatenate([c[:, :1] * u, c[:, 1:]], axis=1)
    else:
        cen = Pc.mean(axis=1)
        _, _, Vt = np.linalg.svd(Pc - cen[:, None], full_matrices=False)
        dirs = Vt[:, 0, :]
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    # closest point of each line to the Z axis (its meeting point when they meet)
    e3 = np.array([0.0, 0.0, 1.0])
    w = cen                                               # line point minus axis point (origin)
    b = dirs @ e3
    denom = 1.0 - b ** 2
    ok = denom > 1e-12
    lam = np.where(ok, (b * (w @ e3) - np.einsum("ni,ni->n", dirs, w)) / np.where(ok, denom, 1.0), 0.0)
    origins = cen + lam[:, None] * dirs
    ahead = np.einsum("nvi,ni->n", Pc - origins[:, None], dirs)
    dirs = np.where(ahead[:, None] < 0, -dirs, dirs)
    return origins, dirs


def calibrate_axial(points, options: AxialOptions | None = None) -> GenericCalibration:
    """Sect. 5.2 of Ramalingam and Sturm 2017: full calibration of an axial camera from V >= 3
    views of a 3D calibration object.

    points (n, V, 3): the object point seen by sample i in view v, in view v's object frame
    (metres); n >= 15. Steps: the tensors F_1v (eq. 8) of the pairs (1, v); the camera axis in
    the first object's frame (joint left null space of the F_1v) and in each object's frame
    (right null spaces); the rotations theta_v about the axis up to pi (Sect. 5.1); for views
    (1, 2, 3) the 16 sign combinations and the linear least squares for t'_3, t''_3 from the
    minors of M; for each further view v the sign and t_3 of v from the triplet (1, 2, v); a
    final joint least squares of all t_3 over the triplets (1, 2, v). Rays: fitted to each
    sample's aligned points, constrained to meet the axis (options.constrain_rays).

    Returns GenericCalibration (kind "axial", frame ref = first object frame): motions
    R_obj_from_ref (V, 3, 3), t_obj_from_ref (V, 3); rays origins (n, 3) (on the axis),
    directions (n, 3); axis_point (the axis point closest to ref's origin), axis_dir; fits: the
    TensorFits of the pairs (1, v); rms_distance of the aligned points to their rays. Fails
    (ok False) when a tensor is not unique, the axis is at infinity or the sign ambiguity is
    not resolved (e.g. all rays perpendicular to the axis).
    """
    opts = _check_options(options)
    P = _check_points(points, "calibrate_axial", 3)
    n, V, _ = P.shape
    kind = "axial"
    if n < _min_samples(False):
        return GenericCalibration.failure(
            f"need at least 15 samples for the 16 coefficients of eq. 8, got {n}", kind)
    fits, Fns, Ns = [], [], []
    N0 = None
    for v in range(1, V):
        fit, Fn, Na, Nb = _fit_pair(P[:, 0], P[:, v], False, opts)
        fits.append(fit)
        if fit.null_dim > 1:
            return GenericCalibration.failure(
                f"the tensor of eq. 8 for views (1, {v + 1}) is not unique (null space dimension "
                f"{fit.null_dim} of 16): more than one line meets all rays (a central camera; rays all "
                "parallel to one plane), a planar object, or too few distinct samples",
                kind, fits=tuple(fits))
        gap = _gap_failure(fit, opts, f"the tensor of eq. 8 of views (1, {v + 1})")
        if gap:
            return GenericCalibration.failure(gap, kind, fits=tuple(fits))
        N0 = Na
        Fn = Fn / np.linalg.norm(Fn)
        Fns.append(Fn)
        Ns.append(Nb)
    fits = tuple(fits)
    # the axis in the first object's frame: joint left null space of [F_12 ... F_1V]
    U, s, _ = np.linalg.svd(np.concatenate(Fns, axis=1))
    if s[1] <= 1e-9 * s[0]:
        return GenericCalibration.failure("the tensors of eq. 8 have rank < 2", kind, fits=fits)
    axis_ref = _line_from_null(U[:, 2:4], N0, "calibrate_axial")
    if axis_ref is None:
        return GenericCalibration.failure("the camera axis is at infinity", kind, fits=fits)
    S_ref, t_ref = axis_frame(axis_ref)
    p_ref = axis_ref.point
    geos = []
    for k, (Fn, Nb) in enumerate(zip(Fns, Ns)):
        F = N0.T @ Fn @ Nb
        F /= np.linalg.norm(F)
        _, _, Vt = np.linalg.svd(Fn)
        g = _pair_geometry(F, Vt[2:].T, Nb, S_ref, t_ref, "calibrate_axial")
        if isinstance(g, str):
            return GenericCalibration.failure(f"views (1, {k + 2}): {g}", kind, fits=fits)
        geos.append(g)
    # points in the first object's axis frame, views v >= 2 rotated by theta_v about Z
    scale = float(np.sqrt(np.mean(np.sum((P[:, 0] - P[:, 0].mean(axis=0)) ** 2, axis=1))))
    scale = scale if scale > 0 else 1.0
    A = _hom((P[:, 0] @ S_ref.T + t_ref) / scale)
    Bs = []
    for v, g in enumerate(geos, start=1):
        Pv = (P[:, v] - g.axis_obj.point) @ g.S_obj.T @ _rz(g.theta).T
        Bs.append(_hom(Pv / scale))
    ranked = _solve_signs_t3(A, Bs[0], Bs[1])
    best, second = ranked[0], ranked[1]
    log.debug("Sect. 5.2 sign combinations: best %s residual %.3g, next %s residual %.3g",
              best[1], best[0], second[1], second[0])
    if not best[0] < opts.ambiguity_ratio * second[0]:
        return GenericCalibration.failure(
            f"the sign ambiguity of Sect. 5.2 is not resolved (best residual {best[0]:.3g}, next "
            f"{second[0]:.3g}): e.g. rays perpendicular to the axis", kind, fits=fits)
    sg = best[1]
    if sg[0] != sg[1] or sg[2] != sg[3]:
        return GenericCalibration.failure(
            f"Sect. 5.2 selected a reflection (signs {sg}): the data are not axial", kind, fits=fits)
    flips = [sg[0], sg[2]]
    # further views: sign from the triplet (1, 2, v) with view 2 fixed
    B2 = Bs[0].copy()
    B2[:, :2] *= flips[0]
    for v in range(3, V):
        scores = []
        for sgn in (1.0, -1.0):
            C = Bs[v - 1].copy()
            C[:, :2] *= sgn
            m4 = _minor_no_row3(A, B2, C)
            coef, rhs = _minor_rows(A, B2, C)
            sol, *_ = np.linalg.lstsq(coef, rhs, rcond=None)
            res = coef @ sol - rhs
            scores.append(float(np.sqrt(np.mean(m4 ** 2) + np.mean(res ** 2))))
        if not min(scores) < opts.ambiguity_ratio * max(scores):
            return GenericCalibration.failure(
                f"the sign ambiguity of view {v + 1} is not resolved (residuals {scores[0]:.3g}, "
                f"{scores[1]:.3g})", kind, fits=fits)
        flips.append(1.0 if scores[0] <= scores[1] else -1.0)
    # joint least squares of t_3 of views 2..V over the triplets (1, 2, v)
    Bsf = []
    for v in range(1, V):
        Bv = Bs[v - 1].copy()
        Bv[:, :2] *= flips[v - 1]
        Bsf.append(Bv)
    blocks, rhss = [], []
    for v in range(2, V):
        coef, rhs = _minor_rows(A, Bsf[0], Bsf[v - 1])
        blk = np.zeros((len(rhs), V - 1))
        blk[:, 0] = coef[:, 0]
        blk[:, v - 1] = coef[:, 1]
        blocks.append(blk)
        rhss.append(rhs)
    Mt = np.concatenate(blocks)
    bt = np.concatenate(rhss)
    sv = np.linalg.svd(Mt, compute_uv=False)
    if sv[-1] <= 1e-9 * sv[0]:
        return GenericCalibration.failure("the least squares for t'_3, t''_3 is singular", kind, fits=fits)
    t3, *_ = np.linalg.lstsq(Mt, bt, rcond=None)
    t3 = t3 * scale
    Rs = [np.eye(3)]
    ts = [np.zeros(3)]
    for v, g in enumerate(geos, start=1):
        th = g.theta + (np.pi if flips[v - 1] < 0 else 0.0)
        R, t = _pose_from_axis_frames(S_ref, p_ref, g.S_obj, g.axis_obj.point, th, t3[v - 1])
        Rs.append(R)
        ts.append(t)
    R_all = np.array(Rs)
    t_all = np.array(ts)
    X_ref = points_to_ref(P, R_all, t_all)
    Pc = X_ref @ S_ref.T + t_ref
    o_c, d_c = _fit_rays_axial(Pc, opts.constrain_rays)
    origins = (o_c - t_ref) @ S_ref
    directions = d_c @ S_ref
    rms = float(np.sqrt(np.mean(point_ray_distances(X_ref, origins, directions) ** 2)))
    if opts.max_rms_distance is not None and not rms <= opts.max_rms_distance:
        return GenericCalibration.failure(
            f"RMS distance of the aligned points to their rays {rms:.3g} m exceeds "
            f"max_rms_distance {opts.max_rms_distance:.3g} m", kind, fits=fits)
    return GenericCalibration(ok=True, reason="", kind=kind, R_obj_from_ref=R_all, t_obj_from_ref=t_all,
                              origins=origins, directions=directions, fits=fits,
                              axis_point=p_ref, axis_dir=axis_ref.direction, rms_distance=rms)


# --------------------------------------------------------------------------------------------
# Sect. 6.1: two views of a planar object


def axial_planar_two_view(points, options: AxialOptions | None = None) -> AxialPlanarTwoView:
    """Sect. 6.1 of Ramalingam and Sturm 2017: what two views of a planar calibration object give
    for an axial camera.

    points (n, V >= 2, 3) with Z = 0 (the object plane; column 2 is ignored after checking it
    is 0 within 1e-9 of the points' extent) or (n, V >= 2, 2); views 0 and 1 are used, n >= 8.
    Estimates the 3x3 tensor F ~ K_{1,2,4} [[R'_{:,1:2}, t'], [0, 1]] (eq. 9) linearly, enforces
    rank 2 and returns its left and right null vectors: the points where the camera axis pierces
    the first and the second object plane (Sect. 6.1). Nothing more is recovered: F has 7
    degrees of freedom against 10 unknowns (axis 4, R' 3, t' 3).
    """
    opts = _check_options(options)
    P = np.asarray(points, dtype=float)
    if P.ndim != 3 or P.shape[2] not in (2, 3) or P.shape[1] < 2 or P.shape[0] < 1:
        raise InputError(f"axial_planar_two_view: points must have shape (n >= 1, V >= 2, 2|3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise InputError(f"axial_planar_two_view: points {P.shape} have non-finite entries")
    if P.shape[2] == 3:
        ext = max(float(np.abs(P[:, :2, :2]).max()), 1e-300)
        if float(np.abs(P[:, :2, 2]).max()) > 1e-9 * ext:
            raise InputError(f"axial_planar_two_view: points {P.shape} are not planar (Z != 0)")
        P = P[:, :, :2]
    n = P.shape[0]
    if n < _min_samples(True):
        return AxialPlanarTwoView(ok=False, reason=f"need at least 8 samples for the 9 coefficients of eq. 9, got {n}")
    P3 = np.concatenate([P[:, :2], np.zeros((n, 2, 1))], axis=2)
    fit, Fn, Na, Nb = _fit_pair(P3[:, 0], P3[:, 1], True, opts)
    why = _pair_tensor_failure(fit, Fn, opts, "the tensor of eq. 9", 9, "central camera or too few distinct samples")
    if why:
        return AxialPlanarTwoView(ok=False, fit=fit, reason=why)
    U, s, Vt = np.linalg.svd(Fn)
    Fn2 = U @ np.diag([s[0], s[1], 0.0]) @ Vt
    F = Na.T @ Fn2 @ Nb
    F /= np.linalg.norm(F)
    left = np.linalg.solve(Na, U[:, 2])
    right = np.linalg.solve(Nb, Vt[2])
    left /= np.linalg.norm(left)
    right /= np.linalg.norm(right)

    def pierce(h):
        if abs(h[2]) <= 1e-12 * np.linalg.norm(h[:2]):
            return np.full(3, np.nan)
        return np.array([h[0] / h[2], h[1] / h[2], 0.0])

    return AxialPlanarTwoView(ok=True, reason="", fit=fit, F=F, pierce_ref=pierce(left),
                              pierce_obj=pierce(right), null_left=left, null_right=right)

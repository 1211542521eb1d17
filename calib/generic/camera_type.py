"""Camera-type detection: is a camera central, axial or non-central? (Ramalingam and Sturm 2017,
Sect. 8 and Table 6: the rank deficiencies of the calibration tensors tell the camera type.)

Input: correspondences ``points`` (n, V >= 3, 3), the object point that sample i sees in view v,
in view v's object frame (metres); a planar object has Z = 0 in every view.

What is computed, per model (``central``, ``axial``, ``non-central``):

1. The linear algorithm of that model and the null-space dimension of its tensors (the paper's
   Table 6 evidence, ``ModelEvidence.null_dim`` / ``n_coefficients``):
   3D objects: central ``calibrate_central_3d`` (Table 5, V and W, 12 coefficients each), axial
   ``calibrate_axial`` (eq. 8, 16 coefficients), non-central ``calibrate_noncentral_3d`` (Table 3,
   30 coefficients each); planar objects: central ``calibrate_central_planar`` (homographies, 9),
   axial ``axial_planar_two_view`` (eq. 9, 9 coefficients; the paper gives no full axial
   calibration from planes, so the axial model is initialised from the other models' results),
   non-central ``calibrate_noncentral_planar`` (Sect. 2.4, 14 coefficients). The linear
   algorithms use views 0..2 (0..1 for the two-view tensors); the poses of further views follow
   from the rays linearly (``view_pose``). With the samples' pixels, central calibrations of
   pixel clusters (k-means, k = 2 and 4) are further starts: a small region of any camera, or one
   camera of a rig shown side by side, is nearly central, and gives the motions when the
   whole-camera linear algorithms are too sensitive to noise (Sect. 2.4's on real images) or
   have no start to give: planar objects and an axial camera leave the non-central planar tensor
   rank deficient on exact data (Table 6: 2/14) and give no linear axial calibration, so without
   pixels (or noise, which makes the tensor unique) the axial model starts from the central one
   only and may stop in a local minimum.
2. A ray-point bundle adjustment (Sect. 7, ``raybundle.refine_rays``) of the motions and rays
   under that model's constraint (rays through one centre / meeting one axis / free), started from
   every usable linear result converted to the model (its rays constrained), and from the other
   refined models: central first; non-central from its linear result and the refined central
   one (a central solution is a non-central one); axial from the refined central (any axis
   through the centre) and the refined non-central one (the line meeting its rays best,
   ``axis_from_rays``): planes give no linear axial calibration and a start from the central
   solution alone can stall far from the axial optimum; non-central again from the refined axial
   one if that fits better. Per model at most MAX_STARTS starts are refined, those of lowest
   initial RMS, and none whose initial RMS exceeds START_RATIO times the best reached. The
   residuals are so nested: S_central >= S_axial >= S_non-central
   up to the optimiser's tolerance.
   ``ModelEvidence.rss`` is the sum of squared point-to-ray distances (m^2), ``rms`` its RMS.

Decision statistic (why not the ranks alone): with noise no singular value is zero and a rank
decision needs a threshold on a singular-value gap that depends on the noise level, the scaling of
the tensors' monomials and the number of samples; worse, the null-space dimension does not order
the models (Table 6: the non-central tensor of exact central data has a 5-dimensional null space,
so the non-central algorithm fails on the camera type it should also accept). Residuals of the
refined models are in metres and nested, so the decision is a model selection on them: the
Bayesian information criterion with the noise variance estimated from the most general model,

    sigma^2 = S_nc / (m - p_nc),     BIC_k = S_k / sigma^2 + p_k log(m),

m = 2 n V the number of residuals (a point's distance to its ray has two components), p_k the
model's parameter count: 6 (V - 1) motion parameters plus central 3 + 2 n (centre, directions),
axial 4 + 3 n (Pluecker axis, foot point and direction per ray), non-central 4 n. The verdict is
the model of smallest BIC. Under a simpler true model the extra parameters reduce S by about
sigma^2 per parameter, far below the log(m) (about 7 for a few hundred samples) they cost, so the
criterion tolerates a misestimated noise variance (in-plane noise of a planar object gives
point-to-ray distances of unequal variance) by a factor of several; a model whose constraint is
violated by more than the noise raises S_k by (violation / sigma)^2 per residual. This is Torr's
GRIC idea (Torr 1998) in its plain BIC form; no threshold depends on the noise level, which is
estimated from the data. When the most general model leaves no redundancy (m <= p_nc) the noise
cannot be estimated and the verdict is the simplest model whose RMS residual is below
``CameraTypeOptions.min_sigma``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from calib.camera.so3 import project_to_rotation
from calib.errors import InputError
from calib.optim.blas import single_threaded_blas
from calib.generic.axial import AxialOptions, axial_planar_two_view, axial_rank, calibrate_axial
from calib.generic.central import CentralOptions, calibrate_central_3d, calibrate_central_planar
from calib.generic.noncentral import (
    NonCentralOptions,
    calibrate_noncentral_3d,
    calibrate_noncentral_planar,
    noncentral_tensor_fits,
)
from calib.generic.raybundle import RayBundleOptions, _foot_parameters, closest_point_to_rays, refine_rays
from calib.generic.result import GenericCalibration, TensorFit, point_ray_distances, points_to_ref

__all__ = ["MODELS", "CameraTypeOptions", "ModelEvidence", "CameraTypeResult", "detect_camera_type",
           "check_correspondences", "is_planar", "fit_model", "axis_from_rays", "model_parameters",
           "calibrate_model", "view_pose"]

log = logging.getLogger(__name__)

MODELS = ("central", "axial", "non-central")


@dataclass(frozen=True, kw_only=True)
class CameraTypeOptions:
    """max_nfev: function evaluations of each ray bundle adjustment. planar_tol: |Z| at or below
    planar_tol times the points' extent counts as planar. rel_tol: singular values at or below
    rel_tol times the largest count as zero in the reported null-space dimensions (exact data; with
    noise they are 0). min_sigma: noise floor (metres) used only when the noise cannot be estimated
    (no redundancy in the non-central model). dense_max_params: passed to RayBundleOptions (0: the
    sparse LSMR trust-region steps, much faster than dense SVD steps for a few hundred rays)."""

    max_nfev: int = 60
    planar_tol: float = 1e-9
    rel_tol: float = 1e-9
    min_sigma: float = 1e-9
    dense_max_params: int = 0


@dataclass(frozen=True)
class ModelEvidence:
    """Evidence for one model. model: "central" | "axial" | "non-central". linear_ok, linear_reason:
    did the model's linear algorithm succeed (and why not). null_dim, n_coefficients: the
    null-space dimension of the model's tensor (for several tensors the largest) out of its number
    of coefficients (Table 6's r/n); smallest_sv: its smallest singular value relative to the
    largest. n_params: parameters of the refined model; rss (m^2), rms (m): residual of the refined
    model (NaN if it could not be fitted); bic: the decision statistic (see the module docstring).
    calibration: the refined GenericCalibration (None if it could not be fitted)."""

    model: str
    linear_ok: bool
    linear_reason: str
    null_dim: int
    n_coefficients: int
    smallest_sv: float
    n_params: int
    rss: float
    rms: float
    bic: float
    calibration: GenericCalibration | None = field(default=None, repr=False)


@dataclass(frozen=True)
class CameraTypeResult:
    """verdict: "central" | "axial" | "non-central". planar: planar object. n_samples, n_views.
    sigma: estimated noise (metres, RMS per residual component). n_residuals: m = 2 n V.
    evidence: one ModelEvidence per model, in MODELS order."""

    verdict: str
    planar: bool
    n_samples: int
    n_views: int
    sigma: float
    n_residuals: int
    evidence: tuple[ModelEvidence, ...]

    def model(self, name: str) -> ModelEvidence:
        for e in self.evidence:
            if e.model == name:
                return e
        raise KeyError(name)


def is_planar(points: np.ndarray, tol: float = 1e-9) -> bool:
    """True if column 2 (Z) of points (n, V, 3) is 0 within tol times the points' extent in every
    view; InputError if some views are planar and others not."""
    P = np.asarray(points, float)
    ext = max(float(np.abs(P).max(initial=0.0)), 1e-300)
    flat = np.all(np.abs(P[:, :, 2]) <= tol * ext, axis=0)
    if np.all(flat):
        return True
    if np.any(flat):
        raise InputError(f"correspondences mix planar views (Z = 0: views {np.flatnonzero(flat).tolist()}) "
                         f"and 3D views ({np.flatnonzero(~flat).tolist()})")
    return False


def check_correspondences(points: np.ndarray, where: str, min_views: int = 3) -> np.ndarray:
    """points as float (n, V, 3); InputError (one line) for a wrong shape, fewer than min_views
    views, non-finite values or mixed planar and 3D views."""
    P = np.asarray(points, dtype=float)
    if P.ndim != 3 or P.shape[2] != 3 or P.shape[0] < 1:
        raise InputError(f"{where}: points must have shape (n, V, 3), got {P.shape}")
    if P.shape[1] < min_views:
        raise InputError(f"{where}: need at least {min_views} views of the object, got {P.shape[1]}")
    if not np.all(np.isfinite(P)):
        raise InputError(f"{where}: points {P.shape} contain non-finite values")
    is_planar(P)
    return P


def model_parameters(model: str, n: int, V: int) -> int:
    """Parameters of a refined model: 6 (V - 1) for the motions plus central 3 + 2 n, axial
    4 + 3 n, non-central 4 n."""
    per = {"central": 3 + 2 * n, "axial": 4 + 3 * n, "non-central": 4 * n}
    if model not in per:
        raise InputError(f"model must be one of {MODELS}, got {model!r}")
    return 6 * (V - 1) + per[model]


def axis_from_rays(origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The line meeting the rays (origins (n, 3), unit directions (n, 3)) best, linearly: the
    Pluecker line (a, m) with a . (o_i x u_i) + m . u_i = 0 for all i (two lines meet iff their
    reciprocal product vanishes), the smallest right singular vector, with the constraint
    a . m = 0 enforced by removing m's component along a. Returns (point (3,), unit direction (3,)),
    the point being the line's point closest to the origin."""
    o = np.asarray(origins, float)
    u = np.asarray(directions, float)
    A = np.concatenate([np.cross(o, u), u], axis=1)
    scale = max(float(np.sqrt(np.mean(np.sum(o * o, axis=1)))), 1e-12)
    A[:, :3] /= scale       # m has the units of a length: balance the columns
    _, _, Vt = np.linalg.svd(A, full_matrices=False)
    a, m = Vt[-1, :3], Vt[-1, 3:] * scale
    na = float(np.linalg.norm(a))
    if na < 1e-12:
        return closest_point_to_rays(o, u), np.array([0.0, 0.0, 1.0])
    a, m = a / na, m / na
    m = m - (m @ a) * a
    return np.cross(a, m), a


def _as_model(cal: GenericCalibration, model: str, P: np.ndarray) -> GenericCalibration:
    """A calibration converted to ``model``'s ray constraint, as the start of a ray bundle
    adjustment: central rays through the point closest to the rays, axial rays meeting the line
    that meets them best (a central calibration: the line through its centre along the principal
    axis of its ray directions), non-central rays unchanged."""
    o, u = cal.origins, cal.directions
    if model == "non-central":
        return replace(cal, kind=model)
    if model == "central":
        c = cal.centre if cal.centre is not None else closest_point_to_rays(o, u)
        return replace(cal, kind=model, centre=np.asarray(c, float))
    if cal.kind == "axial" and cal.axis_point is not None:
        return replace(cal, kind=model)
    if cal.kind == "central":
        c = cal.centre if cal.centre is not None else closest_point_to_rays(o, u)
        _, _, Vt = np.linalg.svd(u - u.mean(axis=0), full_matrices=False)
        return replace(cal, kind=model, axis_point=np.asarray(c, float), axis_dir=Vt[-1])
    p, a = axis_from_rays(o, u)
    return replace(cal, kind=model, axis_point=p, axis_dir=a)


def _start_rms(points: np.ndarray, cal: GenericCalibration, model: str) -> float:
    """RMS point-ray distance of a converted start as the ray bundle adjustment sees it before its
    first step (rays through the centre, or from their foot points on the axis)."""
    o, u = cal.origins, cal.directions / np.linalg.norm(cal.directions, axis=1, keepdims=True)
    if model == "central":
        o = np.broadcast_to(np.asarray(cal.centre, float), o.shape)
    elif model == "axial":
        a = np.asarray(cal.axis_dir, float) / np.linalg.norm(cal.axis_dir)
        p = np.asarray(cal.axis_point, float)
        o = p + _foot_parameters(p, a, o, u)[:, None] * a
    Pr = points_to_ref(points, cal.R_obj_from_ref, cal.t_obj_from_ref)
    d = point_ray_distances(Pr, o, u)
    return float(np.sqrt(np.mean(d ** 2))) if np.all(np.isfinite(d)) else float("inf")


#: A start is refined only if its initial RMS is below this factor times the best RMS reached.
START_RATIO = 50.0


#: At most this many starts are refined per model (those of lowest initial RMS).
MAX_STARTS = 3


def fit_model(points: np.ndarray, model: str, inits, options: RayBundleOptions,
              max_starts: int = MAX_STARTS) -> GenericCalibration | None:
    """Refine ``model`` on points (n, V, 3) from the successful initial calibrations of ``inits``
    (converted with their rays constrained to the model) by the ray bundle adjustment, in order
    of their initial RMS, at most ``max_starts`` of them, skipping those whose initial RMS exceeds
    START_RATIO times the best RMS reached so far; the result of lowest RMS, or None when no
    initial calibration is usable."""
    starts = []
    for cal in inits:
        if cal is None or not cal.ok:
            continue
        try:
            c = _as_model(cal, model, points)
            starts.append((_start_rms(points, c, model), len(starts), c))
        except (InputError, np.linalg.LinAlgError, ValueError) as e:  # degenerate start
            log.info("ray bundle (%s): a %s start is unusable: %s", model, cal.kind, e)
    best = None
    for rms0, _, c in sorted(starts, key=lambda s: (s[0], s[1]))[:max_starts]:
        if best is not None and not rms0 < START_RATIO * best.rms_distance:
            continue
        try:
            res = refine_rays(points, c, replace(options, kind=model))
        except (InputError, np.linalg.LinAlgError, ValueError) as e:
            log.info("ray bundle (%s) from a %s start failed: %s", model, c.kind, e)
            continue
        r = res.calibration
        if np.isfinite(r.rms_distance) and (best is None or r.rms_distance < best.rms_distance):
            best = r
    return best


def _fit_summary(fits) -> tuple[int, int, float]:
    fits = [f for f in fits if isinstance(f, TensorFit)]
    if not fits:
        return -1, 0, float("nan")
    worst = max(fits, key=lambda f: (f.null_dim, -f.singular_values[-1]))
    s = worst.singular_values
    return int(worst.null_dim), int(worst.n_coefficients), float(s[-1] / s[0]) if s[0] > 0 else float("nan")


def _linear_3d(P3, rel_tol):
    """Linear results and tensor fits of the three models on three views of a 3D object."""
    central = calibrate_central_3d(P3, CentralOptions(rel_tol=rel_tol))
    ax_fit = axial_rank(P3, planar=False, options=AxialOptions(rel_tol=rel_tol))
    axial = calibrate_axial(P3, AxialOptions(rel_tol=rel_tol)) if ax_fit.null_dim <= 1 else \
        GenericCalibration.failure(f"the tensor of eq. 8 has a null space of dimension {ax_fit.null_dim}", "axial")
    nc = calibrate_noncentral_3d(P3, NonCentralOptions(rel_tol=rel_tol))
    nc_fits = nc.fits or noncentral_tensor_fits(P3, "3d", NonCentralOptions(rel_tol=rel_tol))
    return {"central": (central, central.fits), "axial": (axial, (ax_fit,)), "non-central": (nc, nc_fits)}


def _linear_planar(P3, rel_tol):
    """Linear results and tensor fits of the three models on three views of a planar object."""
    central = calibrate_central_planar(P3, CentralOptions(rel_tol=rel_tol))
    two = axial_planar_two_view(P3, AxialOptions(rel_tol=rel_tol))
    ax_fit = two.fit if two.fit is not None else axial_rank(P3, planar=True, options=AxialOptions(rel_tol=rel_tol))
    axial = GenericCalibration.failure("no linear axial calibration from planes (Sect. 6.1 gives only the "
                                       "axis' piercing points); started from the other models", "axial")
    nc = calibrate_noncentral_planar(P3, NonCentralOptions(rel_tol=rel_tol))
    nc_fits = nc.fits or noncentral_tensor_fits(P3, "planar", NonCentralOptions(rel_tol=rel_tol))
    nc_fits = tuple(nc_fits)[:2]  # V and W alone (14 coefficients), as Table 6
    reason = two.reason if not two.ok else axial.reason
    return {"central": (central, central.fits), "axial": (replace(axial, reason=reason), (ax_fit,)),
            "non-central": (nc, nc_fits)}


def view_pose(points_in_obj: np.ndarray, origins: np.ndarray, directions: np.ndarray, planar: bool):
    """Pose (R_obj_from_ref (3, 3), t_obj_from_ref (3,)) of one more view from its points (n, 3)
    (object frame) and known rays (reference frame): x_ref = R' x_obj + t' must lie on ray i,
    (I - u u^T)(R' x_obj + t' - o) = 0, linear in (R', t') (12 unknowns; planar: Z = 0 leaves R''s
    first two columns and t', 9 unknowns, the third column their cross product), least squares,
    then the nearest rotation and t' again by least squares. Returns the inverse, obj_from_ref."""
    X = np.asarray(points_in_obj, float)
    n = len(X)
    Pu = np.eye(3)[None] - np.einsum("ni,nj->nij", directions, directions)
    cols = 2 if planar else 3
    # unknowns: R'[:, :cols] column-major (3 cols), then t'
    A = np.zeros((n, 3, 3 * cols + 3))
    for j in range(cols):
        A[:, :, 3 * j:3 * j + 3] = Pu * X[:, j, None, None]
    A[:, :, 3 * cols:] = Pu
    b = np.einsum("nij,nj->ni", Pu, origins)
    x, *_ = np.linalg.lstsq(A.reshape(3 * n, -1), b.ravel(), rcond=None)
    M = x[:3 * cols].reshape(cols, 3).T
    if planar:
        s = np.sqrt(0.5 * (M[:, 0] @ M[:, 0] + M[:, 1] @ M[:, 1]))
        M = np.column_stack([M[:, 0], M[:, 1], np.cross(M[:, 0], M[:, 1]) / max(s, 1e-300)])
    R = project_to_rotation(M)
    t, *_ = np.linalg.lstsq(Pu.reshape(3 * n, 3), (b - np.einsum("nij,nj->ni", Pu, X @ R.T)).ravel(), rcond=None)
    return R.T, -R.T @ t


def _with_all_views(cal: GenericCalibration, P: np.ndarray, planar: bool) -> GenericCalibration:
    """A calibration of the first views extended to all views of P (view_pose per further view)."""
    if cal is None or not cal.ok or len(cal.R_obj_from_ref) >= P.shape[1]:
        return cal
    Rs, ts = list(cal.R_obj_from_ref), list(cal.t_obj_from_ref)
    for v in range(len(Rs), P.shape[1]):
        R, t = view_pose(P[:, v], cal.origins, cal.directions, planar)
        Rs.append(R)
        ts.append(t)
    return replace(cal, R_obj_from_ref=np.array(Rs), t_obj_from_ref=np.array(ts))


def _local_central_starts(P: np.ndarray, pixels, planar: bool, rel_tol: float, ks=(2, 4), min_samples: int = 20):
    """Starts from central calibrations of pixel clusters (k-means on the pixels, k in ks): a small
    region of any camera, or one camera of a rig shown side by side, is (nearly) central, and its
    central calibration gives the motions; the rays of all samples are then the lines through
    their aligned points. Non-central GenericCalibrations (motions of all views)."""
    if pixels is None:
        return []
    from scipy.cluster.vq import kmeans2

    from calib.generic.result import rays_from_points

    px = np.asarray(pixels, float)
    if px.shape != (len(P), 2):
        raise InputError(f"pixels must be ({len(P)}, 2), got {px.shape}")
    scale = px.std(axis=0)
    scale[scale == 0] = 1.0
    out = []
    for k in ks:
        if len(P) < k * min_samples:
            continue
        _, lab = kmeans2(px / scale, k, seed=np.random.default_rng(k), minit="++")
        for j in range(k):
            sel = lab == j
            if sel.sum() < min_samples:
                continue
            f = calibrate_central_planar if planar else calibrate_central_3d
            c = f(P[sel], CentralOptions(rel_tol=rel_tol))
            if not c.ok:
                continue
            o, u = rays_from_points(points_to_ref(P, c.R_obj_from_ref, c.t_obj_from_ref))
            if np.all(np.isfinite(u)):
                out.append(replace(c, kind="non-central", origins=o, directions=u, centre=None))
    return out


def _refine_models(P, linear, ba, up_to: str, extra=()) -> dict:
    """The refined models (module docstring, step 2) needed for ``up_to``: "central" alone,
    "non-central" (central, non-central) or "axial" (all three, nested). extra: further starts
    (e.g. _local_central_starts), tried for every model."""
    extra = list(extra)
    refined: dict[str, GenericCalibration | None] = {}
    refined["central"] = fit_model(P, "central", [linear[k][0] for k in MODELS] + extra, ba)
    if up_to == "central":
        return refined
    nc = fit_model(P, "non-central", [linear["non-central"][0], refined["central"]] + extra, ba)
    refined["non-central"] = nc
    if up_to == "non-central":
        return refined
    refined["axial"] = fit_model(P, "axial", [linear["axial"][0], refined["central"], nc,
                                              linear["non-central"][0]] + extra, ba)
    if refined["axial"] is not None and (nc is None or nc.rms_distance > refined["axial"].rms_distance):
        again = fit_model(P, "non-central", [refined["axial"]], ba)
        if again is not None and (nc is None or again.rms_distance < nc.rms_distance):
            refined["non-central"] = again
    return refined


@single_threaded_blas
def detect_camera_type(points: np.ndarray, options: CameraTypeOptions = CameraTypeOptions(),
                       pixels: np.ndarray | None = None) -> CameraTypeResult:
    """Decide whether correspondences points (n, V >= 3, 3) (metres, each view's object frame;
    planar objects with Z = 0) come from a central, axial or non-central camera (module
    docstring: linear algorithms, ray bundle adjustment per model, BIC). pixels (n, 2), optional:
    the samples' pixels, for further starts from central calibrations of pixel clusters
    (_local_central_starts; e.g. each camera of a rig shown side by side). InputError on bad input.
    """
    P = check_correspondences(points, "detect_camera_type")
    n, V, _ = P.shape
    planar = is_planar(P, options.planar_tol)
    P3 = P[:, :3]
    linear = (_linear_planar if planar else _linear_3d)(P3, options.rel_tol)
    linear = {k: (_with_all_views(c, P, planar), f) for k, (c, f) in linear.items()}
    extra = _local_central_starts(P, pixels, planar, options.rel_tol)
    ba = RayBundleOptions(max_nfev=options.max_nfev, dense_max_params=options.dense_max_params)
    refined = _refine_models(P, linear, ba, "axial", extra)
    m = 2 * n * V
    rss = {}
    for k in MODELS:
        c = refined[k]
        if c is None:
            rss[k] = float("nan")
            continue
        Pr = points_to_ref(P, c.R_obj_from_ref, c.t_obj_from_ref)
        rss[k] = float(np.sum(point_ray_distances(Pr, c.origins, c.directions) ** 2))
    p = {k: model_parameters(k, n, V) for k in MODELS}
    dof = m - p["non-central"]
    if dof > 0 and np.isfinite(rss["non-central"]):
        sigma = float(np.sqrt(max(rss["non-central"] / dof, options.min_sigma ** 2)))
    else:
        sigma = float(options.min_sigma)
    bic = {k: (rss[k] / sigma ** 2 + p[k] * np.log(m)) if np.isfinite(rss[k]) else float("inf") for k in MODELS}
    if dof > 0:
        verdict = min(MODELS, key=lambda k: bic[k])
    else:
        ok = [k for k in MODELS if np.isfinite(rss[k]) and np.sqrt(rss[k] / m) <= options.min_sigma]
        verdict = ok[0] if ok else "non-central"
    evidence = []
    for k in MODELS:
        cal, fits = linear[k]
        nd, nc_, sv = _fit_summary(fits)
        r = rss[k]
        evidence.append(ModelEvidence(model=k, linear_ok=bool(cal.ok), linear_reason=cal.reason,
                                      null_dim=nd, n_coefficients=nc_, smallest_sv=sv, n_params=p[k],
                                      rss=r, rms=float(np.sqrt(r / m)) if np.isfinite(r) else float("nan"),
                                      bic=float(bic[k]), calibration=refined[k]))
    log.info("camera type: %s (sigma %.3g m; BIC %s)", verdict, sigma,
             ", ".join(f"{k} {bic[k]:.1f}" for k in MODELS))
    return CameraTypeResult(verdict=verdict, planar=planar, n_samples=n, n_views=V, sigma=sigma,
                            n_residuals=m, evidence=tuple(evidence))


@single_threaded_blas
def calibrate_model(points: np.ndarray, model: str, options: CameraTypeOptions = CameraTypeOptions(),
                    pixels: np.ndarray | None = None) -> GenericCalibration:
    """Calibrate ``model`` ("central" | "axial" | "non-central") from points (n, V >= 3, 3)
    (metres, each view's object frame; planar objects with Z = 0): the model's linear algorithm
    on views 0..2 and the ray bundle adjustment (Sect. 7) on all views, started as in
    ``detect_camera_type`` (from every linear result and the simpler refined models, the
    lowest residual kept); pixels (n, 2) optional, as in ``detect_camera_type``. Returns the
    refined GenericCalibration (frame: the first view's object frame), or a failure (ok False) when
    no linear algorithm gave a start."""
    if model not in MODELS:
        raise InputError(f"calibrate_model: model must be one of {MODELS}, got {model!r}")
    P = check_correspondences(points, "calibrate_model")
    planar = is_planar(P, options.planar_tol)
    linear = (_linear_planar if planar else _linear_3d)(P[:, :3], options.rel_tol)
    linear = {k: (_with_all_views(c, P, planar), f) for k, (c, f) in linear.items()}
    extra = _local_central_starts(P, pixels, planar, options.rel_tol)
    ba = RayBundleOptions(max_nfev=max(options.max_nfev, 100), dense_max_params=options.dense_max_params)
    cal = _refine_models(P, linear, ba, model, extra)[model]
    if cal is None:
        reasons = "; ".join(f"{k}: {linear[k][0].reason}" for k in MODELS)
        return GenericCalibration.failure(f"no linear algorithm gave a start ({reasons})", model)
    return cal

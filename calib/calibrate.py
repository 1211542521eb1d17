"""Calibration stage: lifted DLT per image, closed-form decomposition, then maximum-likelihood
refinement of the reprojection error over shared intrinsics and one pose per image (Puig et al. 2011
Sect. 3.4).

Entry point: `run(options, correspondences) -> CalibrationResult`.

Distortion and tilt (Sect. 3.3, 5.2): tangential distortion (p1, p2) and tilt (tilt_x, tilt_y) have
nearly the same effect on the image and cannot be estimated together (Puig et al.'s simulations and
Table 3); with distortion on, the default is radial-tangential, which is what cv2.omnidir and
OpenCV users expect and which also absorbs small tilts. Tilt is available with no or radial
distortion only.

Uncertainty: the covariance of the estimate is the Gauss-Newton one, Cov = s^2 (J^T J)^-1 at the
optimum. By default s is the a-posteriori noise estimate sigma0 = sqrt(2 F / r) (F the cost
0.5 sum |r_k|^2, r = n_residuals - n_parameters the redundancy; the a-posteriori variance factor
of photogrammetry, e.g. Foerstner and Wrobel 2016, Sect. 4.2.3); with `sigma_known` it is the
given `sigma_px`.

Degenerate lens models: `fixed` holds intrinsics at given values (not estimated). When strongly
correlated parameters form a group (correlation_warnings), `suggest_fixes` finds the parameters
whose fixing decorrelates the group (from the marginal information of the intrinsics,
Cov_rest|fixed = (Lambda_rest,rest)^-1) and re-runs the calibration with them fixed to report its
RMS (CalibrationResult.suggestions).
"""
from __future__ import annotations

import enum
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from calib.errors import InputError

from calib.camera import so3
from calib.optim.blas import single_threaded_blas
from calib.camera.sphere import INTRINSIC_NAMES, N_INTRINSICS, SphereCamera, pose_jacobian, project_in_cam
from calib.io.calibration import IntrinsicsCovariance
from calib.io.correspondences import Correspondences
from calib.optim.lm import levenberg_marquardt
from calib.optim.robust import INVALID_RESIDUAL_PX, Loss  # Loss re-exported: calib.calibrate.Loss
from calib.dlt.lifted_dlt import MIN_POINTS, DegenerateTargetError, decompose_pcata, estimate_pcata
from calib.dlt.planar import initialise_planar, planar_pose_from_rays, plane_frame, pose_from_rays
from calib.dlt.pinhole import estimate_pinhole

log = logging.getLogger(__name__)

CORRELATION_WARNING = 0.98
PREFER_LIFTED = 4.0


class Distortion(enum.Enum):
    NONE = "none"
    RADIAL = "radial"
    RADTAN = "radtan"


@dataclass(frozen=True, kw_only=True)
class CalibrationOptions:
    width: int
    height: int
    distortion: Distortion = Distortion.NONE
    tilt: bool = False
    skew: bool = False
    loss: Loss = Loss.LINEAR
    loss_scale_px: float = 2.0
    max_iterations: int = 300
    fixed: Mapping[str, float] = field(default_factory=dict)  # name -> value held (not estimated)
    sigma_px: float = 1.0  # the pixel noise, used for the covariances with sigma_known
    sigma_known: bool = False  # False: the covariances are scaled by the estimated sigma0
    suggest_fixes: bool = True  # on a correlated group: which parameters to fix, and the RMS then

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"image size must be positive, got {self.width} x {self.height}")
        bad = [n for n in self.fixed if n not in INTRINSIC_NAMES]
        if bad:
            raise InputError(f"cannot fix unknown intrinsic(s) {', '.join(bad)}; choose from {', '.join(INTRINSIC_NAMES)}")
        if not all(np.isfinite(float(v)) for v in self.fixed.values()):
            raise InputError("fixed intrinsics need finite values")
        if not self.sigma_px > 0:
            raise InputError(f"the pixel noise must be positive, got {self.sigma_px}")
        if self.tilt and self.distortion is Distortion.RADTAN:
            raise InputError("tilt and tangential distortion cannot be estimated together (Puig et al. 2011, Sect. 5.2): "
                             "use --distortion radial or none with --tilt")

    def free_mask(self) -> np.ndarray:
        """Which of the 12 intrinsics are estimated."""
        free = {"xi", "fx", "fy", "cx", "cy"}
        if self.skew:
            free.add("skew")
        if self.distortion in (Distortion.RADIAL, Distortion.RADTAN):
            free |= {"k1", "k2"}
        if self.distortion is Distortion.RADTAN:
            free |= {"p1", "p2"}
        if self.tilt:
            free |= {"tilt_x", "tilt_y"}
        free -= set(self.fixed)
        return np.array([n in free for n in INTRINSIC_NAMES])


@dataclass(frozen=True)
class ImageResult:
    R_cam_from_world: np.ndarray
    t_cam_from_world: np.ndarray
    rms_px: float
    n_points: int


@dataclass(frozen=True)
class FixSuggestion:
    """Parameters to fix (name -> value) that decorrelate a group, and the RMS of the calibration
    re-run with them fixed (NaN when that re-run failed; `message` then says why)."""
    group: tuple[str, ...]
    fix: dict[str, float]
    rms_px: float
    max_correlation: float  # the largest remaining correlation in the group, predicted
    message: str = ""


@dataclass(frozen=True)
class CalibrationResult:
    camera: SphereCamera
    images: dict[str, ImageResult]
    rms_px: float
    std: dict[str, float]  # 1-sigma of every estimated intrinsic
    correlation: np.ndarray  # between the estimated intrinsics, in `estimated` order
    estimated: tuple[str, ...]
    covariance: np.ndarray  # of the estimated intrinsics
    initial_camera: SphereCamera  # from the linear step
    cost_history: list[float]  # 0.5 * sum of squared residuals (robust cost), initial then per iteration
    warnings: list[str] = field(default_factory=list)
    iterations: int = 0
    sigma0_px: float = float("nan")  # a-posteriori noise estimate sqrt(2 cost / redundancy)
    redundancy: int = 0  # n_residuals - n_parameters
    sigma_known: bool = False  # the covariances use options.sigma_px instead of sigma0
    fixed: dict[str, float] = field(default_factory=dict)  # held at these values
    suggestions: list[FixSuggestion] = field(default_factory=list)

    def intrinsics_covariance(self) -> IntrinsicsCovariance:
        """The Gaussian of the estimated intrinsics (calib.yaml's covariance block), e.g. the
        prior of a refinement (omnisfm.sfm.pipeline.PipelineInputs.camera_covariance)."""
        return IntrinsicsCovariance(tuple(self.estimated), np.array([getattr(self.camera, n) for n in self.estimated]),
                                    np.asarray(self.covariance, float))


@dataclass(frozen=True)
class _View:
    image: str
    points: np.ndarray
    pixels: np.ndarray


def _view_rms(camera: SphereCamera, view: _View, R, t) -> float:
    px, valid = camera.project_world(view.points, R, t)
    if not valid.all():
        return np.inf
    return float(np.sqrt(np.mean(np.sum((px - view.pixels) ** 2, axis=1))))


def initialise_view(view: _View, width: int, height: int):
    """Linear initialisation of one view: the lifted DLT and its decomposition (Puig et al. 2011, Sect. 3).

    At xi = 0 the lifted system is degenerate (see calib.pinhole_dlt), so the pinhole DLT is
    computed too and taken when the lifted one reprojects more than PREFER_LIFTED times worse. The
    lifted DLT is preferred otherwise: its xi is biased low under noise (Table 1), but it starts the
    refinement in the right basin and converges in fewer iterations than the pinhole one even when
    its reprojection error is higher.
    """
    lifted_init = decompose_pcata(estimate_pcata(view.points, view.pixels).P_cata, width, height)
    rms_lifted = _view_rms(lifted_init.camera, view, lifted_init.R_cam_from_world, lifted_init.t_cam_from_world)
    try:
        pinhole = estimate_pinhole(view.points, view.pixels, width, height)
        rms_pinhole = _view_rms(pinhole.camera, view, pinhole.R_cam_from_world, pinhole.t_cam_from_world)
    except (np.linalg.LinAlgError, ValueError):
        return lifted_init, rms_lifted
    if not rms_lifted <= PREFER_LIFTED * rms_pinhole:
        return pinhole, rms_pinhole
    return lifted_init, rms_lifted


class _Problem:
    """Residuals and analytic Jacobian of the reprojection error over free intrinsics and poses.

    Parameters: the free intrinsics, then per view (rotation vector r, t) with
    x_cam = exp(r) X + t; d x_cam / d r = -[exp(r) X]_x J_l(r)."""

    def __init__(self, views: list[_View], camera: SphereCamera, free: np.ndarray):
        self.views, self.base, self.free = views, camera.params, free
        self.nf = int(free.sum())
        self.sizes = [2 * len(v.points) for v in views]

    def pack(self, camera: SphereCamera, poses) -> np.ndarray:
        parts = [camera.params[self.free]]
        for R, t in poses:
            parts += [so3.log(R), np.asarray(t, float)]
        return np.concatenate(parts)

    def unpack(self, x: np.ndarray):
        params = self.base.copy()
        params[self.free] = x[: self.nf]
        poses = [(so3.exp(x[self.nf + 6 * i: self.nf + 6 * i + 3]), x[self.nf + 6 * i + 3: self.nf + 6 * i + 6])
                 for i in range(len(self.views))]
        return params, poses

    def residuals(self, x: np.ndarray) -> np.ndarray:
        params, poses = self.unpack(x)
        r = np.concatenate([(project_in_cam(params, v.points @ R.T + t).pixels - v.pixels).ravel()
                            for v, (R, t) in zip(self.views, poses)])
        return np.nan_to_num(r, nan=INVALID_RESIDUAL_PX, posinf=INVALID_RESIDUAL_PX, neginf=-INVALID_RESIDUAL_PX)

    def residuals_and_jacobian(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        params, poses = self.unpack(x)
        m = sum(self.sizes)
        J = np.zeros((m, len(x)))
        r = np.empty(m)
        row = 0
        for i, (v, (R, t)) in enumerate(zip(self.views, poses)):
            RX = v.points @ R.T
            pr = project_in_cam(params, RX + t, with_jacobians=True)
            n = 2 * len(v.points)
            r[row:row + n] = (pr.pixels - v.pixels).ravel()
            J[row:row + n, : self.nf] = pr.d_intrinsics[:, :, self.free].reshape(n, self.nf)
            Jl = so3.left_jacobian(x[self.nf + 6 * i: self.nf + 6 * i + 3])
            c = self.nf + 6 * i
            # d^T (-[x]_x) = (x cross d)^T for each pixel row d of d pixel / d x_cam.
            J[row:row + n, c:c + 3] = (np.cross(RX[:, None, :], pr.d_point) @ Jl).reshape(n, 3)
            J[row:row + n, c + 3:c + 6] = pr.d_point.reshape(n, 3)
            row += n
        return (np.nan_to_num(r, nan=INVALID_RESIDUAL_PX, posinf=INVALID_RESIDUAL_PX, neginf=-INVALID_RESIDUAL_PX),
                np.nan_to_num(J))


def refine(views: list[_View], camera: SphereCamera, poses, free: np.ndarray, *, loss: Loss = Loss.LINEAR,
           loss_scale_px: float = 2.0, max_iterations: int = 100, callback: Callable[[int, float], None] | None = None):
    """Levenberg-Marquardt (calib.optim.lm) on the reprojection error, robust loss by IRLS
    (calib.optim.robust).

    Returns (camera, poses, LMResult, problem)."""
    prob = _Problem(views, camera, free)
    res = levenberg_marquardt(prob.residuals, prob.residuals_and_jacobian, prob.pack(camera, poses), group=2,
                              loss=loss.value, loss_scale=loss_scale_px, max_iterations=max_iterations,
                              callback=callback)
    params, new_poses = prob.unpack(res.x)
    return camera.with_params(params), new_poses, res, prob


MIN_PLANAR_VIEWS = 3


def _is_planar(points: np.ndarray) -> bool:
    c = points - points.mean(axis=0)
    sv = np.linalg.svd(c, compute_uv=False)
    return len(sv) < 3 or sv[2] <= 1e-9 * max(sv[0], 1e-300)


def _initialise(views: list[_View], width: int, height: int):
    """Shared initial intrinsics and one pose per view.

    Views of a 3D target: the lifted DLT per view (initialise_view), the intrinsics being the
    per-parameter median over views (robust to one bad view). Views of one plane: when there are
    no 3D views, calib.planar_init from all of them (at least MIN_PLANAR_VIEWS); otherwise their
    poses from rays with the 3D views' intrinsics."""
    inits: dict[int, tuple] = {}
    failed: dict[int, str] = {}
    planar = []
    for i, v in enumerate(views):
        if len(v.points) < MIN_POINTS:
            raise InputError(f"image {v.image}: the calibration needs at least {MIN_POINTS} correspondences, "
                             f"got {len(v.points)}")
        if _is_planar(v.points):
            planar.append(i)
            continue
        try:
            d, _ = initialise_view(v, width, height)
        except DegenerateTargetError as e:
            raise DegenerateTargetError(f"image {v.image}: {e}") from None
        except (ValueError, np.linalg.LinAlgError) as e:  # a view the linear method cannot start
            failed[i] = f"{e}"
            continue
        inits[i] = (d.camera, (d.R_cam_from_world, d.t_cam_from_world))
    if failed and not inits and not planar:
        i, why = next(iter(failed.items()))
        raise DegenerateTargetError(f"image {views[i].image}: the linear initialisation failed ({why})")
    for i, why in failed.items():
        log.info("image %s: no linear initialisation (%s); its pose comes from the other views' intrinsics",
                 views[i].image, why)
    if inits:
        cam0 = SphereCamera.from_params(np.median([c.params for c, _ in inits.values()], axis=0), width, height)
        planar_cam = cam0
    elif len(planar) >= MIN_PLANAR_VIEWS:
        best = initialise_planar([(views[i].points, views[i].pixels) for i in planar], width, height)
        if best is None:
            raise DegenerateTargetError("planar initialisation failed: no focal length gives valid poses for all "
                                        "views (are the detections right?)")
        cam0, planar_poses, _ = best
        return cam0, planar_poses
    else:
        raise DegenerateTargetError(
            f"image {views[planar[0]].image}: degenerate target: all target points lie on one plane (Puig et al. 2011, Sect. 4.1); "
            f"planar boards need at least {MIN_PLANAR_VIEWS} images, got {len(planar)}")
    for i in planar:
        xy, R_tp, o = plane_frame(views[i].points)
        rays, ok = planar_cam.unproject(views[i].pixels)
        pose = planar_pose_from_rays(rays[ok], xy[ok])
        if pose is None:
            raise DegenerateTargetError(f"image {views[i].image}: cannot estimate the board pose")
        R = pose[0] @ R_tp.T
        inits[i] = (cam0, (R, pose[1] - R @ o))
    for i in failed:
        rays, ok = planar_cam.unproject(views[i].pixels)
        pose = pose_from_rays(rays[ok], views[i].points[ok])
        if pose is None:
            raise DegenerateTargetError(f"image {views[i].image}: cannot estimate the target pose ({failed[i]})")
        inits[i] = (cam0, pose)
    return cam0, [inits[i][1] for i in range(len(views))]


def correlated_groups(corr: np.ndarray) -> list[list[int]]:
    """Groups of parameters linked by correlations above CORRELATION_WARNING (connected
    components), as sorted index lists."""
    n = len(corr)
    strong = np.abs(np.nan_to_num(corr)) > CORRELATION_WARNING
    np.fill_diagonal(strong, False)
    seen, out = set(), []
    for i in range(n):
        if i in seen or not strong[i].any():
            continue
        group, stack = set(), [i]
        while stack:
            k = stack.pop()
            if k not in group:
                group.add(k)
                stack += list(np.flatnonzero(strong[k]))
        seen |= group
        out.append(sorted(int(k) for k in group))
    return out


def correlation_warnings(corr: np.ndarray, names) -> list[str]:
    """One warning per group of parameters linked by correlations above CORRELATION_WARNING
    (correlated_groups), naming the strongest pair."""
    out = []
    for g in correlated_groups(corr):
        sub = np.abs(np.nan_to_num(corr))[np.ix_(g, g)] - np.eye(len(g))
        a, b = np.unravel_index(np.argmax(sub), sub.shape)
        pair = f"{names[g[a]]}-{names[g[b]]} {corr[g[a], g[b]]:+.3f}"
        if len(g) == 2:
            out.append(f"{names[g[0]]} and {names[g[1]]} are correlated ({pair.split()[-1]}): "
                       "their individual values are poorly determined")
        else:
            out.append(f"{', '.join(names[k] for k in g)} are correlated above {CORRELATION_WARNING} (strongest "
                       f"{pair}): their individual values are poorly determined, their combination is not")
    return out


#: Which parameters a suggestion may fix, and the value it fixes them at (None: the estimate).
FIXABLE = {"k2": 0.0, "p2": 0.0, "p1": 0.0, "k1": 0.0, "tilt_y": 0.0, "tilt_x": 0.0, "skew": 0.0, "xi": None}


def _max_correlation(info: np.ndarray, keep: list[int], fixable: np.ndarray) -> float:
    """The largest correlation among `keep` when the others are fixed, Cov = (Lambda_kk)^-1,
    over the pairs with at least one fixable parameter."""
    if len(keep) < 2:
        return 0.0
    try:
        cov = np.linalg.inv(info[np.ix_(keep, keep)])
    except np.linalg.LinAlgError:
        return 1.0
    sd = np.sqrt(np.abs(np.diag(cov)))
    c = np.nan_to_num(np.abs(cov / np.outer(sd, sd)), nan=1.0) - np.eye(len(keep))
    f = fixable[keep]
    return float(c[f[:, None] | f[None, :]].max(initial=0.0))


def suggest_fixes(options: CalibrationOptions, correspondences: Correspondences,
                  result: CalibrationResult) -> CalibrationResult:
    """For each correlated group of the result (correlated_groups), the parameters to fix: those of
    FIXABLE in the group, in FIXABLE's order (distortion first, xi last), until the group's largest
    remaining correlation involving a fixable parameter is below CORRELATION_WARNING (predicted
    from the marginal information Lambda = Cov^-1 of the intrinsics), then pruned to a minimal set;
    the calibration is re-run with them fixed (distortion, tilt and skew at 0, xi at its estimate;
    starting from the result)
    and its RMS reported. Returns the result with `suggestions` and one warning per suggestion."""
    names = list(result.estimated)
    if not len(names) or not np.isfinite(result.covariance).all():
        return result
    try:
        info = np.linalg.inv(result.covariance)
    except np.linalg.LinAlgError:
        return result
    fixable = np.array([n in FIXABLE for n in names])
    out, warns = [], []
    for g in correlated_groups(result.correlation):
        order = sorted((k for k in g if fixable[k]), key=lambda k: list(FIXABLE).index(names[k]))
        chosen: list[int] = []
        for k in order:
            if _max_correlation(info, [q for q in g if q not in chosen], fixable) <= CORRELATION_WARNING:
                break
            chosen.append(k)
        for k in list(chosen):  # minimal: drop those not needed
            trial = [q for q in chosen if q != k]
            if trial and _max_correlation(info, [q for q in g if q not in trial], fixable) <= CORRELATION_WARNING:
                chosen = trial
        keep = [q for q in g if q not in chosen]
        fix = {}
        for k in chosen:
            v = FIXABLE[names[k]]
            fix[names[k]] = float(getattr(result.camera, names[k]) if v is None else v)
        if not fix:
            continue
        group = tuple(names[k] for k in g)
        flags = " ".join(f"--fix {k}={v:.6g}" for k, v in fix.items())
        try:
            again = run(replace(options, fixed={**dict(options.fixed), **fix}, suggest_fixes=False), correspondences,
                        start=result)
            rms, msg = again.rms_px, ""
            still = [w for w in again.warnings if "correlated" in w]
            text = (f"to decorrelate {', '.join(group)}, fix {', '.join(fix)} ({flags}): re-run with them fixed, "
                    f"the RMS becomes {rms:.4f} px (now {result.rms_px:.4f} px)"
                    + (f"; the re-run still warns: {'; '.join(still)}" if still else ""))
        except (ValueError, np.linalg.LinAlgError) as e:  # DegenerateTargetError is a ValueError
            rms, msg = float("nan"), str(e)
            text = f"to decorrelate {', '.join(group)}, fix {', '.join(fix)} ({flags}); the re-run failed: {e}"
        log.warning(text)
        out.append(FixSuggestion(group, fix, float(rms), _max_correlation(info, keep, fixable), msg))
        warns.append(text)
    if not out:
        return result
    return replace(result, suggestions=result.suggestions + out, warnings=result.warnings + warns)


def _views(corr: Correspondences) -> list[_View]:
    return [_View(img, corr.points[idx], corr.pixels[idx]) for img, idx in corr.by_image().items()]


@single_threaded_blas
def run(options: CalibrationOptions, correspondences: Correspondences,
        progress: Callable[[int, float], None] | None = None, *,
        start: CalibrationResult | None = None) -> CalibrationResult:
    """Calibrate one camera from the correspondences of one or more images.

    Every image needs >= 20 points; images of a 3D target need points not on one quadric (three
    planes or more); images of a single plane are accepted when there are at least
    MIN_PLANAR_VIEWS of them (see _initialise). progress(iteration,
    cost) is called during the refinement. Raises ValueError / DegenerateTargetError naming the
    image for unusable input. `start`: a previous result on the same correspondences to start from
    (its intrinsics with options.fixed applied, and its poses) instead of the linear
    initialisation. Without it, a fixed xi moves the initial focal lengths along the xi-f valley,
    f -> f (1 + xi_fixed) / (1 + xi_init), which keeps the image scale at the centre.
    """
    views = _views(correspondences)
    if start is not None:
        cam0 = start.camera
        poses = [(start.images[v.image].R_cam_from_world, start.images[v.image].t_cam_from_world) for v in views]
    else:
        cam0, poses = _initialise(views, options.width, options.height)
    if options.fixed:
        p0 = cam0.params.copy()
        if "xi" in options.fixed and start is None:
            p0[1:3] *= (1.0 + float(options.fixed["xi"])) / (1.0 + cam0.xi)
        for n, v in options.fixed.items():
            p0[INTRINSIC_NAMES.index(n)] = float(v)
        cam0 = cam0.with_params(p0)
    log.info("initialisation: xi=%.4f fx=%.2f fy=%.2f cx=%.2f cy=%.2f", cam0.xi, cam0.fx, cam0.fy, cam0.cx, cam0.cy)
    if len(views) > 1:  # align each pose to the shared intrinsics first
        free_pose_only = np.zeros(N_INTRINSICS, dtype=bool)
        poses = [refine([v], cam0, [pose], free_pose_only, max_iterations=50)[1][0] for v, pose in zip(views, poses)]

    free = options.free_mask()
    camera, poses, res, prob = refine(views, cam0, poses, free, loss=options.loss, loss_scale_px=options.loss_scale_px,
                                      max_iterations=options.max_iterations, callback=progress)
    warnings: list[str] = []
    r = res.residuals
    n_obs, n_par = len(r), len(res.x)
    redundancy = n_obs - n_par
    sigma0 = float(np.sqrt(2 * res.cost / max(redundancy, 1)))
    sigma2 = float(options.sigma_px ** 2) if options.sigma_known else sigma0 ** 2
    J = res.jac  # at the solution (for robust losses, weighted so that J^T J is the Gauss-Newton Hessian)
    try:
        cov_full = sigma2 * np.linalg.inv(J.T @ J)
        cov_full = 0.5 * (cov_full + cov_full.T)
    except np.linalg.LinAlgError:
        cov_full = np.full((n_par, n_par), np.nan)
        warnings.append("the normal equations are singular: parameter uncertainties are unavailable")
    nf = prob.nf
    cov = cov_full[:nf, :nf]
    std_vals = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(all="ignore"):
        corr = cov / np.outer(std_vals, std_vals)
    names = tuple(n for n, f in zip(INTRINSIC_NAMES, free) if f)
    warnings += correlation_warnings(corr, names)
    if not res.success:
        warnings.append(f"refinement did not converge: {res.message}")
    if not np.isfinite(cov_full).all() or np.any(np.diag(cov_full) <= 0):
        warnings.append("the information matrix is near-singular: some parameters are not determined by the data")
    images = {}
    for v, (R, t) in zip(views, poses):
        images[v.image] = ImageResult(R, t, _view_rms(camera, v, R, t), len(v.points))
        if not np.isfinite(images[v.image].rms_px):
            warnings.append(f"image {v.image}: some points project outside the model's domain")
    for w in warnings:
        log.warning(w)
    result = CalibrationResult(
        camera=camera, images=images, rms_px=float(np.sqrt(np.mean(r**2) * 2)),
        std={n: float(s) for n, s in zip(names, std_vals)}, correlation=corr, estimated=names, covariance=cov,
        initial_camera=cam0, cost_history=list(res.history), warnings=warnings, iterations=res.iterations,
        sigma0_px=sigma0, redundancy=int(redundancy), sigma_known=bool(options.sigma_known),
        fixed={n: float(v) for n, v in options.fixed.items()})
    if options.suggest_fixes:
        result = suggest_fixes(options, correspondences, result)
    return result

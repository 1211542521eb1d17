"""Calibration stage: lifted DLT per image, closed-form decomposition, then maximum-likelihood
refinement of the reprojection error over shared intrinsics and one pose per image (seed 000
Sect. 3.4).

Entry point: `run(options, correspondences) -> CalibrationResult`.

Distortion and tilt (Sect. 3.3, 5.2): tangential distortion (p1, p2) and tilt (tilt_x, tilt_y) have
nearly the same effect on the image and cannot be estimated together (the seed's simulations and
Table 3); with distortion on, the default is radial-tangential, which is what cv2.omnidir and
OpenCV users expect and which also absorbs small tilts. Tilt is available with no or radial
distortion only.
"""
from __future__ import annotations

import enum
import logging
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.optimize import least_squares

from calib import so3
from calib._blas import single_threaded_blas
from calib.camera import INTRINSIC_NAMES, N_INTRINSICS, SphereCamera, pose_jacobian, project_in_cam
from calib.correspondences import Correspondences
from calib.dlt import DegenerateTargetError, decompose_pcata, estimate_pcata
from calib.pinhole_dlt import estimate_pinhole

log = logging.getLogger(__name__)

CORRELATION_WARNING = 0.98


class Distortion(enum.Enum):
    NONE = "none"
    RADIAL = "radial"
    RADTAN = "radtan"


class Loss(enum.Enum):
    LINEAR = "linear"
    HUBER = "huber"
    CAUCHY = "cauchy"


@dataclass(frozen=True, kw_only=True)
class CalibrationOptions:
    width: int
    height: int
    distortion: Distortion = Distortion.NONE
    tilt: bool = False
    skew: bool = False
    loss: Loss = Loss.LINEAR
    loss_scale_px: float = 2.0
    max_iterations: int = 100

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width} x {self.height}")
        if self.tilt and self.distortion is Distortion.RADTAN:
            raise ValueError("tilt and tangential distortion cannot be estimated together (seed 000 Sect. 5.2): "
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
        return np.array([n in free for n in INTRINSIC_NAMES])


@dataclass(frozen=True)
class ImageResult:
    R_cam_from_world: np.ndarray
    t_cam_from_world: np.ndarray
    rms_px: float
    n_points: int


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
    cost_history: list[float]  # 0.5 * sum of squared residuals, per Jacobian evaluation
    warnings: list[str] = field(default_factory=list)
    iterations: int = 0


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
    """Linear initialisation of one view: lifted DLT + decomposition, and the pinhole DLT (the only
    one that works at xi = 0); the one with the lower reprojection error wins."""
    candidates = []
    dec = decompose_pcata(estimate_pcata(view.points, view.pixels).P_cata, width, height)
    candidates.append(dec)
    try:
        candidates.append(estimate_pinhole(view.points, view.pixels, width, height))
    except (np.linalg.LinAlgError, ValueError):
        pass
    rms = [_view_rms(c.camera, view, c.R_cam_from_world, c.t_cam_from_world) for c in candidates]
    best = int(np.argmin(rms))
    return candidates[best], rms[best]


class _Problem:
    """Residuals and analytic Jacobian of the reprojection error over free intrinsics and poses.

    Parameters: the free intrinsics, then per view (rotation vector r, t) with
    x_cam = exp(r) X + t; d x_cam / d r = -[exp(r) X]_x J_l(r)."""

    def __init__(self, views: list[_View], camera: SphereCamera, free: np.ndarray):
        self.views, self.base, self.free = views, camera.params, free
        self.nf = int(free.sum())
        self.sizes = [2 * len(v.points) for v in views]
        self.history: list[float] = []
        self._last = None  # (x, residuals): scipy asks for the residuals again at the Jacobian's x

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
        if self._last is not None and np.array_equal(self._last[0], x):
            return self._last[1]
        params, poses = self.unpack(x)
        out = []
        for v, (R, t) in zip(self.views, poses):
            pr = project_in_cam(params, v.points @ R.T + t)
            out.append((pr.pixels - v.pixels).ravel())
        r = np.nan_to_num(np.concatenate(out), nan=1e6, posinf=1e6, neginf=-1e6)
        self._last = (x.copy(), r)
        return r

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        params, poses = self.unpack(x)
        J = np.zeros((sum(self.sizes), len(x)))
        row = 0
        for i, (v, (R, t)) in enumerate(zip(self.views, poses)):
            RX = v.points @ R.T
            pr = project_in_cam(params, RX + t, with_jacobians=True)
            n = 2 * len(v.points)
            J[row:row + n, : self.nf] = pr.d_intrinsics[:, :, self.free].reshape(n, self.nf)
            Jl = so3.left_jacobian(x[self.nf + 6 * i: self.nf + 6 * i + 3])
            J_rot = -(pr.d_point @ so3.skew(RX)) @ Jl
            c = self.nf + 6 * i
            J[row:row + n, c:c + 3] = J_rot.reshape(n, 3)
            J[row:row + n, c + 3:c + 6] = pr.d_point.reshape(n, 3)
            row += n
        self.history.append(0.5 * float(np.sum(self.residuals(x) ** 2)))
        return np.nan_to_num(J)


def refine(views: list[_View], camera: SphereCamera, poses, free: np.ndarray, *, loss: Loss = Loss.LINEAR,
           loss_scale_px: float = 2.0, max_iterations: int = 100, callback: Callable[[int, float], None] | None = None):
    """Levenberg-Marquardt (trust-region for robust losses) on the reprojection error.

    Returns (camera, poses, scipy result, problem)."""
    prob = _Problem(views, camera, free)
    x0 = prob.pack(camera, poses)
    jac = prob.jacobian
    if callback is not None:
        def jac(x):  # noqa: E306 - report after each Jacobian evaluation, i.e. per iteration
            J = prob.jacobian(x)
            callback(len(prob.history), prob.history[-1])
            return J
    if loss is Loss.LINEAR and sum(prob.sizes) >= len(x0):
        res = least_squares(prob.residuals, x0, jac=jac, method="lm", xtol=1e-10, ftol=1e-12, gtol=1e-12,
                            max_nfev=max_iterations * (len(x0) + 1))
    else:
        res = least_squares(prob.residuals, x0, jac=jac, method="trf", loss=loss.value, f_scale=loss_scale_px,
                            xtol=1e-10, ftol=1e-12, gtol=1e-12, max_nfev=max_iterations, x_scale="jac")
    params, new_poses = prob.unpack(res.x)
    return camera.with_params(params), new_poses, res, prob


def _views(corr: Correspondences) -> list[_View]:
    return [_View(img, corr.points[idx], corr.pixels[idx]) for img, idx in corr.by_image().items()]


@single_threaded_blas
def run(options: CalibrationOptions, correspondences: Correspondences,
        progress: Callable[[int, float], None] | None = None) -> CalibrationResult:
    """Calibrate one camera from the correspondences of one or more images of a 3D target.

    Every image needs >= 20 points not on one quadric (three planes or more). progress(iteration,
    cost) is called during the refinement. Raises ValueError / DegenerateTargetError naming the
    image for unusable input.
    """
    views = _views(correspondences)
    inits = []
    for v in views:
        try:
            inits.append(initialise_view(v, options.width, options.height))
        except (ValueError, DegenerateTargetError) as e:
            raise type(e)(f"image {v.image}: {e}") from None
    init_cams = [d.camera for d, _ in inits]
    # Shared initial intrinsics: the per-parameter median over images (robust to one bad view).
    cam0 = SphereCamera.from_params(np.median([c.params for c in init_cams], axis=0), options.width, options.height)
    log.info("linear initialisation: xi=%.4f fx=%.2f fy=%.2f cx=%.2f cy=%.2f", cam0.xi, cam0.fx, cam0.fy, cam0.cx, cam0.cy)
    free_pose_only = np.zeros(N_INTRINSICS, dtype=bool)
    poses = []
    for v, (d, _) in zip(views, inits):
        pose = (d.R_cam_from_world, d.t_cam_from_world)
        if len(views) > 1:  # align each pose to the shared intrinsics first
            _, (pose,), _, _ = refine([v], cam0, [pose], free_pose_only, max_iterations=50)
        poses.append(pose)

    free = options.free_mask()
    camera, poses, res, prob = refine(views, cam0, poses, free, loss=options.loss, loss_scale_px=options.loss_scale_px,
                                      max_iterations=options.max_iterations, callback=progress)
    warnings: list[str] = []
    r = prob.residuals(res.x)
    n_obs, n_par = len(r), len(res.x)
    sigma2 = float(np.sum(r**2) / max(n_obs - n_par, 1))
    J = prob.jacobian(res.x) if options.loss is Loss.LINEAR else res.jac
    prob.history.pop()  # that evaluation was for the covariance, not an iteration
    try:
        cov_full = sigma2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov_full = np.full((n_par, n_par), np.nan)
        warnings.append("the normal equations are singular: parameter uncertainties are unavailable")
    nf = prob.nf
    cov = cov_full[:nf, :nf]
    std_vals = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(all="ignore"):
        corr = cov / np.outer(std_vals, std_vals)
    names = tuple(n for n, f in zip(INTRINSIC_NAMES, free) if f)
    for i in range(nf):
        for j in range(i + 1, nf):
            if abs(corr[i, j]) > CORRELATION_WARNING:
                warnings.append(f"{names[i]} and {names[j]} are correlated ({corr[i, j]:+.3f}): "
                                "their individual values are poorly determined")
    if not res.success:
        warnings.append(f"refinement did not converge: {res.message}")
    images = {}
    for v, (R, t) in zip(views, poses):
        images[v.image] = ImageResult(R, t, _view_rms(camera, v, R, t), len(v.points))
        if not np.isfinite(images[v.image].rms_px):
            warnings.append(f"image {v.image}: some points project outside the model's domain")
    for w in warnings:
        log.warning(w)
    return CalibrationResult(
        camera=camera, images=images, rms_px=float(np.sqrt(np.mean(r**2) * 2)),
        std={n: float(s) for n, s in zip(names, std_vals)}, correlation=corr, estimated=names, covariance=cov,
        initial_camera=cam0, cost_history=list(prob.history), warnings=warnings, iterations=len(prob.history))

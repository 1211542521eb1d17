"""Refinement stage: a reconstruction through the GTSAM bundle adjustment (omnisfm.bundle) and
back.

`run(options, recon, progress=None) -> RefineResult`. The gauge: the first registered image is
fixed and the scale is kept by the distance from it to the farthest camera centre (the bundle's
CAMERA_DISTANCE gauge). Observations above `outlier_threshold_px` are removed after convergence
and the problem refined again. The refined reconstruction carries the intrinsics' 1-sigma
(`camera_std`), the points' angular errors recomputed from the refined state, and in its summary
the cost per iteration, the number of removed observations, and the pose 1-sigma.

The intrinsics (`RefineOptions.intrinsics`, IntrinsicsMode):
- PRIOR: the intrinsics the calibration estimated are free, with the calibration's Gaussian
  (Reconstruction.camera_prior, from calib.yaml's covariance) as a prior factor
  (omnisfm.bundle.graph);
- FIXED: held at the calibration;
- FREE: `free_intrinsics` are free without a prior (the data alone decide).
The default (None) is PRIOR when the reconstruction carries the calibration's covariance and FREE
otherwise (an old calib.yaml without one, or a camera given without it).

Agreement with the calibration: for every camera with a prior, the summary reports how far each
intrinsic moved in the calibration's sigmas, d_i / sigma_i with d = theta_refined - theta_cal,
and a Mahalanobis test at 99 %. With the prior, d is the update of a Gaussian prior by the
refinement's data, of covariance Sigma_cal - Sigma_post when the two agree; in the prior's
whitened coordinates z = L^-1 d (Sigma_cal = L L^T) that is I - A, A = L^-1 Sigma_post L^-T, and
m^2 = sum_k (v_k^T z)^2 / (1 - a_k) over the eigenpairs (a_k, v_k) of A with 1 - a_k > 1e-3 (the
directions the data inform) follows chi^2 with that many degrees of freedom. Without the prior
(FREE) the two estimates are independent: m^2 = d^T (Sigma_cal + Sigma_post)^-1 d, chi^2(n).
m^2 above the 99 % quantile warns that the scene disagrees with the calibration.

Rigs: with frames (omnisfm.io.reconstruction), the images of a frame keep the relative poses of
their rig's cam_from_rig through stiff rig constraints (omnisfm.bundle.rig, sigmas RIG_SIGMAS):
a known cam_from_rig (RigCamera.refine False) is held as the reconstruction has it, one to be
refined (refine True) is a joint variable of the refinement, started from the reconstruction's
value, and the refined rigs carry its result; when every such cam_from_rig is known with a
baseline, the rig fixes the scale (no scale gauge). The refined frames' rig_from_world come from
their reference images (Reconstruction.with_consistent_frames).

Noise: pixel_sigma starts the weights; unless sigma_known the covariances are scaled by the
estimated sigma0 (omnisfm.bundle.covariance), reported in the summary beside the RMS.
"""
from __future__ import annotations

import enum
import logging
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from calib.errors import InputError

from calib.camera.sphere import INTRINSIC_NAMES
from omnisfm.bundle import adjust as B
from calib.camera.rays import angle_between_deg
from omnisfm.io.reconstruction import ImagePose, Reconstruction

log = logging.getLogger(__name__)

DEFAULT_FREE = ("xi", "fx", "fy", "cx", "cy")
AGREEMENT_LEVEL = 0.99  # of the Mahalanobis test against the calibration
RIG_SIGMAS = (1e-5, 1e-5)  # rad, world units: the rig constraints of a reconstruction with frames (stiff)


class IntrinsicsMode(enum.Enum):
    PRIOR = "prior"  # free, with the calibration's covariance as a prior
    FIXED = "fixed"  # held at the calibration
    FREE = "free"  # free_intrinsics free, no prior


@dataclass(frozen=True, kw_only=True)
class RefineOptions:
    intrinsics: IntrinsicsMode | None = None  # None: PRIOR with a calibration covariance, else FREE
    free_intrinsics: tuple[str, ...] = DEFAULT_FREE  # with FREE
    loss: B.Loss = B.Loss.LINEAR
    loss_scale_px: float = 2.0
    outlier_threshold_px: float | None = 4.0
    pixel_sigma: float = 1.0
    sigma_known: bool = False  # pixel_sigma is the true noise (else covariances follow sigma0)
    max_iterations: int = 100

    def __post_init__(self):
        unknown = [n for n in self.free_intrinsics if n not in INTRINSIC_NAMES]
        if unknown:
            raise InputError(f"unknown intrinsic(s) {', '.join(unknown)}; choose from {', '.join(INTRINSIC_NAMES)}")
        if self.outlier_threshold_px is not None and self.outlier_threshold_px <= 0:
            raise InputError("the outlier threshold must be positive")


@dataclass(frozen=True)
class RefineResult:
    success: bool
    message: str
    reconstruction: Reconstruction | None
    bundle: B.BundleResult
    point_covariances: np.ndarray | None = None  # (P, 3, 3) of the refined reconstruction's points
    warnings: list[str] = field(default_factory=list)
    agreement: dict = field(default_factory=dict)  # camera id -> calibration_agreement(...)
    joint: object = None  # bundle.covariance.JointPointCovariance of the refined points (for measure)


def to_problem(recon: Reconstruction) -> tuple[B.BundleProblem, list[str], list[int]]:
    names = list(recon.images)
    cam_ids = sorted(recon.cameras)
    index = recon.point_index()
    img_index = {n: i for i, n in enumerate(names)}
    keep = np.array([str(i) in img_index and int(t) in index for i, t in zip(recon.obs_image, recon.obs_track)],
                    dtype=bool)
    problem = B.BundleProblem(
        cameras=[recon.cameras[c] for c in cam_ids],
        poses=[(recon.images[n].R_cam_from_world, recon.images[n].t_cam_from_world) for n in names],
        image_camera=np.array([cam_ids.index(recon.images[n].camera) for n in names], dtype=int),
        points_in_world=recon.points_in_world,
        obs_image=np.array([img_index[str(i)] for i in recon.obs_image[keep]], dtype=int),
        obs_point=np.array([index[int(t)] for t in recon.obs_track[keep]], dtype=int),
        obs_pixels=recon.obs_pixels[keep])
    return problem, names, cam_ids


def intrinsics_mode(options: RefineOptions, recon: Reconstruction) -> IntrinsicsMode:
    """The mode a refinement of `recon` uses (module docstring)."""
    if options.intrinsics is not None:
        return options.intrinsics
    return IntrinsicsMode.PRIOR if recon.camera_prior else IntrinsicsMode.FREE


def calibration_agreement(prior, refined_values: np.ndarray, refined_cov: np.ndarray, with_prior: bool) -> dict:
    """How far the refinement moved the intrinsics from the calibration (module docstring).

    prior: IntrinsicsCovariance of the calibration; refined_values (12,) and refined_cov (12, 12)
    in INTRINSIC_NAMES order (zero rows for held parameters). Returns {moved_sigmas: {name: d /
    sigma}, mahalanobis2, dof, quantile (chi^2 99 %), agree}."""
    from scipy.stats import chi2

    idx = [INTRINSIC_NAMES.index(n) for n in prior.names]
    S = np.asarray(prior.matrix, float)
    d = np.asarray(refined_values, float)[idx] - np.asarray(prior.values, float)
    Sp = np.asarray(refined_cov, float)[np.ix_(idx, idx)]
    moved = {n: float(v / np.sqrt(S[k, k])) for k, (n, v) in enumerate(zip(prior.names, d))}
    L = np.linalg.cholesky(S)
    if with_prior:
        z = np.linalg.solve(L, d)
        A = np.linalg.solve(L, np.linalg.solve(L, Sp).T)
        a, V = np.linalg.eigh(0.5 * (A + A.T))
        keep = (1.0 - a) > 1e-3
        m2 = float(np.sum((V[:, keep].T @ z) ** 2 / (1.0 - a[keep])))
        dof = int(keep.sum())
    else:
        m2 = float(d @ np.linalg.solve(S + Sp, d))
        dof = len(d)
    q = float(chi2.ppf(AGREEMENT_LEVEL, dof)) if dof else 0.0
    return {"moved_sigmas": moved, "mahalanobis2": m2, "dof": dof, "quantile": q, "agree": bool(m2 <= q)}


def joint_point_covariance(recon: Reconstruction, options: RefineOptions | None = None):
    """The joint covariance of the reconstruction's points at its current state (no iteration),
    with the intrinsics as a refinement with `options` would treat them and the covariances
    scaled by sigma0 unless sigma_known: a bundle.covariance.JointPointCovariance over
    recon.points_in_world, or None when it cannot be computed (degenerate, no observations)."""
    options = options or RefineOptions()
    if not len(recon.obs_track) or not len(recon.track_ids):
        return None
    res = _bundle(replace(options, max_iterations=0, outlier_threshold_px=None), recon, None, joint=True)[0]
    return res.joint_point_covariance if res.success else None


def _bundle(options: RefineOptions, recon: Reconstruction, progress, joint: bool = True):
    """The bundle adjustment of a refinement: (BundleResult, mode, free names, image names, camera ids)."""
    problem, names, cam_ids = to_problem(recon)
    mode = intrinsics_mode(options, recon)
    priors = {}
    if mode is IntrinsicsMode.PRIOR:
        priors = {k: recon.camera_prior[c] for k, c in enumerate(cam_ids) if c in recon.camera_prior}
        if not priors:
            raise InputError("--intrinsics prior needs the calibration's covariance (calib.yaml without a "
                             "covariance block: re-run omnisfm calibrate, or use --intrinsics fixed or free)")
        free = tuple(n for n in INTRINSIC_NAMES if any(n in p.names for p in priors.values()))
    elif mode is IntrinsicsMode.FIXED:
        free = ()
    else:
        free = tuple(options.free_intrinsics)
    bopts = B.BundleOptions(free_intrinsics=free, loss=options.loss, intrinsics_priors=priors,
                            loss_scale_px=options.loss_scale_px, outlier_threshold_px=options.outlier_threshold_px,
                            pixel_sigma=options.pixel_sigma, sigma_known=options.sigma_known,
                            max_iterations=options.max_iterations, joint_point_covariance=joint)
    constraints, metric = _rig_constraints(recon, names, cam_ids)
    return (B.run(bopts, problem, progress=progress, constraints=constraints, constraints_fix_scale=metric), mode, free,
            names, cam_ids)


def _rig_constraints(recon: Reconstruction, names: list[str], cam_ids: list[int]):
    """The rig factors (omnisfm.bundle.rig, sigmas RIG_SIGMAS: a known cam_from_rig held as the
    reconstruction has it, one with refine True a variable keyed by the camera's index in
    cam_ids) over the frames with two or more images, and whether they fix the
    scale (every non-reference camera of the rigs used has a known cam_from_rig, refine False, with a
    non-zero baseline). (None, False) without frames."""
    from omnisfm.bundle.rig import rig_constraints

    pos = {n: k for k, n in enumerate(names)}
    frames = []
    for fr in recon.frames.values():
        cams = recon.rigs[fr.rig].cameras
        members = [(pos[n], (cams[c].R_cam_from_rig, cams[c].t_cam_from_rig), cam_ids.index(c) if cams[c].refine else None)
                   for c, n in fr.images.items() if n in pos]
        if len(members) >= 2:
            frames.append(members)
    if not frames:
        return None, False
    others = [rc for rid in {fr.rig for fr in recon.frames.values()}
              for c, rc in recon.rigs[rid].cameras.items() if c != recon.rigs[rid].ref_camera]
    metric = bool(others) and all(not rc.refine and np.linalg.norm(rc.t_cam_from_rig) > 0 for rc in others)
    poses = [(recon.images[n].R_cam_from_world, recon.images[n].t_cam_from_world) for n in names]
    return rig_constraints(frames, poses, *RIG_SIGMAS), metric


def run(options: RefineOptions, recon: Reconstruction,
        progress: Callable[[int, float], None] | None = None) -> RefineResult:
    res, mode, free, names, cam_ids = _bundle(options, recon, progress)
    if not res.success:
        return RefineResult(False, res.message, None, res, warnings=list(res.warnings))
    cameras = {cid: cam for cid, cam in zip(cam_ids, res.cameras)}
    images = {n: ImagePose(recon.images[n].camera, np.asarray(R), np.asarray(t), recon.images[n].frame)
              for n, (R, t) in zip(names, res.poses)}
    # observations used in the end; points keep at least two of them
    index = recon.point_index()
    keep_obs = np.zeros(len(recon.obs_track), dtype=bool)
    valid = np.array([str(i) in images and int(t) in index for i, t in zip(recon.obs_image, recon.obs_track)])
    keep_obs[np.flatnonzero(valid)[res.used]] = True
    counts = dict(zip(*np.unique(recon.obs_track[keep_obs], return_counts=True)))
    keep_pts = np.array([counts.get(int(t), 0) >= 2 for t in recon.track_ids], dtype=bool)
    keep_obs &= np.isin(recon.obs_track, recon.track_ids[keep_pts])
    X = res.points_in_world[keep_pts]
    tids = recon.track_ids[keep_pts]
    err = angular_rms_deg(cameras, images, tids, X, recon.obs_image[keep_obs], recon.obs_track[keep_obs],
                       recon.obs_pixels[keep_obs])
    std = {}
    for cid, cov in zip(cam_ids, res.intrinsics_covariances or []):
        sd = np.sqrt(np.clip(np.diag(np.asarray(cov)), 0, None))
        std[cid] = {n: float(s) for n, s, is_free in zip(INTRINSIC_NAMES, sd, [n in free for n in INTRINSIC_NAMES])
                    if is_free and s > 0}
    warnings = list(res.warnings)
    agreement = {}
    for k, cid in enumerate(cam_ids):
        prior = recon.camera_prior.get(cid)
        if prior is None or not free or res.intrinsics_covariances is None:
            continue
        ag = calibration_agreement(prior, res.cameras[k].params, res.intrinsics_covariances[k],
                                   mode is IntrinsicsMode.PRIOR)
        agreement[cid] = ag
        if not ag["agree"]:
            worst = max(ag["moved_sigmas"].items(), key=lambda kv: abs(kv[1]))
            msg = (f"camera {cid}: the refined intrinsics disagree with the calibration (Mahalanobis^2 "
                   f"{ag['mahalanobis2']:.1f} > {ag['quantile']:.1f}, chi^2 99 % with {ag['dof']} degrees of freedom; "
                   f"{worst[0]} moved {worst[1]:+.1f} calibration sigmas): the scene, the matches or the "
                   f"calibration is off")
            log.warning(msg)
            warnings.append(msg)
    summary = dict(recon.summary)
    summary["refinement"] = {
        "initial_rms_px": float(res.initial_rms_px), "final_rms_px": float(res.final_rms_px),
        "cost_history": [float(c) for rnd in res.cost_history for c in rnd],
        "outliers_removed": int(res.n_outliers_removed), "iterations": int(res.iterations),
        "fixed_intrinsics": [list(f) for f in res.fixed_intrinsics], "warnings": warnings,
        "intrinsics": mode.value, "sigma0": float(res.sigma0), "sigma0_px": float(res.sigma0 * res.pixel_sigma),
        "redundancy": float(res.redundancy), "sigma_known": bool(options.sigma_known)}
    if agreement:
        summary["refinement"]["calibration_agreement"] = {int(c): a for c, a in agreement.items()}
    if res.pose_covariances is not None:
        summary["refinement"]["pose_sigma"] = {
            n: {"rot_deg": float(np.degrees(np.sqrt(np.trace(c[:3, :3]) / 3))),
                "pos": float(np.sqrt(np.trace(c[3:, 3:]) / 3))} for n, c in zip(names, res.pose_covariances)}
    refined = replace(recon, cameras=cameras, images=images, track_ids=tids, points_in_world=X,
                      colors=recon.colors[keep_pts], error_deg=err, plane=recon.plane[keep_pts],
                      obs_image=recon.obs_image[keep_obs], obs_track=recon.obs_track[keep_obs],
                      obs_pixels=recon.obs_pixels[keep_obs], summary=summary, camera_std=std)
    pcov = None if res.point_covariances is None else np.asarray(res.point_covariances)[keep_pts]
    refined = replace(refined, point_covariances=pcov)
    if refined.frames:
        if res.constraint_values is not None:
            from omnisfm.bundle.rig import cam_from_rig_of
            from omnisfm.io.reconstruction import Rig, RigCamera

            est = cam_from_rig_of(res.constraint_values)
            rigs = {rid: Rig(rig.ref_camera, {c: RigCamera(*est[cam_ids.index(c)], True) if cam_ids.index(c) in est else rc
                                              for c, rc in rig.cameras.items()})
                    for rid, rig in refined.rigs.items()}
            refined = replace(refined, rigs=rigs)
        refined = refined.with_consistent_frames()
    msg = (f"refined: RMS {res.initial_rms_px:.3f} -> {res.final_rms_px:.3f} px, sigma0 "
           f"{res.sigma0 * res.pixel_sigma:.3f} px, in {res.iterations} iterations, "
           f"{res.n_outliers_removed} observations removed as outliers; intrinsics {mode.value}")
    joint = None if res.joint_point_covariance is None else res.joint_point_covariance.take(keep_pts)
    return RefineResult(True, msg, refined, res, pcov, warnings, agreement, joint)


def angular_rms_deg(cameras, images, tids, X, obs_image, obs_track, obs_pixels) -> np.ndarray:
    """RMS angle (deg) between each observation's ray and the direction to its point, (P,):
    cameras id -> SphereCamera, images name -> ImagePose, tids (P,) track ids of the points X
    (P, 3) in the world frame, observations (M,) image names, (M,) track ids, (M, 2) pixels."""
    pos = {int(t): i for i, t in enumerate(tids)}
    sq = np.zeros(len(tids))
    n = np.zeros(len(tids))
    for name in set(obs_image.astype(str)):
        sel = obs_image == name
        im = images[name]
        rays, ok = cameras[im.camera].unproject(obs_pixels[sel])
        idx = np.array([pos[int(t)] for t in obs_track[sel]])
        d = X[idx] @ im.R_cam_from_world.T + im.t_cam_from_world
        a = np.where(ok, angle_between_deg(np.where(ok[:, None], rays, 1.0), d), 0.0)
        np.add.at(sq, idx, a * a)
        np.add.at(n, idx, ok)
    return np.sqrt(sq / np.maximum(n, 1))

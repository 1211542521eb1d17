"""Refinement stage: a reconstruction through the GTSAM bundle adjustment (omnisfm.bundle) and
back.

`run(options, recon, progress=None) -> RefineResult`. The gauge: the first registered image is
fixed and the scale is kept by the distance from it to the farthest camera centre (the bundle's
CAMERA_DISTANCE gauge). Observations above `outlier_threshold_px` are removed after convergence
and the problem refined again. The refined reconstruction carries the intrinsics' 1-sigma
(`camera_std`), the points' angular errors recomputed from the refined state, and in its summary
the cost per iteration, the number of removed observations, and the pose 1-sigma.
"""
from __future__ import annotations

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


@dataclass(frozen=True, kw_only=True)
class RefineOptions:
    free_intrinsics: tuple[str, ...] = DEFAULT_FREE
    loss: B.Loss = B.Loss.LINEAR
    loss_scale_px: float = 2.0
    outlier_threshold_px: float | None = 4.0
    pixel_sigma: float = 1.0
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


def run(options: RefineOptions, recon: Reconstruction,
        progress: Callable[[int, float], None] | None = None) -> RefineResult:
    problem, names, cam_ids = to_problem(recon)
    bopts = B.BundleOptions(free_intrinsics=tuple(options.free_intrinsics), loss=options.loss,
                            loss_scale_px=options.loss_scale_px, outlier_threshold_px=options.outlier_threshold_px,
                            pixel_sigma=options.pixel_sigma, max_iterations=options.max_iterations)
    res = B.run(bopts, problem, progress=progress)
    if not res.success:
        return RefineResult(False, res.message, None, res, warnings=list(res.warnings))
    cameras = {cid: cam for cid, cam in zip(cam_ids, res.cameras)}
    images = {n: ImagePose(recon.images[n].camera, np.asarray(R), np.asarray(t)) for n, (R, t) in zip(names, res.poses)}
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
        std[cid] = {n: float(s) for n, s, free in zip(INTRINSIC_NAMES, sd, [n in options.free_intrinsics for n in
                                                                              INTRINSIC_NAMES]) if free and s > 0}
    summary = dict(recon.summary)
    summary["refinement"] = {
        "initial_rms_px": float(res.initial_rms_px), "final_rms_px": float(res.final_rms_px),
        "cost_history": [float(c) for rnd in res.cost_history for c in rnd],
        "outliers_removed": int(res.n_outliers_removed), "iterations": int(res.iterations),
        "fixed_intrinsics": [list(f) for f in res.fixed_intrinsics], "warnings": list(res.warnings)}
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
    msg = (f"refined: RMS {res.initial_rms_px:.3f} -> {res.final_rms_px:.3f} px in {res.iterations} iterations, "
           f"{res.n_outliers_removed} observations removed as outliers")
    return RefineResult(True, msg, refined, res, pcov, list(res.warnings))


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

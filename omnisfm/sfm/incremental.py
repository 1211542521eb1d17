"""Reconstruction stage: incremental structure from motion on rays.

`run(options, camera, tracks) -> ReconstructResult`:
1. lift every observation to a unit ray (invalid pixels are dropped and counted);
2. initial pair: among the pairs sharing the most tracks, the one whose relative pose
   (omnisfm.relative_pose, RANSAC on rays with an angular inlier test) triangulates the most
   points; its first camera defines the world frame and |t| = 1 the scale;
3. register the remaining images one at a time, the one seeing the most triangulated points
   first, by absolute pose from rays (omnisfm.absolute_pose), then triangulate the tracks that
   became visible in two registered images (omnisfm.triangulation, with its angle and error
   thresholds);
4. recompute every point from all its registered rays and report.
Every ray carries the covariance of sigma_px pixels of noise (omnisfm.lifting.ray_covariances):
the two-view and absolute pose refinements and the triangulation weight their residuals by it (one pixel spans
several times less angle at the rim of a catadioptric image than at its centre), and the point
covariances are those of that pixel noise.

The joint refinement (omnisfm.bundle) is a separate stage; pipelines chain the two.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from calib.camera.sphere import SphereCamera
from omnisfm.geometry.absolute_pose import AbsolutePoseOptions, estimate_absolute_pose
from calib.camera.rays import lift_pixels, ray_covariances
from omnisfm.io.reconstruction import ImagePose, Reconstruction
from omnisfm.geometry.ransac import RansacOptions
from omnisfm.geometry.relative_pose import RelativePoseOptions, estimate_relative_pose
from omnisfm.sfm.tracks import Tracks
from omnisfm.geometry.triangulation import TriangulationOptions, triangulate

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class ReconstructOptions:
    # Inlier thresholds (angles on the sphere); None derives them from sigma_px and the camera:
    # 3 sigma for the relative pose, 4 sigma for the absolute pose and for triangulation.
    max_angular_error_deg: float | None = None
    min_triangulation_angle_deg: float = 1.0
    min_pair_points: int = 20  # points the initial pair must triangulate
    min_registration_points: int = 8  # 2D-3D correspondences needed to register an image
    initial_pair_candidates: int = 6
    sigma_px: float = 1.0  # pixel noise, for point covariances
    seed: int = 0


@dataclass(frozen=True)
class ReconstructResult:
    success: bool
    message: str
    reconstruction: Reconstruction | None
    registration_order: list[str] = field(default_factory=list)
    unregistered: dict[str, str] = field(default_factory=dict)  # image -> reason
    point_covariances: np.ndarray | None = None  # (P, 3, 3), world units^2
    n_invalid_observations: int = 0


def _sigma_rad(camera: SphereCamera, sigma_px: float) -> float:
    """Angular size of sigma_px pixels near the image centre: (1 + xi) sigma / f."""
    return (1.0 + camera.xi) * sigma_px / (0.5 * (camera.fx + camera.fy))


class _State:
    def __init__(self, tracks: Tracks, rays: np.ndarray, covs: np.ndarray):
        self.tracks, self.rays, self.covs = tracks, rays, covs
        self.by_image: dict[str, dict[int, int]] = {}
        for i, (im, t) in enumerate(zip(tracks.image, tracks.track)):
            self.by_image.setdefault(str(im), {})[int(t)] = i
        self.poses: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.points: dict[int, np.ndarray] = {}

    def common(self, a: str, b: str) -> list[int]:
        return sorted(set(self.by_image[a]) & set(self.by_image[b]))

    def triangulate(self, track_ids, options: TriangulationOptions):
        """Triangulate tracks from all their registered views; returns the TriangulationResult and ids."""
        track_ids = list(track_ids)
        views = list(self.poses)
        V = len(views)
        N = len(track_ids)
        rays = np.zeros((N, V, 3))
        rays[..., 2] = 1.0
        covs = np.broadcast_to(np.eye(3), (N, V, 3, 3)).copy()
        observed = np.zeros((N, V), dtype=bool)
        for j, im in enumerate(views):
            obs = self.by_image[im]
            for n, t in enumerate(track_ids):
                k = obs.get(t)
                if k is not None:
                    rays[n, j] = self.rays[k]
                    covs[n, j] = self.covs[k]
                    observed[n, j] = True
        R = np.array([self.poses[v][0] for v in views])
        t = np.array([self.poses[v][1] for v in views])
        return triangulate(rays, R, t, options, observed=observed, ray_covariances=covs), track_ids


def run(options: ReconstructOptions, camera: SphereCamera, tracks: Tracks, masks: dict | None = None,
        progress: Callable[[str, int, int], None] | None = None) -> ReconstructResult:
    """Incremental reconstruction of one camera's images from 2D tracks (see module docstring)."""
    rays = np.full((len(tracks), 3), np.nan)
    valid = np.zeros(len(tracks), dtype=bool)
    for im in tracks.image_names():
        sel = tracks.image == im
        r, ok = lift_pixels(camera, tracks.pixels[sel], None if masks is None else masks.get(im))
        rays[sel], valid[sel] = r, ok
    n_invalid = int((~valid).sum())
    if n_invalid:
        log.info("%d observations outside the image or the model's domain were dropped", n_invalid)
    tracks = tracks.subset(valid)
    rays = rays[valid]
    covs = ray_covariances(camera, rays, options.sigma_px)  # pixel noise on the rays
    state = _State(tracks, rays, covs)
    images = [im for im in tracks.image_names()]
    if len(images) < 2:
        return ReconstructResult(False, f"need at least two images with valid observations, got {len(images)}", None,
                                 n_invalid_observations=n_invalid)
    rng = np.random.default_rng(options.seed)
    sigma = _sigma_rad(camera, options.sigma_px)
    thr = options.max_angular_error_deg
    thr_rel, thr_abs = (thr, thr) if thr is not None else (np.degrees(3 * sigma), np.degrees(4 * sigma))
    tri_opts = TriangulationOptions(min_angle_deg=options.min_triangulation_angle_deg, max_error_deg=thr_abs,
                                    sigma_rad=sigma)
    rel_opts = RelativePoseOptions(max_angular_error_deg=thr_rel, ransac=RansacOptions(seed=rng))
    abs_opts = AbsolutePoseOptions(max_angular_error_deg=thr_abs, ransac=replace(AbsolutePoseOptions().ransac, seed=rng),
                                   min_inliers=options.min_registration_points)

    # 2. initial pair
    pairs = sorted(((len(state.common(a, b)), a, b) for i, a in enumerate(images) for b in images[i + 1:]),
                   reverse=True)
    best = None
    reasons = []
    for n_common, a, b in pairs[: options.initial_pair_candidates]:
        if n_common < options.min_pair_points:
            reasons.append(f"{a}-{b}: {n_common} common tracks")
            continue
        common = state.common(a, b)
        ia = [state.by_image[a][t] for t in common]
        ib = [state.by_image[b][t] for t in common]
        rel = estimate_relative_pose(rays[ia], rays[ib], rel_opts, covariances=(covs[ia], covs[ib]))
        if not rel.success:
            reasons.append(f"{a}-{b}: {rel.message}")
            continue
        state.poses = {a: (np.eye(3), np.zeros(3)), b: (rel.R_cam2_from_cam1, rel.t_cam2_from_cam1)}
        res, ids = state.triangulate(np.array(common)[rel.inlier_mask], tri_opts)
        score = res.n_success
        log.info("pair %s-%s: %d common, %d inliers, %d points", a, b, n_common, rel.n_inliers, score)
        if best is None or score > best[0]:
            best = (score, a, b, dict(state.poses), res, ids)
    state.poses = {}
    if best is None or best[0] < options.min_pair_points:
        why = "; ".join(reasons) or (f"best pair triangulates {best[0]} points" if best else "no pair")
        return ReconstructResult(False, f"no usable initial pair ({why})", None, n_invalid_observations=n_invalid)
    _, a, b, poses, res, ids = best
    state.poses = poses
    for k, t in enumerate(ids):
        if res.success[k]:
            state.points[t] = res.points_in_world[k]
    order = [a, b]
    if progress:
        progress("register", 2, len(images))

    # 3. register the others; an image that sees too few points waits until more are triangulated
    unregistered: dict[str, str] = {}
    deferred: dict[str, str] = {}
    remaining = [im for im in images if im not in state.poses]
    while remaining:
        counts = {im: sum(t in state.points for t in state.by_image[im]) for im in remaining}
        im = max(remaining, key=lambda k: counts[k])
        remaining.remove(im)
        if counts[im] < options.min_registration_points:
            deferred[im] = f"sees only {counts[im]} triangulated points"
            continue
        ts = [t for t in state.by_image[im] if t in state.points]
        k = [state.by_image[im][t] for t in ts]
        ab = estimate_absolute_pose(rays[k], np.array([state.points[t] for t in ts]), abs_opts, covariances=covs[k])
        if not ab.success:
            unregistered[im] = ab.message
            continue
        state.poses[im] = (ab.R_cam_from_world, ab.t_cam_from_world)
        order.append(im)
        new = [t for t in state.by_image[im] if t not in state.points
               and sum(t in state.by_image[o] for o in state.poses) >= 2]
        if new:
            res, ids = state.triangulate(new, tri_opts)
            for k, t in enumerate(ids):
                if res.success[k]:
                    state.points[t] = res.points_in_world[k]
        log.info("registered %s: %d inliers of %d, %d points", im, ab.n_inliers, len(ts), len(state.points))
        if progress:
            progress("register", len(order), len(images))
        remaining += list(deferred)
        deferred = {}
    unregistered.update(deferred)

    # 4. final points from all registered rays
    all_tracks = sorted({t for im in state.poses for t in state.by_image[im]
                         if sum(t in state.by_image[o] for o in state.poses) >= 2})
    res, ids = state.triangulate(all_tracks, tri_opts)
    keep = res.success
    ids = np.array(ids, dtype=int)[keep]
    recon = _assemble(camera, state, ids, res.points_in_world[keep], res.rms_error_deg[keep])
    recon.summary.update({"registration_order": order, "unregistered": unregistered,
                          "n_invalid_observations": n_invalid})
    msg = (f"registered {len(order)} of {len(images)} images, {len(ids)} points"
           + (f"; not registered: {', '.join(unregistered)}" if unregistered else ""))
    return ReconstructResult(True, msg, recon, order, unregistered, res.covariance[keep], n_invalid)


def _assemble(camera, state: _State, ids: np.ndarray, points: np.ndarray, err: np.ndarray) -> Reconstruction:
    tr = state.tracks
    sel = np.isin(tr.track, ids) & np.isin(tr.image.astype(str), list(state.poses))
    colors = np.full((len(ids), 3), 160, dtype=np.uint8)
    plane = np.full(len(ids), "", dtype=object)
    index = {int(t): i for i, t in enumerate(ids)}
    if tr.colors is not None or tr.plane.any():
        acc = np.zeros((len(ids), 3))
        cnt = np.zeros(len(ids))
        for k in np.flatnonzero(sel):
            i = index[int(tr.track[k])]
            if tr.colors is not None:
                acc[i] += tr.colors[k]
                cnt[i] += 1
            if tr.plane[k] and not plane[i]:
                plane[i] = tr.plane[k]
        if tr.colors is not None:
            colors = (acc / np.maximum(cnt, 1)[:, None]).round().astype(np.uint8)
    images = {im: ImagePose(0, *state.poses[im]) for im in state.poses}
    return Reconstruction({0: camera}, images, ids, points, colors, err, plane, tr.image[sel].astype(object),
                          tr.track[sel].astype(int), tr.pixels[sel], summary={})

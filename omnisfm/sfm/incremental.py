"""Reconstruction stage: incremental structure from motion on rays, with observations (not tracks)
as the unit of rejection.

`run(options, camera, tracks) -> ReconstructResult`. The design follows COLMAP's incremental mapper
(Schoenberger and Frahm 2016, Sect. 4; src/colmap/sfm/incremental_mapper, incremental_triangulator,
observation_manager), on unit rays over the full field of view:

1. lift every observation to a unit ray with the covariance of sigma_px pixels of noise
   (calib.camera.rays); invalid pixels are dropped and counted;
2. initial pair: for the images with the most observations, partners ranked by shared tracks are
   tried at ranks 2, 4, 8 and 16 (wider baselines than the nearest), and with rigs the other images
   of the image's frame (the rig's baseline: a static rig has no other); relative pose by RANSAC on rays
   (omnisfm.geometry.relative_pose); the pair whose triangulation keeps the most points wins; its
   first image defines the world frame and its baseline the scale;
3. register the remaining images one at a time, the one seeing the most points first, by absolute
   pose on rays (omnisfm.geometry.absolute_pose); the inlier 2D-3D correspondences extend their
   points (track continuation);
4. triangulation by RANSAC over each track's observations in registered images (`triangulate_tracks`
   below): two-ray hypotheses with enough parallax, the angular error of every observation (angle
   between its ray and the direction to the point, positive depth along the ray), MSAC score; the
   best hypothesis is refined on its inliers (omnisfm.geometry.triangulation) and the inliers
   recomputed; when `min_retry_observations` or more observations remain outside, a second point is
   tried on them;
5. local bundle adjustment after each registration (omnisfm.bundle.adjust.run_local, GTSAM with the
   full-field-of-view sphere factor): the new image and the `local_ba_images - 1` registered images
   sharing most points with it, and every point they see, are free; the other images observing
   those points are held;
6. observation filtering after every adjustment: an observation whose angular error exceeds the
   threshold (or that is behind its ray) leaves its point; a point is deleted only when fewer than
   two observations remain;
7. track completion (observations of a point's tracks in registered images that agree with the
   point join it) and merging (two points within their uncertainty whose observations share no
   image and all agree with the merged position become one);
8. global bundle adjustment when the number of registered images or of points has grown by
   `global_ba_ratio` since the last one, and at the end, with re-triangulation of the tracks that
   failed before, filtering and completion after it;
9. rigs (`run(..., rigs=, image_frame=)`): the images of one frame register together
   (cam_from_world = cam_from_rig o rig_from_world), every adjustment keeps their relative poses
   (omnisfm.bundle.rig), a known cam_from_rig fixes the scale (metric initial pair from a frame),
   one to be refined is first estimated from the frames after a global adjustment and from then
   on is a variable of every adjustment (joint with the poses and points); the Reconstruction
   then holds rigs and frames (omnisfm.io.reconstruction).

Cost: observations are indexed per image and per track (CSR arrays), candidate lists are handled
with vectorised numpy; each registration touches only the observations of its image's tracks and
of its local window, so the mapper's cost grows linearly in the number of observations apart
from the global adjustments (geometric in number, linear in size; omnisfm.bundle.schur solves the
reduced camera system sparse when it is large).

Thresholds are angles on the sphere; None derives them from sigma_px and the camera: 3 sigma for
the relative pose, 4 sigma for the absolute pose, triangulation, filtering and completion (sigma =
(1 + xi) sigma_px / f, the angle of sigma_px pixels at the image centre).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from calib.camera.rays import lift_pixels, ray_covariances
from calib.camera.sphere import SphereCamera
from calib.optim.robust import Loss
from omnisfm.bundle import adjust as BA
from omnisfm.bundle.covariance import reconstruction_sigma0
from omnisfm.bundle.problem import BundleOptions, BundleProblem, ScaleGauge
from omnisfm.geometry.absolute_pose import AbsolutePoseOptions, estimate_absolute_pose
from omnisfm.geometry.ransac import RansacOptions
from omnisfm.geometry.relative_pose import RelativePoseOptions, estimate_relative_pose
from omnisfm.geometry.triangulation import TriangulationOptions, refine_points, triangulate
from omnisfm.io.reconstruction import ImagePose, Reconstruction
from omnisfm.sfm.tracks import Tracks

log = logging.getLogger(__name__)

__all__ = ["ReconstructOptions", "ReconstructResult", "run"]


@dataclass(frozen=True, kw_only=True)
class ReconstructOptions:
    """Options of `run` (module docstring). The defaults need no tuning for the cameras of the
    project's data sets (catadioptric and fisheye, 0.3-1 px noise).

    max_angular_error_deg: inlier threshold; None: 4 sigma (3 sigma for the relative pose).
    min_triangulation_angle_deg: parallax a new point needs (largest angle at the point between
        two observing camera centres).
    min_pair_points, initial_pair_candidates: the initial pair must triangulate that many points;
        how many first images are tried.
    min_registration_points: 2D-3D inliers an image needs.
    triangulation_trials: two-ray hypotheses per track (all pairs when a track has fewer).
    min_retry_observations: observations left outside a track's point that start another point.
    local_ba_images: images free in the local adjustment (the new one and those sharing most
        points with it); 0 disables the local adjustment.
    local_ba_iterations, global_ba_iterations: Levenberg-Marquardt iterations.
    ba_relative_tolerance: relative cost decrease at which the local and the intermediate global
        adjustments stop (more registrations and adjustments follow them; a few observations far
        in the robust loss's linear part make the last digits converge slowly);
        final_ba_relative_tolerance: the same for the global adjustment at the end.
    global_ba_ratio: a global adjustment runs when the registered images or the points have grown
        by this factor since the last one.
    ba_loss, ba_loss_scale_px: robust loss of the adjustments.
    complete_tracks, merge_tracks: track completion and merging after each adjustment.
    final_global_ba: the global adjustment at the end (off only to study drift).
    sigma_px: pixel noise (thresholds, ray and point covariances).
    sigma_known: sigma_px is the true noise; otherwise the point covariances are scaled by
        (sigma0 / sigma_px)^2, sigma0 the a-posteriori noise of the final reprojection residuals
        (omnisfm.bundle.covariance.reconstruction_sigma0), reported in the summary.
    """

    max_angular_error_deg: float | None = None
    min_triangulation_angle_deg: float = 1.0
    min_pair_points: int = 20
    min_registration_points: int = 8
    initial_pair_candidates: int = 2
    triangulation_trials: int = 24
    min_retry_observations: int = 3
    local_ba_images: int = 6
    local_ba_iterations: int = 8
    global_ba_ratio: float = 1.1
    global_ba_iterations: int = 30
    ba_relative_tolerance: float = 1e-4
    final_ba_relative_tolerance: float = 1e-6
    ba_loss: Loss = Loss.HUBER
    ba_loss_scale_px: float = 2.0
    complete_tracks: bool = True
    merge_tracks: bool = True
    final_global_ba: bool = True
    sigma_px: float = 1.0
    sigma_known: bool = False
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
    stats: dict = field(default_factory=dict)  # counts and timings of the mapper's steps


def _sigma_rad(camera: SphereCamera, sigma_px: float) -> float:
    """Angular size of sigma_px pixels near the image centre: (1 + xi) sigma / f."""
    return (1.0 + camera.xi) * sigma_px / (0.5 * (camera.fx + camera.fy))


def _segments(keys: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(order, ptr): rows sorted by key (stable) and CSR pointers, keys in [0, n)."""
    order = np.argsort(keys, kind="stable")
    ptr = np.zeros(n + 1, int)
    np.cumsum(np.bincount(keys, minlength=n), out=ptr[1:])
    return order, ptr


def _gather(ptr: np.ndarray, order: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows of segments `ids`: (rows, segment position) concatenated in `ids` order."""
    ids = np.asarray(ids, int)
    lens = ptr[ids + 1] - ptr[ids]
    if not len(ids) or lens.sum() == 0:
        return np.zeros(0, int), np.zeros(0, int)
    seg = np.repeat(np.arange(len(ids)), lens)
    start = np.repeat(ptr[ids] - np.r_[0, np.cumsum(lens)[:-1]], lens)
    return order[start + np.arange(len(seg))], seg


class _Map:
    """The mapper's state: observations (rays, images, tracks) indexed per track and per image,
    registered poses, points and the observation -> point assignment."""

    def __init__(self, cameras, image_camera, image_names, tracks: Tracks, rays, covs, sigma_obs):
        self.cameras, self.image_camera, self.names = cameras, image_camera, image_names
        self.tracks = tracks
        name_index = {n: i for i, n in enumerate(image_names)}
        self.obs_img = np.array([name_index[str(n)] for n in tracks.image], int)
        self.track_ids, self.obs_trk = np.unique(tracks.track, return_inverse=True)
        self.rays, self.covs, self.sig = rays, covs, sigma_obs
        self.M, self.T, self.N = len(rays), len(self.track_ids), len(image_names)
        self.trk_order, self.trk_ptr = _segments(self.obs_trk, self.T)
        self.img_order, self.img_ptr = _segments(self.obs_img, self.N)
        self.reg = np.zeros(self.N, bool)
        self.R = np.tile(np.eye(3), (self.N, 1, 1))
        self.t = np.zeros((self.N, 3))
        self.C = np.zeros((self.N, 3))
        self.obs_pt = -np.ones(self.M, int)
        cap = max(16, self.T)
        self.X = np.zeros((cap, 3))
        self.alive = np.zeros(cap, bool)
        self.pt_tracks: list[list[int]] = []  # tracks whose observations a point may hold
        self.pt_nobs = np.zeros(cap, int)
        self.trk_main = -np.ones(self.T, int)  # the point a track's unassigned observations refer to
        self.n_vis = np.zeros(self.N, int)  # observations per image whose track has a main point

    # -- indices ---------------------------------------------------------------------------
    def image_obs(self, i: int) -> np.ndarray:
        return self.img_order[self.img_ptr[i]:self.img_ptr[i + 1]]

    def track_obs(self, tr) -> tuple[np.ndarray, np.ndarray]:
        return _gather(self.trk_ptr, self.trk_order, tr)

    def point_obs(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(observations, index into pts) of points pts."""
        pts = np.asarray(pts, int)
        if not len(pts):
            return np.zeros(0, int), np.zeros(0, int)
        tr, owner = [], []
        for k, p in enumerate(pts):
            tr += self.pt_tracks[p]
            owner += [k] * len(self.pt_tracks[p])
        tr, owner = np.array(tr, int), np.array(owner, int)
        obs, seg = self.track_obs(tr)
        own = owner[seg]
        keep = self.obs_pt[obs] == pts[own]
        return obs[keep], own[keep]

    # -- geometry --------------------------------------------------------------------------
    def set_pose(self, i: int, R: np.ndarray, t: np.ndarray) -> None:
        self.R[i], self.t[i] = R, t
        self.C[i] = -R.T @ t
        self.reg[i] = True

    def errors(self, obs: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Angle (rad) between each observation's ray and the direction to X (K, 3), and the depth
        along the ray."""
        im = self.obs_img[obs]
        p = np.einsum("kij,kj->ki", self.R[im], X) + self.t[im]
        n = np.linalg.norm(p, axis=1)
        r = self.rays[obs]
        depth = np.einsum("ki,ki->k", r, p)
        c = np.clip(depth / np.maximum(n, 1e-300), -1.0, 1.0)
        s = np.linalg.norm(np.cross(r, p), axis=1) / np.maximum(n, 1e-300)
        return np.arctan2(s, c), depth

    # -- points ----------------------------------------------------------------------------
    def _grow(self, n: int) -> None:
        cap = len(self.X)
        if len(self.pt_tracks) + n <= cap:
            return
        new = max(2 * cap, len(self.pt_tracks) + n)
        self.X = np.vstack([self.X, np.zeros((new - cap, 3))])
        self.alive = np.r_[self.alive, np.zeros(new - cap, bool)]
        self.pt_nobs = np.r_[self.pt_nobs, np.zeros(new - cap, int)]

    def add_points(self, X: np.ndarray, track: np.ndarray, obs: np.ndarray, owner: np.ndarray) -> np.ndarray:
        """New points X (K, 3) of tracks `track` (K,), with observations obs owned by owner (index
        into the new points). Returns their ids."""
        K = len(X)
        self._grow(K)
        ids = np.arange(len(self.pt_tracks), len(self.pt_tracks) + K)
        self.pt_tracks += [[int(t)] for t in track]
        self.X[ids] = X
        self.alive[ids] = True
        self.obs_pt[obs] = ids[owner]
        self.pt_nobs[ids] = np.bincount(owner, minlength=K)
        for p, tr in zip(ids, track):
            if self.trk_main[tr] < 0:
                self._set_main(int(tr), int(p))
        return ids

    def _set_main(self, tr: int, p: int) -> None:
        old = self.trk_main[tr]
        if (old >= 0) != (p >= 0):
            obs = self.trk_order[self.trk_ptr[tr]:self.trk_ptr[tr + 1]]
            np.add.at(self.n_vis, self.obs_img[obs], 1 if p >= 0 else -1)
        self.trk_main[tr] = p

    def remove_obs(self, obs: np.ndarray) -> np.ndarray:
        """Detach observations from their points; delete points left with fewer than two.
        Returns the deleted point ids."""
        obs = obs[self.obs_pt[obs] >= 0]
        if not len(obs):
            return np.zeros(0, int)
        pts = self.obs_pt[obs]
        np.subtract.at(self.pt_nobs, pts, 1)
        self.obs_pt[obs] = -1
        cand = np.unique(pts)
        dead = cand[self.pt_nobs[cand] < 2]
        self.delete_points(dead)
        return dead

    def delete_points(self, pts: np.ndarray) -> None:
        if not len(pts):
            return
        obs, _ = self.point_obs(pts)
        self.obs_pt[obs] = -1
        self.pt_nobs[pts] = 0
        self.alive[pts] = False
        for p in pts:
            for tr in self.pt_tracks[p]:
                if self.trk_main[tr] == p:
                    others = [q for q in self._track_points(tr) if q != p]
                    self._set_main(tr, others[0] if others else -1)

    def _track_points(self, tr: int) -> list[int]:
        obs = self.trk_order[self.trk_ptr[tr]:self.trk_ptr[tr + 1]]
        q = self.obs_pt[obs]
        return [int(v) for v in np.unique(q[q >= 0])]

    def live_points(self) -> np.ndarray:
        return np.flatnonzero(self.alive[:len(self.pt_tracks)])


# ----------------------------------------------------------------------------------------------
# triangulation by RANSAC over a track's observations
# ----------------------------------------------------------------------------------------------

def _pair_hypotheses(lens: np.ndarray, trials: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two-observation samples per candidate set: (set index, first, second) positions within the
    set; all pairs when a set has at most `trials` of them, else `trials` random distinct pairs."""
    S, A, B = [], [], []
    for n in np.unique(lens):
        sets = np.flatnonzero(lens == n)
        if n < 2:
            continue
        if n * (n - 1) // 2 <= trials:
            a, b = np.triu_indices(n, 1)
            S.append(np.repeat(sets, len(a)))
            A.append(np.tile(a, len(sets)))
            B.append(np.tile(b, len(sets)))
        else:
            a = rng.integers(0, n, (len(sets), trials))
            b = (a + rng.integers(1, n, (len(sets), trials))) % n
            S.append(np.repeat(sets, trials))
            A.append(a.ravel())
            B.append(b.ravel())
    if not S:
        z = np.zeros(0, int)
        return z, z, z
    return np.concatenate(S), np.concatenate(A), np.concatenate(B)


def _midpoints(m: _Map, oa: np.ndarray, ob: np.ndarray):
    """Midpoint of the two observations' world rays (K, 3), the parallax angle (rad) at it and
    whether both depths are positive."""
    ia, ib = m.obs_img[oa], m.obs_img[ob]
    da = np.einsum("kji,kj->ki", m.R[ia], m.rays[oa])
    db = np.einsum("kji,kj->ki", m.R[ib], m.rays[ob])
    ca, cb = m.C[ia], m.C[ib]
    w = ca - cb
    b = np.einsum("ki,ki->k", da, db)
    d, e = np.einsum("ki,ki->k", da, w), np.einsum("ki,ki->k", db, w)
    den = 1.0 - b * b
    ok = den > 1e-12
    den = np.where(ok, den, 1.0)
    sa = (b * e - d) / den
    sb = (e - b * d) / den
    X = 0.5 * (ca + sa[:, None] * da + cb + sb[:, None] * db)
    u, v = X - ca, X - cb
    cosang = np.einsum("ki,ki->k", u, v) / np.maximum(np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1), 1e-300)
    return X, np.arccos(np.clip(cosang, -1, 1)), ok & (sa > 0) & (sb > 0)


def _refine(m: _Map, X0, sets_obs, sets_seg, n_sets, iterations: int = 10):
    """Refine points X0 (n_sets, 3) on their observations (sets_obs of point sets_seg) by the
    angular Levenberg-Marquardt of omnisfm.geometry.triangulation with the rays' pixel-noise
    covariances: (X (n_sets, 3), information (n_sets, 3, 3) in world^-2)."""
    lens = np.bincount(sets_seg, minlength=n_sets)
    V = max(int(lens.max()) if len(lens) else 1, 2)
    pos = np.arange(len(sets_seg)) - np.r_[0, np.cumsum(lens)[:-1]][sets_seg]
    rays = np.zeros((n_sets, V, 3))
    rays[..., 2] = 1.0
    R = np.tile(np.eye(3), (n_sets, V, 1, 1))
    t = np.zeros((n_sets, V, 3))
    cov = np.tile(np.diag([1e-6, 1e-6, 0.0]), (n_sets, V, 1, 1))
    obs_mask = np.zeros((n_sets, V), bool)
    im = m.obs_img[sets_obs]
    rays[sets_seg, pos] = m.rays[sets_obs]
    R[sets_seg, pos] = m.R[im]
    t[sets_seg, pos] = m.t[im]
    cov[sets_seg, pos] = m.covs[sets_obs]
    obs_mask[sets_seg, pos] = True
    X0 = np.where((lens >= 2)[:, None], X0, np.nan)
    return refine_points(X0, rays, R, t, obs_mask, iterations, cov)


def _parallax(m: _Map, X: np.ndarray, obs: np.ndarray, seg: np.ndarray, n: int) -> np.ndarray:
    """Per point, the largest angle (rad) at X between the direction to the centre of its first
    observation's image and to the others' (at least half the largest pairwise angle)."""
    d = m.C[m.obs_img[obs]] - X[seg]
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    first = np.full(n, -1)
    first[seg[::-1]] = np.arange(len(seg))[::-1]
    c = np.einsum("ki,ki->k", d, d[first[seg]])
    out = np.ones(n)
    np.minimum.at(out, seg, c)
    return np.arccos(np.clip(out, -1.0, 1.0))


def triangulate_candidates(m: _Map, obs: np.ndarray, seg: np.ndarray, n_sets: int, track_of_set: np.ndarray,
                           thr: np.ndarray, tri_opts: TriangulationOptions, options: ReconstructOptions, rng) -> int:
    """RANSAC triangulation of candidate sets (observations `obs` of set `seg`, all in registered
    images and unassigned); creates the points; retries on the outliers of each set while
    `min_retry_observations` remain. Returns the number of points created."""
    created = 0
    min_angle = np.radians(options.min_triangulation_angle_deg)
    for _ in range(4):
        if not len(obs):
            break
        lens = np.bincount(seg, minlength=n_sets)
        ptr = np.r_[0, np.cumsum(lens)]
        order = np.argsort(seg, kind="stable")
        obs, seg = obs[order], seg[order]
        hs, ha, hb = _pair_hypotheses(lens, options.triangulation_trials, rng)
        if not len(hs):
            break
        Xh, ang, front = _midpoints(m, obs[ptr[hs] + ha], obs[ptr[hs] + hb])
        good = front & (ang >= min_angle)
        hs, Xh = hs[good], Xh[good]
        if not len(hs):
            break
        # every observation of the set against every hypothesis of the set
        hobs, hseg = _gather(ptr, np.arange(len(obs)), hs)
        e, dep = m.errors(obs[hobs], Xh[hseg])
        th = thr[obs[hobs]]
        cost = np.where((dep > 0) & (e < th), (e / th) ** 2, 1.0)
        score = np.bincount(hseg, cost, minlength=len(hs))
        best = np.full(n_sets, -1)
        order_h = np.lexsort((score, hs))
        first = np.r_[True, hs[order_h][1:] != hs[order_h][:-1]]
        best[hs[order_h][first]] = order_h[first]
        sets = np.flatnonzero(best >= 0)
        X = Xh[best[sets]]
        set_index = -np.ones(n_sets, int)
        set_index[sets] = np.arange(len(sets))
        # inliers, refinement on them, inliers again (twice)
        so = np.flatnonzero(set_index[seg] >= 0)
        for _r in range(2):
            e, dep = m.errors(obs[so], X[set_index[seg[so]]])
            inl = so[(dep > 0) & (e < thr[obs[so]])]
            if not len(inl):
                break
            Xr, _ = _refine(m, X, obs[inl], set_index[seg[inl]], len(sets))
            X = np.where(np.all(np.isfinite(Xr), axis=1)[:, None], Xr, X)
        e, dep = m.errors(obs[so], X[set_index[seg[so]]])
        inl = so[(dep > 0) & (e < thr[obs[so]])]
        n_in = np.bincount(set_index[seg[inl]], minlength=len(sets))
        ok = (n_in >= 2) & (_parallax(m, X, obs[inl], set_index[seg[inl]], len(sets)) >= min_angle)
        inl = inl[ok[set_index[seg[inl]]]]
        made = np.flatnonzero(ok)
        if not len(made):
            break
        new_index = -np.ones(len(sets), int)
        new_index[made] = np.arange(len(made))
        take = inl[new_index[set_index[seg[inl]]] >= 0]
        m.add_points(X[made], track_of_set[sets[made]], obs[take], new_index[set_index[seg[take]]])
        created += len(made)
        # retry on what is left of the sets that produced a point
        rest = np.ones(len(obs), bool)
        rest[take] = False
        rest &= np.isin(seg, sets[made])
        left = np.bincount(seg[rest], minlength=n_sets)
        rest &= left[seg] >= options.min_retry_observations
        obs, seg = obs[rest], seg[rest]
    return created


# ----------------------------------------------------------------------------------------------
# rigs and frames
# ----------------------------------------------------------------------------------------------

class _Rigs:
    """Frames (images taken at one instant by the cameras of a rig) and the rigs' cam_from_rig.

    Per image its frame (-1: none); per camera index its rig's reference camera index (-1: in no
    rig), cam_from_rig (R, t), whether it has a value (`known`: from the rig file, or estimated)
    and whether it may be refined (estimated by the mapper)."""

    def __init__(self, m: _Map, rigs: dict, image_frame: dict | None, cam_ids: list):
        n_cams = len(cam_ids)
        self.rig_ids = list(rigs or {})
        self.rig_of_cam = -np.ones(n_cams, int)
        self.ref = -np.ones(n_cams, int)
        self.R = np.tile(np.eye(3), (n_cams, 1, 1))
        self.t = np.zeros((n_cams, 3))
        self.known = np.zeros(n_cams, bool)
        self.refine = np.zeros(n_cams, bool)
        for r, (rid, rig) in enumerate((rigs or {}).items()):
            for cid, rc in rig.cameras.items():
                if cid not in cam_ids:
                    continue
                c = cam_ids.index(cid)
                if self.rig_of_cam[c] >= 0:
                    raise ValueError(f"camera {cid} is in two rigs")
                self.rig_of_cam[c] = r
                self.ref[c] = cam_ids.index(rig.ref_camera)
                self.R[c], self.t[c] = rc.R_cam_from_rig, rc.t_cam_from_rig
                self.refine[c] = bool(rc.refine) and cid != rig.ref_camera
                self.known[c] = not self.refine[c]
        self.frame_of = -np.ones(m.N, int)
        self.frame_names: list[str] = []
        self.frames: list[np.ndarray] = []
        groups: dict[str, list[int]] = {}
        for i, name in enumerate(m.names):
            f = (image_frame or {}).get(name)
            if f is not None and self.rig_of_cam[m.image_camera[i]] >= 0:
                groups.setdefault(str(f), []).append(i)
        for f, members in groups.items():
            cams = m.image_camera[members]
            if len(set(self.rig_of_cam[cams].tolist())) != 1 or len(set(cams.tolist())) != len(cams):
                raise ValueError(f"frame {f}: its images must be of distinct cameras of one rig")
            self.frame_of[members] = len(self.frames)
            self.frame_names.append(f)
            self.frames.append(np.array(members, int))

    @property
    def active(self) -> bool:
        return bool(self.frames)

    def metric(self) -> bool:
        """Whether every rig camera's cam_from_rig is known with a non-zero baseline (the rig then
        fixes the scale)."""
        rc = self.rig_of_cam >= 0
        nonref = rc & (self.ref != np.arange(len(rc)))
        return bool(self.active and nonref.any() and np.all(self.known[nonref])
                    and np.all(np.linalg.norm(self.t[nonref], axis=1) > 0))

    def propagate(self, m: _Map, i: int) -> list[int]:
        """Register the unregistered images of image i's frame whose cam_from_rig is known:
        cam_from_world = cam_from_rig o (cam_i_from_rig)^-1 o cam_i_from_world."""
        f = self.frame_of[i]
        ci = m.image_camera[i]
        if f < 0 or not self.known[ci]:
            return []
        R_rw = self.R[ci].T @ m.R[i]
        t_rw = self.R[ci].T @ (m.t[i] - self.t[ci])
        new = []
        for j in self.frames[f]:
            cj = m.image_camera[j]
            if not m.reg[j] and self.known[cj]:
                m.set_pose(int(j), self.R[cj] @ R_rw, self.R[cj] @ t_rw + self.t[cj])
                new.append(int(j))
        return new

    def constraints(self, m: _Map, imgs: np.ndarray, sigma_rad: float, sigma_m: float):
        """The rig factors (omnisfm.bundle.rig) over the problem images imgs (registered image
        indices), or None when no frame has two of them; the cam_from_rig to be refined (once
        estimated) are variables of them (`read_back` takes the result)."""
        from omnisfm.bundle.rig import rig_constraints

        if not self.active:
            return None
        pos = {int(i): k for k, i in enumerate(imgs)}
        frames = []
        for f in np.unique(self.frame_of[imgs]):
            if f < 0:
                continue
            members = [(pos[int(j)], (self.R[m.image_camera[j]], self.t[m.image_camera[j]]),
                        int(m.image_camera[j]) if self.refine[m.image_camera[j]] else None)
                       for j in self.frames[f] if int(j) in pos and self.known[m.image_camera[j]]]
            if len(members) >= 2:
                frames.append(members)
        if not frames:
            return None
        return rig_constraints(frames, [(m.R[i], m.t[i]) for i in imgs], sigma_rad, sigma_m)

    def read_back(self, cons, values) -> None:
        """The refined cam_from_rig variables of constraints `cons` from BundleResult.constraint_values."""
        if cons is None or values is None:
            return
        for c, (R, t) in cons.cam_from_rig(values).items():
            self.R[c], self.t[c] = R, t

    def estimate(self, m: _Map) -> None:
        """cam_from_rig of the cameras to be refined and not yet estimated: the mean over the frames with the reference
        image and the camera's image registered of cam_from_world o (ref_from_world)^-1 (rotation:
        the nearest rotation to the mean matrix, translation: the mean)."""
        from omnisfm.bundle.rig import mean_cam_from_rig

        for c in np.flatnonzero(self.refine & ~self.known):
            pairs = []
            for members in self.frames:
                cams = m.image_camera[members]
                if c not in cams or self.ref[c] not in cams:
                    continue
                j, r = members[cams == c][0], members[cams == self.ref[c]][0]
                if m.reg[j] and m.reg[r]:
                    pairs.append(((m.R[j], m.t[j]), (m.R[r], m.t[r])))
            if len(pairs) >= 2:
                self.R[c], self.t[c] = mean_cam_from_rig(pairs)
                self.known[c] = True

    def make_consistent(self, m: _Map) -> dict:
        """Per frame with a registered image: rig_from_world from its reference image (else from the
        first registered member with a known cam_from_rig), and every registered member's pose
        set to cam_from_rig o rig_from_world. Returns frame index -> (R, t) rig_from_world."""
        out = {}
        for f, members in enumerate(self.frames):
            reg = [j for j in members if m.reg[j] and self.known[m.image_camera[j]]]
            if not reg:
                continue
            refs = [j for j in reg if m.image_camera[j] == self.ref[m.image_camera[j]]]
            i = refs[0] if refs else reg[0]
            ci = m.image_camera[i]
            R_rw = self.R[ci].T @ m.R[i]
            t_rw = self.R[ci].T @ (m.t[i] - self.t[ci])
            for j in reg:
                cj = m.image_camera[j]
                m.set_pose(int(j), self.R[cj] @ R_rw, self.R[cj] @ t_rw + self.t[cj])
            out[f] = (R_rw, t_rw)
        return out


# ----------------------------------------------------------------------------------------------
# the mapper
# ----------------------------------------------------------------------------------------------

class _Mapper:
    def __init__(self, m: _Map, options: ReconstructOptions, thr_rad: float, tri_opts, rng, cameras: list):
        self.m, self.options, self.rng = m, options, rng
        self.thr = np.full(m.M, thr_rad)
        self.thr_rad = thr_rad
        self.tri_opts = tri_opts
        self.cameras = cameras
        self.stats = {"local_ba": 0, "global_ba": 0, "local_ba_s": 0.0, "global_ba_s": 0.0, "filtered": 0,
                      "completed": 0, "merged": 0, "triangulation_s": 0.0, "registration_s": 0.0}
        self.rms_px = float("nan")
        self.gauge = (0, 1)
        self.rigs: _Rigs | None = None
        self.rig_sigmas = (1e-5, 1e-5)  # rad, world units: stiff (a cam_from_rig to be refined is a variable)

    # -- triangulation ----------------------------------------------------------------------
    def triangulate_tracks(self, tracks: np.ndarray) -> int:
        """RANSAC-triangulate the unassigned registered observations of `tracks` (those with two or
        more of them)."""
        m = self.m
        t0 = time.perf_counter()
        tracks = np.unique(tracks)
        obs, seg = m.track_obs(tracks)
        free = (m.obs_pt[obs] < 0) & m.reg[m.obs_img[obs]]
        obs, seg = obs[free], seg[free]
        cnt = np.bincount(seg, minlength=len(tracks))
        keep = cnt[seg] >= 2
        # a track that already has a point starts another one only from min_retry_observations
        has = m.trk_main[tracks] >= 0
        keep &= ~has[seg] | (cnt[seg] >= self.options.min_retry_observations)
        n = triangulate_candidates(m, obs[keep], seg[keep], len(tracks), tracks, self.thr, self.tri_opts,
                                   self.options, self.rng) if keep.any() else 0
        self.stats["triangulation_s"] += time.perf_counter() - t0
        return n

    # -- completion and merging -------------------------------------------------------------
    def complete(self, pts: np.ndarray) -> int:
        """Unassigned registered observations of the points' tracks that agree with the point."""
        m = self.m
        pts = pts[m.alive[pts]]
        if not len(pts):
            return 0
        tr, owner = [], []
        for k, p in enumerate(pts):
            tr += m.pt_tracks[p]
            owner += [k] * len(m.pt_tracks[p])
        obs, seg = m.track_obs(np.array(tr, int))
        own = np.array(owner, int)[seg] if len(seg) else seg
        free = (m.obs_pt[obs] < 0) & m.reg[m.obs_img[obs]]
        obs, own = obs[free], own[free]
        if not len(obs):
            return 0
        # one observation per image and point
        e, dep = m.errors(obs, m.X[pts[own]])
        ok = (dep > 0) & (e < self.thr[obs])
        obs, own = obs[ok], own[ok]
        if not len(obs):
            return 0
        pobs, powner = m.point_obs(pts)
        taken = set(zip(powner.tolist(), m.obs_img[pobs].tolist()))
        add = [k for k, (o, w) in enumerate(zip(obs.tolist(), own.tolist())) if (w, int(m.obs_img[o])) not in taken
               and not taken.add((w, int(m.obs_img[o])))]
        obs, own = obs[add], own[add]
        m.obs_pt[obs] = pts[own]
        np.add.at(m.pt_nobs, pts[own], 1)
        return len(obs)

    def merge(self, pts: np.ndarray) -> int:
        """Merge pairs among `pts` within their uncertainty whose observations share no image and
        all agree with the merged position (observation-weighted mean)."""
        m = self.m
        pts = pts[m.alive[pts]]
        if len(pts) < 2:
            return 0
        X = m.X[pts]
        obs, own = m.point_obs(pts)
        # radius: the threshold angle times the distance to the nearest observing centre
        dist = np.linalg.norm(X[own] - m.C[m.obs_img[obs]], axis=1)
        near = np.full(len(pts), np.inf)
        np.minimum.at(near, own, dist)
        rad = 2.0 * self.thr_rad * near
        pairs = cKDTree(X).query_pairs(float(np.max(rad[np.isfinite(rad)], initial=0.0)), output_type="ndarray")
        if len(pairs):
            d = np.linalg.norm(X[pairs[:, 0]] - X[pairs[:, 1]], axis=1)
            pairs = pairs[d < np.minimum(rad[pairs[:, 0]], rad[pairs[:, 1]])]
        # points of one track (a track split by the triangulation's retry) are candidates at any distance
        first = np.array([m.pt_tracks[p][0] for p in pts], int)
        o = np.argsort(first, kind="stable")
        same = np.flatnonzero(first[o][1:] == first[o][:-1])
        pairs = np.vstack([pairs.reshape(-1, 2), np.column_stack([o[same], o[same + 1]])]).astype(int)
        if not len(pairs):
            return 0
        merged = 0
        by_point: dict[int, list[int]] = {}
        for k, o in zip(own.tolist(), obs.tolist()):
            by_point.setdefault(k, []).append(o)
        gone = set()
        for a, b in pairs.tolist():
            if a in gone or b in gone:
                continue
            oa, ob = np.array(by_point.get(a, []), int), np.array(by_point.get(b, []), int)
            if not len(oa) or not len(ob) or np.intersect1d(m.obs_img[oa], m.obs_img[ob]).size:
                continue
            pa, pb = pts[a], pts[b]
            na, nb = len(oa), len(ob)
            both = np.r_[oa, ob]
            Xm, _ = _refine(m, ((na * m.X[pa] + nb * m.X[pb]) / (na + nb))[None], both, np.zeros(len(both), int), 1)
            Xm = Xm[0]
            e, dep = m.errors(both, np.tile(Xm, (len(both), 1)))
            if not (np.all(np.isfinite(Xm)) and np.all((dep > 0) & (e < self.thr[both]))):
                continue
            # b joins a
            m.X[pa] = Xm
            m.obs_pt[ob] = pa
            m.pt_nobs[pa] += nb
            m.pt_nobs[pb] = 0
            m.alive[pb] = False
            m.pt_tracks[pa] = sorted(set(m.pt_tracks[pa]) | set(m.pt_tracks[pb]))
            for tr in m.pt_tracks[pb]:
                if m.trk_main[tr] == pb:
                    m._set_main(tr, int(pa))
            by_point[a] = list(both)
            gone.add(b)
            merged += 1
        return merged

    # -- bundle adjustment and filtering ------------------------------------------------------
    def _bundle_options(self, iterations: int, fixed_image: int, scale_image: int | None,
                        tolerance: float) -> BundleOptions:
        o = self.options
        return BundleOptions(free_intrinsics=(), fixed_image=fixed_image, scale_image=scale_image,
                             scale_gauge=ScaleGauge.CAMERA_DISTANCE, pixel_sigma=o.sigma_px, loss=o.ba_loss,
                             loss_scale_px=o.ba_loss_scale_px, max_iterations=iterations, relative_tolerance=tolerance,
                             detect_undetermined=False, compute_covariances=False, max_undetermined_point_fraction=1.0)

    def adjust(self, free_images: np.ndarray | None, iterations: int, final: bool = False) -> np.ndarray:
        """Bundle adjustment of the registered images (free_images None: global, every image free
        but the first of the initial pair, scale of the initial baseline) or of free_images with the
        points they see and the other observing images held. Returns the points adjusted."""
        m = self.m
        if free_images is None:
            pts = m.live_points()
        else:
            io = np.concatenate([m.image_obs(i) for i in free_images])
            q = m.obs_pt[io]
            pts = np.unique(q[q >= 0])
        if not len(pts):
            return pts
        obs, own = m.point_obs(pts)
        imgs = np.unique(m.obs_img[obs])
        img_index = -np.ones(m.N, int)
        img_index[imgs] = np.arange(len(imgs))
        free = np.ones(len(imgs), bool) if free_images is None else np.isin(imgs, free_images)
        # gauge: two or more held images fix it (local); one held image plus the distance to the
        # farthest free one; else the first image of the initial pair (or of the window) and the
        # distance to the second
        a, b = self.gauge
        held = np.flatnonzero(~free)
        scale = None
        if free_images is not None and len(held):
            fixed = int(held[0])
        else:
            fixed = int(img_index[a]) if img_index[a] >= 0 else (0 if free_images is None else int(img_index[free_images[-1]]))
            free[fixed] = False
            if img_index[b] >= 0 and free[img_index[b]]:
                scale = int(img_index[b])
        cams = self.cameras
        problem = BundleProblem(cameras=cams, poses=[(m.R[i], m.t[i]) for i in imgs],
                                image_camera=m.image_camera[imgs], points_in_world=m.X[pts],
                                obs_image=img_index[m.obs_img[obs]], obs_point=own,
                                obs_pixels=m.tracks.pixels[obs])
        opts = self._bundle_options(iterations, fixed, scale, self.options.final_ba_relative_tolerance if final
                                    else self.options.ba_relative_tolerance)
        kw = {}
        rigs, cons = self.rigs, None
        if rigs is not None and rigs.active:
            cons = rigs.constraints(m, imgs, *self.rig_sigmas)
            if cons is not None:
                kw = dict(constraints=cons, constraints_fix_scale=rigs.metric())
        if free_images is None:
            res = BA.run(opts, problem, **kw)
        else:
            res = BA.run_local(opts, problem, free, **kw)
        if not np.isfinite(res.final_cost) or not res.poses:
            log.debug("bundle adjustment failed: %s", res.message)
            return pts
        for k, i in enumerate(imgs):
            if free[k]:
                m.set_pose(int(i), *res.poses[k])
        if cons is not None:
            rigs.read_back(cons, res.constraint_values)
        Xn = res.points_in_world
        fine = np.all(np.isfinite(Xn), axis=1)
        m.X[pts[fine]] = Xn[fine]
        used = res.used & np.all(np.isfinite(res.residuals), axis=1)
        if used.any():
            self.rms_px = float(np.sqrt(np.mean(np.sum(res.residuals[used] ** 2, axis=1))))
        return pts

    def filter(self, pts: np.ndarray) -> int:
        """Detach the observations of pts whose angular error exceeds the threshold or that lie
        behind their ray; points left with fewer than two observations are deleted."""
        m = self.m
        pts = pts[m.alive[pts]]
        obs, own = m.point_obs(pts)
        if not len(obs):
            return 0
        e, dep = m.errors(obs, m.X[pts[own]])
        bad = obs[~((dep > 0) & (e < self.thr[obs]))]
        m.remove_obs(bad)
        # points whose parallax collapsed
        self.stats["filtered"] += len(bad)
        return len(bad)

    def after_adjustment(self, pts: np.ndarray) -> None:
        self.filter(pts)
        if self.options.complete_tracks:
            self.stats["completed"] += self.complete(pts)
        if self.options.merge_tracks:
            self.stats["merged"] += self.merge(pts)

    def global_adjustment(self, final: bool = False) -> None:
        m = self.m
        t0 = time.perf_counter()
        # re-triangulate the tracks that failed before (unassigned registered observations)
        free = (m.obs_pt < 0) & m.reg[m.obs_img]
        self.triangulate_tracks(np.unique(m.obs_trk[free]))
        pts = self.adjust(None, self.options.global_ba_iterations, final)
        rg = self.rigs
        if rg is not None and (rg.refine & ~rg.known).any():
            before = rg.known.copy()
            rg.estimate(self.m)  # first estimate; a variable of the adjustments from then on
            if (rg.known & ~before).any():  # adjust again with the rig factors (the rig jointly refined)
                pts = self.adjust(None, self.options.global_ba_iterations, final)
        self.after_adjustment(pts)
        free = (m.obs_pt < 0) & m.reg[m.obs_img]
        self.triangulate_tracks(np.unique(m.obs_trk[free]))
        self.stats["global_ba"] += 1
        self.stats["global_ba_s"] += time.perf_counter() - t0

    def continue_image(self, j: int) -> int:
        """Observations of a newly posed image j (posed from its rig) whose track's point agrees
        with them join the point (one per point)."""
        m = self.m
        oj = m.image_obs(j)
        main = m.trk_main[m.obs_trk[oj]]
        sel = (main >= 0) & (m.obs_pt[oj] < 0)
        k, p = oj[sel], main[sel]
        if not len(k):
            return 0
        e, dep = m.errors(k, m.X[p])
        ok = (dep > 0) & (e < self.thr[k])
        k, p = k[ok], p[ok]
        _, first = np.unique(p, return_index=True)
        k, p = k[first], p[first]
        m.obs_pt[k] = p
        np.add.at(m.pt_nobs, p, 1)
        return len(k)

    def local_window(self, i: int) -> np.ndarray:
        """The new image and the registered images sharing most points with it."""
        m = self.m
        q = m.obs_pt[m.image_obs(i)]
        pts = np.unique(q[q >= 0])
        obs, _ = m.point_obs(pts)
        counts = np.bincount(m.obs_img[obs], minlength=m.N)
        counts[i] = 0
        k = self.options.local_ba_images - 1
        others = np.flatnonzero(counts > 0)
        others = others[np.argsort(-counts[others], kind="stable")][:k]
        return np.r_[i, others].astype(int)


def _initial_pair(mp: _Mapper, options: ReconstructOptions, rel_opts, images_order: np.ndarray):
    """Candidate pairs (module docstring, step 2); returns (a, b, R, t, n_points) or the reasons."""
    m = mp.m
    n_obs = np.diff(m.img_ptr)
    firsts = np.argsort(-n_obs, kind="stable")[: max(options.initial_pair_candidates, 1)]
    best, reasons = None, []
    for a in firsts:
        oa = m.image_obs(a)
        trk_a = m.obs_trk[oa]
        obs, seg = m.track_obs(trk_a)
        common = np.bincount(m.obs_img[obs], minlength=m.N)
        common[a] = 0
        partners = np.argsort(-common, kind="stable")
        n_partners = int(np.count_nonzero(common))  # the image itself and images sharing nothing are no partners
        ranks = [r for r in (1, 3, 7, 15) if r < n_partners] or [0]  # two images: the only partner
        cands = [int(partners[r]) for r in ranks]
        if mp.rigs is not None and mp.rigs.frame_of[a] >= 0:  # and the other images of a's frame (a rig's baseline)
            cands += [int(j) for j in mp.rigs.frames[mp.rigs.frame_of[a]] if j != a and int(j) not in cands]
        for b in cands:
            if common[b] < options.min_pair_points:
                reasons.append(f"{m.names[a]}-{m.names[b]}: {common[b]} common tracks")
                continue
            ob = m.image_obs(b)
            ta, tb = m.obs_trk[oa], m.obs_trk[ob]
            shared, ia, ib = np.intersect1d(ta, tb, assume_unique=True, return_indices=True)
            ka, kb = oa[ia], ob[ib]
            rel = estimate_relative_pose(m.rays[ka], m.rays[kb], rel_opts, covariances=(m.covs[ka], m.covs[kb]))
            if not rel.success:
                reasons.append(f"{m.names[a]}-{m.names[b]}: {rel.message}")
                continue
            R = np.array([np.eye(3), rel.R_cam2_from_cam1])
            t = np.array([np.zeros(3), rel.t_cam2_from_cam1])
            inl = rel.inlier_mask
            rays = np.stack([m.rays[ka[inl]], m.rays[kb[inl]]], axis=1)
            covs = np.stack([m.covs[ka[inl]], m.covs[kb[inl]]], axis=1)
            res = triangulate(rays, R, t, mp.tri_opts, ray_covariances=covs)
            score = res.n_success
            log.info("pair %s-%s: %d common, %d inliers, %d points", m.names[a], m.names[b], len(shared),
                     rel.n_inliers, score)
            if best is None or score > best[4]:
                best = (int(a), b, rel.R_cam2_from_cam1, rel.t_cam2_from_cam1, score)
    return best, reasons


def _initial_frame_pair(mp: _Mapper, options: ReconstructOptions):
    """For metric rigs: among the frames with the most observations, the pair (reference image,
    other image) with its known relative pose b_from_a = cam_b_from_rig o (cam_a_from_rig)^-1
    that triangulates the most points: (a, b, R_ba, t_ba, n_points) or None."""
    m, rg = mp.m, mp.rigs
    n_obs = np.diff(m.img_ptr)
    frame_obs = [int(n_obs[f].sum()) for f in rg.frames]
    best = None
    for f in np.argsort(frame_obs)[::-1][: max(options.initial_pair_candidates, 1) * 2]:
        members = rg.frames[f]
        cams = m.image_camera[members]
        refs = members[cams == rg.ref[cams]]
        a = int(refs[0]) if len(refs) else int(members[0])
        for b in members:
            b = int(b)
            if b == a or not (rg.known[m.image_camera[a]] and rg.known[m.image_camera[b]]):
                continue
            ca, cb = m.image_camera[a], m.image_camera[b]
            R_ba = rg.R[cb] @ rg.R[ca].T
            t_ba = rg.t[cb] - R_ba @ rg.t[ca]
            oa, ob = m.image_obs(a), m.image_obs(b)
            _, ia, ib = np.intersect1d(m.obs_trk[oa], m.obs_trk[ob], assume_unique=True, return_indices=True)
            if len(ia) < options.min_pair_points:
                continue
            ka, kb = oa[ia], ob[ib]
            rays = np.stack([m.rays[ka], m.rays[kb]], axis=1)
            covs = np.stack([m.covs[ka], m.covs[kb]], axis=1)
            res = triangulate(rays, np.array([np.eye(3), R_ba]), np.array([np.zeros(3), t_ba]), mp.tri_opts,
                              ray_covariances=covs)
            if best is None or res.n_success > best[4]:
                best = (a, b, R_ba, t_ba, res.n_success)
    return best


def _attach_rigs(recon: Reconstruction, m: _Map, rg: _Rigs, cam_ids: list, rigs_in: dict) -> None:
    """The rigs (cam_from_rig as known or estimated) and the frames with a registered image into
    the Reconstruction; the frames' images get cam_from_world = cam_from_rig o rig_from_world."""
    from omnisfm.io.reconstruction import Frame, Rig, RigCamera

    poses = rg.make_consistent(m)
    out_rigs = {}
    for r, rid in enumerate(rg.rig_ids):
        cams = {}
        for c in np.flatnonzero(rg.rig_of_cam == r):
            cams[cam_ids[c]] = RigCamera(rg.R[c].copy(), rg.t[c].copy(), bool(rg.refine[c]))
        out_rigs[rid] = Rig(rigs_in[rid].ref_camera, cams)
    frames = {}
    for f, (R, t) in poses.items():
        members = [int(j) for j in rg.frames[f] if m.reg[j] and rg.known[m.image_camera[j]]]
        fid = rg.frame_names[f]
        frames[fid] = Frame(rg.rig_ids[rg.rig_of_cam[m.image_camera[members[0]]]], R.copy(), t.copy(),
                            {cam_ids[m.image_camera[j]]: m.names[j] for j in members})
        for j in members:
            recon.images[m.names[j]] = ImagePose(cam_ids[m.image_camera[j]], m.R[j].copy(), m.t[j].copy(), fid)
    recon.rigs.update(out_rigs)
    recon.frames.update(frames)


def run(options: ReconstructOptions, camera: SphereCamera | dict, tracks: Tracks, masks: dict | None = None,
        progress: Callable[[str, int, int], None] | None = None, *,
        image_camera: dict[str, int] | None = None, rigs: dict | None = None,
        image_frame: dict[str, str] | None = None) -> ReconstructResult:
    """Incremental reconstruction from 2D tracks (module docstring).

    camera: one SphereCamera for every image, or {camera id: SphereCamera} with image_camera
    {image: camera id}. rigs: {rig id: omnisfm.io.reconstruction.Rig} over those camera ids and
    image_frame {image: frame id}: the images of one frame keep the rig's relative poses in every
    adjustment (omnisfm.bundle.rig); with every cam_from_rig known the initial pair is a frame's
    pair with its known (metric) relative pose and the scale stays metric; a camera whose
    cam_from_rig is to be refined is registered alone until it is estimated from the frames
    (after a global adjustment; a variable of every adjustment from then on, with stiff rig
    factors). When an image of a frame registers,
    the frame's images of known cam_from_rig register with it. progress(stage, done, total) with
    stage "register | P points | RMS x px" after every registration (done = registered images)."""
    t_start = time.perf_counter()
    cams = camera if isinstance(camera, dict) else {0: camera}
    cam_ids = list(cams)
    names = tracks.image_names()
    if image_camera is None:
        if len(cams) != 1:
            raise ValueError("several cameras need image_camera (image -> camera id)")
        image_camera = {n: cam_ids[0] for n in names}
    img_cam = np.array([cam_ids.index(image_camera[n]) for n in names], int) if names else np.zeros(0, int)
    cam_list = [cams[c] for c in cam_ids]
    rays = np.full((len(tracks), 3), np.nan)
    valid = np.zeros(len(tracks), dtype=bool)
    for k, im in enumerate(names):
        sel = tracks.image == im
        r, ok = lift_pixels(cam_list[img_cam[k]], tracks.pixels[sel], None if masks is None else masks.get(im))
        rays[sel], valid[sel] = r, ok
    n_invalid = int((~valid).sum())
    if n_invalid:
        log.info("%d observations outside the image or the model's domain were dropped", n_invalid)
    tracks = tracks.subset(valid)
    rays = rays[valid]
    names_valid = tracks.image_names()
    if len(names_valid) < 2:
        return ReconstructResult(False, f"need at least two images with valid observations, got {len(names_valid)}",
                                 None, n_invalid_observations=n_invalid)
    img_cam = np.array([img_cam[names.index(n)] for n in names_valid], int)
    names = names_valid
    covs = np.empty((len(tracks), 3, 3))
    idx = {n: k for k, n in enumerate(names)}
    obs_cam = img_cam[np.array([idx[str(n)] for n in tracks.image], int)]
    for c in np.unique(obs_cam):
        sel = obs_cam == c
        covs[sel] = ray_covariances(cam_list[c], rays[sel], options.sigma_px)
    rng = np.random.default_rng(options.seed)
    sigma = max(_sigma_rad(c, options.sigma_px) for c in cam_list)
    thr = options.max_angular_error_deg
    thr_rel, thr_abs = (thr, thr) if thr is not None else (np.degrees(3 * sigma), np.degrees(4 * sigma))
    tri_opts = TriangulationOptions(min_angle_deg=options.min_triangulation_angle_deg, max_error_deg=thr_abs,
                                    sigma_rad=sigma)
    rel_opts = RelativePoseOptions(max_angular_error_deg=thr_rel, ransac=RansacOptions(seed=rng))
    abs_opts = AbsolutePoseOptions(max_angular_error_deg=thr_abs, ransac=replace(AbsolutePoseOptions().ransac, seed=rng),
                                   min_inliers=options.min_registration_points)
    m = _Map(cams, img_cam, names, tracks, rays, covs, None)
    mp = _Mapper(m, options, np.radians(thr_abs), tri_opts, rng, cam_list)
    if rigs:
        mp.rigs = _Rigs(m, rigs, image_frame, cam_ids)

    # 2. initial pair (a frame's pair with its known relative pose for metric rigs)
    best, reasons = None, []
    if mp.rigs is not None and mp.rigs.metric():
        best = _initial_frame_pair(mp, options)
    if best is None or best[4] < options.min_pair_points:
        best, reasons = _initial_pair(mp, options, rel_opts, np.arange(m.N))
    if best is None or best[4] < options.min_pair_points:
        why = "; ".join(reasons[:6]) or (f"best pair triangulates {best[4]} points" if best else "no pair")
        return ReconstructResult(False, f"no usable initial pair ({why})", None, n_invalid_observations=n_invalid)
    a, b, R_ba, t_ba, _ = best
    m.set_pose(a, np.eye(3), np.zeros(3))
    m.set_pose(b, R_ba, t_ba)
    mp.gauge = (a, b)
    order = [names[a], names[b]]
    for i0 in (a, b):
        for j in (mp.rigs.propagate(m, i0) if mp.rigs is not None else []):
            order.append(names[j])
    mp.triangulate_tracks(m.obs_trk[np.concatenate([m.image_obs(int(k)) for k in np.flatnonzero(m.reg)])])
    if options.local_ba_images:
        pts = mp.adjust(np.array([b, a]), options.global_ba_iterations)
        mp.after_adjustment(pts)
    last_global = (2, max(len(m.live_points()), 1))

    def report():
        if progress:
            progress(f"register | {len(m.live_points())} points | RMS {mp.rms_px:.2f} px", len(order), len(names))

    report()
    # 3. register the others; an image that sees too few points waits until more are triangulated
    unregistered: dict[str, str] = {}
    failed = np.zeros(m.N, bool)
    while True:
        cand = ~m.reg & ~failed
        if not cand.any():
            break
        score = np.where(cand, m.n_vis, -1)
        i = int(np.argmax(score))
        if score[i] < options.min_registration_points:
            for k in np.flatnonzero(cand):
                unregistered[names[k]] = f"sees only {m.n_vis[k]} triangulated points"
            break
        t0 = time.perf_counter()
        oi = m.image_obs(i)
        main = m.trk_main[m.obs_trk[oi]]
        sel = main >= 0
        k2, p2 = oi[sel], main[sel]
        ab = estimate_absolute_pose(m.rays[k2], m.X[p2], abs_opts, covariances=m.covs[k2])
        mp.stats["registration_s"] += time.perf_counter() - t0
        if not ab.success:
            failed[i] = True
            unregistered[names[i]] = ab.message
            continue
        m.set_pose(i, ab.R_cam_from_world, ab.t_cam_from_world)
        order.append(names[i])
        # continue the points of the inlier correspondences (one observation per image and point)
        kin, pin = k2[ab.inlier_mask], p2[ab.inlier_mask]
        _, first = np.unique(pin, return_index=True)
        kin, pin = kin[first], pin[first]
        m.obs_pt[kin] = pin
        np.add.at(m.pt_nobs, pin, 1)
        window_extra = []
        for j in (mp.rigs.propagate(m, i) if mp.rigs is not None else []):
            order.append(names[j])
            mp.continue_image(j)
            window_extra.append(j)
            oi = np.r_[oi, m.image_obs(j)]
        mp.triangulate_tracks(m.obs_trk[oi])
        if failed.any():
            failed[:] = False  # new points: images that failed may register now
            for n in list(unregistered):
                unregistered.pop(n)
        n_reg, n_pts = len(order), len(m.live_points())
        if n_reg >= options.global_ba_ratio * last_global[0] or n_pts >= options.global_ba_ratio * last_global[1] \
                and n_reg > last_global[0]:
            mp.global_adjustment()
            last_global = (n_reg, max(len(m.live_points()), 1))
        elif options.local_ba_images:
            t0 = time.perf_counter()
            win = mp.local_window(i)
            win = np.r_[win[:1], window_extra, [w for w in win[1:] if w not in window_extra]].astype(int)
            pts = mp.adjust(win, options.local_ba_iterations)
            mp.after_adjustment(pts)
            mp.stats["local_ba"] += 1
            mp.stats["local_ba_s"] += time.perf_counter() - t0
        log.info("registered %s: %d inliers of %d, %d points", names[i], ab.n_inliers, len(k2), len(m.live_points()))
        report()
    for k in np.flatnonzero(~m.reg):
        unregistered.setdefault(names[k], "not registered")
    # 8. final global adjustment
    if options.final_global_ba:
        mp.global_adjustment(final=True)
    report()
    recon, cov = _assemble(m, cams, cam_ids, mp)
    if mp.rigs is not None and mp.rigs.active:
        _attach_rigs(recon, m, mp.rigs, cam_ids, rigs)
    sigma0_px, redundancy = reconstruction_sigma0(recon)  # a-posteriori noise; scales the point covariances
    if not options.sigma_known and np.isfinite(sigma0_px):
        cov = cov * (sigma0_px / options.sigma_px) ** 2
    recon.summary.update({"sigma0_px": sigma0_px, "redundancy": redundancy, "sigma_known": options.sigma_known})
    mp.stats["time_s"] = time.perf_counter() - t_start
    recon.summary.update({"registration_order": order, "unregistered": unregistered,
                          "n_invalid_observations": n_invalid,
                          "mapper": {k: (round(v, 3) if isinstance(v, float) else v) for k, v in mp.stats.items()}})
    msg = (f"registered {len(order)} of {len(names)} images, {len(recon.track_ids)} points"
           + (f"; not registered: {', '.join(unregistered)}" if unregistered else ""))
    return ReconstructResult(True, msg, recon, order, unregistered, cov, n_invalid, dict(mp.stats))


def _assemble(m: _Map, cams: dict, cam_ids: list, mp: _Mapper):
    """The Reconstruction: one point per track id (a point's id is its first track's; of several
    points of one track the one with the most observations), observations of registered images, colours and face
    labels from the tracks, RMS angular error and covariance from a triangulation of the final
    observations with the final poses."""
    pts = m.live_points()
    obs, own = m.point_obs(pts)
    keep = m.reg[m.obs_img[obs]]
    obs, own = obs[keep], own[keep]
    cnt = np.bincount(own, minlength=len(pts))
    good = cnt >= 2
    # one point per track id (the one with the most observations)
    first_track = np.array([m.pt_tracks[p][0] for p in pts], int) if len(pts) else np.zeros(0, int)
    rank = np.lexsort((-cnt, first_track))
    lead = np.zeros(len(pts), bool)
    lead[rank[np.r_[True, first_track[rank][1:] != first_track[rank][:-1]]] if len(pts) else []] = True
    good &= lead
    remap = -np.ones(len(pts), int)
    remap[good] = np.arange(int(good.sum()))
    pts, first_track = pts[good], first_track[good]
    P = len(pts)
    ids = m.track_ids[first_track].astype(int) if P else np.zeros(0, int)
    sel = remap[own] >= 0
    obs, own = obs[sel], remap[own[sel]]
    order = np.argsort(own, kind="stable")
    obs, own = obs[order], own[order]
    tr = m.tracks
    err = np.zeros(P)
    cov = np.full((P, 3, 3), np.nan)
    if P:
        res = _refine_stats(m, pts, obs, own, mp.tri_opts)
        err, cov = res
    colors = np.full((P, 3), 160, dtype=np.uint8)
    plane = np.full(P, "", dtype=object)
    if tr.colors is not None and P:
        acc = np.zeros((P, 3))
        np.add.at(acc, own, tr.colors[obs].astype(float))
        colors = (acc / np.maximum(np.bincount(own, minlength=P), 1)[:, None]).round().astype(np.uint8)
    lab = tr.plane[obs]
    has = lab != ""
    if has.any():
        plane[own[has][::-1]] = lab[has][::-1]  # the first label of each point
    images = {m.names[i]: ImagePose(cam_ids[m.image_camera[i]], m.R[i].copy(), m.t[i].copy())
              for i in np.flatnonzero(m.reg)}
    recon = Reconstruction({c: cams[c] for c in cam_ids}, images, ids, m.X[pts].copy(), colors, err, plane,
                           tr.image[obs].astype(object), ids[own], tr.pixels[obs], summary={})
    return recon, cov


def _refine_stats(m: _Map, pts, obs, own, tri_opts):
    """RMS angular error (deg) of each point's rays at its position and its covariance (pixel
    noise on the rays, poses known: the inverse of the Gauss-Newton information)."""
    e, _ = m.errors(obs, m.X[pts[own]])
    P = len(pts)
    rms = np.degrees(np.sqrt(np.bincount(own, e * e, minlength=P) / np.maximum(np.bincount(own, minlength=P), 1)))
    _, H = _refine(m, m.X[pts], obs, own, P, iterations=1)
    cov = np.full((P, 3, 3), np.nan)
    fine = np.all(np.isfinite(H), axis=(1, 2))
    fine[fine] = np.linalg.cond(H[fine]) < 1e14
    cov[fine] = np.linalg.inv(H[fine])
    return rms, cov

"""Features and matching for omnidirectional images: SIFT (OpenCV) inside the visible mask,
mutual nearest neighbours with Lowe's ratio test, and guided matching on rays once the relative
pose is known (the epipolar test is an angle on the sphere).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class FeatureOptions:
    max_features: int = 8000
    ratio: float = 0.8
    contrast_threshold: float = 0.02
    mutual: bool = True


@dataclass(frozen=True)
class Features:
    pixels: np.ndarray  # (K, 2), (0, 0) the centre of the top-left pixel
    descriptors: np.ndarray  # (K, 128) float32
    colors: np.ndarray  # (K, 3) uint8 (RGB)


def detect_features(image: np.ndarray, mask: np.ndarray | None = None,
                    options: FeatureOptions = FeatureOptions()) -> Features:
    """SIFT keypoints and descriptors of an 8-bit image (grey or BGR), inside `mask` (H, W) bool."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    sift = cv2.SIFT_create(nfeatures=options.max_features, contrastThreshold=options.contrast_threshold)
    m = None if mask is None else (np.asarray(mask, dtype=bool).astype(np.uint8) * 255)
    kps, desc = sift.detectAndCompute(grey, m)
    if desc is None or not kps:
        return Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros((0, 3), np.uint8))
    px = np.array([k.pt for k in kps], dtype=float)  # OpenCV keypoints use the same pixel-centre convention
    iu = np.clip(np.rint(px[:, 0]).astype(int), 0, grey.shape[1] - 1)
    iv = np.clip(np.rint(px[:, 1]).astype(int), 0, grey.shape[0] - 1)
    if image.ndim == 2:
        col = np.repeat(image[iv, iu][:, None], 3, axis=1)
    else:
        col = image[iv, iu][:, ::-1]
    return Features(px, desc.astype(np.float32), col.astype(np.uint8))


def match_descriptors(d1: np.ndarray, d2: np.ndarray, options: FeatureOptions = FeatureOptions()) -> np.ndarray:
    """Indices (L, 2) of matches passing the ratio test (and mutual, if asked)."""
    if len(d1) < 2 or len(d2) < 2:
        return np.zeros((0, 2), dtype=int)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    knn = matcher.knnMatch(d1, d2, k=2)
    fwd = {m[0].queryIdx: m[0].trainIdx for m in knn if len(m) == 2 and m[0].distance < options.ratio * m[1].distance}
    if options.mutual:
        back = matcher.match(d2, d1)
        best_back = {m.queryIdx: m.trainIdx for m in back}
        fwd = {i: j for i, j in fwd.items() if best_back.get(j) == i}
    return np.array(sorted(fwd.items()), dtype=int).reshape(-1, 2)


def guided_matches(rays1: np.ndarray, rays2: np.ndarray, d1: np.ndarray, d2: np.ndarray, E: np.ndarray,
                   max_angle_deg: float = 0.5, ratio: float = 0.7) -> np.ndarray:
    """Matches (L, 2) consistent with the essential matrix E (x2^T E x1 = 0): the best descriptor
    among the features of the other image whose ray lies within max_angle_deg of the epipolar
    plane, with a ratio test among those candidates, kept only when mutual (the same pair is found
    from both images)."""
    sin_lim = np.sin(np.radians(max_angle_deg))

    def one_way(ra, rb, da, db, F):
        n = ra @ F.T  # normals of the epipolar planes in the other image
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-300
        best = {}
        for i in range(len(ra)):
            cand = np.flatnonzero(np.abs(rb @ n[i]) < sin_lim)
            if len(cand) == 0:
                continue
            dist = np.linalg.norm(db[cand] - da[i], axis=1)
            order = np.argsort(dist)
            if len(cand) == 1 or dist[order[0]] < ratio * dist[order[1]]:
                best[i] = int(cand[order[0]])
        return best

    fwd = one_way(rays1, rays2, d1, d2, E)
    back = one_way(rays2, rays1, d2, d1, E.T)
    return np.array([(i, j) for i, j in fwd.items() if back.get(j) == i], dtype=int).reshape(-1, 2)


def _one_to_one(m: np.ndarray) -> np.ndarray:
    """Keep the first occurrence of every index on either side of a match list (L, 2)."""
    seen_a, seen_b, keep = set(), set(), []
    for k, (i, j) in enumerate(m):
        if int(i) not in seen_a and int(j) not in seen_b:
            seen_a.add(int(i))
            seen_b.add(int(j))
            keep.append(k)
    return m[keep].astype(int).reshape(-1, 2)


def read_image_folder(folder) -> dict[str, np.ndarray]:
    """All images of a folder (calib.io.images: the accepted file types, in natural order: frame2
    before frame10) as 8-bit BGR arrays; InputError for an empty or missing folder, an unreadable
    image or mixed image sizes."""
    from pathlib import Path

    from calib.errors import InputError
    from calib.io.images import list_images, read_image

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"image folder {folder} does not exist")
    paths = list_images(folder)
    images, size = {}, None
    for p in paths:
        img = read_image(p, gray=False)
        if size is None:
            size = img.shape[:2]
        elif img.shape[:2] != size:
            raise InputError(f"mixed image sizes: {p.name} is {img.shape[1]} x {img.shape[0]}, "
                             f"{paths[0].name} is {size[1]} x {size[0]}")
        images[p.name] = img
    return images


@dataclass(frozen=True, kw_only=True)
class MatchingOptions:
    features: FeatureOptions = FeatureOptions()
    max_angular_error_deg: float = 0.5  # epipolar inlier threshold of the pairwise verification
    min_matches: int = 20  # verified matches a pair needs to contribute
    window: int | None = None  # match image i only with i+1..i+window (None: all pairs)
    guided: bool = False  # after a pair's pose is found, add the matches consistent with it (guided_matches)
    seed: int = 0


@dataclass(frozen=True)
class PairMatches:
    """The outcome of matching one image pair: `n_verified` matches kept (0 when dropped) and,
    for a dropped pair, the reason."""
    image_a: str
    image_b: str
    n_putative: int
    n_verified: int
    reason: str = ""

    @property
    def used(self) -> bool:
        return not self.reason


@dataclass(frozen=True)
class MatchingReport:
    """Per-pair outcomes of :func:`match_images`, in the order the pairs were matched."""
    pairs: tuple[PairMatches, ...]

    @property
    def n_used(self) -> int:
        return sum(p.used for p in self.pairs)

    def reasons(self) -> list[str]:
        """The distinct reasons pairs were dropped, most frequent first."""
        counts: dict[str, int] = {}
        for p in self.pairs:
            if not p.used:
                counts[p.reason] = counts.get(p.reason, 0) + 1
        return sorted(counts, key=lambda r: -counts[r])


def match_images(options: MatchingOptions, camera, images: dict[str, np.ndarray],
                 masks: dict[str, np.ndarray] | None = None, progress=None):
    """Features, pairwise matching verified by the relative pose on rays, and tracks.

    camera: the SphereCamera of every image, or {name: SphereCamera} (several cameras: every pair
    of images is matched, across cameras and within a rig's frame too, on the rays of each image's
    own camera). images: name -> (H, W[, 3]) uint8; masks: name -> (H, W) bool (where the scene is
    visible). progress(stage, done, total) with stage "features" or "matching". Returns (Tracks,
    MatchingReport)."""
    from calib.camera.rays import lift_pixels
    from omnisfm.geometry.ransac import RansacOptions
    from omnisfm.geometry.relative_pose import RelativePoseOptions, essential_from_pose, estimate_relative_pose
    from omnisfm.sfm.tracks import tracks_from_matches

    names = list(images)
    feats, rays = {}, {}
    for k, n in enumerate(names):
        f = detect_features(images[n], None if masks is None else masks.get(n), options.features)
        r, ok = lift_pixels(camera[n] if isinstance(camera, dict) else camera, f.pixels,
                            None if masks is None else masks.get(n))
        feats[n] = Features(f.pixels[ok], f.descriptors[ok], f.colors[ok])
        rays[n] = r[ok]
        if progress:
            progress("features", k + 1, len(names))
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]
             if options.window is None or names.index(b) - i <= options.window]
    rng = np.random.default_rng(options.seed)
    rel_opts = RelativePoseOptions(max_angular_error_deg=options.max_angular_error_deg, ransac=RansacOptions(seed=rng),
                                   min_inliers=options.min_matches)
    # with guided matching, a pair only needs a sound pose from its putative matches
    guided_opts = RelativePoseOptions(max_angular_error_deg=options.max_angular_error_deg, ransac=RansacOptions(seed=rng),
                                      min_inliers=max(8, options.min_matches // 2))
    matches, report = {}, []
    for k, (a, b) in enumerate(pairs):
        m = match_descriptors(feats[a].descriptors, feats[b].descriptors, options.features)
        if len(m) < options.min_matches:
            report.append(PairMatches(a, b, len(m), 0, f"fewer than {options.min_matches} putative matches"))
        else:
            rel = estimate_relative_pose(rays[a][m[:, 0]], rays[b][m[:, 1]], guided_opts if options.guided else rel_opts)
            verified = m[rel.inlier_mask] if rel.success else np.zeros((0, 2), dtype=int)
            if options.guided and rel.success:
                E = essential_from_pose(rel.R_cam2_from_cam1, rel.t_cam2_from_cam1)
                extra = guided_matches(rays[a], rays[b], feats[a].descriptors, feats[b].descriptors, E,
                                       options.max_angular_error_deg)
                verified = _one_to_one(np.vstack([verified, extra]))
            if rel.success and len(verified) >= options.min_matches:
                matches[(a, b)] = verified
                report.append(PairMatches(a, b, len(m), int(len(verified))))
            else:
                why = rel.message if not rel.success else f"fewer than {options.min_matches} verified matches"
                report.append(PairMatches(a, b, len(m), 0, why))
        if progress:
            progress("matching", k + 1, len(pairs))
    tracks = tracks_from_matches({n: feats[n].pixels for n in names}, matches, {n: feats[n].colors for n in names})
    return tracks, MatchingReport(tuple(report))

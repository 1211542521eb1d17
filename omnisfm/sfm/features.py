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


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".tif", ".tiff")


def read_image_folder(folder) -> dict[str, np.ndarray]:
    """All images of a folder (sorted by name) as 8-bit arrays; InputError for an empty or missing
    folder, an unreadable image or mixed image sizes."""
    from pathlib import Path

    from calib.errors import InputError

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"image folder {folder} does not exist")
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise InputError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
    images, size = {}, None
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"cannot read image {p}")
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


def match_images(options: MatchingOptions, camera, images: dict[str, np.ndarray],
                 masks: dict[str, np.ndarray] | None = None, progress=None):
    """Features, pairwise matching verified by the relative pose on rays, and tracks.

    Returns (Tracks, report) where report maps "a|b" to the number of verified matches or the
    reason the pair was dropped."""
    from calib.camera.rays import lift_pixels
    from omnisfm.geometry.relative_pose import RelativePoseOptions, essential_from_pose, estimate_relative_pose
    from omnisfm.sfm.tracks import tracks_from_matches

    names = list(images)
    feats, rays = {}, {}
    for k, n in enumerate(names):
        f = detect_features(images[n], None if masks is None else masks.get(n), options.features)
        r, ok = lift_pixels(camera, f.pixels, None if masks is None else masks.get(n))
        feats[n] = Features(f.pixels[ok], f.descriptors[ok], f.colors[ok])
        rays[n] = r[ok]
        if progress:
            progress("features", k + 1, len(names))
    pairs = [(a, b) for i, a in enumerate(names) for b in names[i + 1:]
             if options.window is None or names.index(b) - i <= options.window]
    rng = np.random.default_rng(options.seed)
    rel_opts = RelativePoseOptions(max_angular_error_deg=options.max_angular_error_deg, seed=rng,
                                   min_inliers=options.min_matches)
    # with guided matching, a pair only needs a sound pose from its putative matches
    guided_opts = RelativePoseOptions(max_angular_error_deg=options.max_angular_error_deg, seed=rng,
                                      min_inliers=max(8, options.min_matches // 2))
    matches, report = {}, {}
    for k, (a, b) in enumerate(pairs):
        m = match_descriptors(feats[a].descriptors, feats[b].descriptors, options.features)
        if len(m) < options.min_matches:
            report[f"{a}|{b}"] = f"{len(m)} putative matches"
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
                report[f"{a}|{b}"] = int(len(verified))
            else:
                report[f"{a}|{b}"] = rel.message if not rel.success else f"{rel.n_inliers} verified matches"
        if progress:
            progress("matching", k + 1, len(pairs))
    tracks = tracks_from_matches({n: feats[n].pixels for n in names}, matches, {n: feats[n].colors for n in names})
    return tracks, report


def mask_from_motion(grays: list[np.ndarray], margin: float = 4.0):
    """(mask uint8 or None, (cx, cy, r)): the mirror disc of a moving catadioptric camera, from the
    per-pixel standard deviation over the images: the scene moves inside the mirror and the
    holder around it does not. A Hough circle on the deviation image, refined by a robust circle
    fit to the strongest inward drop along rays from its centre; the camera's own static
    reflection near the centre is cut out."""
    s = cv2.GaussianBlur(np.array(grays, dtype=np.float32).std(axis=0), (0, 0), 2)
    h, w = s.shape
    g = np.clip(s * 255 / max(np.percentile(s, 99.5), 1e-6), 0, 255).astype(np.uint8)
    c = cv2.HoughCircles(g, cv2.HOUGH_GRADIENT, dp=1, minDist=50, param1=60, param2=30,
                         minRadius=int(0.3 * min(h, w)), maxRadius=int(0.75 * max(h, w)))
    if c is None:
        return None, None
    cx, cy, r = (float(v) for v in c[0][0])
    ang = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    rad = np.arange(int(0.8 * r), int(1.2 * r))
    xs = (cx + np.cos(ang)[:, None] * rad).astype(np.float32)
    ys = (cy + np.sin(ang)[:, None] * rad).astype(np.float32)
    inside = (xs >= 0) & (xs < w - 1) & (ys >= 0) & (ys < h - 1)
    prof = cv2.remap(s, xs, ys, cv2.INTER_LINEAR)
    d = np.diff(prof, axis=1)
    d[~(inside[:, 1:] & inside[:, :-1])] = 0
    k = np.argmin(d, axis=1)
    a = np.arange(len(ang))
    ok = inside[a, k] & (d[a, k] < 0.3 * d.min(axis=1).mean())
    P = np.c_[xs[a, k], ys[a, k]][ok].astype(float)
    if len(P) < 20:
        return None, None
    keep = np.ones(len(P), bool)
    for _ in range(10):
        A = np.c_[2 * P[keep], np.ones(keep.sum())]
        sol, *_ = np.linalg.lstsq(A, (P[keep] ** 2).sum(1), rcond=None)
        cx, cy = sol[:2]
        r = float(np.sqrt(sol[2] + cx * cx + cy * cy))
        res = np.abs(np.hypot(P[:, 0] - cx, P[:, 1] - cy) - r)
        new = res < max(1.5, 3 * np.median(res))
        if new.sum() < 20 or np.array_equal(new, keep):
            break
        keep = new
    mask = np.zeros((h, w), np.uint8)
    cv2.circle(mask, (int(round(cx)), int(round(cy))), int(round(r - margin)), 255, -1)
    # the camera's own reflection: a static (low deviation) blob near the centre
    low = (s < 0.25 * np.median(s[mask > 0])).astype(np.uint8)
    low = cv2.morphologyEx(low, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
    n, lab, stats, cent = cv2.connectedComponentsWithStats(low)
    for i in range(1, n):
        if np.hypot(cent[i][0] - cx, cent[i][1] - cy) < 0.3 * r and stats[i, cv2.CC_STAT_AREA] > 50:
            pts = np.argwhere(lab == i)[:, ::-1].astype(np.int32)
            blob = np.zeros_like(mask)
            cv2.fillConvexPoly(blob, cv2.convexHull(pts), 255)
            mask[cv2.dilate(blob, np.ones((21, 21), np.uint8)) > 0] = 0
    return mask, (float(cx), float(cy), float(r))


def scene_mask(images: dict[str, np.ndarray]):
    """(mask bool (H, W) or None, description) of where the scene is visible in a set of images
    from one camera: calib.detect.estimate_mirror_mask (dark outside of a mirror or image
    circle), else mask_from_motion (a moving catadioptric camera), else None (the whole image)."""
    from calib.detect.detector import estimate_mirror_mask

    grays = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) if im.ndim == 3 else im for im in images.values()]
    m, circ = estimate_mirror_mask(grays)
    if m is not None:
        return m > 0, f"estimate_mirror_mask: centre ({circ[0]:.1f}, {circ[1]:.1f}), radius {circ[2]:.1f} px"
    m, circ = mask_from_motion(grays)
    if m is None:
        return None, "no mirror rim found (no mask)"
    return m > 0, (f"estimate_mirror_mask found no dark outside; rim from the per-pixel deviation over the images: "
                   f"centre ({circ[0]:.1f}, {circ[1]:.1f}), radius {circ[2]:.1f} px, camera reflection cut out; "
                   f"{100 * (m > 0).mean():.0f} % of the image kept")

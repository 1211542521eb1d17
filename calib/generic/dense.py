"""Dense correspondences for the generic calibration (Ramalingam and Sturm 2017, Sect. 1: every
pixel must see a point of the calibration object in several views).

From images (static camera, moving board: each image is one view, i.e. one object pose):
``dense_correspondences`` takes the detected board corners of each image (pixel (u, v) and board
point (X, Y, 0), metres) and, for each pixel of a regular grid, interpolates the board
coordinates it sees in every image: a Delaunay triangulation of the image's detected corner
pixels and barycentric interpolation of their board coordinates within the triangle holding the
pixel (a piecewise-affine approximation of the pixel-to-board map, exact where the map is affine
over a triangle; triangles whose board points are not neighbouring corners, i.e. with a board
edge longer than ``max_edge_squares`` squares, are dropped, so pixels outside the board or in
holes of the detection get nothing). A grid pixel becomes a sample when it lies inside the
interpolated region of every image of the chosen set of views (``DenseOptions.views``: the
generic algorithms need every sample in every view, so the images are chosen to overlap).
Output: points (n, V, 3) in each view's board frame (Z = 0) and the pixels (n, 2).

Synthetic (exact per-pixel correspondences): ``synthetic_camera`` builds the ray bundle of a
named synthetic camera (central, axial stereo pair, axial mirror, non-central mirror, non-central
random; through calib.generic.synthetic) restricted to rays a planar object can meet, and
``synthetic_correspondences`` the points each ray sees on V objects, with optional noise.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay, QhullError

from calib.errors import InputError
from calib.optim.blas import single_threaded_blas
from calib.generic.synthetic import (
    RayCamera,
    correspondences,
    misaligned_catadioptric,
    random_camera,
    random_poses,
    stereo_pair,
)

__all__ = ["SYNTHETIC_CAMERAS", "synthetic_camera", "synthetic_correspondences", "DenseOptions",
           "DenseCorrespondences", "interpolate_board", "dense_correspondences", "choose_views",
           "pixel_grid", "dense_from_detections"]

log = logging.getLogger(__name__)

#: Named synthetic cameras: kind and what they are.
SYNTHETIC_CAMERAS = {
    "central": ("central", "random central ray bundle (one centre, wide field of view)"),
    "axial-stereo": ("axial", "two sphere cameras 10 cm apart seen as one camera (axis through both centres)"),
    "axial-mirror": ("axial", "pinhole on the axis of a prolate spheroidal mirror (radius 5 cm, semi-axis 10 cm, "
                              "centre 15 cm away)"),
    "axial-random": ("axial", "random axial ray bundle (origins spread over 20 cm along a line)"),
    "non-central-mirror": ("non-central", "pinhole 4 cm off the axis of the same prolate spheroidal mirror"),
    "non-central-random": ("non-central", "random non-central ray bundle (origins in a 20 cm cube)"),
}


def _cone_subset(cam: RayCamera, n: int, axis: np.ndarray, half_deg: float) -> RayCamera:
    keep = np.flatnonzero(cam.directions @ axis >= np.cos(np.radians(half_deg)))[:n]
    if len(keep) < n:
        raise InputError(f"synthetic_camera: only {len(keep)} of the wanted {n} rays within "
                         f"{half_deg} deg of the view direction")
    return RayCamera(cam.origins[keep], cam.directions[keep], cam.kind, centre=cam.centre,
                     axis_point=cam.axis_point, axis_dir=cam.axis_dir)


def synthetic_camera(name: str, n: int, rng, *, planar: bool) -> tuple[RayCamera, np.ndarray]:
    """A named synthetic camera (``SYNTHETIC_CAMERAS``) of n rays, camera frame, metres, and its
    mean view direction (3,) (the direction objects are placed along). planar: keep only rays
    within 55 deg of the view direction (a plane must meet every ray in front of it); otherwise
    the full field of view (240 deg for the random bundles)."""
    if name not in SYNTHETIC_CAMERAS:
        raise InputError(f"synthetic_camera: name must be one of {tuple(SYNTHETIC_CAMERAS)}, got {name!r}")
    n = int(n)
    z = np.array([0.0, 0.0, 1.0])
    if name in ("central", "axial-random", "non-central-random"):
        kind = SYNTHETIC_CAMERAS[name][0]
        return random_camera(kind, n, rng, fov_deg=110.0 if planar else 240.0), z
    if name == "axial-stereo":
        cam, _, _ = stereo_pair(4 * n, rng, baseline=0.1)
        axis = z
    else:
        offset = 0.0 if name == "axial-mirror" else 0.04
        cam = misaligned_catadioptric(4 * n, rng, offset=offset, mirror_radius=0.05, axial_ratio=2.0,
                                      mirror_distance=0.15)
        axis = cam.directions.mean(axis=0)
        axis /= np.linalg.norm(axis)
    half = 55.0 if planar else 180.0
    idx = rng.permutation(cam.n)
    cam = RayCamera(cam.origins[idx], cam.directions[idx], cam.kind, centre=cam.centre,
                    axis_point=cam.axis_point, axis_dir=cam.axis_dir)
    return _cone_subset(cam, n, axis, half), axis


def synthetic_correspondences(name: str, n: int, n_views: int, rng, *, planar: bool, noise: float = 0.0,
                              distance: float = 1.0):
    """Exact (noise 0) or noisy per-ray correspondences of a named synthetic camera: (points
    (n, V, 3) in each view's object frame, metres, camera RayCamera, poses [(R_obj_from_cam,
    t_obj_from_cam)]). Objects at ``distance`` metres along the camera's view direction (planar:
    every ray meets every plane in front); noise: standard deviation (metres) on the object points
    (within the plane for a planar object)."""
    cam, axis = synthetic_camera(name, n, rng, planar=planar)
    poses = random_poses(cam, n_views, rng, planar=planar, distance=distance, view_dir=axis)
    return correspondences(cam, poses, planar, rng, noise=noise), cam, poses


# ------------------------------------------------------------------------------------ from images

@dataclass(frozen=True, kw_only=True)
class DenseOptions:
    """step: spacing (pixels) of the sampling grid. method: "homography" (each pixel's board point
    from the homography fitted to the ``neighbours`` detected corners nearest to it, within its
    face; exact for a pinhole, a local approximation under distortion) or "barycentric" (affine
    within the Delaunay triangle of corner pixels). max_edge_squares: triangles with a board edge
    longer than this many corner spacings are not interpolated over (holes, the board's outside).
    n_views: views per sample (3: the non-central and planar algorithms need three); views: the
    image indices to use (None: the n_views images whose interpolated regions overlap most).
    min_samples: InputError when fewer samples are found."""

    step: float = 10.0
    method: str = "homography"
    neighbours: int = 9
    max_edge_squares: float = 1.5
    n_views: int = 3
    views: tuple[int, ...] | None = None
    min_samples: int = 30


@dataclass(frozen=True)
class DenseCorrespondences:
    """points (n, V, 3): the board point each sample pixel sees in each view (metres, target frame:
    Z = 0 for a single board); pixels (n, 2); views: the image indices used (V,); names: their
    names; coverage (N,): grid pixels each image covers."""

    points: np.ndarray
    pixels: np.ndarray
    views: tuple[int, ...]
    names: tuple[str, ...]
    coverage: np.ndarray


def _homographies(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Batched DLT: src, dst (m, k, 2) -> H (m, 3, 3) with dst ~ H src (points normalised per
    batch for conditioning)."""
    def norm(X):
        c = X.mean(axis=1, keepdims=True)
        s = np.sqrt(2) / np.maximum(np.sqrt(np.mean(np.sum((X - c) ** 2, axis=2), axis=1)), 1e-12)
        T = np.zeros((len(X), 3, 3))
        T[:, 0, 0] = T[:, 1, 1] = s
        T[:, :2, 2] = -s[:, None] * c[:, 0]
        T[:, 2, 2] = 1
        return (X - c) * s[:, None, None], T
    a, Ta = norm(src)
    b, Tb = norm(dst)
    m, k, _ = a.shape
    one = np.ones((m, k, 1))
    ah = np.concatenate([a, one], axis=2)
    z = np.zeros_like(ah)
    r1 = np.concatenate([ah, z, -b[..., :1] * ah], axis=2)
    r2 = np.concatenate([z, ah, -b[..., 1:] * ah], axis=2)
    A = np.concatenate([r1, r2], axis=1)
    _, _, Vt = np.linalg.svd(A)
    Hn = Vt[:, -1].reshape(m, 3, 3)
    return np.linalg.inv(Tb) @ Hn @ Ta


@single_threaded_blas
def interpolate_board(corner_pixels: np.ndarray, corner_points: np.ndarray, query: np.ndarray,
                      groups=None, options: DenseOptions = DenseOptions()):
    """Board points seen at the query pixels (m, 2), from one image's detected corners: pixels
    (k, 2), board points (k, 3) (metres, target frame), groups (k,) labels of corners that may be
    interpolated together (a face of the target, a half of a side-by-side image; None: one group).
    Returns (points (m, 3), ok (m,)): NaN and False where no valid triangle of one group holds
    the pixel. Within a group the board points must be coplanar (a face)."""
    px = np.asarray(corner_pixels, float)
    X = np.asarray(corner_points, float)
    q = np.asarray(query, float)
    if px.ndim != 2 or px.shape[1] != 2 or X.shape != (len(px), 3) or q.ndim != 2 or q.shape[1] != 2:
        raise InputError(f"interpolate_board: need corner pixels (k, 2), points (k, 3), query (m, 2); got "
                         f"{px.shape}, {X.shape}, {q.shape}")
    if options.method not in ("homography", "barycentric"):
        raise InputError(f"interpolate_board: method must be homography or barycentric, got {options.method!r}")
    g = np.zeros(len(px), dtype=object) if groups is None else np.asarray(groups, dtype=object)
    out = np.full((len(q), 3), np.nan)
    ok = np.zeros(len(q), bool)
    for lab in dict.fromkeys(g.tolist()):
        idx = np.flatnonzero(g == lab)
        if len(idx) < 4:
            continue
        P, B = px[idx], X[idx]
        c = B.mean(axis=0)
        _, sv, Vt = np.linalg.svd(B - c, full_matrices=False)
        if sv[1] <= 1e-9 * max(sv[0], 1e-300):
            continue
        E = Vt[:2]                           # in-plane axes of the face
        b2 = (B - c) @ E.T                   # (k, 2) face coordinates
        try:
            tri = Delaunay(P)
        except QhullError:
            continue
        d_nn = np.sort(np.linalg.norm(b2[:, None] - b2[None], axis=2), axis=1)[:, 1]
        spacing = float(np.median(d_nn))
        s = tri.simplices
        edges = np.stack([np.linalg.norm(b2[s[:, i]] - b2[s[:, (i + 1) % 3]], axis=1) for i in range(3)], axis=1)
        good = edges.max(axis=1) <= options.max_edge_squares * spacing * np.sqrt(2) * 1.0001
        simp = tri.find_simplex(q)
        inside = (simp >= 0) & ~ok
        inside[inside] = good[simp[inside]]
        if not np.any(inside):
            continue
        qi = q[inside]
        if options.method == "barycentric":
            T = tri.transform[simp[inside]]
            lam = np.einsum("mij,mj->mi", T[:, :2], qi - T[:, 2])
            w = np.concatenate([lam, 1 - lam.sum(axis=1, keepdims=True)], axis=1)
            f2 = np.einsum("mk,mkj->mj", w, b2[s[simp[inside]]])
        else:
            kk = min(int(options.neighbours), len(idx))
            if kk < 4:
                continue
            dist = np.linalg.norm(qi[:, None] - P[None], axis=2)
            nn = np.argsort(dist, axis=1)[:, :kk]
            H = _homographies(P[nn], b2[nn])
            qh = np.concatenate([qi, np.ones((len(qi), 1))], axis=1)
            f = np.einsum("mij,mj->mi", H, qh)
            f2 = f[:, :2] / f[:, 2:]
        out[inside] = c + f2 @ E
        ok[inside] = True
    return out, ok


def pixel_grid(width: int, height: int, step: float) -> np.ndarray:
    """Pixel centres (m, 2) of a regular grid of spacing step over a width x height image."""
    if not (width > 0 and height > 0 and step > 0):
        raise InputError(f"pixel_grid: need width, height, step > 0, got {width}, {height}, {step}")
    u = np.arange(step / 2, width, step)
    v = np.arange(step / 2, height, step)
    U, Vv = np.meshgrid(u, v)
    return np.stack([U.ravel(), Vv.ravel()], axis=1)


def choose_views(covered: np.ndarray, n_views: int) -> tuple[int, ...]:
    """The n_views images (rows of covered (N, m), bool: grid pixel j interpolated in image i)
    that cover the most grid pixels together (exhaustive for n_views <= 3 over the images, greedy
    beyond). InputError when there are fewer than n_views images."""
    C = np.asarray(covered, bool)
    N = len(C)
    if N < n_views:
        raise InputError(f"choose_views: {N} image(s) with detections, need {n_views}")
    counts = C.sum(axis=1)
    order = np.argsort(-counts)
    best, best_n = None, -1
    if n_views <= 3:
        from itertools import combinations
        Ci = C.astype(np.int32)
        pair = Ci @ Ci.T
        for combo in combinations(range(N), n_views):
            if n_views == 3:
                i, j, k = combo
                if min(pair[i, j], pair[i, k], pair[j, k]) <= best_n:
                    continue
                cnt = int(np.count_nonzero(C[i] & C[j] & C[k]))
            else:
                cnt = int(pair[combo[0], combo[1]]) if n_views == 2 else int(counts[combo[0]])
            if cnt > best_n:
                best, best_n = combo, cnt
        return tuple(int(v) for v in best)
    chosen = list(choose_views(C, 3))
    while len(chosen) < n_views:
        common = np.all(C[chosen], axis=0)
        rest = [i for i in order if i not in chosen]
        chosen.append(int(max(rest, key=lambda i: np.count_nonzero(common & C[i]))))
    return tuple(chosen)


@single_threaded_blas
def dense_correspondences(views, width: int, height: int, options: DenseOptions = DenseOptions(),
                          names=None) -> DenseCorrespondences:
    """Dense correspondences from the detected corners of N images of one static camera.

    views: a list of N tuples (corner pixels (k, 2), board points (k, 3), groups (k,) or None),
    one per image (one object pose each). width, height: the image size (pixels; for a rig shown
    side by side, the whole composite). Samples are the grid pixels (``DenseOptions.step``)
    interpolated in every one of the chosen views (options.views, or the n_views that overlap
    most, ``choose_views``). InputError when fewer than options.min_samples remain."""
    views = list(views)
    grid = pixel_grid(width, height, options.step)
    pts, cov = [], []
    for (p, X, g) in views:
        Y, ok = interpolate_board(p, X, grid, g, options)
        pts.append(Y)
        cov.append(ok)
    cov = np.array(cov) if cov else np.zeros((0, len(grid)), bool)
    chosen = tuple(options.views) if options.views is not None else choose_views(cov, options.n_views)
    if any(not (0 <= v < len(views)) for v in chosen) or len(set(chosen)) != len(chosen):
        raise InputError(f"dense_correspondences: views {chosen} invalid for {len(views)} images")
    common = np.all(cov[list(chosen)], axis=0)
    n = int(np.count_nonzero(common))
    names = tuple(str(x) for x in (names if names is not None else range(len(views))))
    if n < options.min_samples:
        raise InputError(f"dense_correspondences: only {n} grid pixels (step {options.step} px) are seen on the "
                         f"board in all of the views {[names[v] for v in chosen]}; need {options.min_samples}")
    P = np.stack([pts[v][common] for v in chosen], axis=1)
    log.info("dense correspondences: %d samples in views %s", n, [names[v] for v in chosen])
    return DenseCorrespondences(points=P, pixels=grid[common], views=chosen,
                                names=tuple(names[v] for v in chosen), coverage=cov.sum(axis=1))


def dense_from_detections(corr, width: int, height: int, options: DenseOptions = DenseOptions()) -> DenseCorrespondences:
    """dense_correspondences from a calib.io.correspondences.Correspondences (detect_images'
    output: one image per view, groups = the target's face labels)."""
    by = corr.by_image()
    views = [(corr.pixels[i], corr.points[i], corr.plane[i]) for i in by.values()]
    return dense_correspondences(views, width, height, options, names=list(by))

"""Marker-level checks and retries of the ChArUco detection.

ArUco misreads markers (a marker read as the id of another one, e.g. on another face) and misses
small, sheared or blurred ones. Once a face's chessboard corners are accepted, they predict where
each of its markers lies:

markers_on_grid drops the markers ArUco found more than half a marker side from where the
face's accepted corners (where those are too few, its other markers) put them.

retry_markers reads the markers ArUco missed where the grid puts them. A local homography of
accepted corners (the marker square's own four, else those within 1.5 or 2.5 squares, not
degenerate; where they are too few, all accepted corners and found markers' corners within three
squares) maps the marker's code cells (black border included) into the image; each cell is the
mean of 3 x 3 bilinear samples over its middle. Extrapolated under omnidirectional distortion the
prediction can be a cell or more off and slightly too large or small, so the marker is placed
shifted by up to 4/3 cells, then scaled by up to 12 % around the best shift, and the placement
whose cells, thresholded by Otsu's method, best fit the code of the id the board puts there is
read. The marker is accepted only when that id fits within the dictionary's correctable bits,
every other id and rotation fits worse, and the border and the white margin around it differ in
contrast: a retry never reports an id the board does not put at that place.

retry_markers_upscaled, for the markers still missing (no accepted corners nearby), runs ArUco
again on a 3x upscaled crop around the square predicted by the face's corners and markers within
three squares, and accepts only that marker's own id there.

Marker corners are (4, 2) pixels in ArUco's order (top-left, top-right, bottom-right,
bottom-left of the marker as printed); face-frame points are (x, y) in metres on the face
(calib.targets); `acc` maps inner-corner indices of the face to accepted pixels (2,).
"""
from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from calib.detect import corners
from calib.detect.corners import bilinear
from calib.targets.definitions import dictionary_by_name

__all__ = ["markers_on_grid", "retry_markers", "retry_markers_upscaled"]


def _otsu(v: np.ndarray) -> np.ndarray:
    """Otsu's threshold of each row of v (m, k): midway across the split of the sorted values
    that maximises the between-class variance."""
    x = np.sort(v, axis=1)
    k = x.shape[1]
    i = np.arange(1, k)
    c = np.cumsum(x, axis=1)[:, :-1]
    m0, m1 = c / i, (x.sum(axis=1, keepdims=True) - c) / (k - i)
    best = np.argmax(i * (k - i) * (m1 - m0) ** 2, axis=1)
    r = np.arange(len(x))
    return 0.5 * (x[r, best] + x[r, best + 1])


@lru_cache(maxsize=None)
def _codes(dictionary_name: str) -> np.ndarray:
    """(n_ids, 4, n + 2, n + 2) bool: every marker of the dictionary (white = True, black border
    included) in its four rotations (rotation 0 as on the board)."""
    d = dictionary_by_name(dictionary_name)
    n = d.markerSize + 2
    m = np.array([cv2.aruco.generateImageMarker(d, i, n) > 127 for i in range(len(d.bytesList))])
    return np.stack([np.rot90(m, k, axes=(1, 2)) for k in range(4)], axis=1)


def _local_homography(A_obj: np.ndarray, A_px: np.ndarray, centre: np.ndarray, square: float):
    """Face-to-image homography of the accepted corners (face frame A_obj, pixels A_px) around
    a marker's centre: its square's own four corners, else those within 1.5 or 2.5 squares (at
    least two in each of two grid rows and two grid columns, so not degenerate); None if none."""
    dd = np.max(np.abs(A_obj - centre), axis=1)
    for lim in (0.51, 1.51, 2.51):
        near = np.flatnonzero(dd <= lim * square)
        g = np.rint(A_obj[near] / square)
        if len(near) >= 4 and all((np.unique(g[:, a], return_counts=True)[1] >= 2).sum() >= 2 for a in (0, 1)):
            return cv2.findHomography(A_obj[near].astype(np.float32), A_px[near].astype(np.float32), 0)[0]
    return None


def _anchor_homography(X: np.ndarray, U: np.ndarray, centre: np.ndarray, square: float):
    """Face-to-image homography of all anchors (face frame X, pixels U: accepted corners and
    found markers' corners) within three squares of `centre`; None if fewer than 8 or all on a
    line. Coarser than _local_homography (ArUco's marker corners are off where the marker edges
    are curved by the omnidirectional distortion)."""
    near = np.max(np.abs(X - centre), axis=1) <= 3.01 * square
    if near.sum() < 8 or np.linalg.eigvalsh(np.cov(X[near].T))[0] < 0.05 * square ** 2:
        return None
    return cv2.findHomography(X[near].astype(np.float32), U[near].astype(np.float32), 0)[0]


def _anchors(inner, acc: dict, geo, found: dict):
    """(face frame (n, 2), pixels (n, 2)) of the accepted corners and the found markers' corners."""
    js = sorted(acc)
    return (np.vstack([inner[js].reshape(-1, 2)] + [geo[m][0] for m in found]),
            np.vstack([np.array([acc[j] for j in js]).reshape(-1, 2)] + [found[m] for m in found]))


def _place_cells(gray, H, obj, pts, T, n):
    """A marker (face-frame corners obj) placed by each row of T (scale u, scale v, shift u,
    shift v; in marker sides, about its centre) and mapped by H: pixels (m, points, 2) of pts
    (uv: 9 samples in each of the n x n cells, then the white margin's, then 4 corners), the
    cells' mean levels (m, n, n) and the margin's median (m,)."""
    UV = (pts[None] - 0.5) * T[:, None, :2] + 0.5 + T[:, None, 2:]
    q = obj[0] + UV[..., :1] * (obj[1] - obj[0]) + UV[..., 1:] * (obj[3] - obj[0])
    px = cv2.perspectiveTransform(q.reshape(-1, 1, 2), H).reshape(q.shape)
    v = bilinear(gray, px[:, :-4])
    nc = 9 * n * n
    return px, v[:, :nc].reshape(-1, n, 3, n, 3).mean(axis=(2, 4)), np.median(v[:, nc:], axis=1)


def _best_fit(cells, bright, code, border):
    """(index, threshold, black level) of the placement whose cells, thresholded by Otsu's method
    (kept within the middle half between the border cells' and the margin's median levels),
    have the fewest cells unlike `code`, ties broken by the normalised levels' distance."""
    dark = np.median(cells[:, border], axis=1)
    thr = np.clip(_otsu(cells.reshape(len(cells), -1)), 0.75 * dark + 0.25 * bright, 0.25 * dark + 0.75 * bright)
    x = np.clip((cells - dark[:, None, None]) / np.maximum(bright - dark, 1e-9)[:, None, None], 0, 1)
    e = ((cells > thr[:, None, None]) != code).sum(axis=(1, 2))
    k = int(np.lexsort((np.abs(x - code).sum(axis=(1, 2)), e))[0])
    return k, thr[k], dark[k]


def markers_on_grid(face, geo, inner, acc: dict, found: dict, tol: float = 0.5) -> dict:
    """`found` (id -> marker corners) without the markers more than `tol` marker sides from where
    the face's accepted corners (where they are too few, its other markers) put them: misreads
    of a marker elsewhere, e.g. on another face. Markers nothing predicts are kept."""
    js = sorted(acc)
    A_obj, A_px = inner[js].reshape(-1, 2), np.array([acc[j] for j in js]).reshape(-1, 2)
    out = {}
    for mid, c in found.items():
        obj = geo[mid][0]
        H = _local_homography(A_obj, A_px, obj.mean(axis=0), face.square)
        if H is None:
            others = {m: v for m, v in found.items() if m != mid}
            H = _anchor_homography(*_anchors(inner, acc, geo, others), obj.mean(axis=0), face.square)
        if H is not None:
            p = cv2.perspectiveTransform(obj.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)
            side = np.linalg.norm(p - np.roll(p, 1, axis=0), axis=1).mean()
            if not np.linalg.norm(c.mean(axis=0) - p.mean(axis=0)) <= tol * side:
                continue
        out[mid] = c
    return out


def retry_markers(gray, face, geo, inner, acc: dict, have, dist, min_contrast: float = 30.0):
    """Markers of a face that ArUco missed (not in `have`: id -> corners of those it found), read
    where the accepted corners predict them: (id, corners (4, 2) in ArUco's order) per marker.

    A local homography of accepted corners (the marker square's own four, else those within 1.5
    or 2.5 squares of its centre, at least two in each of two grid rows and columns; where they
    are too few, the coarser _anchor_homography that adds the markers found) maps the marker's
    code cells (black border included) into the image; each cell is the mean of 3 x 3 bilinear
    samples over its middle. Extrapolated under omnidirectional distortion, the prediction can
    be a cell or more off and a little too large or small, so the marker is placed shifted by
    up to 4/3 cells (steps of 1/3), then scaled by up to 12 % (and shifted by 1/6 cell) around
    the best shift, and the placement where the cells, thresholded by Otsu's method, fit the code
    of the id the board puts there (rotation 0) best is read. Accepted when the border cells'
    median and the surrounding white margin's differ by min_contrast, at most a tenth of the
    border cells (at least one) read white (the white margin blurs into them), at most the
    dictionary's correctable code bits are wrong, and every other id and rotation has more
    wrong bits."""
    if not acc and not have:
        return []
    codes = _codes(face.dictionary)
    n = codes.shape[-1]
    corr = dictionary_by_name(face.dictionary).maxCorrectionBits
    A_j = np.array(sorted(acc), int)
    A_obj, A_px = inner[A_j].reshape(-1, 2), np.array([acc[j] for j in A_j]).reshape(-1, 2)
    X, U = _anchors(inner, acc, geo, have)
    s = face.square
    m = (0.5 * (s - face.marker)) / face.marker  # the white margin, in marker sides
    cell = ((np.arange(n)[:, None] + 0.5 + np.array([-0.25, 0, 0.25])) / n).ravel()  # 3 samples per cell
    ring = np.linspace(0, 1, 9)
    white = np.r_[np.c_[ring, np.full(9, -m / 2)], np.c_[ring, np.full(9, 1 + m / 2)],
                  np.c_[np.full(9, -m / 2), ring], np.c_[np.full(9, 1 + m / 2), ring]]  # (u, v) in the margin
    uv = np.r_[np.stack(np.meshgrid(cell, cell), axis=-1).reshape(-1, 2), white]  # u along the row, v down
    pts = np.r_[uv, [[0, 0], [1, 0], [1, 1], [0, 1]]]  # then the marker's corners, ArUco's order
    # Placements (scale u, scale v, shift u, shift v) in the marker's frame: shifts of up to 4/3
    # cells first, then scales of +-12 % with shifts of +-1/6 cell around the best.
    steps = np.arange(-4, 5) / (3.0 * n)
    T1 = np.c_[np.ones((81, 2)), np.stack(np.meshgrid(steps, steps), axis=-1).reshape(-1, 2)]
    g = np.array([-1.0, 0.0, 1.0])
    T2 = np.stack(np.meshgrid(0.12 * g, 0.12 * g, g / (6 * n), g / (6 * n), indexing="ij"), axis=-1).reshape(-1, 4)
    border = np.ones((n, n), bool)
    border[1:-1, 1:-1] = False
    h, w = gray.shape
    out = []
    for mid, (obj, _) in geo.items():
        if mid in have:
            continue
        H = _local_homography(A_obj, A_px, obj.mean(axis=0), s)
        if H is None:
            H = _anchor_homography(X, U, obj.mean(axis=0), s)
        if H is None:
            continue
        px, cells, bright = _place_cells(gray, H, obj, pts, T1, n)
        if not (np.isfinite(px).all() and (px.min(axis=(0, 1)) >= 1).all() and px[..., 0].max() < w - 2
                and px[..., 1].max() < h - 2):
            continue
        cell_px = np.rint(px[:, :9 * n * n, ::-1].reshape(-1, 2)).astype(int)
        if dist is not None and not (dist[tuple(cell_px.T)] > 1).all():
            continue  # cells outside the mask
        k = _best_fit(cells, bright, codes[mid, 0], border)[0]
        T = np.r_[T1, T1[k] + T2]
        px2, cells2, bright2 = _place_cells(gray, H, obj, pts, T1[k] + T2, n)
        px, cells, bright = np.r_[px, px2], np.r_[cells, cells2], np.r_[bright, bright2]
        k, thr, dark = _best_fit(cells, bright, codes[mid, 0], border)
        bits = cells[k] > thr
        err = (codes != bits).reshape(len(codes), 4, -1).sum(axis=2)  # (ids, rotations)
        e0 = err[mid, 0]
        err[mid, 0] = n * n
        e_border = int(bits[border].sum())  # border cells read white (blur from the white margin)
        ok = (bright[k] - dark >= min_contrast and e_border <= max(1, border.sum() // 10)
              and e0 - e_border <= corr and err.min() > e0)
        if corners.DIAGNOSTICS is not None:
            corners.DIAGNOSTICS.append(dict(retry=True, face=face.label, mid=mid, ok=ok, e0=e0, other=err.min(),
                               contrast=bright[k] - dark, px=px[k], cells=cells[k], T=T[k]))
        if ok:
            out.append((mid, px[k, -4:].astype(np.float32)))
    return out


def retry_markers_upscaled(gray, face, geo, inner, acc: dict, found: dict, detector, scale: int = 3):
    """Markers still missing after retry_markers (no accepted corners predict them well):
    ArUco again on a `scale` times upscaled crop (the marker's square plus a quarter square
    around it) where the homography of the face's accepted corners and found markers' corners
    within three squares predicts the square; accepted when the marker's own id is found there,
    its centre within 0.35 squares of the prediction. found: id -> corners (4, 2) of the face's
    markers found so far. Returns (id, corners (4, 2)) per marker found."""
    if not found:
        return []
    X, U = _anchors(inner, acc, geo, found)
    s = face.square
    h, w = gray.shape
    out = []
    for mid, (obj, _) in geo.items():
        if mid in found:
            continue
        c = obj.mean(axis=0)
        H = _anchor_homography(X, U, c, s)
        if H is None:
            continue
        sq = c + 0.5 * s * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [0, 0]])
        p = cv2.perspectiveTransform(sq.reshape(-1, 1, 2), H).reshape(-1, 2)
        if not np.isfinite(p).all():
            continue
        side = np.linalg.norm(p[:4] - np.roll(p[:4], 1, axis=0), axis=1).mean()
        x0, y0 = np.maximum(np.floor(p[:4].min(axis=0) - 0.25 * side), 0).astype(int)
        x1, y1 = np.minimum(np.ceil(p[:4].max(axis=0) + 0.25 * side), [w, h]).astype(int)
        if x1 - x0 < 8 or y1 - y0 < 8:
            continue
        up = cv2.resize(gray[y0:y1, x0:x1], None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
        co, ids, _ = detector.detectMarkers(up)
        for cc, i in zip(co, np.ravel(ids) if ids is not None else []):
            q = (cc.reshape(4, 2) + 0.5) / scale - 0.5 + [x0, y0]
            if i == mid and np.linalg.norm(q.mean(axis=0) - p[4]) < 0.35 * side:
                out.append((mid, q.astype(np.float32)))
                break
    return out

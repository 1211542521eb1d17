"""Chessboard corners of checkerboard faces.

cv2.findChessboardCornersSB finds a board (then, as a fall-back, the classic
cv2.findChessboardCorners refined by cv2.cornerSubPix with a half window of 0.35 of the distance
to the nearest neighbouring corner), one face after the other from the largest; a found board
is blanked out before the next face is searched. The corner ordering OpenCV gives is ambiguous
by 180 degrees. When the board has one odd and one even number of squares (cols + rows of inner
corners odd) the colours of the two outer corner squares fix it (square (0, 0) is black, see
calib.targets); otherwise (even x even or odd x odd squares) the ordering is whatever OpenCV
gives and the image's notes say `ambiguous 180`. Such boards give consistent target points only
up to that flip, which single-board calibration tolerates (the pose absorbs it) and multi-face
targets do not. Faces with the same grid size cannot be told apart: a board is assigned to the
first face of its size still unassigned, and the notes say so.

Pixels (u, v), (0, 0) the centre of the top-left pixel; corner grids (rows * cols, 2) in
OpenCV's row-major order.
"""
from __future__ import annotations

import cv2
import numpy as np

from calib.detect.corners import refine
from calib.detect.masks import window_inside
from calib.detect.report import ImageDetection

__all__ = ["detect_checkerboard_faces"]


def _square_colour(gray, centre: np.ndarray) -> float:
    h, w = gray.shape
    u, v = int(round(centre[0])), int(round(centre[1]))
    if not (1 <= u < w - 1 and 1 <= v < h - 1):
        return np.nan
    return float(gray[v - 1:v + 2, u - 1:u + 2].mean())


def _orient_checkerboard(gray, P: np.ndarray, cols: int, rows: int) -> tuple[np.ndarray, bool]:
    """Fix the 180-degree ambiguity from the outer corner squares' colours where the board
    allows it (cols + rows odd). Returns (pixels in the target's order, resolved)."""
    if (cols + rows) % 2 == 0:
        return P, False
    G = P.reshape(rows, cols, 2)
    c00 = G[0, 0] + 0.5 * ((G[0, 0] - G[0, 1]) + (G[0, 0] - G[1, 0]))
    cnn = G[-1, -1] + 0.5 * ((G[-1, -1] - G[-1, -2]) + (G[-1, -1] - G[-2, -1]))
    a, b = _square_colour(gray, c00), _square_colour(gray, cnn)
    if not (np.isfinite(a) and np.isfinite(b)) or abs(a - b) < 10:
        return P, False
    # Square (0, 0) is black; the opposite corner square is white when cols + rows is odd.
    return (P if a < b else P[::-1].copy()), True


def _find_checkerboard(gray, cols: int, rows: int):
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    ok, c = cv2.findChessboardCornersSB(gray, (cols, rows), flags=flags)
    if ok:
        return c.reshape(-1, 2).astype(float)
    ok, c = cv2.findChessboardCorners(gray, (cols, rows),
                                      flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    P = c.reshape(-1, 2).astype(float)
    G = P.reshape(rows, cols, 2)
    d = np.full((rows, cols), np.inf)
    dx = np.linalg.norm(np.diff(G, axis=1), axis=2)
    dy = np.linalg.norm(np.diff(G, axis=0), axis=2)
    d[:, :-1] = np.minimum(d[:, :-1], dx)
    d[:, 1:] = np.minimum(d[:, 1:], dx)
    d[:-1, :] = np.minimum(d[:-1, :], dy)
    d[1:, :] = np.minimum(d[1:, :], dy)
    hw = np.clip(np.floor(0.35 * d.ravel()), 2, 11).astype(int)
    return refine(gray, P, hw)


def detect_checkerboard_faces(gray, faces, dist, det: ImageDetection, original=None):
    """Corners of the checkerboard faces: lists, one entry per face found, of target corner ids
    (k,), pixels (k, 2) and face labels (k,); notes on the ordering go to det.notes.

    `gray` has the outside of the mask painted over; `original` (the unpainted image) is
    searched too when the board is not found in `gray` (the painted rim can change OpenCV's
    normalisation); corners outside the mask are dropped either way."""
    work = gray.copy()
    work2 = original.copy() if original is not None and original is not gray else None
    ids_all, px_all, lab_all = [], [], []
    fill = np.uint8(np.median(gray))
    sizes = [f.corner_grid for f in faces]
    for f in sorted(faces, key=lambda f: -f.corner_grid[0] * f.corner_grid[1]):
        cols, rows = f.corner_grid
        P = _find_checkerboard(work, cols, rows)
        if P is None and work2 is not None:
            P = _find_checkerboard(work2, cols, rows)
        if P is None:
            continue
        if sizes.count((cols, rows)) > 1:
            det.notes.append(f"{f.label}: faces of the same size {cols}x{rows} cannot be told apart")
        P, resolved = _orient_checkerboard(gray, P, cols, rows)
        if not resolved:
            det.notes.append(f"{f.label}: ambiguous 180 (ordering as OpenCV gives)")
        hull = cv2.convexHull(P.astype(np.float32)).astype(np.int32)
        G = P.reshape(rows, cols, 2)
        pad = int(np.ceil(np.median(np.linalg.norm(np.diff(G, axis=1), axis=2)) * 1.5))
        m = np.zeros_like(work)
        cv2.fillConvexPoly(m, hull, 255)
        m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pad + 1,) * 2))
        work[m > 0] = fill
        if work2 is not None:
            work2[m > 0] = fill
        G = P.reshape(rows, cols, 2)
        keep = window_inside(P, np.full(len(P), 2), dist)
        ids_all.append(f.corner_ids[keep])
        px_all.append(P[keep])
        lab_all.append(np.full(int(keep.sum()), f.label, dtype=object))
    return ids_all, px_all, lab_all

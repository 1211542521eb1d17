"""Sub-pixel refinement of chessboard corners and the local checks a corner candidate passes.

A candidate corner (a predicted pixel) is refined by cv2.cornerSubPix with a half window that
stays inside the white border between the corner and the nearest marker edge (markers sit close
to the corners of a ChArUco board, and an edge inside the window pulls the corner). The callers
accept a refined corner when
  * the border is at least MIN_BORDER_PX pixels in the image,
  * a second refinement (another window, from a start 0.7 px away) agrees to STABILITY_PX (an
    edge or a mask rim inside the window moves the corner by different amounts for different
    windows; a clean saddle does not move),
  * the four squares around it have the board's colours (saddle_ok, with the expected colours
    from quadrant_colours),
  * its window lies inside the mask (calib.detect.masks.window_inside).

Pixels are (u, v) arrays (n, 2), (0, 0) the centre of the top-left pixel (OpenCV's convention).

DIAGNOSTICS: None, or a list to which the ChArUco detection appends one dict of per-candidate
arrays per refinement stage (for inspecting why corners are rejected); set it with
`calib.detect.corners.DIAGNOSTICS = []`.
"""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["MIN_BORDER_PX", "STABILITY_PX", "DIAGNOSTICS", "refine", "bilinear", "saddle_ok", "quadrant_colours"]

MIN_BORDER_PX = 2.5  # ChArUco: pixels between a corner and the nearest marker edge, at least
STABILITY_PX = 0.25  # ChArUco: refinements with two window sizes must agree to this (pixels)
DIAGNOSTICS: list | None = None


def refine(gray, pts: np.ndarray, half_windows: np.ndarray) -> np.ndarray:
    """Refined pixels (n, 2) of the starts pts (n, 2) by cv2.cornerSubPix, half window
    half_windows (n,) pixels each (one call per window size). Points whose window does not lie
    inside the image (or that are not finite) come back NaN, so the callers' agreement checks
    reject them."""
    out = np.full(pts.shape, np.nan, dtype=np.float32)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 60, 0.002)
    h, w_img = gray.shape[:2]
    for w in np.unique(half_windows):
        sel = np.flatnonzero(half_windows == w)
        p = pts[sel]
        inside = (np.isfinite(p).all(axis=1) & (p[:, 0] >= w + 1) & (p[:, 0] <= w_img - w - 2)
                  & (p[:, 1] >= w + 1) & (p[:, 1] <= h - w - 2))
        sel, p = sel[inside], p[inside]
        if len(sel) == 0:
            continue
        c = p.astype(np.float32).reshape(-1, 1, 2).copy()
        cv2.cornerSubPix(gray, c, (int(w), int(w)), (-1, -1), crit)
        out[sel] = c.reshape(-1, 2)
    return out.astype(float)


def bilinear(gray, pts: np.ndarray) -> np.ndarray:
    """Bilinear samples at pts (..., 2); NaN points (unrefined corners) sample the top-left pixel
    and are rejected by the callers' own finiteness checks."""
    h, w = gray.shape
    pts = np.nan_to_num(pts, nan=0.0)
    x = np.clip(pts[..., 0], 0, w - 1.001)
    y = np.clip(pts[..., 1], 0, h - 1.001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    g = gray.astype(float)
    return ((1 - fx) * (1 - fy) * g[y0, x0] + fx * (1 - fy) * g[y0, x0 + 1]
            + (1 - fx) * fy * g[y0 + 1, x0] + fx * fy * g[y0 + 1, x0 + 1])


def saddle_ok(gray, pts: np.ndarray, axes: np.ndarray, white: np.ndarray, min_contrast: float = 12.0):
    """The four squares around each corner have the board's colours: samples at 0.6 of the white
    border along both board axes (axes (n, 2, 2): image offsets of +border along x and y) are
    bright where the board is white and dark where it is black (white (n, 4) as
    quadrant_colours gives), by min_contrast grey levels. Returns (n,) bool."""
    if len(pts) == 0:
        return np.zeros(0, bool)
    signs = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1]], float)
    off = 0.6 * (signs[None, :, 0:1] * axes[:, None, 0, :] + signs[None, :, 1:2] * axes[:, None, 1, :])
    v = bilinear(gray, pts[:, None, :] + off)
    big = np.where(white, v, np.inf).min(axis=1)
    small = np.where(white, -np.inf, v).max(axis=1)
    return (big - small > min_contrast) & np.isfinite(pts).all(axis=1)


def quadrant_colours(face) -> np.ndarray:
    """(n, 4) bool: True where the square at (-x -y, +x -y, -x +y, +x +y) of each inner corner
    (board axes) is white near the corner (checked on the face's own pattern image)."""
    pps = 20
    pat = face.pattern_image(pps)
    nc, nr = face.corner_grid
    out = np.zeros((nc * nr, 4), bool)
    for k in range(nc * nr):
        i, j = k % nc, k // nc
        x, y = (i + 1) * pps, (j + 1) * pps
        out[k] = [pat[y - 2, x - 2] > 127, pat[y - 2, x + 1] > 127, pat[y + 1, x - 2] > 127, pat[y + 1, x + 1] > 127]
    return out

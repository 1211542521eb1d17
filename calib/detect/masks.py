"""The usable region of omnidirectional images (the mirror mask) and its use in the detection.

estimate_mirror_mask(images) finds the mask of a catadioptric camera from its images. On the
per-pixel maximum over the images the image corners must be dark (else there is no mask:
perspective or full-frame fisheye images). The bright region (threshold a quarter of the way
from the corners' grey level to the centre's) gives the rim: the circle through the points of
its convex hull (dark things touching the rim dent the contour, not its hull), fitted by robust
least squares without the points on the image border. The central blind spot (the camera's own
reflection) is the set of rings around the centre that are dark all round (dark target squares
cover only part of a ring).

mask_from_arg turns the `mask` argument of the detection into a mask: None or "auto" estimates
it, False or "none" means no mask, an (H, W) array or an image file is usable where nonzero, a
tuple (cx, cy, radius) in pixels is a disc. apply_mask paints the outside with the median grey of
the inside (so the rim makes no corners) and returns the distance to the outside, which
window_inside uses to drop corners whose refinement window reaches outside the mask.

Masks are uint8 (H, W), 255 = usable; circles (cx, cy, radius) in pixels, (0, 0) the centre of
the top-left pixel.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from calib.errors import InputError

__all__ = ["estimate_mirror_mask", "mask_from_arg", "apply_mask", "window_inside"]


def estimate_mirror_mask(images) -> tuple[np.ndarray | None, tuple | None]:
    """(mask uint8 (H, W) or None, (cx, cy, r) or None) from one gray image or a list of them.

    None when the bright region is not a disc inside the frame (perspective or full-frame
    fisheye images)."""
    imgs = [images] if isinstance(images, np.ndarray) else list(images)
    mx = imgs[0].copy()
    for im in imgs[1:]:
        np.maximum(mx, im, out=mx)
    h, w = mx.shape
    blur = cv2.GaussianBlur(mx, (0, 0), 1.5)
    k = max(4, min(h, w) // 20)
    outside = float(np.median(np.concatenate([blur[:k, :k].ravel(), blur[:k, -k:].ravel(),
                                              blur[-k:, :k].ravel(), blur[-k:, -k:].ravel()])))
    inside = float(np.median(blur[h // 4:3 * h // 4, w // 4:3 * w // 4]))
    # A dark outside must exist: the image corners, well below the inside.
    if outside > 60 or inside - outside < 40:
        return None, None
    th = np.where(blur > outside + 0.25 * (inside - outside), 255, 0).astype(np.uint8)
    contours, _ = cv2.findContours(th, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None, None
    c = max(contours, key=cv2.contourArea)
    hull = cv2.convexHull(c)
    (cx, cy), r = cv2.minEnclosingCircle(hull)
    if r < 0.1 * min(h, w) or cv2.contourArea(hull) < 0.6 * np.pi * r * r or cv2.contourArea(hull) > 0.97 * h * w:
        return None, None
    # The rim: a circle through the hull's points (dark things touching the rim only dent the
    # contour, not its hull), leaving out points on the image border; robust least squares.
    pts = cv2.convexHull(c, returnPoints=True)[:, 0, :].astype(float)
    P = pts[(pts[:, 0] > 1) & (pts[:, 0] < w - 2) & (pts[:, 1] > 1) & (pts[:, 1] < h - 2)]
    if len(P) >= 8:
        keep = np.ones(len(P), bool)
        for _ in range(5):
            A = np.c_[2 * P[keep], np.ones(keep.sum())]
            sol, *_ = np.linalg.lstsq(A, (P[keep] ** 2).sum(1), rcond=None)
            cx2, cy2 = sol[0], sol[1]
            r2 = np.sqrt(max(sol[2] + cx2 ** 2 + cy2 ** 2, 0.0))
            res = np.abs(np.hypot(P[:, 0] - cx2, P[:, 1] - cy2) - r2)
            new = res < max(1.5, 3 * np.median(res))
            if new.sum() < 8 or np.array_equal(new, keep):
                break
            keep = new
        if np.median(res[keep]) < 0.02 * r2:
            cx, cy, r = cx2, cy2, r2
    mask = np.zeros((h, w), np.uint8)
    cv2.circle(mask, (int(round(cx)), int(round(cy))), int(round(r)), 255, -1)
    # The central blind spot (the camera's own reflection): the rings around the centre that
    # are dark all round (dark target squares cover only part of a ring).
    yy, xx = np.mgrid[0:h, 0:w]
    rr = np.hypot(xx - cx, yy - cy).astype(int).ravel()
    near = rr < int(0.5 * r)
    n_all = np.bincount(rr[near], minlength=int(0.5 * r))
    n_dark = np.bincount(rr[near], weights=(th.ravel()[near] == 0).astype(float), minlength=int(0.5 * r))
    with np.errstate(all="ignore"):
        frac = n_dark / n_all
    not_dark = np.flatnonzero(~(frac > 0.9))
    r_blind = int(not_dark[0]) if len(not_dark) else 0
    if r_blind > 3:
        cv2.circle(mask, (int(round(cx)), int(round(cy))), r_blind + 2, 0, -1)
    return mask, (float(cx), float(cy), float(r))


def mask_from_arg(mask, shape, gray_images):
    """(mask uint8 (H, W) or None, circle (cx, cy, r) or None, description) for images of
    shape (H, W); gray_images are what "auto" estimates the mask from. InputError for a mask
    file that cannot be read or a mask of another size."""
    h, w = shape
    if mask is False or (isinstance(mask, str) and mask == "none"):
        return None, None, "none"
    if mask is None or (isinstance(mask, str) and mask == "auto"):
        m, circ = estimate_mirror_mask(gray_images)
        if m is None:
            return None, None, "auto (no mirror rim found)"
        return m, circ, f"auto (circle at {circ[0]:.1f}, {circ[1]:.1f}, radius {circ[2]:.1f} px)"
    if isinstance(mask, tuple) and len(mask) == 3:
        cx, cy, r = (float(v) for v in mask)
        m = np.zeros((h, w), np.uint8)
        cv2.circle(m, (int(round(cx)), int(round(cy))), int(round(r)), 255, -1)
        return m, (cx, cy, r), f"circle at {cx:.1f}, {cy:.1f}, radius {r:.1f} px"
    if isinstance(mask, (str, Path)):
        arr = cv2.imread(str(mask), cv2.IMREAD_GRAYSCALE)
        if arr is None:
            raise InputError(f"cannot read mask image {mask}")
        mask, desc = arr, f"file {mask}"
    else:
        desc = "given"
    arr = np.asarray(mask)
    if arr.shape != (h, w):
        raise InputError(f"mask is {arr.shape[1]} x {arr.shape[0]} but the images are {w} x {h}")
    return np.where(arr != 0, 255, 0).astype(np.uint8), None, desc


def apply_mask(gray: np.ndarray, mask: np.ndarray | None):
    """(image with the outside painted the inside's median grey, distance in pixels to the
    outside (H, W) float32 or None without a mask)."""
    if mask is None:
        return gray, None
    inside = mask > 0
    fill = np.uint8(np.median(gray[inside])) if inside.any() else np.uint8(128)
    out = gray.copy()
    out[~inside] = fill
    dist = cv2.distanceTransform(np.where(inside, 255, 0).astype(np.uint8), cv2.DIST_L2, 3)
    return out, dist


def window_inside(px: np.ndarray, half_windows: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """(n,) bool: the corners px (n, 2) that are finite and whose refinement window (half
    widths half_windows (n,), plus 2 px) lies inside the mask (dist from apply_mask)."""
    finite = np.isfinite(px).all(axis=1)
    if dist is None:
        return finite
    h, w = dist.shape
    u = np.rint(np.where(finite, px[:, 0], -1)).astype(int)
    v = np.rint(np.where(finite, px[:, 1], -1)).astype(int)
    ok = finite & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    ok[ok] = dist[v[ok], u[ok]] > np.sqrt(2) * (np.asarray(half_windows)[ok] + 2)
    return ok

"""Where the scene is visible in the images of one camera: the mirror disc or image circle
(calib.detect's estimate_mirror_mask), or the rim of a moving catadioptric camera from the
per-pixel deviation over the images."""
from __future__ import annotations

import cv2
import numpy as np

__all__ = ["mask_from_motion", "scene_mask"]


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
    from calib.detect import estimate_mirror_mask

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

"""Growing a face's grid of accepted chessboard corners.

The corners of a face that no marker predicted well (rejected ones, or those without a detected
marker next to them) are predicted by the homography of accepted neighbouring corners within one
square (two where fewer than five are that close): refined corners predict a neighbour far
better than a marker's four corners do. Each prediction is refined and checked as in
calib.detect.corners; the corners accepted in one round are neighbours in the next.
"""
from __future__ import annotations

import cv2
import numpy as np

from calib.detect import corners
from calib.detect.corners import MIN_BORDER_PX, STABILITY_PX, refine, saddle_ok
from calib.detect.masks import window_inside

__all__ = ["grow_grid"]


def grow_grid(gray, inner: np.ndarray, border: float, square: float, acc: dict, dist, quad, rounds: int = 3):
    """Add the face's missing corners to `acc` (inner-corner index -> pixel (2,), changed in
    place), up to `rounds` rounds: predicted by the homography of accepted neighbours, refined
    and checked as the marker predictions are. inner (n, 2): the face's inner corners in the face
    frame (metres); border: the white border between corner and marker (metres); square: the
    square side (metres); dist: distance to the mask's outside or None; quad (n, 4): the expected
    colours (calib.detect.corners.quadrant_colours)."""
    h, w = gray.shape
    for _ in range(rounds):
        cand = [j for j in range(len(inner)) if j not in acc]
        if len(acc) < 4 or not cand:
            return
        A_j = np.array(sorted(acc))
        A_obj = inner[A_j]
        A_px = np.array([acc[j] for j in A_j])
        P, J, B, AX = [], [], [], []
        for j in cand:
            d = np.max(np.abs(A_obj - inner[j]), axis=1)
            near = np.flatnonzero(d <= 1.01 * square)
            if len(near) < 5:
                near = np.flatnonzero(d <= 2.01 * square)
            if len(near) < 4 or np.linalg.eigvalsh(np.cov(A_obj[near].T))[0] < 0.05 * square ** 2:
                continue  # too few or collinear neighbours
            H, _ = cv2.findHomography(A_obj[near].astype(np.float32), A_px[near].astype(np.float32), 0)
            if H is None:
                continue
            q = inner[j]
            pp = np.array([q, q + [border, 0], q + [0, border], q - [border, 0], q - [0, border]])
            im = cv2.perspectiveTransform(pp.reshape(-1, 1, 2), H).reshape(-1, 2)
            if not (np.all(np.isfinite(im)) and 10 <= im[0, 0] < w - 10 and 10 <= im[0, 1] < h - 10):
                continue
            P.append(im[0])
            AX.append(np.array([im[1] - im[0], im[2] - im[0]]))
            J.append(j)
            B.append(np.min(np.linalg.norm(im[1:] - im[0], axis=1)))
        if not P:
            return
        P, J, B, AX = np.array(P), np.array(J), np.array(B), np.array(AX)
        ok = (B >= MIN_BORDER_PX) & window_inside(P, np.clip(np.floor(0.8 * B), 2, 12), dist)
        P, J, B, AX = P[ok], J[ok], B[ok], AX[ok]
        if not len(P):
            return
        hw = np.clip(np.floor(0.8 * B), 2, 12).astype(int)
        R = refine(gray, P, hw)
        R2 = refine(gray, P + [0.6, -0.4], np.where(hw > 2, hw - 1, 3))
        good = ((np.linalg.norm(R - R2, axis=1) < STABILITY_PX)
                & (np.linalg.norm(R - P, axis=1) < np.maximum(1.0, 0.3 * B)) & window_inside(R, hw, dist)
                & saddle_ok(gray, R, AX, quad[J]))
        if corners.DIAGNOSTICS is not None:
            corners.DIAGNOSTICS.append(dict(grow=True, j=J, P=P, R=R, R2=R2, b=B, good=good.copy()))
        if not good.any():
            return
        for k in np.flatnonzero(good):
            acc[int(J[k])] = R[k]

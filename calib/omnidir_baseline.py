"""cv2.omnidir.calibrate on the same correspondences, the baseline the scripts compare with.

cv2.omnidir assumes planar boards (it ignores Z), so every target face of every image is passed as
one planar view, with the face's points expressed in a 2D frame of that face. The faces of one
image then get separate poses, which is what a user of cv2.omnidir would have to do.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib.camera.sphere import SphereCamera
from calib.io.correspondences import Correspondences


@dataclass(frozen=True)
class OmnidirResult:
    success: bool
    camera: SphereCamera | None
    rms_px: float
    message: str = ""


def _face_frame(points: np.ndarray) -> np.ndarray:
    """2D coordinates (N, 3 with Z = 0) of coplanar points in a frame of their plane."""
    c = points.mean(axis=0)
    _, _, Vt = np.linalg.svd(points - c)
    return np.c_[(points - c) @ Vt[:2].T, np.zeros(len(points))]


def planar_views(corr: Correspondences, min_points: int = 6):
    """(object points, image points) per (image, plane) group, as float64 (1, N, 3) / (1, N, 2)."""
    obj, img = [], []
    for name, idx in corr.by_image().items():
        planes = corr.plane[idx]
        for label in dict.fromkeys(planes):
            sel = idx[planes == label]
            if len(sel) >= min_points:
                obj.append(_face_frame(corr.points[sel]).reshape(1, -1, 3))
                img.append(corr.pixels[sel].reshape(1, -1, 2).astype(np.float64))
    return obj, img


def calibrate_omnidir(corr: Correspondences, width: int, height: int, distortion: bool = False,
                      views=None) -> OmnidirResult:
    """Run cv2.omnidir.calibrate (skew fixed at 0; distortion fixed at 0 unless `distortion`)."""
    obj, img = views if views is not None else planar_views(corr)
    flags = cv2.omnidir.CALIB_FIX_SKEW
    if not distortion:
        flags |= cv2.omnidir.CALIB_FIX_K1 | cv2.omnidir.CALIB_FIX_K2 | cv2.omnidir.CALIB_FIX_P1 | cv2.omnidir.CALIB_FIX_P2
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-8)
    try:
        rms, K, xi, D, _, _, idx = cv2.omnidir.calibrate(obj, img, (width, height), None, None, None, flags, criteria)
    except cv2.error as e:
        return OmnidirResult(False, None, np.inf, str(e).strip().splitlines()[-1])
    xi = float(np.ravel(xi)[0])
    D = np.ravel(D)
    if not np.all(np.isfinite(K)) or not np.isfinite(xi) or K[0, 0] <= 0 or xi <= -1:
        return OmnidirResult(False, None, float(rms), "non-finite or invalid result")
    cam = SphereCamera(width=width, height=height, xi=xi, fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]),
                       cy=float(K[1, 2]), skew=float(K[0, 1]), k1=float(D[0]), k2=float(D[1]), p1=float(D[2]),
                       p2=float(D[3]))
    used = 0 if idx is None else int(np.size(idx))
    return OmnidirResult(True, cam, float(rms), f"{used} of {len(obj)} planar views used")

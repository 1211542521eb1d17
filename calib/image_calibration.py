"""Calibration from images: detect the target, calibrate, reject outlying corners, recalibrate.

`run(options, images, target, mask=None, progress=None) -> ImageCalibration`

- Images where nothing is detected, that cannot be read, or with fewer than the calibration's
  minimum number of corners are left out and named with the reason.
- After each calibration, corners whose reprojection error exceeds
  max(options.min_outlier_px, options.outlier_sigmas * sigma), sigma a robust per-axis scale of
  the errors (median / 1.1774 plus 1.4826 MAD), are removed and
  the calibration repeated (at most options.outlier_rounds times); each removed corner is reported
  with its image, corner id and error.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from calib import calibrate as C
from calib.io.correspondences import Correspondences
from calib.errors import InputError
from calib.dlt.lifted_dlt import MIN_POINTS

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class ImageCalibrationOptions:
    calibration: C.CalibrationOptions | None = None  # width/height are taken from the images
    distortion: C.Distortion = C.Distortion.NONE
    tilt: bool = False
    outlier_sigmas: float = 5.0
    min_outlier_px: float = 2.0
    outlier_rounds: int = 3


@dataclass(frozen=True)
class RejectedCorner:
    image: str
    corner_id: int
    error_px: float


@dataclass(frozen=True)
class ImageCalibration:
    result: C.CalibrationResult
    correspondences: Correspondences  # the ones used in the end
    corner_ids: np.ndarray  # (N,) of those correspondences
    detection: object  # calib.detect.DetectionReport
    unusable: dict[str, str] = field(default_factory=dict)
    rejected: list[RejectedCorner] = field(default_factory=list)


def _subset(corr: Correspondences, keep: np.ndarray) -> Correspondences:
    return Correspondences(corr.image[keep], corr.plane[keep], corr.points[keep], corr.pixels[keep])


def run(options: ImageCalibrationOptions, images, target, mask=None,
        progress: Callable[[str, int, int], None] | None = None) -> ImageCalibration:
    from calib.detect import detect_images

    def det_progress(i, n, name):
        if progress:
            progress("detect", i + 1, n)

    corr, report = detect_images(images, target, mask=mask, progress=det_progress)
    unusable = {d.name: d.status + (f" ({d.message})" if d.message else "") for d in report.images if d.status != "ok"}
    ids = np.concatenate([d.ids for d in report.images if d.status == "ok"] or [np.zeros(0, int)])
    if len(ids) != len(corr):  # the correspondences follow the order of the usable detections
        raise RuntimeError("detection report and correspondences disagree")
    counts = {k: len(v) for k, v in corr.by_image().items()}
    for name, n in counts.items():
        if n < MIN_POINTS:
            unusable[name] = f"only {n} corners detected (at least {MIN_POINTS} needed)"
    keep = np.array([counts[str(i)] >= MIN_POINTS for i in corr.image], dtype=bool)
    corr, ids = _subset(corr, keep), ids[keep]
    if len(corr) == 0:
        raise InputError("no image has enough detected corners to calibrate"
                         + (f" ({'; '.join(f'{k}: {v}' for k, v in list(unusable.items())[:3])})" if unusable else ""))
    h, w = _image_size(report)
    copts = options.calibration or C.CalibrationOptions(width=w, height=h, distortion=options.distortion,
                                                        tilt=options.tilt)
    rejected: list[RejectedCorner] = []
    round_opts = replace(copts, suggest_fixes=False)  # suggestions once, on the final corners
    for round_ in range(options.outlier_rounds + 1):
        result = C.run(round_opts, corr, progress=None if progress is None else (lambda i, c: progress("refine", i, 0)))
        err = np.zeros(len(corr))
        for name, idx in corr.by_image().items():
            im = result.images[name]
            px, _ = result.camera.project_world(corr.points[idx], im.R_cam_from_world, im.t_cam_from_world)
            err[idx] = np.linalg.norm(px - corr.pixels[idx], axis=1)
        # robust per-axis scale: the median of a 2D Gaussian's norm is 1.1774 sigma; the MAD term
        # keeps the limit loose when the errors are not Gaussian (e.g. a few bad images)
        sigma = 1.4826 * np.median(np.abs(err - np.median(err))) + np.median(err) / 1.1774
        limit = max(options.min_outlier_px, options.outlier_sigmas * sigma)
        bad = err > limit
        if round_ == options.outlier_rounds or not bad.any():
            break
        rejected += [RejectedCorner(str(corr.image[k]), int(ids[k]), float(err[k])) for k in np.flatnonzero(bad)]
        log.info("rejecting %d corners above %.2f px", int(bad.sum()), limit)
        keep = ~bad
        counts = {}
        for name in corr.image[keep]:
            counts[str(name)] = counts.get(str(name), 0) + 1
        for name in set(corr.image.astype(str)) - {k for k, n in counts.items() if n >= MIN_POINTS}:
            unusable[name] = "too few corners left after outlier rejection"
        keep &= np.array([counts.get(str(i), 0) >= MIN_POINTS for i in corr.image], dtype=bool)
        corr, ids = _subset(corr, keep), ids[keep]
    if copts.suggest_fixes:
        result = C.suggest_fixes(copts, corr, result)
    return ImageCalibration(result, corr, ids, report, unusable, rejected)


def _image_size(report) -> tuple[int, int]:
    import cv2

    for d in report.images:
        if d.status == "ok" and d.path:
            img = cv2.imread(d.path, cv2.IMREAD_UNCHANGED)
            if img is not None:
                return img.shape[:2]
    raise InputError("cannot determine the image size")

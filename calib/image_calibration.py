"""Calibration from images: detect the target, calibrate, reject outlying corners, recalibrate.

`run(options, images, target, mask=None, progress=None) -> ImageCalibration`

- Images where nothing is detected, that cannot be read, or with fewer than the calibration's
  minimum number of corners are left out and named with the reason.
- After each calibration, corners whose reprojection error exceeds
  max(options.min_outlier_px, options.outlier_sigmas * sigma), sigma a robust per-axis scale of
  the errors (median / 1.1774 plus 1.4826 MAD), are removed and
  the calibration repeated (at most options.outlier_rounds times); each removed corner is reported
  with its image, corner id and error.

The 180-degree ambiguity of symmetric checkerboards: when the inner corners per row plus per column
are even (8 x 6, 11 x 7), the board is unchanged by a half turn about its normal and OpenCV's
corner ordering may start from either end. A single camera's calibration does not see it (the
view's pose absorbs the turn: the turned labelling reprojects exactly as well), but views that
share the board do: `board_turn` gives the turn (ids k -> N - 1 - k, X -> R X + g in the target
frame), `consistent_turns` chooses per view the labelling that makes a relative rotation agree
with the consensus over all views (e.g. the rig rotation of a stereo pair), `stereo_turns` does it
for two calibrations of the same board images and `turn_views` relabels the chosen views of a
calibration (ids, 3D points and poses consistently).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from calib import calibrate as C
from calib.camera.so3 import project_to_rotation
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


@dataclass(frozen=True)
class BoardTurn:
    """The half turn of a symmetric board: the physical corner of id k is labelled perm[k] by the
    turned ordering, and X_perm[k] = R X_k + g (target frame, metres)."""
    perm: np.ndarray  # (N,) over the board's corner ids (position in target.ids)
    R: np.ndarray  # (3, 3)
    g: np.ndarray  # (3,)
    ids: np.ndarray  # the board's corner ids (target.ids)


def board_turn(target) -> BoardTurn | None:
    """The half turn of a one-face checkerboard whose inner corners per row plus per column are
    even; None for every other target (no ambiguity)."""
    if len(target.faces) != 1 or target.faces[0].kind != "checkerboard":
        return None
    cols, rows = target.faces[0].corner_grid
    if (cols + rows) % 2:
        return None
    X = target.points
    n = len(X)
    perm = np.arange(n)[::-1].copy()  # row-major grid: (c, r) -> (cols-1-c, rows-1-r)
    c = X.mean(axis=0)
    normal = np.linalg.svd(X - c)[2][2]
    R = 2.0 * np.outer(normal, normal) - np.eye(3)  # half turn about the normal
    g = c - R @ c
    if not np.allclose(X[perm], X @ R.T + g, atol=1e-9 * max(1.0, float(np.abs(X).max()))):
        return None
    return BoardTurn(perm, R, g, np.asarray(target.ids))


def _rotation_mean(Rs: np.ndarray) -> np.ndarray:
    """Chordal mean of rotations (n, 3, 3): the rotation nearest to their sum."""
    return project_to_rotation(Rs.sum(axis=0))


def _angle_deg(R: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))


def consistent_turns(candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per view, which of two candidate rotations (n, 2, 3, 3) (as labelled, turned) agrees with
    the others: starting from the first view's first candidate, each view takes the candidate
    nearest to the consensus, the consensus being the chordal mean of the chosen ones, until the
    choice is stable. Returns (turned (n,) bool, consensus (3, 3), angle of each chosen candidate
    to the consensus (n,) deg)."""
    C = np.asarray(candidates, float)
    ref, turned = C[0, 0], None
    for _ in range(10):
        d = _angle_deg(np.einsum("ji,nkjl->nkil", ref, C))  # (n, 2): angle of ref^T C
        new = d[:, 1] < d[:, 0]
        if turned is not None and np.array_equal(new, turned):
            break
        turned = new
        ref = _rotation_mean(C[np.arange(len(C)), turned.astype(int)])
    chosen = C[np.arange(len(C)), turned.astype(int)]
    return turned, ref, _angle_deg(np.einsum("ji,njl->nil", ref, chosen))


def stereo_turns(left: "ImageCalibration", right: "ImageCalibration", turn: BoardTurn) -> dict[str, bool]:
    """For the images whose board both calibrations saw (same image names), whether the right
    labelling is turned relative to the left one, by consistency of the rig rotation
    R_right R_left^T over all pairs (consistent_turns). A turned right labelling has the pose
    R' = R R_turn (turn_views), so the candidates are R'_right R_turn^f R_left^T."""
    names = [n for n in left.result.images if n in right.result.images]
    if not names:
        return {}
    cand = []
    for n in names:
        Rl = left.result.images[n].R_cam_from_world
        Rr = right.result.images[n].R_cam_from_world
        cand.append([Rr @ Rl.T, Rr @ turn.R @ Rl.T])
    turned, _, _ = consistent_turns(np.array(cand))
    return dict(zip(names, turned.tolist()))


def turn_views(ic: "ImageCalibration", names, turn: BoardTurn) -> "ImageCalibration":
    """The calibration with the views `names` relabelled by the half turn: corner ids k ->
    perm[k], their 3D points X -> R X + g, and their poses (R_c, t_c) -> (R_c R, t_c - R_c R g),
    so that every projection is unchanged."""
    from calib.io.correspondences import Correspondences

    names = set(names)
    pos = {int(i): k for k, i in enumerate(turn.ids)}
    ids = ic.corner_ids.copy()
    pts = ic.correspondences.points.copy()
    sel = np.isin(ic.correspondences.image.astype(str), list(names))
    ids[sel] = turn.ids[turn.perm[[pos[int(i)] for i in ids[sel]]]]
    pts[sel] = pts[sel] @ turn.R.T + turn.g
    images = dict(ic.result.images)
    for n in names & set(images):
        im = images[n]
        Rc = im.R_cam_from_world @ turn.R
        images[n] = replace(im, R_cam_from_world=Rc, t_cam_from_world=im.t_cam_from_world - Rc @ turn.g)
    c = ic.correspondences
    corr = Correspondences(c.image, c.plane, pts, c.pixels)
    return replace(ic, result=replace(ic.result, images=images), correspondences=corr, corner_ids=ids)


def _image_size(report) -> tuple[int, int]:
    import cv2

    for d in report.images:
        if d.status == "ok" and d.path:
            img = cv2.imread(d.path, cv2.IMREAD_UNCHANGED)
            if img is not None:
                return img.shape[:2]
    raise InputError("cannot determine the image size")

"""Corner detection of calibration targets (calib.targets) on omnidirectional images.

detect_image finds the corners of a target in one image, detect_images in a folder of images
(or a list of paths) and returns them as Correspondences with a DetectionReport. Each face of
the target is searched by its kind: ChArUco faces by calib.detect.charuco, checkerboard faces by
calib.detect.checkerboard. Before that, the outside of the mirror mask (calib.detect.masks) is
painted with the median grey of the inside, and corners whose refinement window does not lie
inside the mask are dropped.

The `mask` argument: None or "auto" (default) estimates the mask from the images
(estimate_mirror_mask; no mask when the images have no dark outside), False or "none" means no
mask, an (H, W) array or an image file is usable where nonzero, a tuple (cx, cy, radius) in
pixels is a disc.

Image ids in the Correspondences are the file names (without folders); a folder is read in
natural order (calib.io.images.list_images: frame2 before frame10). Pixels (u, v), (0, 0) the
centre of the top-left pixel; target points in metres in the target frame.
"""
from __future__ import annotations

from typing import Callable

import cv2
import numpy as np

from calib.detect.charuco import detect_charuco_faces
from calib.detect.checkerboard import detect_checkerboard_faces
from calib.detect.masks import apply_mask, mask_from_arg
from calib.detect.report import DetectionReport, ImageDetection
from calib.errors import InputError
from calib.io.correspondences import Correspondences
from calib.io.images import list_images, read_image
from calib.targets import Target, load_target

__all__ = ["detect_image", "detect_images"]


def detect_image(gray: np.ndarray, target: Target | str, mask=None, name: str = "image") -> ImageDetection:
    """Detect the target's corners in one image (gray (H, W) or BGR (H, W, 3), 8-bit or
    clipped to it); `mask` as in the module docstring, estimated from this image alone for
    "auto"."""
    target = load_target(target) if not isinstance(target, Target) else target
    if gray.ndim == 3:
        gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
    if gray.dtype != np.uint8:
        gray = np.clip(gray, 0, 255).astype(np.uint8)
    m, circ, _ = mask_from_arg(mask, gray.shape, [gray])
    return _detect(gray, target, m, circ, name, "")


def _detect(gray, target: Target, mask, circle, name, path) -> ImageDetection:
    det = ImageDetection(name=name, path=path, mask_circle=circle)
    work, dist = apply_mask(gray, mask)
    ch = [f for f in target.faces if f.kind == "charuco"]
    cb = [f for f in target.faces if f.kind == "checkerboard"]
    parts = ([], [], [])
    if ch:
        for a, b in zip(parts, detect_charuco_faces(work, ch, dist, det)):
            a += b
    if cb:
        for a, b in zip(parts, detect_checkerboard_faces(work, cb, dist, det, original=gray)):
            a += b
    if parts[0] and sum(len(x) for x in parts[0]):
        det.ids = np.concatenate(parts[0]).astype(int)
        det.pixels = np.vstack(parts[1])
        det.labels = np.concatenate(parts[2])
        det.points, _ = target.lookup(det.ids)
    else:
        det.status = "nothing detected"
        n_m = len(det.marker_ids)
        det.message = (f"{n_m} ArUco markers but no corners" if n_m else
                       "no markers or boards of the target found")
    return det


def detect_images(folder_or_paths, target: Target | str | None = None, mask=None,
                  progress: Callable[[int, int, str], None] | None = None) -> tuple[Correspondences, DetectionReport]:
    """Detect the target (default: calib.targets' default target) in a folder of images (read
    in natural order, calib.io.images.list_images) or a list of paths (in the given order).

    Returns the correspondences (image id = file name; plane = face label; target points; pixels)
    and a DetectionReport. Unreadable images and images without detections are reported and
    skipped; InputError for an empty folder, a missing path, duplicate file names, images of
    different sizes or when no image can be read. The correspondences may be empty (nothing
    detected anywhere): check len() or report.n_usable. progress(i, n, name) is called before
    each image."""
    target = load_target(target if target is not None else None) if not isinstance(target, Target) else target
    files = list_images(folder_or_paths)
    names = [q.name for q in files]
    for n_ in names:
        if names.count(n_) > 1:
            raise InputError(f"two images named {n_}: image ids are file names and must be unique")
    grays: list[np.ndarray | None] = []
    size = None
    first = None
    for q in files:
        try:
            g = read_image(q, gray=True)
        except InputError:
            g = None  # reported below, as unusable
        if g is not None:
            if size is None:
                size, first = g.shape, q.name
            elif g.shape != size:
                raise InputError(f"image {q.name} is {g.shape[1]} x {g.shape[0]} but {first} is "
                                 f"{size[1]} x {size[0]}: all images must have one size")
        grays.append(g)
    readable = [g for g in grays if g is not None]
    if not readable:
        raise InputError(f"none of the {len(files)} images can be read (first: {files[0]})")
    m, circ, desc = mask_from_arg(mask, size, readable)
    dets = []
    for i, (q, g) in enumerate(zip(files, grays)):
        if progress is not None:
            progress(i, len(files), q.name)
        if g is None:
            dets.append(ImageDetection(name=q.name, path=str(q), status="unreadable",
                                       message="not an image OpenCV can decode"))
            continue
        dets.append(_detect(g, target, m, circ, q.name, str(q)))
    ok = [d for d in dets if d.status == "ok"]
    if ok:
        corr = Correspondences(np.concatenate([np.full(d.n_corners, d.name, dtype=object) for d in ok]),
                               np.concatenate([d.labels.astype(object) for d in ok]),
                               np.vstack([d.points for d in ok]), np.vstack([d.pixels for d in ok]))
    else:
        corr = Correspondences(np.zeros(0, object), np.zeros(0, object), np.zeros((0, 3)), np.zeros((0, 2)))
    return corr, DetectionReport(dets, target.name, desc)

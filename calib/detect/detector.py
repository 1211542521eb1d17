"""Corner detection of calibration targets (calib.targets) on omnidirectional images.

ChArUco faces: the ArUco markers are found once per image and dictionary
(cv2.aruco.ArucoDetector, sub-pixel marker corners); every marker of a face predicts the (up to
four) chessboard corners of its square by the homography of its own four corners (a local
homography, valid over one square even under strong omnidirectional distortion), the
predictions of a corner (two markers) are averaged, and cv2.cornerSubPix refines them with a
half window of 0.8 times the white border between the corner and the nearest marker edge
(markers sit close to the corners, so the window must stay small). A corner is kept when
  * the border is at least MIN_BORDER_PX in the image,
  * a second refinement (other window, start 0.7 px away) agrees to STABILITY_PX,
  * the refinements from both markers' predictions converge to the same point, or, with one
    prediction, the refined corner stays near it,
  * the four squares around it have the board's colours (dark where black, bright where white),
  * its window lies inside the mask.
Rejected corners are retried from the estimate of cv2.aruco.CharucoDetector (fed the same
markers) with a 3 px half window; then the grid is grown: missing corners of a face are
predicted by the homography of accepted neighbouring corners and checked the same way.
(ArUco marker corners are 0.5-2 px off under omnidirectional distortion since the marker
edges are curved; the local checks catch the predictions this spoils.) On rendered
catadioptric images (xi 0.9, fx 300, 1000 x 1000; tests/calib/test_detect.py) this finds
every corner of the fully visible markers with a border of 3 px or more, median error about
0.07 px, max below 0.4 px, and more corners than CharucoDetector with default parameters plus
cornerSubPix (`detect_charuco_opencv`, kept for comparison).
Marker ids are unique over the target, so a face seen alone identifies itself and ChArUco boards
have no 180-degree ambiguity.

Markers: ids on no face of the dictionary and ids ArUco reads twice are dropped before the
corners are predicted (misreads: a marker read as a foreign id, or as the id of another visible
marker), and after it the markers more than half a side from where the face's accepted corners
(or other markers) put them (`_markers_on_grid`: e.g. a marker read as the id of one on another
face, hidden). Then a marker-level retry finds the markers ArUco missed (small, sheared,
blurred ones; about 2 px per code cell at 800 px images):
  * `_retry_markers`: where the local homography of accepted corners (the square's own four, or
    its neighbours within 1.5 or 2.5 squares; where they are too few, all corners and markers
    found within three squares) puts a missing marker, its 6 x 6 code cells (black border
    included; 3 x 3 bilinear samples per cell) are read, shifted by up to 4/3 cells and scaled
    by up to 12 % to fit best, thresholded by Otsu's method; accepted when they match the id the
    board puts there (rotation 0) up to the dictionary's correctable bits (and two border cells
    of 20 for 4 x 4 codes), every other id and rotation worse, contrast at least 30 grey levels;
  * `_retry_markers_upscaled`, for those still missing (no accepted corners nearby, e.g. where
    the white border is below MIN_BORDER_PX, or extrapolated too far near a face's edge):
    ArUco again on a 3x upscaled crop around the square predicted by the face's corners and
    markers within three squares; only that id, there, is accepted.
Retried markers are appended to marker_corners / marker_ids (their corners: the prediction, or
ArUco's in the crop); the chessboard corners are unchanged (an extra grow round seeded by them
added 2 corners in 18 views at 800 px). Measured with scripts/detection_coverage.py (rendered,
2 x 2 samples per pixel, blur 0.6 px, noise 2, vignetting 0.15; fully visible = whole outline
inside the rim and outside the blind spot by 4 px, unoccluded; the benchmark's 3 views and 3
random ones per case, xi 0.8, 0.9 and 1.0): before, ArUco alone missed 45 of 1916 fully
visible markers at 800 px / f 240, 0 of 1920 at 1000 px / f 300 and 2 of 1924 at 1300 px /
f 400, and reported 28 false or misplaced ids in the 54 views; with the retry none is missed
and no false or misplaced id reported.

Checkerboard faces: cv2.findChessboardCornersSB (then the classic cv2.findChessboardCorners with
cv2.cornerSubPix as a fall-back), one face after the other from the largest; a found board is
blanked out before the next face is searched. The corner ordering OpenCV gives is ambiguous by
180 degrees: when the board has one odd and one even number of squares (inner corners cols + rows
odd) the colours of the two outer corner squares fix it (the top-left square is black, see
calib.targets); otherwise (even x even or odd x odd squares) the ordering is whatever OpenCV
gives and the image report says `ambiguous 180`; such boards give consistent 3D points only up
to that flip, which single-board calibration tolerates (the pose absorbs it) but multi-face
targets do not. Faces with the same grid size cannot be told apart: a board is assigned to the
first face of its size that is still unassigned.

Mirror mask: None or "auto" (default) estimates it from the images (estimate_mirror_mask): on
the per-pixel maximum over the images, the image corners must be dark; the bright region
(threshold a quarter of the way from the corners' to the centre's grey level) gives the rim as
the circle through its convex hull (robust least squares, points on the image border left
out), and the central blind spot as the rings around the centre that are dark all round. No
mask when there is no dark outside (perspective or full-frame fisheye images). False or "none":
no mask; an (H, W) array or an image file: nonzero = usable; a tuple (cx, cy, radius): a disc.
The outside is painted with the median grey of the inside before detection, and corners whose
refinement window does not lie inside the mask are dropped.

Image ids in the Correspondences are the file names (without folders).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from calib.io.correspondences import Correspondences
from calib.errors import InputError
from calib.targets.definitions import Target, dictionary_by_name, load_target

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".pnm", ".bmp", ".tif", ".tiff", ".webp")
MIN_BORDER_PX = 2.5  # ChArUco: pixels between a corner and the nearest marker edge, at least
_DEBUG: list | None = None  # set to a list to collect per-corner diagnostics
STABILITY_PX = 0.25  # ChArUco: refinements with two window sizes must agree to this


@dataclass
class ImageDetection:
    """Corners found in one image (ids, pixels (n, 2), target points (n, 3), face labels) and
    why an image was unusable (status != 'ok')."""

    name: str
    path: str = ""
    status: str = "ok"  # ok | unreadable | nothing detected
    message: str = ""
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    pixels: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    labels: np.ndarray = field(default_factory=lambda: np.zeros(0, object))
    marker_corners: list = field(default_factory=list)  # marker corners (4, 2) each, ArUco's order
    marker_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    notes: list = field(default_factory=list)
    mask_circle: tuple | None = None

    @property
    def n_corners(self) -> int:
        return int(len(self.ids))

    def per_face(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for lab in self.labels:
            out[str(lab)] = out.get(str(lab), 0) + 1
        return out


@dataclass
class DetectionReport:
    """Per image: how many corners were found (per face) or why it was unusable."""

    images: list[ImageDetection]
    target: str
    mask: str

    @property
    def n_usable(self) -> int:
        return sum(1 for d in self.images if d.status == "ok")

    def lines(self) -> list[str]:
        out = []
        for d in self.images:
            if d.status == "ok":
                faces = ", ".join(f"{k} {v}" for k, v in d.per_face().items())
                extra = f"; {'; '.join(d.notes)}" if d.notes else ""
                out.append(f"{d.name}: {d.n_corners} corners ({faces}){extra}")
            else:
                out.append(f"{d.name}: unusable, {d.status}" + (f" ({d.message})" if d.message else ""))
        return out

    def __str__(self) -> str:
        head = f"target {self.target}, mask {self.mask}: {self.n_usable} of {len(self.images)} images usable"
        return "\n".join([head] + ["  " + s for s in self.lines()])

    def as_dict(self) -> dict:
        return {"target": self.target, "mask": self.mask,
                "images": {d.name: {"status": d.status, "n_corners": d.n_corners, "per_face": d.per_face(),
                                    **({"message": d.message} if d.message else {}),
                                    **({"notes": list(d.notes)} if d.notes else {})}
                           for d in self.images}}


# ------------------------------------------------------------------------------------ masks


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


def _mask_from_arg(mask, shape, gray_images):
    """(mask uint8 or None, circle or None, description)."""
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


def _apply_mask(gray: np.ndarray, mask: np.ndarray | None):
    """(image with the outside painted mid-grey, distance in pixels to the outside or None)."""
    if mask is None:
        return gray, None
    inside = mask > 0
    fill = np.uint8(np.median(gray[inside])) if inside.any() else np.uint8(128)
    out = gray.copy()
    out[~inside] = fill
    dist = cv2.distanceTransform(np.where(inside, 255, 0).astype(np.uint8), cv2.DIST_L2, 3)
    return out, dist


def _window_inside(px: np.ndarray, half_windows: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """Corners whose refinement window (plus 2 px) lies inside the mask."""
    finite = np.isfinite(px).all(axis=1)
    if dist is None:
        return finite
    h, w = dist.shape
    u = np.rint(np.where(finite, px[:, 0], -1)).astype(int)
    v = np.rint(np.where(finite, px[:, 1], -1)).astype(int)
    ok = finite & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    ok[ok] = dist[v[ok], u[ok]] > np.sqrt(2) * (np.asarray(half_windows)[ok] + 2)
    return ok


# ------------------------------------------------------------------------------------ ChArUco


def _aruco_detector(dictionary_name: str):
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 4
    # Small, sheared markers (about 15 px at 800 px images): finer threshold windows and 8 px per
    # bit when reading the code. On rendered 800 px catadioptric images this halves the missed
    # markers (13 -> 4 of 324 visible over three views) and removes the 2 false ids seen before.
    params.adaptiveThreshWinSizeMin = 3
    params.adaptiveThreshWinSizeMax = 45
    params.adaptiveThreshWinSizeStep = 4
    params.perspectiveRemovePixelPerCell = 8
    params.minMarkerPerimeterRate = 0.01
    params.polygonalApproxAccuracyRate = 0.05
    return cv2.aruco.ArucoDetector(dictionary_by_name(dictionary_name), params)


def _charuco_geometry(face):
    """Per marker id: (marker corners in the face frame (4, 2), indices of its square's inner
    corners, those corners (k, 2)); inner corners (n, 2) in the face frame."""
    board = face.charuco_board()
    obj = np.asarray(board.getObjPoints(), float)[:, :, :2]
    ids = np.asarray(board.getIds()).ravel()
    inner = np.asarray(board.getChessboardCorners(), float)[:, :2]
    s = face.square
    geo = {}
    for k, mid in enumerate(ids):
        c = obj[k].mean(axis=0)
        near = np.flatnonzero(np.max(np.abs(inner - c), axis=1) < 0.51 * s)
        geo[int(mid)] = (obj[k], near)
    return geo, inner


def _refine(gray, pts: np.ndarray, half_windows: np.ndarray) -> np.ndarray:
    """cornerSubPix per window size; points whose window does not lie inside the image (or that
    are not finite) come back NaN, so the callers' agreement checks reject them."""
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


def _detect_charuco_faces(gray, faces, dist, det: ImageDetection):
    by_dict: dict[str, list] = {}
    for f in faces:
        by_dict.setdefault(f.dictionary, []).append(f)
    ids_all, px_all, lab_all = [], [], []
    for dname, flist in by_dict.items():
        detector = _aruco_detector(dname)
        corners, mids, _ = detector.detectMarkers(gray)
        if mids is None or len(mids) == 0:
            continue
        mids = mids.ravel()
        # Ids on none of these faces are misreads (or foreign markers), ids read twice are
        # ambiguous: dropped (the retries below read the real marker where the grid puts it).
        u, n_u = np.unique(mids, return_counts=True)
        on = np.flatnonzero(np.isin(mids, np.concatenate([f.marker_ids for f in flist])) & np.isin(mids, u[n_u == 1]))
        corners, mids = [corners[k] for k in on], mids[on]
        for f in flist:
            geo, inner = _charuco_geometry(f)
            border = 0.5 * (f.square - f.marker)
            preds: dict[int, list] = {}
            scales: dict[int, list] = {}
            axes: dict[int, list] = {}
            quad = _quadrant_colours(f)
            seen = set()
            for c, mid in zip(corners, mids):
                mid = int(mid)
                if mid not in geo or mid in seen:
                    continue  # not this face, or a duplicate decode
                seen.add(mid)
                obj, near = geo[mid]
                H, _ = cv2.findHomography(obj.astype(np.float32), c.reshape(4, 2).astype(np.float32), 0)
                if H is None:
                    continue
                for j in near:
                    q = inner[j]
                    pp = np.array([q, q + [border, 0], q + [0, border], q - [border, 0], q - [0, border]])
                    im = cv2.perspectiveTransform(pp.reshape(-1, 1, 2), H).reshape(-1, 2)
                    preds.setdefault(j, []).append(im[0])
                    scales.setdefault(j, []).append(np.min(np.linalg.norm(im[1:] - im[0], axis=1)))
                    axes.setdefault(j, []).append(np.array([im[1] - im[0], im[2] - im[0]]))
            # Also the corners cv2.aruco.CharucoDetector interpolates from the same markers: they
            # add candidates (checked like ours) where our single-square predictions are rejected.
            ocv = {}
            sel = [k for k, m_ in enumerate(mids) if int(m_) in geo]
            if sel:
                try:
                    cc, cid, _, _ = cv2.aruco.CharucoDetector(f.charuco_board()).detectBoard(
                        gray, markerCorners=[corners[k] for k in sel], markerIds=mids[sel].reshape(-1, 1))
                except cv2.error:
                    cc, cid = None, None
                if cid is not None:
                    ocv = {int(j): c.reshape(2) for j, c in zip(cid.ravel(), cc)}
            if not preds:
                continue  # no marker of this face
            js = np.array(sorted(preds))
            P = np.array([np.mean(preds[j], axis=0) for j in js])
            spread = np.array([np.max(np.linalg.norm(np.array(preds[j]) - np.mean(preds[j], axis=0), axis=1))
                               for j in js])
            b = np.array([min(scales[j]) for j in js])
            # Half window: inside the white border (cornerSubPix also skips the central pixel).
            hw = np.clip(np.floor(0.8 * b), 2, 12).astype(int)
            R = _refine(gray, P, hw)
            # Stability: another window (one pixel smaller, or 3 for the smallest) from a start
            # 0.7 px away must agree (marker edges or a mask rim inside the window pull the corner
            # by different amounts for different windows; a flat window does not move it) ...
            R2 = _refine(gray, P + [0.6, -0.4], np.where(hw > 2, hw - 1, 3))
            stable = np.linalg.norm(R - R2, axis=1) < STABILITY_PX
            # ... and where two markers predict the corner, refinements from each prediction must
            # converge to the same point (then the predictions may differ by a few pixels).
            n_pred = np.array([len(preds[j]) for j in js])
            two = np.flatnonzero(n_pred >= 2)
            agree = np.zeros(len(js), bool)
            if len(two):
                A = _refine(gray, np.array([preds[js[k]][0] for k in two]), hw[two])
                B = _refine(gray, np.array([preds[js[k]][1] for k in two]), hw[two])
                agree[two] = ((np.linalg.norm(A - R[two], axis=1) < STABILITY_PX)
                              & (np.linalg.norm(B - R[two], axis=1) < STABILITY_PX))
            moved = np.linalg.norm(R - P, axis=1)
            close = moved < np.maximum(1.0, 0.4 * b)
            keep = (b >= MIN_BORDER_PX) & stable & np.where(agree, moved < np.maximum(2.0, b), close
                                                            & (spread < np.maximum(1.0, 0.3 * b)))
            keep &= _window_inside(R, hw, dist)
            ax = np.array([np.mean(axes[j], axis=0) for j in js])
            keep &= _saddle_ok(gray, R, ax, quad[js])
            if _DEBUG is not None:
                _DEBUG.append(dict(face=f.label, ids=f.corner_ids[js], P=P, R=R, R2=R2, b=b, spread=spread,
                                   n_pred=n_pred, agree=agree, keep=keep.copy()))
            # Rejected corners: retry from OpenCV's estimate, with its 3 px half window.
            retry = np.flatnonzero(~keep & (b >= 1.5) & np.isin(js, list(ocv)))
            if len(retry):
                P0 = np.array([ocv[int(j)] for j in js[retry]])
                Q = _refine(gray, P0, np.full(len(retry), 3))
                Q2 = _refine(gray, P0, np.full(len(retry), 2))
                good = ((np.linalg.norm(Q - Q2, axis=1) < 0.5 * STABILITY_PX)
                        & (np.linalg.norm(Q - P[retry], axis=1) < np.maximum(1.0, 0.4 * b[retry]))
                        & _window_inside(Q, np.full(len(retry), 3), dist)
                        & _saddle_ok(gray, Q, ax[retry], quad[js[retry]]))
                R[retry[good]] = Q[good]
                keep[retry[good]] = True
            acc = {int(j): R[k] for k, j in enumerate(js) if keep[k]}
            _grow_grid(gray, inner, border, f.square, acc, dist, quad)
            # ArUco's markers where the grid puts them, then those it missed.
            found = {int(m): c.reshape(4, 2) for c, m in zip(corners, mids) if int(m) in geo}
            found = _markers_on_grid(f, geo, inner, acc, found)
            found.update(_retry_markers(gray, f, geo, inner, acc, found, dist))
            found.update(_retry_markers_upscaled(gray, f, geo, inner, acc, found, detector))
            det.marker_corners += list(found.values())
            det.marker_ids = np.concatenate([det.marker_ids, list(found)]).astype(int)
            order = sorted(acc)
            ids_all.append(f.corner_ids[order])
            px_all.append(np.array([acc[j] for j in order]).reshape(-1, 2))
            lab_all.append(np.full(len(order), f.label, dtype=object))
    return ids_all, px_all, lab_all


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
    line. Coarser than _local_homography (ArUco's marker corners are 0.5-3 px off)."""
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
    v = _bilinear(gray, px[:, :-4])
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


def _markers_on_grid(face, geo, inner, acc: dict, found: dict, tol: float = 0.5) -> dict:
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


def _retry_markers(gray, face, geo, inner, acc: dict, have, dist, min_contrast: float = 30.0):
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
        if _DEBUG is not None:
            _DEBUG.append(dict(retry=True, face=face.label, mid=mid, ok=ok, e0=e0, other=err.min(),
                               contrast=bright[k] - dark, px=px[k], cells=cells[k], T=T[k]))
        if ok:
            out.append((mid, px[k, -4:].astype(np.float32)))
    return out


def _retry_markers_upscaled(gray, face, geo, inner, acc: dict, found: dict, detector, scale: int = 3):
    """Markers still missing after _retry_markers (no accepted corners predict them well):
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


def _quadrant_colours(face) -> np.ndarray:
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


def _bilinear(gray, pts: np.ndarray) -> np.ndarray:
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


def _saddle_ok(gray, pts: np.ndarray, axes: np.ndarray, white: np.ndarray, min_contrast: float = 12.0):
    """The four squares around each corner have the board's colours: samples at 0.6 of the white
    border along both board axes (axes (n, 2, 2): image offsets of +border along x and y) are
    bright where the board is white and dark where it is black."""
    if len(pts) == 0:
        return np.zeros(0, bool)
    signs = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1]], float)
    off = 0.6 * (signs[None, :, 0:1] * axes[:, None, 0, :] + signs[None, :, 1:2] * axes[:, None, 1, :])
    v = _bilinear(gray, pts[:, None, :] + off)
    big = np.where(white, v, np.inf).min(axis=1)
    small = np.where(white, -np.inf, v).max(axis=1)
    return (big - small > min_contrast) & np.isfinite(pts).all(axis=1)


def _grow_grid(gray, inner: np.ndarray, border: float, square: float, acc: dict, dist, quad, rounds: int = 3):
    """Add the face's missing corners (rejected ones, or without a detected marker) predicted by
    the homography of accepted neighbours (within two squares; the grid of refined corners
    predicts far better than a marker's four corners), with the same refinement checks."""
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
        ok = (B >= MIN_BORDER_PX) & _window_inside(P, np.clip(np.floor(0.8 * B), 2, 12), dist)
        P, J, B, AX = P[ok], J[ok], B[ok], AX[ok]
        if not len(P):
            return
        hw = np.clip(np.floor(0.8 * B), 2, 12).astype(int)
        R = _refine(gray, P, hw)
        R2 = _refine(gray, P + [0.6, -0.4], np.where(hw > 2, hw - 1, 3))
        good = ((np.linalg.norm(R - R2, axis=1) < STABILITY_PX)
                & (np.linalg.norm(R - P, axis=1) < np.maximum(1.0, 0.3 * B)) & _window_inside(R, hw, dist)
                & _saddle_ok(gray, R, AX, quad[J]))
        if _DEBUG is not None:
            _DEBUG.append(dict(grow=True, j=J, P=P, R=R, R2=R2, b=B, good=good.copy()))
        if not good.any():
            return
        for k in np.flatnonzero(good):
            acc[int(J[k])] = R[k]


def detect_charuco_opencv(gray: np.ndarray, face) -> tuple[np.ndarray, np.ndarray]:
    """cv2.aruco.CharucoDetector with default parameters on one ChArUco face, then
    cv2.cornerSubPix (3 x 3 half window): (corner ids of the target, pixels). For comparison."""
    detector = cv2.aruco.CharucoDetector(face.charuco_board())
    cc, cid, _, _ = detector.detectBoard(gray)
    if cid is None or len(cid) == 0:
        return np.zeros(0, int), np.zeros((0, 2))
    px = _refine(gray, cc.reshape(-1, 2), np.full(len(cc), 3))
    return face.corner_ids[cid.ravel()], px


# ------------------------------------------------------------------------------------ checkerboard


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
    return _refine(gray, P, hw)


def _detect_checkerboard_faces(gray, faces, dist, det: ImageDetection, original=None):
    """`gray` has the outside of the mask painted over; `original` (the unpainted image) is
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
        keep = _window_inside(P, np.full(len(P), 2), dist)
        ids_all.append(f.corner_ids[keep])
        px_all.append(P[keep])
        lab_all.append(np.full(int(keep.sum()), f.label, dtype=object))
    return ids_all, px_all, lab_all


# ------------------------------------------------------------------------------------ images


def detect_image(gray: np.ndarray, target: Target | str, mask=None, name: str = "image") -> ImageDetection:
    """Detect the target's corners in one gray (or BGR) image; `mask` as in detect_images."""
    target = load_target(target) if not isinstance(target, Target) else target
    if gray.ndim == 3:
        gray = cv2.cvtColor(gray, cv2.COLOR_BGR2GRAY)
    if gray.dtype != np.uint8:
        gray = np.clip(gray, 0, 255).astype(np.uint8)
    m, circ, _ = _mask_from_arg(mask, gray.shape, [gray])
    return _detect(gray, target, m, circ, name, "")


def _detect(gray, target: Target, mask, circle, name, path) -> ImageDetection:
    det = ImageDetection(name=name, path=path, mask_circle=circle)
    work, dist = _apply_mask(gray, mask)
    ch = [f for f in target.faces if f.kind == "charuco"]
    cb = [f for f in target.faces if f.kind == "checkerboard"]
    parts = ([], [], [])
    if ch:
        for a, b in zip(parts, _detect_charuco_faces(work, ch, dist, det)):
            a += b
    if cb:
        for a, b in zip(parts, _detect_checkerboard_faces(work, cb, dist, det, original=gray)):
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


def _list_images(folder_or_paths) -> list[Path]:
    if isinstance(folder_or_paths, (str, Path)):
        p = Path(folder_or_paths)
        if p.is_dir():
            files = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise InputError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in folder {p}")
            return files
        if not p.exists():
            raise InputError(f"no such image or folder: {p}")
        return [p]
    files = [Path(q) for q in folder_or_paths]
    if not files:
        raise InputError("no images given")
    for q in files:
        if not q.is_file():
            raise InputError(f"no such image: {q}")
    return files


def detect_images(folder_or_paths, target: Target | str | None = None, mask=None,
                  progress: Callable[[int, int, str], None] | None = None) -> tuple[Correspondences, DetectionReport]:
    """Detect the target in a folder of images (or a list of paths).

    Returns the correspondences (image id = file name; plane = face label; target points; pixels)
    and a DetectionReport. Unreadable images and images without detections are reported and
    skipped; InputError for an empty folder, a missing path, duplicate file names, images of
    different sizes or when no image can be read. The correspondences may be empty (nothing
    detected anywhere): check len() or report.n_usable. progress(i, n, name) is called before
    each image."""
    target = load_target(target if target is not None else None) if not isinstance(target, Target) else target
    files = _list_images(folder_or_paths)
    names = [q.name for q in files]
    for n_ in names:
        if names.count(n_) > 1:
            raise InputError(f"two images named {n_}: image ids are file names and must be unique")
    grays: list[np.ndarray | None] = []
    size = None
    first = None
    for q in files:
        g = cv2.imread(str(q), cv2.IMREAD_GRAYSCALE)
        if g is not None and g.size == 0:
            g = None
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
    m, circ, desc = _mask_from_arg(mask, size, readable)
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


# ------------------------------------------------------------------------------------ drawing

_COLOURS = [(0, 200, 0), (0, 128, 255), (255, 64, 64), (200, 0, 200), (0, 200, 200), (200, 200, 0)]


def draw_detections(image: np.ndarray, detections: ImageDetection, draw_ids: bool = True) -> np.ndarray:
    """A BGR picture: the image, the mask circle, the ArUco markers, the corners coloured per face
    (with ids), and a status line."""
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image.copy()
    scale = max(out.shape[:2]) / 1000.0
    th = max(1, int(round(scale)))
    if detections.mask_circle is not None:
        cx, cy, r = detections.mask_circle
        cv2.circle(out, (int(round(cx)), int(round(cy))), int(round(r)), (0, 255, 255), th)
    if detections.marker_corners:
        cv2.aruco.drawDetectedMarkers(out, [c.reshape(1, 4, 2).astype(np.float32) for c in detections.marker_corners],
                                      np.asarray(detections.marker_ids, np.int32).reshape(-1, 1), (255, 160, 0))
    labels = sorted(set(str(x) for x in detections.labels))
    for i, (p, cid, lab) in enumerate(zip(detections.pixels, detections.ids, detections.labels)):
        col = _COLOURS[labels.index(str(lab)) % len(_COLOURS)]
        c = (int(round(p[0])), int(round(p[1])))
        cv2.drawMarker(out, c, col, cv2.MARKER_CROSS, max(6, int(8 * scale)), th)
        if draw_ids:
            cv2.putText(out, str(int(cid)), (c[0] + 3, c[1] - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.35 * scale + 0.1,
                        col, 1, cv2.LINE_AA)
    text = (f"{detections.name}: {detections.n_corners} corners" if detections.status == "ok"
            else f"{detections.name}: {detections.status}")
    cv2.putText(out, text, (10, int(25 * scale) + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.7 * scale + 0.2, (0, 0, 255),
                th, cv2.LINE_AA)
    return out

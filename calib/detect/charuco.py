"""Chessboard corners of ChArUco faces.

The ArUco markers are found once per image and dictionary (cv2.aruco.ArucoDetector, sub-pixel
marker corners); ids on none of the faces and ids read twice are dropped (misreads). Every
marker of a face predicts the (up to four) chessboard corners of its square by the homography of
its own four corners: a local homography, valid over one square even under strong
omnidirectional distortion. The predictions of a corner (one per neighbouring marker) are
averaged and refined (calib.detect.corners), with a half window of 0.8 times the white border
between the corner and the nearest marker edge. Besides the checks of calib.detect.corners, a
corner predicted by two markers is kept when the refinements from both predictions converge to
the same point, and one predicted by a single marker when the refined corner stays near its
prediction. Rejected corners are retried from the estimate of cv2.aruco.CharucoDetector (fed the
same markers) with a 3 px half window. Then the grid is grown (calib.detect.grid), and the
face's markers are checked against and completed from the accepted corners
(calib.detect.markers); the chessboard corners do not depend on the retried markers.

Marker ids are unique over the target, so a face seen alone identifies itself and ChArUco boards
have no 180-degree ambiguity.

detect_charuco_opencv is OpenCV's own pipeline (CharucoDetector with default parameters, then
cornerSubPix), for comparison.

Pixels (u, v), (0, 0) the centre of the top-left pixel; face-frame points (x, y) in metres.
"""
from __future__ import annotations

import cv2
import numpy as np

from calib.detect import corners as corners_mod
from calib.detect.corners import MIN_BORDER_PX, STABILITY_PX, quadrant_colours, refine, saddle_ok
from calib.detect.grid import grow_grid
from calib.detect.markers import markers_on_grid, retry_markers, retry_markers_upscaled
from calib.detect.masks import window_inside
from calib.detect.report import ImageDetection
from calib.targets.definitions import dictionary_by_name

__all__ = ["aruco_detector", "charuco_geometry", "detect_charuco_faces", "detect_charuco_opencv"]


def aruco_detector(dictionary_name: str) -> cv2.aruco.ArucoDetector:
    """cv2.aruco.ArucoDetector for the named dictionary, with sub-pixel marker corners and
    parameters for small, sheared markers."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 4
    # Small, sheared markers (down to about 15 px across): finer threshold windows and 8 px per
    # bit when reading the code.
    params.adaptiveThreshWinSizeMin = 3
    params.adaptiveThreshWinSizeMax = 45
    params.adaptiveThreshWinSizeStep = 4
    params.perspectiveRemovePixelPerCell = 8
    params.minMarkerPerimeterRate = 0.01
    params.polygonalApproxAccuracyRate = 0.05
    return cv2.aruco.ArucoDetector(dictionary_by_name(dictionary_name), params)


def charuco_geometry(face):
    """(geo, inner) of a ChArUco face: geo maps each marker id to (its corners in the face frame
    (4, 2), indices (k,) of the inner corners of its square, k <= 4); inner: the face's inner
    corners (n, 2) in the face frame (metres), in the order of face.corner_ids."""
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


def detect_charuco_faces(gray, faces, dist, det: ImageDetection):
    """Corners of the ChArUco faces in `gray` (uint8 (H, W), outside of the mask painted over;
    dist: distance to the mask's outside or None): lists, one entry per face found, of target
    corner ids (k,), pixels (k, 2) and face labels (k,). The markers read (ArUco's, checked,
    and the retried ones) are appended to det.marker_corners / det.marker_ids."""
    by_dict: dict[str, list] = {}
    for f in faces:
        by_dict.setdefault(f.dictionary, []).append(f)
    ids_all, px_all, lab_all = [], [], []
    for dname, flist in by_dict.items():
        detector = aruco_detector(dname)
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
            geo, inner = charuco_geometry(f)
            border = 0.5 * (f.square - f.marker)
            preds: dict[int, list] = {}
            scales: dict[int, list] = {}
            axes: dict[int, list] = {}
            quad = quadrant_colours(f)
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
            R = refine(gray, P, hw)
            # Stability: another window (one pixel smaller, or 3 for the smallest) from a start
            # 0.7 px away must agree (marker edges or a mask rim inside the window pull the corner
            # by different amounts for different windows; a flat window does not move it) ...
            R2 = refine(gray, P + [0.6, -0.4], np.where(hw > 2, hw - 1, 3))
            stable = np.linalg.norm(R - R2, axis=1) < STABILITY_PX
            # ... and where two markers predict the corner, refinements from each prediction must
            # converge to the same point (then the predictions may differ by a few pixels).
            n_pred = np.array([len(preds[j]) for j in js])
            two = np.flatnonzero(n_pred >= 2)
            agree = np.zeros(len(js), bool)
            if len(two):
                A = refine(gray, np.array([preds[js[k]][0] for k in two]), hw[two])
                B = refine(gray, np.array([preds[js[k]][1] for k in two]), hw[two])
                agree[two] = ((np.linalg.norm(A - R[two], axis=1) < STABILITY_PX)
                              & (np.linalg.norm(B - R[two], axis=1) < STABILITY_PX))
            moved = np.linalg.norm(R - P, axis=1)
            close = moved < np.maximum(1.0, 0.4 * b)
            keep = (b >= MIN_BORDER_PX) & stable & np.where(agree, moved < np.maximum(2.0, b), close
                                                            & (spread < np.maximum(1.0, 0.3 * b)))
            keep &= window_inside(R, hw, dist)
            ax = np.array([np.mean(axes[j], axis=0) for j in js])
            keep &= saddle_ok(gray, R, ax, quad[js])
            if corners_mod.DIAGNOSTICS is not None:
                corners_mod.DIAGNOSTICS.append(dict(face=f.label, ids=f.corner_ids[js], P=P, R=R, R2=R2, b=b, spread=spread,
                                   n_pred=n_pred, agree=agree, keep=keep.copy()))
            # Rejected corners: retry from OpenCV's estimate, with its 3 px half window.
            retry = np.flatnonzero(~keep & (b >= 1.5) & np.isin(js, list(ocv)))
            if len(retry):
                P0 = np.array([ocv[int(j)] for j in js[retry]])
                Q = refine(gray, P0, np.full(len(retry), 3))
                Q2 = refine(gray, P0, np.full(len(retry), 2))
                good = ((np.linalg.norm(Q - Q2, axis=1) < 0.5 * STABILITY_PX)
                        & (np.linalg.norm(Q - P[retry], axis=1) < np.maximum(1.0, 0.4 * b[retry]))
                        & window_inside(Q, np.full(len(retry), 3), dist)
                        & saddle_ok(gray, Q, ax[retry], quad[js[retry]]))
                R[retry[good]] = Q[good]
                keep[retry[good]] = True
            acc = {int(j): R[k] for k, j in enumerate(js) if keep[k]}
            grow_grid(gray, inner, border, f.square, acc, dist, quad)
            # ArUco's markers where the grid puts them, then those it missed.
            found = {int(m): c.reshape(4, 2) for c, m in zip(corners, mids) if int(m) in geo}
            found = markers_on_grid(f, geo, inner, acc, found)
            found.update(retry_markers(gray, f, geo, inner, acc, found, dist))
            found.update(retry_markers_upscaled(gray, f, geo, inner, acc, found, detector))
            det.marker_corners += list(found.values())
            det.marker_ids = np.concatenate([det.marker_ids, list(found)]).astype(int)
            order = sorted(acc)
            ids_all.append(f.corner_ids[order])
            px_all.append(np.array([acc[j] for j in order]).reshape(-1, 2))
            lab_all.append(np.full(len(order), f.label, dtype=object))
    return ids_all, px_all, lab_all


def detect_charuco_opencv(gray: np.ndarray, face) -> tuple[np.ndarray, np.ndarray]:
    """cv2.aruco.CharucoDetector with default parameters on one ChArUco face, then
    cv2.cornerSubPix (half window 3 px): (target corner ids (k,), pixels (k, 2)). For comparison."""
    detector = cv2.aruco.CharucoDetector(face.charuco_board())
    cc, cid, _, _ = detector.detectBoard(gray)
    if cid is None or len(cid) == 0:
        return np.zeros(0, int), np.zeros((0, 2))
    px = refine(gray, cc.reshape(-1, 2), np.full(len(cc), 3))
    return face.corner_ids[cid.ravel()], px

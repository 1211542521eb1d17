"""Pictures of what the detection found in an image."""
from __future__ import annotations

import cv2
import numpy as np

from calib.detect.report import ImageDetection

__all__ = ["draw_detections"]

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

"""Corner detection of calibration targets (ChArUco and checkerboard faces) on omnidirectional
images, the mirror mask, and pictures of what was found; the method is in docs/detection.md.

    corr, report = detect_images("images/", "corner-charuco")   # Correspondences, DetectionReport
"""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "detect_image": "calib.detect.detector",
    "detect_images": "calib.detect.detector",
    "ImageDetection": "calib.detect.report",
    "DetectionReport": "calib.detect.report",
    "draw_detections": "calib.detect.draw",
    "estimate_mirror_mask": "calib.detect.masks",
    "detect_charuco_opencv": "calib.detect.charuco",
    "aruco_detector": "calib.detect.charuco",
    "charuco_geometry": "calib.detect.charuco",
})

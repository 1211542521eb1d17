"""End to end on a real image set (issue 3): the OCamCalib VMR catadioptric images (10 JPEG 1024 x 768,
checkerboard 7 x 6 inner corners, 30 mm), detected and calibrated with nothing but the board size.

Bounds from scripts/real_datasets.py (measured: 10/10 images, 420 corners, none rejected; RMS
0.3186 px with radial-tangential distortion, 0.3353 px without; xi 1.173 +- 0.022, principal
point (515.7, 384.4) +- 0.4 px; cv2.omnidir.calibrate on the same corners 0.3186 px). Skipped when
../shared/datasets/ocamcalib_vmr is absent.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calib import calibrate as C
from calib import image_calibration as IC
from calib.io.manifest import data_root

DATASETS = data_root()
VMR = DATASETS / "ocamcalib_vmr"
TARGET = "checkerboard:7x6:0.03"

pytestmark = pytest.mark.skipif(not VMR.is_dir(), reason=f"dataset folder {VMR} absent")


@pytest.fixture(scope="module")
def vmr():
    return IC.run(IC.ImageCalibrationOptions(distortion=C.Distortion.RADTAN), VMR, TARGET)


def test_vmr_detects_and_calibrates(vmr):
    assert vmr.detection.n_usable == 10 and not vmr.unusable
    assert len(vmr.correspondences) >= 410 and len(vmr.rejected) <= 5
    r = vmr.result
    assert 0.28 < r.rms_px < 0.34, r.rms_px
    cam = r.camera
    assert 1.0 < cam.xi < 1.4, cam.xi  # a catadioptric (hyperbolic-like) mirror
    assert 250 < cam.fx < 320 and abs(cam.fx / cam.fy - 1) < 0.01, (cam.fx, cam.fy)
    assert abs(cam.cx - 515.7) < 3 and abs(cam.cy - 384.4) < 3, (cam.cx, cam.cy)
    assert abs(cam.k1) < 0.3 and abs(cam.p1) < 0.01 and abs(cam.p2) < 0.01
    assert all(s > 0 and np.isfinite(s) for s in r.std.values())
    assert max(im.rms_px for im in r.images.values()) < 0.6


def test_vmr_no_distortion_fit_and_cv2_on_same_corners(vmr):
    from calib.omnidir_baseline import calibrate_omnidir

    corr = vmr.correspondences
    r = vmr.result
    none = C.run(C.CalibrationOptions(width=r.camera.width, height=r.camera.height), corr)
    assert r.rms_px < none.rms_px < 0.37, none.rms_px
    assert 0.85 < none.camera.xi < 1.15, none.camera.xi
    cv = calibrate_omnidir(corr, r.camera.width, r.camera.height, distortion=True)
    assert cv.success, cv.message
    # cv2's return value is sqrt(mean |r|^2) over the views it used: all of them here.
    assert cv.message.startswith("10 of 10"), cv.message
    assert r.rms_px <= cv.rms_px + 1e-4, (r.rms_px, cv.rms_px)

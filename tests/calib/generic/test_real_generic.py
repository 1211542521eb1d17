"""Camera-type detection on real board images (skipped without ../shared/datasets):
ocamcalib_fisheye190, a fisheye (central) with a moving board, from dense correspondences of its
three most overlapping images (20 px grid); opencv_fisheye_stereo_JY's left and right cameras as
one camera (axial), three pairs side by side (scripts/generic_real_data.py does the same on a
finer grid, with both cameras calibrated from all 34 pairs)."""
import importlib
import os

import numpy as np
import pytest

from calib.detect import detect_images
from calib.generic.camera_type import detect_camera_type
from calib.generic.dense import DenseOptions, dense_from_detections
from calib.io.manifest import real_set
from calib.targets.definitions import load_target

FISHEYE = real_set("ocamcalib_fisheye190")
JY = real_set("opencv_fisheye_stereo_JY")
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
JY_PAIRS = ["stereo_pair_001.jpg", "stereo_pair_018.jpg", "stereo_pair_033.jpg"]


@pytest.mark.skipif(not FISHEYE.path().is_dir(), reason=f"{FISHEYE.path()} not available")
def test_fisheye190_is_central():
    corr, rep = detect_images(FISHEYE.path(), load_target(FISHEYE.board))
    d = dense_from_detections(corr, FISHEYE.width, FISHEYE.height, DenseOptions(step=20.0))
    assert d.points.shape[1] == 3 and np.all(d.points[:, :, 2] == 0) and len(d.pixels) > 100
    res = detect_camera_type(d.points, pixels=d.pixels)
    assert res.verdict == "central"
    ev = {e.model: e for e in res.evidence}
    # the central model explains the points to about the detection noise (0.1-1 mm at 20-50 cm)
    assert 1e-5 < ev["central"].rms < 1e-3


@pytest.mark.skipif(not JY.path().is_dir(), reason=f"{JY.path()} not available")
def test_jy_rig_is_axial():
    import sys

    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    try:
        G = importlib.import_module("generic_real_data")
        rig = importlib.import_module("stereo_rig_check").calibrate_rig(JY.path(), JY.board, names=JY_PAIRS)
    finally:
        sys.path.remove(os.path.join(ROOT, "scripts"))
    P, px, names, left = G.jy_dense(rig, JY.width, JY.height, 24.0)
    assert sorted(names) == JY_PAIRS and left.sum() > 50 and (~left).sum() > 50
    res = detect_camera_type(P, pixels=px)
    assert res.verdict == "axial"
    ev = {e.model: e for e in res.evidence}
    assert ev["central"].rms > 5 * ev["axial"].rms

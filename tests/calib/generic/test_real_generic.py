"""Camera-type detection on real board images (skipped without ../shared/datasets):
ocamcalib_fisheye190, a fisheye (central) with a moving board, from dense correspondences of its
three most overlapping images (12 px grid)."""
import numpy as np
import pytest

from calib.detect import detect_images
from calib.generic.camera_type import detect_camera_type
from calib.generic.dense import DenseOptions, dense_from_detections
from calib.io.manifest import real_set
from calib.targets.definitions import load_target

FISHEYE = real_set("ocamcalib_fisheye190")
pytestmark = pytest.mark.skipif(not FISHEYE.path().is_dir(), reason=f"{FISHEYE.path()} not available")


def test_fisheye190_is_central():
    corr, rep = detect_images(FISHEYE.path(), load_target(FISHEYE.board))
    d = dense_from_detections(corr, FISHEYE.width, FISHEYE.height, DenseOptions(step=12.0))
    assert d.points.shape[1] == 3 and np.all(d.points[:, :, 2] == 0) and len(d.pixels) > 200
    res = detect_camera_type(d.points)
    assert res.verdict == "central"
    ev = {e.model: e for e in res.evidence}
    # the central model explains the points to about the detection noise (0.1-1 mm at 20-50 cm)
    assert 1e-5 < ev["central"].rms < 1e-3

"""Real-data check on the JY fisheye stereo rig (../shared/datasets/opencv_fisheye_stereo_JY),
through scripts/stereo_rig_check.py: each camera calibrated from 8 of its board images, the board
corners of two pairs reconstructed by the two-view pipeline (rays, essential matrix,
triangulation, two-camera bundle), the scale fixed from the 24.4 mm squares in one pair, and the
board of the other pair measured with that metric rig. Skipped without the data set; ~15 s.

Bounds from the measured values (scripts/stereo_rig_check.py, this calibration subset): the two
pairs' rotations agree to 0.12 deg and their translation directions to 0.64 deg; the baseline is
99.96 mm (board-pose rig over all 34 pairs: 99.6 mm); the other pair's squares measure 24.331 mm
(-0.28 %), its right angle 90.05 deg, its planarity 0.32 mm RMS.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from calib.io.manifest import data_root

ROOT = Path(__file__).resolve().parents[2]
DATASETS = data_root()
JY = DATASETS / "opencv_fisheye_stereo_JY"

pytestmark = pytest.mark.skipif(not JY.is_dir(), reason=f"{JY} not available")

CALIB_PAIRS = [f"stereo_pair_{i:03d}.jpg" for i in (0, 4, 7, 12, 20, 26, 30, 33)]
SCALE_PAIR, OTHER_PAIR = "stereo_pair_000.jpg", "stereo_pair_020.jpg"


def _load_script():
    spec = importlib.util.spec_from_file_location("stereo_rig_check", ROOT / "scripts" / "stereo_rig_check.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("stereo_rig_check", mod)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def rig():
    SR = _load_script()
    return SR, SR.calibrate_rig(JY, SR.JY_TARGET, names=CALIB_PAIRS)


def test_calibrations_fit_the_corners(rig):
    SR, r = rig
    for side in ("left", "right"):
        ic = r.calibrations[side]
        assert len(ic.result.images) == len(CALIB_PAIRS)
        assert ic.result.rms_px < 0.5
    assert r.pairs == sorted(CALIB_PAIRS)


def test_two_pairs_give_one_rig_and_the_board_squares(rig):
    SR, r = rig
    a, b = SR.two_view(r, SCALE_PAIR), SR.two_view(r, OTHER_PAIR)
    assert a is not None and b is not None
    assert len(a.point_ids) == 48 and len(b.point_ids) == 48
    assert a.rms_px < 0.2 and b.rms_px < 0.2
    # a static rig: one relative pose
    assert SR.rot_angle_deg(a.R.T @ b.R) < 0.5
    assert SR.angle_deg(a.t, b.t) < 1.5
    # rotation of the rig about 4 deg, right camera along -x of the left one
    assert 3.5 < SR.rot_angle_deg(a.R) < 4.5
    assert a.t[0] < -0.99
    # scale from the scale pair's 24.4 mm squares
    base = SR.SQUARE_MM / SR.board_metrics(a.point_ids, a.points, r.cols, r.rows)["square"]
    assert 98.0 < base < 102.0
    # the other pair's board with that metric rig
    ids, X, err = SR.triangulate_with_rig(r, OTHER_PAIR, a.R, a.t * base)
    m = SR.board_metrics(ids, X, r.cols, r.rows)
    assert m["n"] == 48
    assert abs(m["square"] / SR.SQUARE_MM - 1) < 0.006
    assert abs(m["angle"] - 90.0) < 0.3
    assert m["planarity"] < 0.6
    assert err < 0.05
    # the board-pose rig of the calibrations agrees
    Rb, tb, _ = r.board_rig(OTHER_PAIR)
    assert SR.rot_angle_deg(Rb.T @ a.R) < 0.6
    assert abs(np.linalg.norm(tb) * 1000 - base) < 2.0

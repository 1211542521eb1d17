"""The 180-degree ambiguity of symmetric checkerboards (8 x 6 inner corners): resolved in the
library by consistency (calib.image_calibration), on synthetic rotations (seeded) and on the JY
stereo pairs (skipped without the data set)."""
import numpy as np
import pytest

from calib import calibrate as C
from calib import image_calibration as IC
from calib.camera import so3
from calib.io.manifest import real_set
from calib.targets.definitions import load_target


def test_board_turn_maps_the_grid_onto_itself_and_only_for_symmetric_boards():
    t = load_target("checkerboard:8x6:0.0244")
    turn = IC.board_turn(t)
    np.testing.assert_allclose(t.points[turn.perm], t.points @ turn.R.T + turn.g, atol=1e-12)
    assert turn.perm[0] == len(t.points) - 1
    assert IC.board_turn(load_target("checkerboard:8x5:0.03")) is None  # 9 x 6 squares: not symmetric
    assert IC.board_turn(load_target("corner-charuco")) is None


def test_consistent_turns_recovers_turned_views():
    # seed 3: 12 views of one relative rotation (0.5 deg noise), 4 of them turned
    rng = np.random.default_rng(3)
    turn = IC.board_turn(load_target("checkerboard:8x6:0.0244"))
    R0 = so3.exp(np.array([0.02, 0.07, -0.03]))
    truth = np.zeros(12, bool)
    truth[[1, 4, 5, 9]] = True
    cand = []
    for f in truth:
        R = so3.exp(rng.normal(0, np.radians(0.5), 3)) @ R0 @ (turn.R if f else np.eye(3))
        cand.append([R, R @ turn.R])
    turned, mean, spread = IC.consistent_turns(np.array(cand))
    assert np.array_equal(turned, truth)
    assert np.degrees(np.linalg.norm(so3.log(mean.T @ R0))) < 0.5 and spread.max() < 2.0


JY_PAIRS = [f"stereo_pair_{i:03d}.jpg" for i in (0, 3, 6, 18, 24)]


def _jy():
    try:
        return real_set("opencv_fisheye_stereo_JY").path()
    except Exception:  # the data set or its manifest is absent
        return None


@pytest.mark.skipif(_jy() is None or not _jy().is_dir(), reason="opencv_fisheye_stereo_JY not available")
def test_jy_pairs_get_one_rig_after_the_turns():
    # the rig is static: after stereo_turns and turn_views every pair gives the same rotation
    # R_right R_left^T (measured spread 0.3 deg over 12 pairs); before, some are 180 degrees off
    root = _jy()
    target = load_target("checkerboard:8x6:0.0244")
    opts = IC.ImageCalibrationOptions(calibration=None, distortion=C.Distortion.RADTAN)
    cals = {s: IC.run(opts, [root / s / n for n in JY_PAIRS], target) for s in ("left", "right")}
    turn = IC.board_turn(target)
    turned = IC.stereo_turns(cals["left"], cals["right"], turn)
    assert set(turned) == set(JY_PAIRS)

    def rig_angles(right):
        out = []
        for n in JY_PAIRS:
            R = right.result.images[n].R_cam_from_world @ cals["left"].result.images[n].R_cam_from_world.T
            out.append(np.degrees(np.linalg.norm(so3.log(R))))
        return np.array(out)

    before = rig_angles(cals["right"])
    right = IC.turn_views(cals["right"], [n for n, f in turned.items() if f], turn)
    after = rig_angles(right)
    assert 0 < sum(turned.values()) < len(JY_PAIRS)
    assert before.max() > 170.0 and after.max() - after.min() < 1.0
    # relabelled views reproject exactly as before
    for n in JY_PAIRS:
        sel = right.correspondences.image == n
        im = right.result.images[n]
        px, _ = right.result.camera.project_world(right.correspondences.points[sel], im.R_cam_from_world,
                                                  im.t_cam_from_world)
        assert np.sqrt(np.mean(np.sum((px - right.correspondences.pixels[sel]) ** 2, axis=1))) == pytest.approx(
            im.rms_px, rel=1e-6)

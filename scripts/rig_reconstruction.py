#!/usr/bin/env python3
"""The JY fisheye stereo pairs (../shared/datasets/opencv_fisheye_stereo_JY) reconstructed as ONE
rig by the incremental mapper (omnisfm.sfm.incremental with rigs and frames). Prints markdown.

1. Left and right calibrated separately from their board images (as scripts/stereo_rig_check.py:
   sphere model with radial-tangential distortion, 8x6 inner corners, 24.4 mm squares; the
   right labelling turned where the detector's 180-degree ambiguity calls for it).
2. The board is the scene: track id = corner id, in every left and right image where it was
   detected (the board moves in front of the static rig, which is the same as a rig moving around
   a static board). Frames: the left and right image of one pair (same file name); rig: camera 0
   (left, the reference) and camera 1 (right).
3. The mapper with cam_from_rig of the right camera ESTIMATED (identity given, refine: true): the
   scale is then arbitrary; it is fixed afterwards by the board, so that the mean distance between
   neighbouring corners is 24.4 mm. Reported: images and frames registered, RMS reprojection
   error, the rig's baseline (mm) and rotation against the calibration's (from the two
   calibrations' board poses, the mean over the pairs), and the board figures: square size from
   an affine grid fit (row and column pitch, the other estimate of the square beside the scale
   constraint's mean neighbour distance), the right angle of the grid, planarity.
4. The mapper with cam_from_rig KNOWN (the calibration's, metric): the board's square size and
   right angle are then independent measurements.

    python scripts/rig_reconstruction.py
"""
from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from stereo_rig_check import SQUARE_MM, board_metrics, calibrate_jy, calibration_rig_pose  # noqa: E402

from omnisfm.io.reconstruction import Rig, RigCamera  # noqa: E402
from omnisfm.sfm import incremental as RC  # noqa: E402
from omnisfm.sfm.tracks import Tracks  # noqa: E402


def rig_tracks(rig):
    """Tracks (image 'left/NAME' or 'right/NAME', track = corner id in the left labelling),
    image -> camera id, image -> frame (NAME)."""
    images, ids, px = [], [], []
    image_camera, image_frame = {}, {}
    for cid, side in enumerate(("left", "right")):
        ic = rig.calibrations[side]
        corr = ic.correspondences
        for name in sorted(set(str(n) for n in corr.image)):
            sel = corr.image == name
            key = f"{side}/{name}"
            images += [key] * int(sel.sum())
            ids.append(ic.corner_ids[sel])
            px.append(corr.pixels[sel])
            image_camera[key] = cid
            image_frame[key] = name
    n = len(images)
    return (Tracks(np.array(images, dtype=object), np.concatenate(ids).astype(int), np.vstack(px),
                   np.full(n, "", dtype=object)), image_camera, image_frame)


def reprojection_rms(rec) -> float:
    index = rec.point_index()
    d = []
    for name, im in rec.images.items():
        sel = rec.obs_image == name
        X = rec.points_in_world[[index[int(t)] for t in rec.obs_track[sel]]]
        px, ok = rec.cameras[im.camera].project_world(X, im.R_cam_from_world, im.t_cam_from_world)
        d.append(np.linalg.norm(px[ok] - rec.obs_pixels[sel][ok], axis=1))
    return float(np.sqrt(np.mean(np.concatenate(d) ** 2)))


RIG_HEADER = ("| engine | cam_from_rig | images | frames | RMS px | baseline mm | vs calibration "
              "| rotation vs calibration deg | square (neighbours) mm | grid pitch row / col mm | right angle deg "
              "| planarity mm | time s |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def rig_row(engine: str, mode: str, rec, n_images: int, rig, R_cal, t_cal, wall: float) -> str:
    """One markdown row of RIG_HEADER for a reconstruction of the pairs with rigs and frames (mode
    'estimated': the scale set by the board's mean neighbour distance, else metric)."""
    m0 = board_metrics(rec.track_ids, rec.points_in_world, rig.cols, rig.rows)
    scale = SQUARE_MM / (1000 * m0["square"]) if mode == "estimated" else 1.0
    m = board_metrics(rec.track_ids, rec.points_in_world * scale, rig.cols, rig.rows)
    rc = rec.rigs[0].cameras[1]
    base = 1000 * np.linalg.norm(rc.t_cam_from_rig) * scale
    rot = np.degrees(Rotation.from_matrix(rc.R_cam_from_rig @ R_cal.T).magnitude())
    return (f"| {engine} | {mode} | {len(rec.images)}/{n_images} | {len(rec.frames)} | {reprojection_rms(rec):.3f} "
            f"| {base:.2f} | {base / (1000 * np.linalg.norm(t_cal)):.4f} | {rot:.3f} | {1000 * m['square']:.2f} "
            f"| {1000 * m['pitch_a']:.2f} / {1000 * m['pitch_b']:.2f} | {m['angle']:.3f} | {1000 * m['planarity']:.3f} "
            f"| {f'{wall:.1f}' if np.isfinite(wall) else '-'} |")


def rig_inputs(mode: str, R_cal, t_cal) -> dict:
    """The rig file of a mode: the right camera's cam_from_rig estimated (identity given, refine:
    true) or known (the calibration's)."""
    right = RigCamera(np.eye(3), np.zeros(3), True) if mode == "estimated" else RigCamera(R_cal, t_cal, False)
    return {0: Rig(0, {0: RigCamera(np.eye(3), np.zeros(3)), 1: right})}


def main() -> int:
    logging.basicConfig(level=logging.ERROR)
    t0 = time.perf_counter()
    rig = calibrate_jy()
    if rig is None:
        return 1
    print(f"# JY fisheye stereo pairs as one rig ({len(rig.pairs)} pairs with the board in both images; "
          f"calibration {time.perf_counter() - t0:.1f} s)\n")
    R_cal, t_cal = calibration_rig_pose(rig)
    print(f"calibration's rig (mean over the pairs of the board poses): baseline {1000 * np.linalg.norm(t_cal):.2f} mm, "
          f"rotation {np.degrees(Rotation.from_matrix(R_cal).magnitude()):.3f} deg\n")
    tracks, image_camera, image_frame = rig_tracks(rig)
    cameras = {0: rig.left, 1: rig.right}
    print(RIG_HEADER)
    for mode in ("estimated", "known"):
        rigs = rig_inputs(mode, R_cal, t_cal)
        t1 = time.perf_counter()
        res = RC.run(RC.ReconstructOptions(sigma_px=0.5), cameras, tracks, image_camera=image_camera, rigs=rigs,
                     image_frame=image_frame)
        wall = time.perf_counter() - t1
        if not res.success:
            print(f"| native | {mode} | failed: {res.message} |")
            continue
        print(rig_row("native", mode, res.reconstruction, len(set(tracks.image)), rig, R_cal, t_cal, wall), flush=True)
    print("\n(estimated: the scale is set by the board's mean neighbour distance = 24.4 mm, so that column "
          "is 24.40 by construction and the grid pitch is the check; known: metric from the calibration's rig, "
          "every board figure is a measurement)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

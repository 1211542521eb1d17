#!/usr/bin/env python3
"""The JY fisheye stereo pairs (../shared/datasets/opencv_fisheye_stereo_JY) through the IMAGE path
with several cameras and a rig: SIFT features per camera, every pair of images matched (the two
images of a pair included), the incremental mapper with the rig, the refinement with the rig
constraints (omnisfm.sfm.pipeline with PipelineInputs of two cameras, as `omnisfm reconstruct
--images ROOT --calib left=... --calib right=... --rig rigs.yaml`). Prints markdown.

The scene: the rig is STATIC in front of a room (whiteboard, monitors, shelves); a person moves the
board in front of it. A static-scene reconstruction of the background gives every frame the same
rig pose, so the spread of the frames' rig centres (RMS distance to their mean) and rotations
(largest angle to their mean) is the check (zero for a perfect one), beside the rig's
cam_from_rig against the calibration's (each camera calibrated alone from its board images, the
rig from the two calibrations' board poses, as scripts/rig_reconstruction.py). The moving board
and person break the static-scene assumption: their matches across frames are outliers. When the
refinement fails, the mapper's reconstruction is printed with the reason.

Modes: cam_from_rig known (the calibration's: metric, the spread in mm) or estimated (identity
given, refine: true: the scale is arbitrary, the spread is given in baselines x the calibration's
baseline, and the baseline's direction against the calibration's).

    python scripts/rig_features_jy.py [--frames 12]
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from rig_reconstruction import reprojection_rms, rig_inputs  # noqa: E402
from stereo_rig_check import JY_DIR, calibrate_jy, calibration_rig_pose, mean_rotation  # noqa: E402

from omnisfm.sfm import incremental as RC  # noqa: E402
from omnisfm.sfm import pipeline as P  # noqa: E402
from omnisfm.sfm import refine as RF  # noqa: E402
from omnisfm.sfm.features import read_image_folder  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12, help="pairs used, evenly spaced over the 34 (matching is "
                                                           "quadratic in the images)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    t0 = time.perf_counter()
    rig = calibrate_jy()
    if rig is None:
        return 1
    R_cal, t_cal = calibration_rig_pose(rig)
    base_cal = 1000 * np.linalg.norm(t_cal)
    print(f"# JY stereo pairs through the image path as one rig (calibration {time.perf_counter() - t0:.1f} s; "
          f"calibration's rig: baseline {base_cal:.2f} mm, rotation "
          f"{np.degrees(Rotation.from_matrix(R_cal).magnitude()):.3f} deg)\n")
    left, right = read_image_folder(JY_DIR / "left"), read_image_folder(JY_DIR / "right")
    names = sorted(set(left) & set(right))
    keep = [names[int(round(k))] for k in np.linspace(0, len(names) - 1, min(args.frames, len(names)))]
    images = {**{f"left/{n}": left[n] for n in keep}, **{f"right/{n}": right[n] for n in keep}}
    image_camera = {k: 0 if k.startswith("left/") else 1 for k in images}
    image_frame = {k: k.split("/", 1)[1] for k in images}
    print(f"{len(keep)} pairs, {len(images)} images\n")
    print("| cam_from_rig | images | frames | points | RMS px | baseline mm | baseline direction vs calibration deg "
          "| rotation vs calibration deg | frames' rig centres spread mm | frames' rig rotation spread deg "
          "| matched pairs | stage | time s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for mode in ("known", "estimated"):
        t1 = time.perf_counter()
        res = P.run(P.PipelineOptions(refine=RF.RefineOptions(intrinsics=RF.IntrinsicsMode.FIXED, pixel_sigma=0.5),
                                      reconstruct=RC.ReconstructOptions(sigma_px=0.5)),
                    P.PipelineInputs(camera={0: rig.left, 1: rig.right}, images=images, image_camera=image_camera,
                                     rigs=rig_inputs(mode, R_cal, t_cal), image_frame=image_frame))
        wall = time.perf_counter() - t1
        if res.reconstruction is None or not res.reconstruction.success:
            print(f"| {mode} | failed: {res.message} | | | | | | | | | | | {wall:.1f} |", flush=True)
            continue
        rec = res.final
        stage = "refined" if res.success else f"mapper ({res.message})"
        rc = rec.rigs[0].cameras[1]
        b = np.linalg.norm(rc.t_cam_from_rig)
        unit = 1000.0 if mode == "known" else base_cal / b  # mm per world unit
        C = np.array([-f.R_rig_from_world.T @ f.t_rig_from_world for f in rec.frames.values()])
        spread = float(np.sqrt(np.mean(np.sum((C - C.mean(axis=0)) ** 2, axis=1)))) * unit
        Rm = mean_rotation([f.R_rig_from_world for f in rec.frames.values()])
        rot_spread = max(np.degrees(Rotation.from_matrix(f.R_rig_from_world @ Rm.T).magnitude())
                         for f in rec.frames.values())
        direction = np.degrees(np.arccos(np.clip(rc.t_cam_from_rig @ t_cal / (b * np.linalg.norm(t_cal)), -1, 1)))
        n_pairs = res.matching.n_used if res.matching is not None else 0
        print(f"| {mode} | {len(rec.images)}/{len(images)} | {len(rec.frames)} | {len(rec.track_ids)} "
              f"| {reprojection_rms(rec):.3f} | {1000 * b * (1 if mode == 'known' else np.nan):.2f} | {direction:.3f} "
              f"| {np.degrees(Rotation.from_matrix(rc.R_cam_from_rig @ R_cal.T).magnitude()):.3f} | {spread:.2f} "
              f"| {rot_spread:.3f} | {n_pairs} | {stage} | {wall:.1f} |", flush=True)
    print("\n(baseline: metric with the known rig, which fixes it; nan when estimated: the scale is arbitrary. "
          "The rig is static, so the spread of the frames' rig poses is the reconstruction's error.)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

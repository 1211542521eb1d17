#!/usr/bin/env python3
"""The real image sequences of ../shared/datasets through the native and the COLMAP engines, side
by side (run by hand, prints markdown).

ocamcalib_miniomni (catadioptric) and urban_fisheye2 (fisheye): the camera is calibrated from the
images in which the checkerboard is found (as scripts/real_reconstruction.py: sphere model,
radial-tangential distortion), the scene mask found as there (MiniOmni: omnisfm.sfm.masks.
scene_mask; Fisheye2: the image circle), then every image goes through each engine (native:
SIFT matching on rays and the incremental mapper; colmap-*: SIFT (COLMAP's, inside the mask) in the
COLMAP database as equirectangular pixels of the rays, COLMAP's exhaustive matcher, verification
on rays, COLMAP's mapper) and the GTSAM refinement (intrinsics with the calibration's prior).
Per engine: images registered, points, mean track length, observations, RMS angular and
reprojection error after the refinement, the median and largest relative-rotation difference
against the board poses of the calibration over the image pairs, and the wall time. For Fisheye2 the virtual equirectangular
camera's poles are chosen from the calibration's rays (omnisfm.geometry.equirect.
equirect_for_camera): the share of the visible rays within 30 deg of each camera axis is printed.

    python scripts/real_engines.py [--sets miniomni,fisheye2,jy]
                                   [--engines native,colmap-incremental,colmap-global,colmap-incremental+opencv]

(ENGINE+opencv: the same engine with OpenCV's SIFT instead of COLMAP's, pycolmap.FeatureExtractor.)

jy: the JY fisheye stereo pairs as one rig (run_jy; ENGINE+opencv does not apply): per engine and
cam_from_rig estimated / known, frames registered, the rig's baseline and rotation against the
calibration's and the board's square size and right angle, as scripts/rig_reconstruction.py.

Wall times on the shared machine (2 cores) under load.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from real_reconstruction import DATASETS, MULTI_VIEW, board_rotation_check, recon_row  # noqa: E402

from calib import calibrate as C  # noqa: E402
from calib import image_calibration as IC  # noqa: E402
from calib.detect import estimate_mirror_mask  # noqa: E402
from calib.targets.definitions import load_target  # noqa: E402
from omnisfm.geometry.equirect import equirect_for_camera  # noqa: E402
from omnisfm.sfm import colmap_engine as CE  # noqa: E402
from omnisfm.sfm import features as F  # noqa: E402
from omnisfm.sfm import pipeline as P  # noqa: E402
from omnisfm.sfm import refine as RF  # noqa: E402
from omnisfm.sfm.masks import scene_mask  # noqa: E402


def run_set(key: str, engines: list[str]) -> None:
    folder, spec, catadioptric = MULTI_VIEW[key]
    path = DATASETS / folder
    images = F.read_image_folder(path)
    names = list(images)
    target = load_target(spec)
    ic = IC.run(IC.ImageCalibrationOptions(distortion=C.Distortion.RADTAN), [path / n for n in names], target)
    cam = ic.result.camera
    if catadioptric:
        mask, desc = scene_mask(images)
    else:
        m, circ = estimate_mirror_mask([cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in images.values()])
        mask, desc = (None, "none") if m is None else (m > 0, f"image circle radius {circ[2]:.1f} px")
    eq, share = equirect_for_camera(cam, mask)
    axis = "xyz"[int(np.argmax(np.abs(eq.R_eq_from_cam[1])))]
    print(f"\n## {folder}: {len(names)} images, {cam.width} x {cam.height}, mask: {desc}\n")
    print(f"Virtual equirectangular camera {eq.width} x {eq.height}; visible rays within 30 deg of the camera's "
          f"x / y / z axis: {share[0]:.3f} / {share[1]:.3f} / {share[2]:.3f}; poles on {axis}\n")
    print("| engine | images registered | points | mean track length | observations | RMS angular error (deg) "
          "| RMS reprojection error (px) | median / max rotation difference to the board poses (deg) | wall time (s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for label in engines:
        engine, _, extractor = label.partition("+")
        opts = P.PipelineOptions(engine=P.Engine(engine), mask=P.MaskMode.GIVEN if mask is not None else P.MaskMode.NONE,
                                 refine=RF.RefineOptions(),
                                 colmap=CE.ColmapOptions(extractor=CE.Extractor(extractor or "colmap")))
        with tempfile.TemporaryDirectory(prefix=f"real-{key}-") as ws:
            t0 = time.perf_counter()
            out = P.run(opts, P.PipelineInputs(camera=cam, camera_covariance=ic.result.intrinsics_covariance(),
                                               images=images, mask=mask,
                                               workspace=None if engine == "native" else ws))
            wall = time.perf_counter() - t0
        if out.final is None:
            print(f"| {label} | failed: {out.message} | | | | | | | {wall:.0f} |")
            continue
        row = recon_row(label, out.final, len(names))
        chk = board_rotation_check(out.final, ic.result.images, IC.board_turn(target))
        print(f"{row} {chk[2]:.3f} / {chk[3]:.3f} ({chk[0]} images) | {wall:.0f} |" if chk else f"{row} | {wall:.0f} |",
              flush=True)


def run_jy(engines: list[str]) -> None:
    """The JY stereo pairs as one rig (scripts/rig_reconstruction.py: each camera calibrated from its
    board images, the board corners the tracks, a frame per pair, the right camera's cam_from_rig
    estimated or known) through each engine: native (the incremental mapper with rigs), colmap-*
    (the COLMAP engine with the rigs as COLMAP rigs and frames, then the GTSAM refinement with the
    rig constraints, intrinsics held at the calibrations as the native mapper holds them)."""
    from rig_reconstruction import RIG_HEADER, rig_inputs, rig_row, rig_tracks
    from stereo_rig_check import calibrate_jy, calibration_rig_pose

    from omnisfm.sfm import incremental as RC

    rig = calibrate_jy()
    if rig is None:
        return
    R_cal, t_cal = calibration_rig_pose(rig)
    tracks, image_camera, image_frame = rig_tracks(rig)
    cameras = {0: rig.left, 1: rig.right}
    n_images = len(set(tracks.image))
    print(f"\n## opencv_fisheye_stereo_JY: {len(rig.pairs)} pairs as one rig (board corners as tracks); calibration's "
          f"rig: baseline {1000 * np.linalg.norm(t_cal):.2f} mm, rotation {np.degrees(np.linalg.norm(cv2.Rodrigues(R_cal)[0])):.3f} deg\n")
    print(RIG_HEADER)
    for engine in [e for e in engines if "+" not in e]:
        for mode in ("estimated", "known"):
            rigs = rig_inputs(mode, R_cal, t_cal)
            t0 = time.perf_counter()
            if engine == "native":
                res = RC.run(RC.ReconstructOptions(sigma_px=0.5), cameras, tracks, image_camera=image_camera,
                             rigs=rigs, image_frame=image_frame)
                rec, msg = res.reconstruction, res.message
            else:
                opts = P.PipelineOptions(engine=P.Engine(engine), mask=P.MaskMode.NONE,
                                         colmap=CE.ColmapOptions(sigma_px=0.5),
                                         refine=RF.RefineOptions(intrinsics=RF.IntrinsicsMode.FIXED, pixel_sigma=0.5))
                with tempfile.TemporaryDirectory(prefix="real-jy-") as ws:
                    out = P.run(opts, P.PipelineInputs(camera=cameras, tracks=tracks, image_camera=image_camera,
                                                       rigs=rigs, image_frame=image_frame, workspace=ws))
                rec, msg = out.final if out.success else None, out.message
                mapped = out.reconstruction.reconstruction if out.reconstruction is not None else None
                if mapped is not None and mapped.frames:
                    print(rig_row(f"{engine} (COLMAP's model, before the refinement)", mode, mapped, n_images, rig,
                                  R_cal, t_cal, float("nan")), flush=True)
            wall = time.perf_counter() - t0
            if rec is None or not rec.frames:
                print(f"| {engine} | {mode} | failed: {msg} | | | | | | | | | | {wall:.1f} |", flush=True)
                continue
            print(rig_row(engine, mode, rec, n_images, rig, R_cal, t_cal, wall), flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", default="miniomni,fisheye2")
    ap.add_argument("--engines", default="native,colmap-incremental,colmap-global,colmap-incremental+opencv",
                    help="comma separated; ENGINE+opencv: OpenCV's SIFT instead of COLMAP's")
    args = ap.parse_args(argv)
    import pycolmap

    pycolmap.logging.minloglevel = 2
    if not Path(DATASETS).is_dir():
        print(f"{DATASETS} not found")
        return 1
    for key in args.sets.split(","):
        if key == "jy":
            run_jy(args.engines.split(","))
        else:
            run_set(key, args.engines.split(","))
    return 0


if __name__ == "__main__":
    sys.exit(main())

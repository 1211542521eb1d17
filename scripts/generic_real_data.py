#!/usr/bin/env python3
"""Generic calibration on real image sets (Ramalingam and Sturm 2017): camera-type detection on
dense correspondences from board images, and the JY stereo rig as one axial camera.

1. Central: ocamcalib_fisheye190 (a 190-degree fisheye, static camera, 8 images of a moving
   7x6 checkerboard). A fisheye lens is central up to the motion of its entrance pupil with the
   field angle, a fraction of a millimetre to a millimetre for small lenses, against boards at
   20-50 cm: at the detection noise it should be detected as central. Dense correspondences:
   calib.generic.dense (homography of the 9 nearest corners, 8 px grid), the three images whose
   boards overlap most; the samples' pixels give the pixel-cluster starts
   (calib.generic.camera_type).
2. Axial: opencv_fisheye_stereo_JY, the left and right cameras as one camera: each left/right
   pair is one view (the same board pose), its two images side by side as one image (right pixels
   shifted by the image width; the two halves are interpolated separately). The right images'
   board labelling is turned by 180 degrees where it disagrees with the left one
   (scripts/stereo_rig_check.py's calibrate_rig, calib.image_calibration.stereo_turns), so that
   each view has one board frame. The
   three pairs are those whose common board region is largest in the smaller of the two halves.
3. The rig calibrated as one axial camera (calib.generic.camera_type.calibrate_model, "axial"):
   its axis, in the first pair's board frame (of the two mirror solutions of planar objects, the
   one on the cameras' side of the board), against the two camera centres from the
   project's sphere-model calibration of each camera from its 34 images (the centres in that
   board frame: C = -R_cam_from_board^T t_cam_from_board); the distance of each centre to the axis
   and the baseline |C_right - C_left| (scripts/stereo_rig_check.py computes the same baseline).

    python3 scripts/generic_real_data.py [--step 8] [--jy-step 16]
"""
from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from calib.detect import detect_images  # noqa: E402
from calib.generic.camera_type import calibrate_model, detect_camera_type  # noqa: E402
from calib.generic.dense import DenseOptions, dense_from_detections, interpolate_board, pixel_grid  # noqa: E402
from calib.io.manifest import real_set  # noqa: E402
from calib.targets.definitions import load_target  # noqa: E402

def show(res) -> None:
    print(f"  {res.n_samples} samples, {res.n_views} views, {'planar' if res.planar else '3D'}; noise estimate "
          f"{1e3 * res.sigma:.3f} mm")
    print("  | model | linear | rank r/n | RMS mm | params | BIC |")
    print("  |---|---|---|---|---|---|")
    for e in res.evidence:
        print(f"  | {e.model} | {'ok' if e.linear_ok else 'failed'} | {e.null_dim}/{e.n_coefficients} | "
              f"{1e3 * e.rms:.4f} | {e.n_params} | {e.bic:.0f} |")
    print(f"  verdict: **{res.verdict}**")


def central_set(name: str, step: float):
    rs = real_set(name)
    corr, rep = detect_images(rs.path(), load_target(rs.board))
    d = dense_from_detections(corr, rs.width, rs.height, DenseOptions(step=step))
    print(f"\n## {name}: {rep.n_usable} of {len(rep.images)} images with the board; views {', '.join(d.names)}")
    res = detect_camera_type(d.points, pixels=d.pixels)
    show(res)
    return res


def jy_views(rig, names, width: int):
    """Per pair: (composite pixels, board points in the left labelling, half labels); the rig's
    right calibration is already relabelled to the left's (calibrate_rig)."""
    out = []
    for name in names:
        parts = []
        for side, du in (("left", 0.0), ("right", float(width))):
            ic = rig.calibrations[side]
            sel = ic.correspondences.image == name
            X = ic.correspondences.points[sel]
            parts.append((ic.correspondences.pixels[sel] + [du, 0.0], X, np.full(int(sel.sum()), side)))
        out.append(tuple(np.concatenate(p) for p in zip(*parts)))
    return out


def jy_dense(rig, width: int, height: int, step: float, n_views: int = 3):
    """Dense correspondences of the rig seen as one camera (module docstring, 2): the n_views pairs
    maximising the smaller half's common coverage. Returns (points, pixels, names)."""
    grid = pixel_grid(2 * width, height, step)
    views = jy_views(rig, rig.pairs, width)
    opts = DenseOptions(step=step)
    interp = [interpolate_board(p, X, grid, g, opts) for p, X, g in views]
    cov = np.array([ok for _, ok in interp])
    left = grid[:, 0] < width
    best, best_n = None, -1
    for combo in itertools.combinations(range(len(views)), n_views):
        common = np.all(cov[list(combo)], axis=0)
        m = min(int(np.count_nonzero(common & left)), int(np.count_nonzero(common & ~left)))
        if m > best_n:
            best, best_n = combo, m
    common = np.all(cov[list(best)], axis=0)
    P = np.stack([interp[v][0][common] for v in best], axis=1)
    return P, grid[common], [rig.pairs[v] for v in best], left[common]


def centres_in_board(rig, name):
    """Left and right camera centres (m) in pair `name`'s board frame (left labelling)."""
    li = rig.calibrations["left"].result.images[name]
    ri = rig.calibrations["right"].result.images[name]
    Rl, tl = li.R_cam_from_world, li.t_cam_from_world
    Rr, tr = ri.R_cam_from_world, ri.t_cam_from_world
    return -Rl.T @ tl, -Rr.T @ tr


def line_distance(p, a, x) -> float:
    w = x - p
    return float(np.linalg.norm(w - (w @ a) * a))


def jy(step: float):
    from stereo_rig_check import calibrate_rig

    rs = real_set("opencv_fisheye_stereo_JY")
    t0 = time.time()
    rig = calibrate_rig(rs.path(), rs.board)
    print(f"\n## opencv_fisheye_stereo_JY as one camera (left | right side by side); {len(rig.pairs)} pairs; "
          f"both cameras calibrated in {time.time() - t0:.0f} s")
    P, px, names, left = jy_dense(rig, rs.width, rs.height, step)
    print(f"  pairs {', '.join(names)}: {int(left.sum())} samples in the left half, {int((~left).sum())} in the right")
    res = detect_camera_type(P, pixels=px)
    show(res)
    cal = calibrate_model(P, "axial", pixels=px)
    if not cal.ok:
        print(f"  axial calibration failed: {cal.reason}")
        return res, None
    a = cal.axis_dir / np.linalg.norm(cal.axis_dir)
    p = np.asarray(cal.axis_point, float)
    cl, cr = centres_in_board(rig, names[0])
    # planar objects determine the camera up to a reflection in the first object's plane (Sect. 2.4,
    # the two mirror solutions; the generic algorithms put the camera at Z > 0): take the one on
    # the side of the board where the calibrated centres are
    ray_side = float(np.mean(cal.origins[:, 2]))
    if ray_side * (cl[2] + cr[2]) < 0:
        M = np.diag([1.0, 1.0, -1.0])
        p, a = M @ p, M @ a
        print("  (the mirror solution, reflected in the first board's plane, is the one on the cameras' side)")
    dl, dr = line_distance(p, a, cl), line_distance(p, a, cr)
    ang = np.degrees(np.arccos(min(1.0, abs(a @ (cr - cl)) / np.linalg.norm(cr - cl))))
    print(f"  axial calibration: RMS point-ray distance {1e3 * cal.rms_distance:.3f} mm")
    print(f"  sphere-model centres (pair {names[0]}'s board frame): left {np.round(1e3 * cl, 1).tolist()} mm, "
          f"right {np.round(1e3 * cr, 1).tolist()} mm; baseline {1e3 * np.linalg.norm(cr - cl):.2f} mm")
    print(f"  distance to the generic axis: left centre {1e3 * dl:.2f} mm, right centre {1e3 * dr:.2f} mm; "
          f"angle between the axis and the baseline {ang:.2f} deg")
    return res, (dl, dr)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=8.0, help="grid step (px) for the central set")
    ap.add_argument("--jy-step", type=float, default=16.0, help="grid step (px) for the JY rig (1280 x 800 halves)")
    ap.add_argument("--skip-jy", action="store_true")
    ap.add_argument("--skip-central", action="store_true")
    a = ap.parse_args()
    t0 = time.time()
    if not a.skip_central:
        central_set("ocamcalib_fisheye190", a.step)
    if not a.skip_jy:
        jy(a.jy_step)
    print(f"\n{time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()

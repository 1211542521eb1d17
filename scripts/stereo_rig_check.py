#!/usr/bin/env python3
"""Metric check of the JY fisheye stereo rig (../shared/datasets/opencv_fisheye_stereo_JY) by the
two-view pipeline. Prints markdown.

1. Each camera is calibrated alone from its 34 board images (calib.image_calibration, sphere
   model with radial-tangential distortion, 8x6 inner corners, 24.4 mm squares).
2. For each left/right pair, the board corners detected in both images are the matched points
   (track id = corner id; the board is nothing more than a source of matches here). The 8x6 board
   has an even number of inner corners in total, so the detector cannot tell a 180-degree turn of
   the board: where the left and right labellings disagree, the right one is turned (id k ->
   47 - k) by the library (calib.image_calibration.stereo_turns: the labelling whose rig rotation
   from the two calibrations' board poses agrees with the consensus of all pairs; turn_views
   relabels the right calibration).
3. Two-view reconstruction of each pair: rays (each camera's own calibration), essential matrix
   (omnisfm.relative_pose, RANSAC on rays, 3 px inlier threshold expressed as an angle, no
   zero-baseline test: see two_view),
   triangulation (omnisfm.triangulation), then the GTSAM bundle (omnisfm.bundle) with TWO cameras
   (left intrinsics for the left image, right for the right), intrinsics held at the calibration,
   the left camera fixed and the baseline held at 1.
4. Scale pair s: its board's mean neighbouring-corner distance (rows and columns) is set to
   24.4 mm, which gives the rig's baseline (mm) and relative rotation. With that metric rig and
   the intrinsics held, the board corners of every other pair are triangulated, and per board:
   square size = mean distance between neighbouring corners along rows and columns (mm), row and
   column pitch and the right angle from an affine grid fit X(i, j) = O + i a + j b (a: along
   rows, b: along columns; angle = angle(a, b)), planarity = RMS distance to the TLS plane (mm).
5. Every pair is taken as the scale pair in turn: the spread of the baseline and of the rotation
   over the choices, and the per-choice medians of the other pairs' figures.

The rig given directly by the two calibrations' board poses (R_r R_l^T, t_r - R R_l^T t_l, metric
through the calibration) is printed beside it as an independent reference.

    python scripts/stereo_rig_check.py [--scale-pair stereo_pair_000.jpg]
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib import calibrate as C  # noqa: E402
from calib import image_calibration as IC  # noqa: E402
from calib.camera.sphere import SphereCamera  # noqa: E402
from calib.targets.definitions import load_target  # noqa: E402
from omnisfm.bundle import adjust as B  # noqa: E402
from calib.camera.rays import lift_pixels, ray_covariances  # noqa: E402
from omnisfm.geometry.ransac import RansacOptions  # noqa: E402
from omnisfm.geometry.relative_pose import RelativePoseOptions, estimate_relative_pose  # noqa: E402
from omnisfm.geometry.triangulation import TriangulationOptions, triangulate  # noqa: E402
from calib.io.manifest import data_root  # noqa: E402

DATASETS = data_root()
JY_DIR = DATASETS / "opencv_fisheye_stereo_JY"
JY_TARGET = "checkerboard:8x6:0.0244"
SQUARE_MM = 24.4


def pixel_angle_deg(camera: SphereCamera, px: float) -> float:
    """Angle (deg) of `px` pixels near the image centre: (1 + xi) px / f."""
    return float(np.degrees((1.0 + camera.xi) * px / (0.5 * (camera.fx + camera.fy))))


def rot_angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b))))


# ------------------------------------------------------------------------------------------ rig data


@dataclass
class Rig:
    calibrations: dict  # side -> calib.image_calibration.ImageCalibration
    cols: int
    rows: int
    square: float  # metres
    pairs: list  # image names with the board in both images
    turned: dict  # image name -> the right labelling was turned to the left's (IC.stereo_turns)

    @property
    def left(self) -> SphereCamera:
        return self.calibrations["left"].result.camera

    @property
    def right(self) -> SphereCamera:
        return self.calibrations["right"].result.camera

    def corners(self, side: str, name: str) -> tuple[np.ndarray, np.ndarray]:
        ic = self.calibrations[side]
        sel = ic.correspondences.image == name
        return ic.corner_ids[sel], ic.correspondences.pixels[sel]

    def board_pixels(self, side: str, name: str) -> np.ndarray:
        return self.corners(side, name)[1]

    def board_rig(self, name: str):
        """(R_right_from_left, t_right_from_left (m), turned) from the calibrations' board poses
        (the right calibration in the left's labelling). None if the board is not in both."""
        li = self.calibrations["left"].result.images.get(name)
        ri = self.calibrations["right"].result.images.get(name)
        if li is None or ri is None:
            return None
        R = ri.R_cam_from_world @ li.R_cam_from_world.T
        return R, ri.t_cam_from_world - R @ li.t_cam_from_world, self.turned.get(name, False)

    def matched_corners(self, name: str):
        """(ids in the left labelling, left pixels, right pixels, turned) of the corners in both."""
        il, pl = self.corners("left", name)
        ir, pr = self.corners("right", name)
        common, a, b = np.intersect1d(il, ir, return_indices=True)
        return common, pl[a], pr[b], self.turned.get(name, False)


def calibrate_rig(folder: Path = JY_DIR, spec: str = JY_TARGET, names: list[str] | None = None) -> Rig:
    """Calibrate left and right separately (all images, or the given names)."""
    target = load_target(spec)
    cols, rows = target.faces[0].corner_grid
    square = float(np.linalg.norm(target.points[1] - target.points[0]))
    cals = {}
    for side in ("left", "right"):
        paths = sorted((folder / side).glob("*.jpg")) if names is None else [folder / side / n for n in names]
        cals[side] = IC.run(IC.ImageCalibrationOptions(distortion=C.Distortion.RADTAN), paths, target)
    pairs = sorted(set(cals["left"].result.images) & set(cals["right"].result.images))
    turn = IC.board_turn(target)
    turned = IC.stereo_turns(cals["left"], cals["right"], turn) if turn is not None else {}
    cals["right"] = IC.turn_views(cals["right"], [n for n, f in turned.items() if f], turn) if turned else cals["right"]
    return Rig(cals, cols, rows, square, pairs, turned)


# ------------------------------------------------------------------------------------------ geometry


@dataclass
class TwoView:
    name: str
    ids: np.ndarray
    R: np.ndarray  # right_from_left
    t: np.ndarray  # unit baseline
    points: np.ndarray  # (N, 3) in the left camera frame, unit baseline
    point_ids: np.ndarray
    rms_px: float
    n_inliers: int
    flipped: bool


def _rays(rig: Rig, pl: np.ndarray, pr: np.ndarray):
    r1, ok1 = lift_pixels(rig.left, pl)
    r2, ok2 = lift_pixels(rig.right, pr)
    return r1, r2, ok1 & ok2


def two_view(rig: Rig, name: str, seed: int = 0, free_intrinsics: tuple = ()) -> TwoView | None:
    """Essential matrix, triangulation and two-camera bundle of one pair (module docstring, 3)."""
    ids, pl, pr, flipped = rig.matched_corners(name)
    r1, r2, ok = _rays(rig, pl, pr)
    ids, pl, pr, r1, r2 = ids[ok], pl[ok], pr[ok], r1[ok], r2[ok]
    if len(ids) < 8:
        return None
    thr = pixel_angle_deg(rig.left, 3.0)
    # pure_rotation_ratio > 1: no zero-baseline test. A board far from the rig spans a small angle,
    # and a rotation alone then explains most corners within 3 px (stereo_pair_025: 92 %) although
    # the full model fits them all; the baseline is known to be nonzero here.
    rel = estimate_relative_pose(r1, r2, RelativePoseOptions(max_angular_error_deg=thr, ransac=RansacOptions(seed=seed),
                                                             pure_rotation_ratio=1.01),
                                 covariances=(ray_covariances(rig.left, r1), ray_covariances(rig.right, r2)))
    if not rel.success:
        return None
    m = rel.inlier_mask
    R, t = rel.R_cam2_from_cam1, rel.t_cam2_from_cam1
    tri = triangulate(np.stack([r1[m], r2[m]], axis=1), np.array([np.eye(3), R]), np.array([np.zeros(3), t]),
                      TriangulationOptions(min_angle_deg=0.05, max_error_deg=4 * thr))
    good = tri.success
    X, pid = tri.points_in_world[good], ids[m][good]
    k = len(X)
    problem = B.BundleProblem(
        cameras=[rig.left, rig.right], poses=[(np.eye(3), np.zeros(3)), (R, t)], image_camera=np.array([0, 1]),
        points_in_world=X, obs_image=np.r_[np.zeros(k, int), np.ones(k, int)], obs_point=np.r_[np.arange(k), np.arange(k)],
        obs_pixels=np.r_[pl[m][good], pr[m][good]])
    res = B.run(B.BundleOptions(free_intrinsics=tuple(free_intrinsics), fixed_image=0, scale_image=1,
                                scale_gauge=B.ScaleGauge.CAMERA_DISTANCE, compute_covariances=False,
                                point_covariances=False), problem)
    if not res.success:
        return None
    (R0, t0), (R1, t1) = res.poses
    R0, t0, R1, t1 = (np.asarray(v, float) for v in (R0, t0, R1, t1))
    # express in the left camera frame (the left pose is fixed at identity, but be exact)
    Rrl = R1 @ R0.T
    trl = t1 - Rrl @ t0
    Xl = res.points_in_world @ R0.T + t0
    s = np.linalg.norm(trl)
    return TwoView(name, ids, Rrl, trl / s, Xl / s, pid, float(res.final_rms_px), int(m.sum()), flipped)


def triangulate_with_rig(rig: Rig, name: str, R: np.ndarray, t: np.ndarray):
    """(ids, points (N, 3) in the left frame, in the units of t, RMS angular error deg) of the
    corners of `name` triangulated with a fixed rig."""
    ids, pl, pr, _ = rig.matched_corners(name)
    r1, r2, ok = _rays(rig, pl, pr)
    tri = triangulate(np.stack([r1[ok], r2[ok]], axis=1), np.array([np.eye(3), R]), np.array([np.zeros(3), t]),
                      TriangulationOptions(min_angle_deg=0.05, max_error_deg=1.0))
    g = tri.success
    return ids[ok][g], tri.points_in_world[g], float(np.sqrt(np.mean(tri.rms_error_deg[g] ** 2)))


def board_metrics(ids: np.ndarray, X: np.ndarray, cols: int, rows: int) -> dict:
    """Square size (mean neighbour distance), row / column pitch and angle of an affine grid fit,
    planarity (RMS to the TLS plane); lengths in the units of X."""
    i, j = ids % cols, ids // cols
    pos = {int(k): p for k, p in zip(ids, X)}
    d_row = [np.linalg.norm(pos[k + 1] - pos[k]) for k in pos if k % cols < cols - 1 and k + 1 in pos]
    d_col = [np.linalg.norm(pos[k + cols] - pos[k]) for k in pos if k + cols in pos]
    A = np.c_[np.ones(len(ids)), i, j]
    coef, *_ = np.linalg.lstsq(A, X, rcond=None)
    a, b = coef[1], coef[2]
    c = X.mean(axis=0)
    _, _, Vt = np.linalg.svd(X - c)
    planarity = float(np.sqrt(np.mean(((X - c) @ Vt[2]) ** 2)))
    d = np.r_[d_row, d_col]
    return {"square": float(d.mean()), "row": float(np.mean(d_row)), "col": float(np.mean(d_col)),
            "pitch_a": float(np.linalg.norm(a)), "pitch_b": float(np.linalg.norm(b)), "angle": angle_deg(a, b),
            "planarity": planarity, "n": int(len(ids)), "distance": float(np.linalg.norm(c))}


# ------------------------------------------------------------------------------------------ report


def mean_rotation(Rs) -> np.ndarray:
    return Rotation.from_matrix(np.asarray(Rs)).mean().as_matrix()


def calibration_rig_pose(rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """The calibrations' right_from_left (R, t metres): the mean over the pairs of the board poses."""
    boards = [rig.board_rig(n) for n in rig.pairs]
    return mean_rotation([b[0] for b in boards]), np.mean([b[1] for b in boards], axis=0)


def calibrate_jy() -> Rig | None:
    """The JY rig calibrated (calibrate_rig), or None (with a line saying so) when the set is absent."""
    if not JY_DIR.is_dir():
        print(f"{JY_DIR} not found")
        return None
    return calibrate_rig()


def summary_stats(v) -> str:
    v = np.asarray(v, float)
    return f"median {np.median(v):.4g}, mean {v.mean():.4g}, std {v.std():.3g}, min {v.min():.4g}, max {v.max():.4g}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale-pair", default=None, help="image name of the scale pair (default: the first pair)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    if not JY_DIR.is_dir():
        print(f"{JY_DIR} not found")
        return 1
    t0 = time.time()
    rig = calibrate_rig()
    print("# JY fisheye stereo rig: baseline, relative rotation and board measurements by the two-view pipeline\n")
    for side in ("left", "right"):
        ic = rig.calibrations[side]
        c = ic.result.camera
        print(f"- {side}: board in {len(ic.result.images)} images, {len(ic.correspondences)} corners, "
              f"{len(ic.rejected)} rejected, RMS {ic.result.rms_px:.3f} px; xi {c.xi:.4f}, fx {c.fx:.2f}, "
              f"fy {c.fy:.2f}, cx {c.cx:.2f}, cy {c.cy:.2f}, k1 {c.k1:.4f}, k2 {c.k2:.4f}, p1 {c.p1:.5f}, "
              f"p2 {c.p2:.5f}")
    print(f"- {len(rig.pairs)} pairs with the board in both images; calibration {time.time() - t0:.0f} s\n")

    views: dict[str, TwoView] = {}
    failed = []
    for name in rig.pairs:
        tv = two_view(rig, name, seed=args.seed)
        if tv is None:
            failed.append(name)
        else:
            views[name] = tv
    # baseline of each pair when it is the scale pair
    base = {}
    for name, tv in views.items():
        m = board_metrics(tv.point_ids, tv.points, rig.cols, rig.rows)
        base[name] = SQUARE_MM / m["square"]
    names = list(views)
    scale_pair = args.scale_pair or names[0]
    if scale_pair not in views:
        print(f"scale pair {scale_pair} unusable (choose from {', '.join(names)})")
        return 2
    tv_s = views[scale_pair]
    R_s, t_s = tv_s.R, tv_s.t * base[scale_pair]
    rv = Rotation.from_matrix(R_s).as_rotvec()
    board = [rig.board_rig(n) for n in names]
    Rb = mean_rotation([b[0] for b in board])
    tb = np.median([b[1] for b in board], axis=0) * 1000
    print(f"## Scale pair {scale_pair}\n")
    print(f"- baseline {np.linalg.norm(t_s):.3f} mm, t (right from left) {np.round(t_s, 3)} mm, direction "
          f"{np.round(tv_s.t, 4)}")
    print(f"- relative rotation {rot_angle_deg(R_s):.3f} deg, rotation vector {np.round(np.degrees(rv), 3)} deg "
          f"(right_from_left)")
    print(f"- two-view bundle RMS {tv_s.rms_px:.3f} px over {len(tv_s.point_ids)} corners")
    print(f"- reference, rig from the two calibrations' board poses (median over the pairs): baseline "
          f"{np.linalg.norm(tb):.3f} mm, rotation {rot_angle_deg(Rb):.3f} deg; the scale pair's rig differs by "
          f"{rot_angle_deg(R_s.T @ Rb):.3f} deg (R) and {angle_deg(t_s, tb):.3f} deg (t direction)\n")

    print("Per pair: the pair's own two-view rig (baseline if it were the scale pair, rotation, bundle RMS) and the "
          f"board measured with the scale pair's metric rig (lengths in mm, target {SQUARE_MM} mm, 90 deg).\n")
    print("| pair | corners | flipped | own baseline (mm) | own rotation (deg) | dR to scale pair (deg) | bundle RMS (px)"
          " | board distance (mm) | square (mm) | row pitch (mm) | column pitch (mm) | angle (deg) | planarity (mm)"
          " | triangulation RMS (deg) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    meas = {}
    for name in names:
        tv = views[name]
        ids, X, terr = triangulate_with_rig(rig, name, R_s, t_s)
        bm = board_metrics(ids, X, rig.cols, rig.rows)
        meas[name] = bm
        print(f"| {name}{' (scale)' if name == scale_pair else ''} | {bm['n']} | {'yes' if tv.flipped else 'no'} | "
              f"{base[name]:.3f} | {rot_angle_deg(tv.R):.3f} | {rot_angle_deg(tv.R.T @ R_s):.3f} | {tv.rms_px:.3f} | "
              f"{bm['distance']:.0f} | {bm['square']:.3f} | {bm['pitch_a']:.3f} | {bm['pitch_b']:.3f} | "
              f"{bm['angle']:.3f} | {bm['planarity']:.3f} | {terr:.4f} |")
    if failed:
        print(f"\nfailed pairs: {', '.join(failed)}")
    others = [n for n in names if n != scale_pair]
    sq = np.array([meas[n]["square"] for n in others])
    ang = np.array([meas[n]["angle"] for n in others])
    pl = np.array([meas[n]["planarity"] for n in others])
    print(f"\nOver the {len(others)} other pairs (scale pair {scale_pair}):\n")
    print(f"- square size (mm): {summary_stats(sq)}; median error {100 * (np.median(sq) / SQUARE_MM - 1):+.3f} %")
    print(f"- right angle (deg): {summary_stats(ang)}; median |angle - 90| {np.median(np.abs(ang - 90)):.3f} deg")
    print(f"- planarity RMS (mm): {summary_stats(pl)}")

    # every pair as the scale pair
    print("\n## Every pair as the scale pair\n")
    bl = np.array([base[n] for n in names])
    Rm = mean_rotation([views[n].R for n in names])
    tm = np.mean([views[n].t for n in names], axis=0)
    tm /= np.linalg.norm(tm)
    dR = np.array([rot_angle_deg(Rm.T @ views[n].R) for n in names])
    dt = np.array([angle_deg(views[n].t, tm) for n in names])
    print(f"- baseline (mm): {summary_stats(bl)} (std {100 * bl.std() / bl.mean():.3f} % of the mean)")
    dist = np.array([meas[n]["distance"] for n in names])
    groups = [(0, 300), (300, 450), (450, np.inf)]
    print("- baseline by the scale pair's board distance: " + "; ".join(
        f"{lo:.0f}-{hi:.0f} mm: {int(s.sum())} pairs, median {np.median(bl[s]):.2f} mm, std {bl[s].std():.2f} mm"
        for lo, hi in groups if (s := (dist >= lo) & (dist < hi)).any())
          + f" (correlation baseline / distance {np.corrcoef(bl, dist)[0, 1]:+.2f})")
    print(f"- rotation: mean {rot_angle_deg(Rm):.3f} deg; deviation of each pair's R from the mean (deg): "
          f"{summary_stats(dR)}")
    print(f"- t direction: deviation from the mean (deg): {summary_stats(dt)}")
    med_sq, med_err, med_ang = [], [], []
    for s in names:
        R, t = views[s].R, views[s].t * base[s]
        sqs, angs = [], []
        for n in names:
            if n == s:
                continue
            # the metric board of pair n with rig s: the unit-baseline reconstruction with rig s's
            # rotation differs from the pair's own one, so triangulate again
            ids, X, _ = triangulate_with_rig(rig, n, R, t)
            bm = board_metrics(ids, X, rig.cols, rig.rows)
            sqs.append(bm["square"])
            angs.append(bm["angle"])
        med_sq.append(np.median(sqs))
        med_err.append(100 * (np.median(sqs) / SQUARE_MM - 1))
        med_ang.append(np.median(np.abs(np.array(angs) - 90)))
    med_err = np.array(med_err)
    print(f"- median square size of the other pairs, per choice of the scale pair (mm): {summary_stats(med_sq)}; "
          f"its error: {summary_stats(med_err)} %; within 0.3 % for {int(np.sum(np.abs(med_err) <= 0.3))} of "
          f"{len(names)} choices")
    print(f"- median |angle - 90| of the other pairs, per choice (deg): {summary_stats(med_ang)}; within 0.2 deg for "
          f"{int(np.sum(np.array(med_ang) <= 0.2))} of {len(names)} choices")
    print(f"\n({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

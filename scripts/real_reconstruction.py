#!/usr/bin/env python3
"""Multi-view reconstruction of the real omnidirectional image sets of ../shared/datasets, and the
relative pose of the JY fisheye stereo rig from SIFT matches. Prints markdown.

(a) ocamcalib_miniomni (small catadioptric camera) and urban_fisheye2 (fisheye): the camera is
    calibrated from the images in which the checkerboard is detected (sphere model, radial-
    tangential distortion, calib.image_calibration); then ALL images go through SIFT matching on
    rays (omnisfm.features.match_images, pairwise verification by the relative pose on rays),
    incremental SfM (omnisfm.reconstruct) and the joint GTSAM refinement (omnisfm.refine, xi, fx,
    fy, cx, cy free, outliers above 4 px removed). Reported: images registered, points, mean track
    length, RMS angular error (deg, over all observations: the angle between each observation's
    ray and the direction to its point) and RMS reprojection error (px, pixel distance), before and
    after the refinement. Written under --out: <set>/initial and <set>/refined reconstruction
    folders (omnisfm.reconstruction.write) and <set>.rrd (rerun).

    Independent check: the board is static in the room, so the calibration's board poses give the
    cameras' relative rotations; they are compared with the SfM rotations (median and max over
    image pairs seen by both). Both boards have an even number of inner corners in total (11+7,
    8+6): the detector cannot tell a 180-degree turn of the board from the unturned board, so each
    image's board pose is taken, of the two, as the one that agrees with the SfM rotation (a
    binary choice, 180 degrees apart; the agreement within it is what is measured).

    Mirror mask (catadioptric set): calib.detect.estimate_mirror_mask first. On MiniOmni it returns
    None (outside the rim is the bright mirror holder, not a dark background), so the rim is then
    found on the per-pixel standard deviation over the images (the room moves in the mirror, the
    holder and the camera's own reflection do not): Hough circle, refined by the steepest radial
    drop of the deviation and a robust circle fit; the static blob at the centre (the camera's
    reflection) is cut out too.

(b) opencv_fisheye_stereo_JY: left and right calibrated separately from their board images; for
    each of the 34 pairs, SIFT matches between the left and the right image, lifted with each
    camera's calibration, give the relative pose (omnisfm.relative_pose, RANSAC on rays, inlier
    threshold 3 px expressed as an angle). A static rig should give one pose: the spread over the
    pairs is the angle between each pair's R and the mean rotation, and between each pair's t
    direction and the mean direction. The inliers are split into those on the (moving) board
    (inside the detected corners' hull grown by 1.5 squares) and the rest (static background).
    The rig from the calibration's board poses (R_r R_l^T per pair) is given for comparison.

    python scripts/real_reconstruction.py [--out real_recon] [--sets miniomni,fisheye2,jy]
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib import calibrate as C  # noqa: E402
from calib import image_calibration as IC  # noqa: E402
from calib.detect import estimate_mirror_mask  # noqa: E402
from calib.targets.definitions import load_target  # noqa: E402
from omnisfm.sfm import features as F  # noqa: E402
from omnisfm.sfm import incremental as RC  # noqa: E402
from omnisfm.sfm import pipeline as P  # noqa: E402
from omnisfm.sfm.masks import scene_mask  # noqa: E402
from omnisfm.io import reconstruction as RIO  # noqa: E402
from omnisfm.sfm import refine as RF  # noqa: E402
from omnisfm.viz import log as viz  # noqa: E402
from calib.camera.rays import angle_between_deg, lift_pixels, ray_covariances  # noqa: E402
from omnisfm.geometry.ransac import RansacOptions  # noqa: E402
from omnisfm.geometry.relative_pose import RelativePoseOptions, estimate_relative_pose  # noqa: E402
from omnisfm.geometry.triangulation import TriangulationOptions, triangulate  # noqa: E402
from calib.io.manifest import data_root  # noqa: E402

DATASETS = data_root()

# key, folder, inline target (square size unknown / uncertain: it only scales the board poses)
MULTI_VIEW = {
    "miniomni": ("ocamcalib_miniomni", "checkerboard:11x7:0.03", True),
    "fisheye2": ("urban_fisheye2", "checkerboard:8x6:0.0325", False),
}
JY = ("opencv_fisheye_stereo_JY", "checkerboard:8x6:0.0244")


# ------------------------------------------------------------------------------------------ masks


# ------------------------------------------------------------------------------------------ statistics


def observation_errors(recon) -> tuple[np.ndarray, np.ndarray]:
    """Per observation: angle (deg) between its ray and the direction to its point, and pixel
    distance to the point's projection (NaN where not projectable)."""
    index = recon.point_index()
    ang, pix = [], []
    for name, im in recon.images.items():
        sel = recon.obs_image == name
        if not sel.any():
            continue
        cam = recon.cameras[im.camera]
        X = recon.points_in_world[[index[int(t)] for t in recon.obs_track[sel]]]
        uv = recon.obs_pixels[sel]
        rays, ok = cam.unproject(uv)
        d = X @ im.R_cam_from_world.T + im.t_cam_from_world
        a = np.full(len(uv), np.nan)
        a[ok] = angle_between_deg(rays[ok], d[ok])
        px, valid = cam.project_world(X, im.R_cam_from_world, im.t_cam_from_world)
        p = np.where(valid, np.linalg.norm(px - uv, axis=1), np.nan)
        ang.append(a)
        pix.append(p)
    return np.concatenate(ang), np.concatenate(pix)


def rms(v) -> float:
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    return float(np.sqrt(np.mean(v ** 2))) if len(v) else float("nan")


def recon_row(label: str, recon, n_images: int) -> str:
    a, p = observation_errors(recon)
    n_obs = recon.n_obs
    return (f"| {label} | {len(recon.images)} / {n_images} | {len(recon.track_ids)} | {n_obs.mean():.2f} | "
            f"{len(recon.obs_track)} | {rms(a):.3f} | {rms(p):.3f} |")


def rot_angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def board_rotation_check(recon, calib_images: dict, turn):
    """Compare the SfM rotations with the calibration's board rotations (see module docstring); the
    board labellings turned by 180 degrees are found by the library (calib.image_calibration.
    consistent_turns on world_from_board = R_sfm^T R_board, as labelled or turned).
    Returns (n images, n turned, median, max relative-rotation difference in deg) or None."""
    names = [n for n in recon.images if n in calib_images]
    if len(names) < 2:
        return None
    Rs = {n: recon.images[n].R_cam_from_world for n in names}
    Rb = {n: calib_images[n].R_cam_from_world for n in names}
    turned = np.zeros(len(names), bool)
    if turn is not None:
        cand = np.array([[Rs[n].T @ Rb[n], Rs[n].T @ Rb[n] @ turn.R] for n in names])
        turned, _, _ = IC.consistent_turns(cand)
        Rb = {n: Rb[n] @ turn.R if f else Rb[n] for n, f in zip(names, turned)}
    diffs = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            diffs.append(rot_angle_deg((Rs[b] @ Rs[a].T).T @ (Rb[b] @ Rb[a].T)))
    return len(names), int(turned.sum()), float(np.median(diffs)), float(np.max(diffs))


# ------------------------------------------------------------------------------------------ (a)


def run_multi_view(key: str, out: Path, seed: int) -> None:
    folder, spec, catadioptric = MULTI_VIEW[key]
    path = DATASETS / folder
    print(f"\n## {folder}\n")
    t0 = time.time()
    images = F.read_image_folder(path)
    names = list(images)
    target = load_target(spec)
    ic = IC.run(IC.ImageCalibrationOptions(distortion=C.Distortion.RADTAN), [path / n for n in names], target)
    cam = ic.result.camera
    n_board = len(ic.result.images)
    print(f"Calibration (board {spec}; the square size only scales the board poses): board in {n_board} of "
          f"{len(names)} images, {len(ic.correspondences)} corners, {len(ic.rejected)} rejected, "
          f"RMS {ic.result.rms_px:.3f} px ({time.time() - t0:.0f} s)"
          + (f"; not used: {', '.join(f'{k} ({v})' for k, v in ic.unusable.items())}" if ic.unusable else ""))
    print(f"xi {cam.xi:.4f}, fx {cam.fx:.2f}, fy {cam.fy:.2f}, cx {cam.cx:.2f}, cy {cam.cy:.2f}, k1 {cam.k1:.4f}, "
          f"k2 {cam.k2:.4f}, p1 {cam.p1:.5f}, p2 {cam.p2:.5f}\n")
    if catadioptric:
        m, desc = scene_mask(images)
        print(f"Mirror mask: {desc}\n")
    else:  # a circular fisheye: the image circle, when estimate_mirror_mask finds one
        m, circ = estimate_mirror_mask([cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in images.values()])
        m = None if m is None else m > 0
        print("Image-circle mask: " + ("none found" if m is None else
                                       f"estimate_mirror_mask, centre ({circ[0]:.1f}, {circ[1]:.1f}), radius "
                                       f"{circ[2]:.1f} px") + "\n")
    t0 = time.time()
    out_p = P.run(P.PipelineOptions(matching=F.MatchingOptions(seed=seed), mask=P.MaskMode.NONE if m is None else P.MaskMode.GIVEN,
                                    reconstruct=RC.ReconstructOptions(seed=seed), refine=RF.RefineOptions()),
                  P.PipelineInputs(camera=cam, camera_covariance=ic.result.intrinsics_covariance(), images=images,
                                   mask=m))
    tracks, report = out_p.tracks, out_p.matching
    verified = [p.n_verified for p in report.pairs if p.used]
    reasons: dict[str, list[str]] = {}
    for pr in report.pairs:
        if not pr.used:
            reasons.setdefault(pr.reason.split(":")[0], []).append(f"{pr.image_a}-{pr.image_b}".replace(".jpg", ""))
    n_dropped = len(report.pairs) - len(verified)
    print(f"Matching: {len(report.pairs)} pairs, {len(verified)} verified (median {np.median(verified):.0f} matches), "
          f"{n_dropped} dropped{(' (' + '; '.join(f'{r}: {len(v)} pairs' for r, v in reasons.items()) + ')') if n_dropped else ''}; "
          f"{len(set(tracks.track.tolist()))} tracks\n")
    for r, v in reasons.items():
        print(f"- dropped, {r}: {', '.join(v)}")
    if reasons:
        print()
    res, ref = out_p.reconstruction, out_p.refinement
    if res is None or not res.success:
        print(f"reconstruction failed: {out_p.message}")
        return
    rec = res.reconstruction
    print(f"{res.message}; {ref.message} ({time.time() - t0:.0f} s)\n")
    print("| stage | images registered | points | mean track length | observations | RMS angular error (deg) "
          "| RMS reprojection error (px) |")
    print("|---|---|---|---|---|---|---|")
    print(recon_row("incremental SfM", rec, len(names)))
    if ref.success:
        final = ref.reconstruction
        print(recon_row("refined", final, len(names)))
        c = final.cameras[0]
        print(f"\nRefined intrinsics: xi {c.xi:.4f}, fx {c.fx:.2f}, fy {c.fy:.2f}, cx {c.cx:.2f}, cy {c.cy:.2f} "
              f"(calibration: xi {cam.xi:.4f}, fx {cam.fx:.2f}, fy {cam.fy:.2f}, cx {cam.cx:.2f}, cy {cam.cy:.2f}); "
              f"{ref.message}")
        ag = ref.agreement.get(0)
        if ag:
            print(f"- moved from the calibration, in calibration sigmas: "
                  + ", ".join(f"{n} {v:+.2f}" for n, v in ag["moved_sigmas"].items())
                  + f"; Mahalanobis^2 {ag['mahalanobis2']:.2f} against the chi^2 99 % quantile {ag['quantile']:.2f} "
                    f"({ag['dof']} dof): {'agrees' if ag['agree'] else 'disagrees (the refinement warns)'}")
        for w in ref.warnings:
            print(f"- warning: {w}")
    else:
        final = rec
        print(f"\nrefinement failed: {ref.message}")
    for label, r in (("incremental", rec), ("refined", final)):
        chk = board_rotation_check(r, ic.result.images, IC.board_turn(target))
        if chk:
            n, fl, med, mx = chk
            print(f"- rotations against the board poses ({label}): {n} images, {n * (n - 1) // 2} pairs, "
                  f"relative-rotation difference median {med:.3f} deg, max {mx:.3f} deg "
                  f"({fl} board labellings turned by 180 deg)")
    out.mkdir(parents=True, exist_ok=True)
    RIO.write(out / key / "initial", rec)
    if ref.success:
        RIO.write(out / key / "refined", final)
    with viz.recording(out / f"{key}.rrd") as rr_rec:
        viz.log_reconstruction(rr_rec, rec, images=images, registration_order=res.registration_order)
        if ref.success:
            viz.log_refinement(rr_rec, rec, ref)
    print(f"\nwrote {out / key}/initial, {out / key}/refined and {out / (key + '.rrd')}")


# ------------------------------------------------------------------------------------------ (b)


def board_region(pixels: np.ndarray, shape, cols: int, rows: int, grow: float = 1.5) -> np.ndarray:
    """Mask (H, W) bool of the board: the corners' hull grown by `grow` squares."""
    hull = cv2.convexHull(pixels.astype(np.float32)).astype(np.int32)
    m = np.zeros(shape[:2], np.uint8)
    cv2.fillConvexPoly(m, hull, 255)
    hull_area = max(cv2.contourArea(hull.astype(np.float32)), 1.0)
    square = np.sqrt(hull_area / ((cols - 1) * (rows - 1)))
    k = int(np.ceil(2 * grow * square)) | 1
    m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    return m > 0


def mean_rotation(Rs: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(Rs).mean().as_matrix()


def run_stereo(seed: int) -> None:
    import stereo_rig_check as SR

    folder, spec = JY
    print(f"\n## {folder}: relative pose of the rig from SIFT matches, pair by pair\n")
    t0 = time.time()
    rig = SR.calibrate_rig(DATASETS / folder, spec)
    for side in ("left", "right"):
        ic = rig.calibrations[side]
        c = ic.result.camera
        print(f"- {side}: board in {len(ic.result.images)} images, RMS {ic.result.rms_px:.3f} px, xi {c.xi:.4f}, "
              f"fx {c.fx:.2f}, fy {c.fy:.2f}, cx {c.cx:.2f}, cy {c.cy:.2f}, k1 {c.k1:.4f}, k2 {c.k2:.4f}")
    print(f"  ({time.time() - t0:.0f} s)\n")
    target = load_target(spec)
    cols, rows = target.faces[0].corner_grid
    rng = np.random.default_rng(seed)
    fopts = F.FeatureOptions()
    rows_out, Rs, ts, Rb, tb, tb_metric = [], [], [], [], [], []
    for name in rig.pairs:
        L = cv2.imread(str(DATASETS / folder / "left" / name))
        Rimg = cv2.imread(str(DATASETS / folder / "right" / name))
        fl, fr = F.detect_features(L, None, fopts), F.detect_features(Rimg, None, fopts)
        m = F.match_descriptors(fl.descriptors, fr.descriptors, fopts)
        r1, ok1 = lift_pixels(rig.left, fl.pixels[m[:, 0]])
        r2, ok2 = lift_pixels(rig.right, fr.pixels[m[:, 1]])
        ok = ok1 & ok2
        m, r1, r2 = m[ok], r1[ok], r2[ok]
        thr = SR.pixel_angle_deg(rig.left, 3.0)
        rel = estimate_relative_pose(r1, r2, RelativePoseOptions(max_angular_error_deg=thr, ransac=RansacOptions(seed=rng)),
                                     covariances=(ray_covariances(rig.left, r1), ray_covariances(rig.right, r2)))
        bl = rig.board_pixels("left", name)
        on_board = board_region(bl, L.shape, cols, rows)
        uv = np.rint(fl.pixels[m[:, 0]]).astype(int)
        uv[:, 0] = np.clip(uv[:, 0], 0, L.shape[1] - 1)
        uv[:, 1] = np.clip(uv[:, 1], 0, L.shape[0] - 1)
        board = on_board[uv[:, 1], uv[:, 0]]
        ref = rig.board_rig(name)
        row = {"pair": name, "matches": len(m), "board": int(board.sum()), "success": rel.success,
               "message": rel.message}
        if rel.success:
            inl = rel.inlier_mask
            row.update(inliers=int(inl.sum()), inl_board=int((inl & board).sum()), R=rel.R_cam2_from_cam1,
                       t=rel.t_cam2_from_cam1, med_res=float(np.median(rel.residuals_deg[inl])))
            tri = triangulate(np.stack([r1[inl], r2[inl]], axis=1), np.array([np.eye(3), rel.R_cam2_from_cam1]),
                              np.array([np.zeros(3), rel.t_cam2_from_cam1]),
                              TriangulationOptions(min_angle_deg=0.0, max_error_deg=90.0))
            depth = np.linalg.norm(tri.points_in_world, axis=1)  # in baselines
            row.update(depth_board=depth[board[inl]], depth_bg=depth[~board[inl]])
            Rs.append(rel.R_cam2_from_cam1)
            ts.append(rel.t_cam2_from_cam1)
            if ref is not None:
                row["vs_board_R"] = rot_angle_deg(rel.R_cam2_from_cam1.T @ ref[0])
                row["vs_board_t"] = float(angle_between_deg(rel.t_cam2_from_cam1[None], ref[1][None])[0])
        if ref is not None:
            Rb.append(ref[0])
            tb.append(ref[1] / np.linalg.norm(ref[1]))
            tb_metric.append(ref[1])
        rows_out.append(row)
    Rm = mean_rotation(np.array(Rs))
    tm = np.mean(ts, axis=0)
    tm /= np.linalg.norm(tm)
    Rbm = mean_rotation(np.array(Rb))
    tbm = np.mean(tb, axis=0)
    tbm /= np.linalg.norm(tbm)
    print(f"Inlier threshold {SR.pixel_angle_deg(rig.left, 3.0):.3f} deg (3 px at the left image centre). "
          "dR, dt: angle of the pair's R and t direction from the mean over the pairs; 'vs board': from the rig "
          "given by the two calibrations' board poses of the same pair.\n")
    print("| pair | matches | on board | inliers | inliers on board | median residual (deg) | dR (deg) | dt (deg) "
          "| vs board R (deg) | vs board t (deg) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    dR, dt = [], []
    for row in rows_out:
        if not row["success"]:
            print(f"| {row['pair']} | {row['matches']} | {row['board']} | failed: {row['message']} | | | | | | |")
            continue
        a = rot_angle_deg(Rm.T @ row["R"])
        b = float(angle_between_deg(row["t"][None], tm[None])[0])
        dR.append(a)
        dt.append(b)
        print(f"| {row['pair']} | {row['matches']} | {row['board']} | {row['inliers']} | {row['inl_board']} | "
              f"{row['med_res']:.3f} | {a:.3f} | {b:.3f} | {row.get('vs_board_R', np.nan):.3f} | "
              f"{row.get('vs_board_t', np.nan):.3f} |")
    ok = [r for r in rows_out if r["success"]]
    inl = np.array([r["inliers"] for r in ok])
    inb = np.array([r["inl_board"] for r in ok])
    dRb = [rot_angle_deg(Rbm.T @ R) for R in Rb]
    dtb = [float(angle_between_deg(t[None], tbm[None])[0]) for t in tb]
    print(f"\nSIFT relative pose: {len(ok)} of {len(rows_out)} pairs; spread of R about the mean: median "
          f"{np.median(dR):.3f}, RMS {rms(dR):.3f}, max {np.max(dR):.3f} deg; of the t direction: median "
          f"{np.median(dt):.3f}, RMS {rms(dt):.3f}, max {np.max(dt):.3f} deg.")
    print(f"Mean SIFT rig: rotation {rot_angle_deg(Rm):.3f} deg, rotation vector "
          f"{np.degrees(Rotation.from_matrix(Rm).as_rotvec()).round(3)} deg"
          f", t direction {tm.round(4)}; it differs from the mean board rig by {rot_angle_deg(Rm.T @ Rbm):.3f} deg "
          f"(R) and {float(angle_between_deg(tm[None], tbm[None])[0]):.3f} deg (t).")
    print(f"Board-pose rig over the same pairs: spread of R median {np.median(dRb):.3f}, max {np.max(dRb):.3f} deg; "
          f"of t median {np.median(dtb):.3f}, max {np.max(dtb):.3f} deg.")
    base_m = float(np.median([np.linalg.norm(t) for t in tb_metric]))
    db = np.concatenate([r["depth_board"] for r in ok]) * base_m
    dg = np.concatenate([r["depth_bg"] for r in ok]) * base_m
    print(f"Inliers on the board: {inb.sum()} of {inl.sum()} ({100 * inb.sum() / inl.sum():.0f} %; per pair median "
          f"{100 * np.median(inb / inl):.0f} %): the static background dominates. Triangulated with each pair's "
          f"pose and the board rig's baseline ({1000 * base_m:.1f} mm), the board inliers lie at median "
          f"{np.median(db):.2f} m, the background inliers at median {np.median(dg):.2f} m (quartiles "
          f"{np.percentile(dg, 25):.2f}-{np.percentile(dg, 75):.2f} m), i.e. ~{np.median(dg) / base_m:.0f} "
          f"baselines away: little parallax, so the rotation is well determined and the translation direction "
          f"much less.")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="real_recon", type=Path)
    ap.add_argument("--sets", default="miniomni,fisheye2,jy")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    if not DATASETS.is_dir():
        print(f"{DATASETS} not found")
        return 1
    print("# Real omnidirectional image sets: multi-view reconstruction and stereo-rig relative pose")
    for key in args.sets.split(","):
        if key in MULTI_VIEW:
            run_multi_view(key, args.out, args.seed)
        elif key == "jy":
            run_stereo(args.seed)
        else:
            print(f"unknown set {key}")
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

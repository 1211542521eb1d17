#!/usr/bin/env python3
"""Reproduce Puig et al. 2011, Sect. 6.3 in simulation: two omnidirectional images of the three-plane
target (210 x 294 mm faces, 144 points, plane angles 90.06 / 89.60 / 90.54 degrees), calibration
with the calibration stage (lifted DLT + ML on the two images of the known target), rays,
essential matrix and triangulation (omnisfm.reconstruct), joint refinement of poses and points
with the calibration fixed (omnisfm.refine), then measure-planes (omnisfm.measure) against the
target. Reports the plane-angle and point errors as ratios to the Cramer-Rao bound of the same
geometry at the same noise (scripts/plane_angle_bound.py: the full ML problem, points on their
planes for the angles, free points for the point error after the similarity alignment, the
intrinsics with the covariance of the calibration as a prior), and whether the reported 1-sigma of
the angles agrees with the observed scatter. The intrinsics are held at the calibration in the
refinement: the calibration comes from the same two images (of the known target), so taking its
covariance as a prior would count those observations twice; the reported 1-sigma then leaves out
the calibration's uncertainty, which the bound includes. The pixel noise is not given to the
pipeline (sigma0 estimated).

    python scripts/reproduce_puig_sfm.py [--trials 100] [--noise 1.0] [--distance 0.4] [--baseline 0.15]
    python scripts/reproduce_puig_sfm.py --rendered [--trials 5]   # through rendering + detection
"""
from __future__ import annotations

import argparse
import logging
import sys
import time

import numpy as np

from calib import calibrate as C
from calib.optim.blas import single_threaded_blas
from omnisfm.sim.target_views import ANGLES_DEG, puig_sfm_camera, puig_sfm_poses, puig_sfm_target
from calib.sim.three_planes import simulate
from omnisfm import measure as M
from omnisfm.sfm import incremental as RC
from omnisfm.sfm import refine as RF
from omnisfm.sfm.tracks import Tracks

from plane_angle_bound import fisher_bound, free_point_bound  # noqa: E402 (scripts/ is on sys.path)

PUIG_ANGLE_ERR, PUIG_POINT_ERR = 0.86, 1.03  # Puig et al. 2011, real images (for reference only)


def run_trial(rng, noise, distance, baseline):
    P, L, _ = puig_sfm_target()
    cam_true = puig_sfm_camera()
    poses = puig_sfm_poses(distance, baseline)
    sim = simulate(cam_true, poses, noise, rng, P, L)
    corr = sim.correspondences
    calib = C.run(C.CalibrationOptions(width=cam_true.width, height=cam_true.height), corr)
    # track id = target point index, so measure-planes can match the target
    index = {tuple(p): i for i, p in enumerate(P)}
    track = np.array([index[tuple(p)] for p in corr.points])
    tracks = Tracks(corr.image.copy(), track, corr.pixels.copy(), corr.plane.copy())
    rec = RC.run(RC.ReconstructOptions(seed=int(rng.integers(1 << 30))), calib.camera, tracks)  # noise unknown
    if not rec.success:
        return None, rec.message
    ref = RF.run(RF.RefineOptions(intrinsics=RF.IntrinsicsMode.FIXED, outlier_threshold_px=None), rec.reconstruction)
    if not ref.success:
        return None, ref.message
    target = {i: p for i, p in enumerate(P)}
    labels = {i: str(lab) for i, lab in enumerate(L)}
    meas = M.run(M.MeasureOptions(), ref.reconstruction, target, labels, joint=ref.joint)
    ang = {a.planes: a for a in meas.angles}
    errs = [(ang[k].deg - v, ang[k].sigma_deg) for k, v in ANGLES_DEG.items()]
    return {"angle_err": np.array([e for e, _ in errs]), "angle_sigma": np.array([s for _, s in errs]),
            "point_err_mm": float(meas.point_errors_mm.mean()),
            "point_rms_mm": float(np.sqrt(np.mean(meas.point_errors_mm ** 2))), "calib_rms": calib.rms_px,
            "xi": calib.camera.xi, "n_points": len(ref.reconstruction.track_ids), "calib_cov": calib.covariance}, ""


def rendered_trial(seed, distance, baseline):
    """The same through the image pipeline: render the default ChArUco corner target (Puig et al.'s
    geometry is not printable as ChArUco, so the shipped corner target stands in), detect,
    calibrate from the detections, reconstruct from the detected corners, refine, measure."""
    import tempfile
    from pathlib import Path

    import cv2

    from calib import image_calibration as IC
    from calib.targets.definitions import load_target
    from calib.sim.render import render

    target = load_target("corner-charuco")
    cam = puig_sfm_camera()
    poses = puig_sfm_poses(distance, baseline)
    with tempfile.TemporaryDirectory() as d:
        for k, (name, (R, t)) in enumerate(poses.items()):
            img = render(cam, target, R, t, supersample=2, blur_sigma=0.7, noise_sigma=2.0, seed=seed * 10 + k)
            cv2.imwrite(str(Path(d) / f"{name}.png"), img)
        ic = IC.run(IC.ImageCalibrationOptions(calibration=C.CalibrationOptions(width=cam.width, height=cam.height)),
                    d, target)
    corr = ic.correspondences
    tracks = Tracks(corr.image.copy(), ic.corner_ids.astype(int), corr.pixels.copy(), corr.plane.copy())
    rec = RC.run(RC.ReconstructOptions(sigma_px=0.3, seed=seed), ic.result.camera, tracks)
    if not rec.success:
        return None, rec.message
    ref = RF.run(RF.RefineOptions(free_intrinsics=(), pixel_sigma=0.3, outlier_threshold_px=None), rec.reconstruction)
    tp = {int(i): p for i, p in zip(target.ids, target.points)}
    tl = {int(i): str(lab) for i, lab in zip(target.ids, target.labels)}
    meas = M.run(M.MeasureOptions(), ref.reconstruction, tp, tl)
    return {"angles": meas.angles, "point_err_mm": float(meas.point_errors_mm.mean()), "calib_rms": ic.result.rms_px,
            "n_points": len(ref.reconstruction.track_ids)}, ""


@single_threaded_blas
def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--noise", type=float, default=1.0)
    ap.add_argument("--distance", type=float, default=0.40)
    ap.add_argument("--baseline", type=float, default=0.15)
    ap.add_argument("--seed", type=int, default=63)
    ap.add_argument("--rendered", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    t0 = time.perf_counter()
    if args.rendered:
        print(f"# Puig et al. 2011, Sect. 6.3 through rendered images ({args.trials} trials)\n")
        print("| trial | corners | calib RMS px | angles (deg, true 90 each) | mean point error mm |")
        print("|---|---|---|---|---|")
        errs = []
        for k in range(args.trials):
            r, msg = rendered_trial(args.seed + k, args.distance, args.baseline)
            if r is None:
                print(f"| {k} | failed: {msg} | | | |")
                continue
            errs.append([abs(a.deg - 90.0) for a in r["angles"]] + [r["point_err_mm"]])
            print(f"| {k} | {r['n_points']} | {r['calib_rms']:.3f} | "
                  + ", ".join(f"{a.deg:.3f}+-{a.sigma_deg:.3f}" for a in r["angles"])
                  + f" | {r['point_err_mm']:.3f} |")
        e = np.array(errs)
        print(f"\nmean plane-angle error {e[:, :3].mean():.3f} deg, mean point error {e[:, 3].mean():.3f} mm "
              f"({time.perf_counter() - t0:.0f} s)")
        return 0
    rng = np.random.default_rng(args.seed)
    res, fails = [], []
    for _ in range(args.trials):
        r, msg = run_trial(rng, args.noise, args.distance, args.baseline)
        (res.append(r) if r is not None else fails.append(msg))
    ae = np.array([r["angle_err"] for r in res])
    asig = np.array([r["angle_sigma"] for r in res])
    pe = np.array([r["point_err_mm"] for r in res])
    print(f"# Puig et al. 2011, Sect. 6.3 in simulation: {args.trials} trials, noise {args.noise} px, cameras "
          f"{args.distance * 100:.0f} cm from the corner, baseline {args.baseline * 100:.0f} cm\n")
    print(f"trials that reconstructed: {len(res)} / {args.trials}" + (f" (failures: {set(fails)})" if fails else ""))
    print("\n| | alpha (a-b) | beta (a-c) | gamma (b-c) | all |")
    print("|---|---|---|---|---|")
    print("| true (deg) | " + " | ".join(f"{v:.2f}" for v in ANGLES_DEG.values()) + " | |")
    print("| mean abs error (deg) | " + " | ".join(f"{v:.4f}" for v in np.abs(ae).mean(0)) + f" | {np.abs(ae).mean():.4f} |")
    print("| RMS error (deg) | " + " | ".join(f"{v:.4f}" for v in np.sqrt((ae**2).mean(0))) + " | |")
    print("| mean reported 1-sigma (deg) | " + " | ".join(f"{v:.4f}" for v in asig.mean(0)) + " | |")
    z = ae / asig
    print("| std of error / sigma | " + " | ".join(f"{v:.3f}" for v in z.std(0)) + f" | {z.std():.3f} |")
    # the bound of this geometry at this noise, the calibration's mean covariance as the prior
    P_, L_, normals = puig_sfm_target()
    cam, poses = puig_sfm_camera(), puig_sfm_poses(args.distance, args.baseline)
    cov = np.mean([r["calib_cov"] for r in res], axis=0)
    bound, _, Q = fisher_bound(cam, poses, P_, L_, normals, args.noise, cov, pairs=tuple(ANGLES_DEG))
    pbound_mm = 1000.0 * free_point_bound(cam, poses, P_, args.noise, cov, Q)
    b = np.array([bound[k] for k in ANGLES_DEG])
    rms = np.sqrt((ae ** 2).mean(0))
    prms = np.sqrt(np.mean(np.array([r["point_rms_mm"] for r in res]) ** 2))
    print("| Cramer-Rao bound (deg) | " + " | ".join(f"{v:.4f}" for v in b) + " | |")
    print("| RMS error / bound | " + " | ".join(f"{v:.2f}" for v in rms / b) + " | |")
    print(f"\nRMS point error after similarity alignment: {prms:.4f} mm, bound {pbound_mm:.4f} mm: ratio "
          f"{prms / pbound_mm:.2f} (mean {pe.mean():.4f} mm; Puig et al. 2011 on real images: {PUIG_POINT_ERR} mm)")
    print(f"plane-angle RMS error / bound: {', '.join(f'{v:.2f}' for v in rms / b)} (mean abs error "
          f"{np.abs(ae).mean():.4f} deg; Puig et al. 2011 on real images: {PUIG_ANGLE_ERR} deg)")
    print(f"calibration RMS {np.mean([r['calib_rms'] for r in res]):.3f} px, xi {np.mean([r['xi'] for r in res]):.4f}; "
          f"{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

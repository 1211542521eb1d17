#!/usr/bin/env python3
"""Are the refinement's reported covariances honest? Repeated synthetic trials through the whole
reconstruction + refinement pipeline, with 40 % or more of the observations behind the image
plane (z < 0).

For each trial: a seeded scene (points all around, xi = 1, f = 200 px, 1000 x 1000), 1 px noise,
incremental reconstruction, then the GTSAM refinement with xi, fx, fy, cx, cy free. Normalised
errors z = (estimate - truth) / reported sigma are collected for the intrinsics and for each
camera's rotation relative to the first (gauge) camera, in GTSAM's tangent convention (the
rotation part of the world_from_cam right perturbation). For honest covariances each z has unit
variance; the target is within 20 %. The share of |z| < 3 is printed too.

    python scripts/check_refine_covariance.py [--trials 100]
"""
from __future__ import annotations

import argparse
import logging
import sys
import time

import numpy as np

from calib.camera import so3
from omnisfm.sim.scenes import behind_fraction, default_camera, random_scene
from omnisfm.sfm import incremental as RC
from omnisfm.sfm import refine as RF

NAMES = ("xi", "fx", "fy", "cx", "cy")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--images", type=int, default=5)
    ap.add_argument("--points", type=int, default=400)
    ap.add_argument("--seed", type=int, default=1000)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    cam = default_camera(xi=1.0, f=200.0)
    z_int = {n: [] for n in NAMES}
    z_rot = []
    behind, fails, costs_monotonic = [], 0, True
    t0 = time.perf_counter()
    for k in range(args.trials):
        scene = random_scene(cam, n_points=args.points, n_images=args.images, seed=args.seed + k)
        behind.append(behind_fraction(scene))
        rec = RC.run(RC.ReconstructOptions(seed=k), cam, scene.tracks())
        if not rec.success:
            fails += 1
            continue
        res = RF.run(RF.RefineOptions(outlier_threshold_px=None), rec.reconstruction)
        if not res.success:
            fails += 1
            continue
        hist = res.reconstruction.summary["refinement"]["cost_history"]
        costs_monotonic &= all(b <= a * (1 + 1e-12) for a, b in zip(hist, hist[1:]))
        out = res.reconstruction
        std = out.camera_std[0]
        for n in NAMES:
            z_int[n].append((getattr(out.cameras[0], n) - getattr(cam, n)) / std[n])
        names = list(rec.reconstruction.images)
        R0_true = scene.poses[names[0]][0]
        R0_est = out.images[names[0]].R_cam_from_world
        covs = res.bundle.pose_covariances
        for i, n in enumerate(names[1:], start=1):
            # world = first camera's frame in both; world_from_cam of camera n
            R_wc_true = R0_true @ scene.poses[n][0].T
            R_wc_est = R0_est @ out.images[n].R_cam_from_world.T
            w = so3.log(R_wc_true.T @ R_wc_est)  # T_wc_est = T_wc_true Exp(w, .)
            C = covs[i][:3, :3]
            L = np.linalg.cholesky(0.5 * (C + C.T))
            z_rot.extend(np.linalg.solve(L, w))
    print(f"{args.trials} trials ({fails} failed), {args.images} images, {args.points} points, 1 px noise, xi 1, f 200; "
          f"observations with z < 0: {np.mean(behind):.0%} (min {np.min(behind):.0%}); "
          f"cost monotonic in every trial: {costs_monotonic}; {time.perf_counter() - t0:.0f} s\n")
    print("| quantity | n | mean z | var z | share abs z < 3 | within 20 %? |")
    print("|---|---|---|---|---|---|")
    for n, z in list(z_int.items()) + [("rotations (whitened, per axis)", z_rot)]:
        z = np.array(z)
        var = float(np.var(z))
        print(f"| {n} | {len(z)} | {z.mean():+.3f} | {var:.3f} | {np.mean(np.abs(z) < 3):.3f} | "
              f"{'yes' if 0.8 <= var <= 1.2 else 'no'} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

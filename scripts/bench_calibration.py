#!/usr/bin/env python3
"""Wall time of one full calibration (lifted DLT + decomposition + refinement) on Puig et al.'s 45 cm
setup (xi 0.96, f 360, 1000 x 1000, 1 px noise), side by side with cv2.omnidir.calibrate on the
same points (each face one planar view, distortion and skew fixed). Runs alternate between the two
on the same data sets; medians are compared. Target: ratio <= 1.0.

    python scripts/bench_calibration.py [--runs 60] [--images 1]
"""
from __future__ import annotations

import argparse
import logging
import sys
import time

import numpy as np

from calib import calibrate as C
from calib.omnidir_baseline import calibrate_omnidir, planar_views
from calib.sim.three_planes import puig_setup


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=60)
    ap.add_argument("--images", type=int, default=1)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    sims = [puig_setup(seed=s, n_images=args.images) for s in range(10)]
    opts = C.CalibrationOptions(width=1000, height=1000)
    for sim in sims[:2]:  # warm up both
        C.run(opts, sim.correspondences)
        calibrate_omnidir(sim.correspondences, 1000, 1000)
    ours, theirs, err_ours, err_cv = [], [], [], []
    for i in range(args.runs):
        sim = sims[i % len(sims)]
        views = planar_views(sim.correspondences)  # cv2's input preparation is not timed
        t0 = time.perf_counter()
        r = C.run(opts, sim.correspondences)
        t1 = time.perf_counter()
        cv = calibrate_omnidir(sim.correspondences, 1000, 1000, views=views)
        t2 = time.perf_counter()
        ours.append(t1 - t0)
        theirs.append(t2 - t1)
        err_ours.append(abs(r.camera.xi - 0.96) / 0.96)
        err_cv.append(abs(cv.camera.xi - 0.96) / 0.96 if cv.success else np.nan)
    mo, mc = np.median(ours) * 1e3, np.median(theirs) * 1e3
    print(f"setup: 45 cm, xi 0.96, f 360, {args.images} image(s), {len(sims[0].correspondences)} points, "
          f"{args.runs} alternating runs")
    print(f"omnisfm (DLT + decomposition + LM):  median {mo:.2f} ms  (p10 {np.percentile(ours, 10) * 1e3:.2f}, "
          f"p90 {np.percentile(ours, 90) * 1e3:.2f})  mean |err xi| {100 * np.mean(err_ours):.3f} %")
    print(f"cv2.omnidir.calibrate:               median {mc:.2f} ms  (p10 {np.percentile(theirs, 10) * 1e3:.2f}, "
          f"p90 {np.percentile(theirs, 90) * 1e3:.2f})  mean |err xi| {100 * np.nanmean(err_cv):.3f} %")
    print(f"ratio omnisfm / cv2.omnidir: {mo / mc:.3f}  (target <= 1.0)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

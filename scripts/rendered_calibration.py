#!/usr/bin/env python3
"""Calibration from rendered images of the default target against the truth (issue "Calibrate
from images"): for catadioptric cameras with xi 0.8 to 1.0, focal lengths of a few hundred
pixels and 1 to 3 images (8 x 8 samples per pixel, blur 0.6 px, sensor noise 2 grey levels, vignetting, mirror rim and
blind spot), the median and maximum ray-angle error over the image disc the target covers, each
parameter's error in units of its reported 1-sigma, and how many of the fully visible corners the
detector found.

    python scripts/rendered_calibration.py [--seeds 3]
"""
from __future__ import annotations

import argparse
import logging
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from calib import calibrate as C
from calib import image_calibration as IC
from calib.camera.sphere import SphereCamera, ray_angles_deg
from calib.targets.definitions import load_target
from calib.sim.render import render, visible_corners
from calib.sim.three_planes import look_at

CENTRES = [np.array(v) / np.linalg.norm(v) for v in ([1, 1, 1.1], [1.15, 0.95, 1], [0.9, 1.2, 1])]


def ray_errors_deg(a: SphereCamera, b: SphereCamera, radius: float) -> np.ndarray:
    """Ray-angle errors over a 60 x 60 pixel grid within `radius` of a's principal point."""
    u, v = np.meshgrid(np.linspace(0, a.width - 1, 60), np.linspace(0, a.height - 1, 60))
    px = np.c_[u.ravel(), v.ravel()]
    return ray_angles_deg(a, b, px[np.hypot(px[:, 0] - a.cx, px[:, 1] - a.cy) < radius])


def run(size, f, xi, n_views, seed, target, supersample=8):
    cam = SphereCamera(width=size, height=size, xi=xi, fx=f, fy=f, cx=size / 2 + 2.3, cy=size / 2 - 1.7)
    rim, blind = 0.49 * size, 0.05 * size
    with tempfile.TemporaryDirectory() as d:
        truth_ids = {}
        for k, c in enumerate(CENTRES[:n_views]):
            R, t = look_at(0.45 * c)
            img = render(cam, target, R, t, supersample=supersample, blur_sigma=0.6, noise_sigma=2.0, vignetting=0.15,
                         mirror_radius=rim, blind_radius=blind, seed=seed * 10 + k)
            cv2.imwrite(str(Path(d) / f"v{k}.png"), img)
            ids, _, _, _ = visible_corners(cam, target, R, t, mirror_radius=rim, blind_radius=blind, margin_px=8)
            truth_ids[f"v{k}.png"] = set(int(i) for i in ids)
        res = IC.run(IC.ImageCalibrationOptions(calibration=C.CalibrationOptions(width=size, height=size)), d, target)
    found = {n: set(int(i) for i in res.corner_ids[res.correspondences.image == n]) for n in truth_ids}
    missed = sum(len(truth_ids[n] - found.get(n, set())) for n in truth_ids)
    est = res.result
    reach = np.hypot(*(res.correspondences.pixels - [cam.cx, cam.cy]).T).max()
    ang = ray_errors_deg(cam, est.camera, reach)
    z = {n: (getattr(est.camera, n) - getattr(cam, n)) / est.std[n] for n in ("xi", "fx", "fy", "cx", "cy")}
    return len(res.correspondences), sum(len(v) for v in truth_ids.values()), missed, est.rms_px, ang, z


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--supersample", type=int, default=8,
                    help="samples per pixel and axis; below about 8 the renderer's own aliasing (~0.05 px, "
                         "correlated between neighbouring corners) biases the principal point by up to 0.1 px")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    target = load_target("corner-charuco")
    print("| image px | f px | xi | images | seed | corners | visible (8 px margin) missed | RMS px | median ray err deg "
          "| max ray err deg | max abs z (xi, fx, fy, cx, cy) |")
    print("|---" * 11 + "|")
    meds, zs = [], []
    for size, f, xi in ((800, 240, 0.9), (1000, 300, 0.8), (1000, 300, 1.0), (1300, 400, 0.9)):
        for n_views in (1, 2, 3):
            for seed in range(args.seeds):
                try:
                    n, vis, missed, rms, ang, z = run(size, f, xi, n_views, seed, target, args.supersample)
                except Exception as e:  # a configuration that cannot be calibrated is reported, not hidden
                    print(f"| {size} | {f} | {xi} | {n_views} | {seed} | failed: {type(e).__name__}: {e} | | | | | |")
                    continue
                meds.append(np.median(ang))
                zs += list(z.values())
                print(f"| {size} | {f} | {xi} | {n_views} | {seed} | {n} | {missed} of {vis} | {rms:.3f} | "
                      f"{np.median(ang):.4f} | {ang.max():.4f} | {max(abs(v) for v in z.values()):.2f} |")
    zs = np.array(zs)
    print(f"\nmedian ray-angle error: median over runs {np.median(meds):.4f} deg, worst {np.max(meds):.4f} deg; "
          f"runs below 0.02 deg: {np.mean(np.array(meds) < 0.02):.0%}; parameters within 3 sigma: "
          f"{np.mean(np.abs(zs) < 3):.1%} (var of z {np.var(zs):.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

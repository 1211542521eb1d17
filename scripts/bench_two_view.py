#!/usr/bin/env python3
"""Relative pose accuracy and time on synthetic pairs, side by side with pycolmap.

Pairs: points all around two sphere-model cameras (so many observations have z < 0), at 2-8 m
from a baseline of 0.5 m, projected to pixels, 1 px Gaussian noise, 30 % of the matches replaced
by random pixels (outliers). Estimators:
  - omnisfm: lift pixels to rays, omnisfm.relative_pose.estimate_relative_pose on all matches,
    with the rays' pixel-noise covariances (omnisfm.lifting.ray_covariances), as
    omnisfm.reconstruct does; "omnisfm (angular)" without them (every ray equally noisy in angle);
  - pycolmap (camera): estimate_relative_pose with EUCM cameras (exact for the sphere model
    without distortion) on the matches it can take: both observations with z > 0 (its EUCM
    returns NaN behind the image plane);
  - pycolmap (rays): its ray overload of estimate_relative_pose on the same rays as omnisfm.
Reports the median, 90th percentile and RMS of the rotation and translation-direction errors, the
share of the matches each one can use, and the median time; and the Cramer-Rao bound of each pair
(the pose covariance of the maximum-likelihood estimate from the true inliers' pixels with the
points as nuisance parameters: no unbiased estimator does better), as RMS and as the ratio
RMS error / RMS bound (1 = statistically efficient).

    python scripts/bench_two_view.py [--pairs 40] [--matches 200] [--outliers 0.3] [--noise 1.0]
        [--xi 0.9] [--f 300] [--size 1000] [--baseline 0.5]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from calib.camera import so3
from calib.camera.sphere import SphereCamera
from omnisfm.io.colmap import eucm_params
from calib.camera.rays import lift_pixels, ray_covariances
from omnisfm.geometry.ransac import RansacOptions
from omnisfm.geometry.relative_pose import RelativePoseOptions, estimate_relative_pose


def make_pair(cam, n, outliers, noise, rng, baseline=0.5):
    R = so3.exp(rng.normal(size=3) * 0.3)
    c2 = rng.normal(size=3)
    c2 *= baseline / np.linalg.norm(c2)
    t = -R @ c2
    pts, px1, px2 = [], [], []
    while len(pts) < n:
        d = rng.normal(size=3)
        X = d / np.linalg.norm(d) * rng.uniform(2, 8)
        p1, v1 = cam.project(X[None])
        p2, v2 = cam.project((R @ X + t)[None])
        if v1[0] and v2[0] and cam.in_image(p1)[0] and cam.in_image(p2)[0]:
            pts.append(X)
            px1.append(p1[0])
            px2.append(p2[0])
    X = np.array(pts)
    px1 = np.array(px1) + rng.normal(scale=noise, size=(n, 2))
    px2 = np.array(px2) + rng.normal(scale=noise, size=(n, 2))
    bad = rng.random(n) < outliers
    px2[bad] = rng.uniform([0, 0], [cam.width - 1, cam.height - 1], size=(int(bad.sum()), 2))
    front = (X[:, 2] > 0) & ((X @ R.T + t)[:, 2] > 0)
    return X, px1, px2, R, t, bad, front


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def two_view_crb(cam, X, R, t, sigma_px=1.0):
    """Cramer-Rao bound of the relative pose from the pixels of points X (N, 3, in cam1) seen by
    cam1 = identity and cam2 = (R, t): covariance (5, 5) of (left rotation increment, rad (3);
    translation direction, rad (2)), the points' 3N coordinates eliminated by the Schur
    complement of the Fisher information J^T J / sigma^2."""
    J1 = cam.project_jacobians(X).d_point  # (N, 2, 3)
    J2 = cam.project_jacobians(X @ R.T + t).d_point
    d = t / np.linalg.norm(t)
    b1 = np.cross(d, np.eye(3)[np.argmin(np.abs(d))])
    b1 /= np.linalg.norm(b1)
    dt_ddir = np.c_[b1, np.cross(d, b1)] * np.linalg.norm(t)
    B = np.zeros((len(X), 4, 5))  # d pixels / d pose
    B[:, 2:, :3] = J2 @ -np.stack([_skew(v) for v in X @ R.T])
    B[:, 2:, 3:] = J2 @ dt_ddir
    C = np.concatenate([J1, J2 @ R], axis=1)  # d pixels / d point, (N, 4, 3)
    BC = np.einsum("nki,nkj->nij", B, C)
    S = np.einsum("nki,nkj->ij", B, B) - np.einsum("nij,njk,nlk->il", BC,
                                                    np.linalg.inv(np.einsum("nki,nkj->nij", C, C)), BC)
    return np.linalg.inv(S) * sigma_px ** 2


def errors(R, t, R_true, t_true):
    rot = np.degrees(np.arccos(np.clip((np.trace(R @ R_true.T) - 1) / 2, -1, 1)))
    tr = np.degrees(np.arccos(np.clip(t @ t_true / np.linalg.norm(t) / np.linalg.norm(t_true), -1, 1)))
    return rot, tr


def main(argv=None) -> int:
    import pycolmap

    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=40)
    ap.add_argument("--matches", type=int, default=200)
    ap.add_argument("--outliers", type=float, default=0.3)
    ap.add_argument("--noise", type=float, default=1.0)
    ap.add_argument("--xi", type=float, default=0.9)
    ap.add_argument("--f", type=float, default=300.0)
    ap.add_argument("--size", type=int, default=1000)
    ap.add_argument("--baseline", type=float, default=0.5, help="metres; points at 2-8 m")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    cam = SphereCamera(width=args.size, height=args.size, xi=args.xi, fx=args.f, fy=args.f, cx=args.size / 2,
                       cy=args.size / 2)
    pcam = pycolmap.Camera(model="EUCM", width=cam.width, height=cam.height, params=eucm_params(cam))
    deg_per_px = np.degrees((1 + cam.xi) / cam.f if hasattr(cam, "f") else (1 + cam.xi) / cam.fx)
    opts = RelativePoseOptions(max_angular_error_deg=3 * args.noise * deg_per_px, ransac=RansacOptions(seed=rng))
    ropts = pycolmap.RANSACOptions()
    ropts.max_error = 3 * args.noise * np.radians(deg_per_px)  # the ray overload thresholds in radians
    copts = pycolmap.RANSACOptions()
    copts.max_error = 3 * args.noise
    names = ["omnisfm", "omnisfm (angular)", "pycolmap camera (z>0 only)", "pycolmap rays"]
    rows = {k: [] for k in names}
    share = {k: [] for k in names}
    bound = []
    times = {k: [] for k in rows}
    behind = []
    for _ in range(args.pairs):
        X, px1, px2, R, t, bad, front = make_pair(cam, args.matches, args.outliers, args.noise, rng, args.baseline)
        behind.append(1 - front.mean())
        r1, ok1 = lift_pixels(cam, px1)
        r2, ok2 = lift_pixels(cam, px2)
        ok = ok1 & ok2
        S = two_view_crb(cam, X[~bad], R, t, args.noise)
        bound.append(np.degrees(np.sqrt([np.trace(S[:3, :3]), np.trace(S[3:, 3:])])))
        for k in ("omnisfm", "omnisfm (angular)"):
            t0 = time.perf_counter()
            covs = (ray_covariances(cam, r1[ok]), ray_covariances(cam, r2[ok])) if k == "omnisfm" else None
            res = estimate_relative_pose(r1[ok], r2[ok], opts, covariances=covs)
            times[k].append(time.perf_counter() - t0)
            share[k].append(ok.mean())
            rows[k].append(errors(res.R_cam2_from_cam1, res.t_cam2_from_cam1, R, t) if res.success else (np.inf,) * 2)
        sel = front & ok  # the matches pycolmap's EUCM can project (outliers included where z > 0 holds)
        t0 = time.perf_counter()
        pr = pycolmap.estimate_relative_pose(pcam, px1[sel], pcam, px2[sel], copts)
        times["pycolmap camera (z>0 only)"].append(time.perf_counter() - t0)
        share["pycolmap camera (z>0 only)"].append(sel.mean())
        rows["pycolmap camera (z>0 only)"].append(_pc_err(pr, R, t))
        t0 = time.perf_counter()
        pr = pycolmap.estimate_relative_pose(r1[ok], r2[ok], ropts)
        times["pycolmap rays"].append(time.perf_counter() - t0)
        share["pycolmap rays"].append(ok.mean())
        rows["pycolmap rays"].append(_pc_err(pr, R, t))
    print(f"{args.pairs} pairs, {args.matches} matches, {args.outliers:.0%} outliers, {args.noise} px noise, "
          f"baseline {args.baseline} m, xi {cam.xi}, f {cam.fx:.0f}, {cam.width} px (1 px ~ {deg_per_px:.3f} deg near the centre); "
          f"matches with z < 0 in a view: {np.mean(behind):.0%}\n")
    crb = np.array(bound)
    crb_rms = np.sqrt(np.mean(crb ** 2, axis=0))
    print("| estimator | matches used | rot median deg | rot p90 | rot RMS / bound | trans dir median deg | trans p90 "
          "| trans RMS / bound | failures | time ms |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for k, v in rows.items():
        e = np.array(v)
        fin = np.isfinite(e[:, 0])
        rms = np.sqrt(np.mean(e[fin] ** 2, axis=0))
        print(f"| {k} | {np.mean(share[k]):.0%} | {np.median(e[fin, 0]):.4f} | {np.percentile(e[fin, 0], 90):.4f} | "
              f"{rms[0] / crb_rms[0]:.2f} | {np.median(e[fin, 1]):.4f} | {np.percentile(e[fin, 1], 90):.4f} | "
              f"{rms[1] / crb_rms[1]:.2f} | {int((~fin).sum())} | {1000 * np.median(times[k]):.1f} |")
    print(f"| Cramer-Rao bound (true inliers) | | {np.median(crb[:, 0]):.4f} | {np.percentile(crb[:, 0], 90):.4f} | "
          f"RMS {crb_rms[0]:.4f} | {np.median(crb[:, 1]):.4f} | {np.percentile(crb[:, 1], 90):.4f} | "
          f"RMS {crb_rms[1]:.4f} | | |")
    print("(the bound's columns are each pair's 1-sigma of the angle, sqrt(trace) of its covariance block)")
    o = np.array(rows["omnisfm"])
    p = np.array(rows["pycolmap camera (z>0 only)"])
    print(f"\nratio of median rotation errors omnisfm / pycolmap (camera): {np.median(o[:, 0]) / np.median(p[:, 0]):.2f}; "
          f"translation: {np.median(o[:, 1]) / np.median(p[:, 1]):.2f} (<= 1 is the target)")
    return 0


def _pc_err(pr, R, t):
    if pr is None:
        return (np.inf, np.inf)
    rig = pr["cam2_from_cam1"]
    M = rig.matrix()
    return errors(M[:, :3], M[:, 3], R, t)


if __name__ == "__main__":
    sys.exit(main())

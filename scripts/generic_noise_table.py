#!/usr/bin/env python3
"""Errors of the generic calibration algorithms (Ramalingam and Sturm 2017) against object-point
noise, on synthetic data (calib.generic.synthetic).

For each algorithm entry and each noise level (standard deviation of isotropic Gaussian noise on
the object points, metres; within the plane for planar objects), ``--trials`` random cameras
and poses are drawn, calibrated, and compared with the truth in the reference frame (view 0's
object frame). Printed: the median over the trials of the worst view's rotation error (deg), the
worst view's translation error (m), the median ray-direction error (deg), the worst ray's
direction error (deg), and the number of failed calibrations (ok False).

Entries are (name, function) pairs in ENTRIES; a function takes (noise, rng, n) and returns
(result, camera, poses) with result a GenericCalibration, camera the true synthetic.RayCamera,
poses its true object poses. Add algorithms by appending to ENTRIES.

Run: python3 scripts/generic_noise_table.py [--trials 10] [--n 100] [--seed 0]
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from calib.generic import synthetic as syn  # noqa: E402
from calib.generic.central import (  # noqa: E402
    calibrate_central_2d,
    calibrate_central_3d,
    calibrate_central_planar,
)
from calib.generic.raybundle import refine_rays  # noqa: E402
from calib.generic.axial import calibrate_axial  # noqa: E402
from calib.generic.noncentral import (  # noqa: E402
    calibrate_noncentral_2d,
    calibrate_noncentral_2d_linear,
    calibrate_noncentral_3d,
    calibrate_noncentral_planar,
)

NOISES = (0.0, 1e-4, 3e-4, 1e-3, 3e-3)


def central_2d(noise, rng, n):
    cam = syn.random_camera_2d("central", n, rng)
    poses = [syn.random_pose_2d(rng) for _ in range(2)]
    return calibrate_central_2d(syn.correspondences_2d(cam, poses, False, rng, noise)), cam, poses


def central_3d(noise, rng, n):
    cam = syn.random_camera("central", n, rng)
    poses = [syn.random_pose(rng) for _ in range(2)]
    return calibrate_central_3d(syn.correspondences(cam, poses, False, rng, noise)), cam, poses


def central_3d_ba(noise, rng, n):
    cam = syn.random_camera("central", n, rng)
    poses = [syn.random_pose(rng) for _ in range(2)]
    P = syn.correspondences(cam, poses, False, rng, noise)
    lin = calibrate_central_3d(P)
    return (refine_rays(P, lin).calibration if lin.ok else lin), cam, poses


def central_planar(noise, rng, n):
    cam = syn.random_camera("central", n, rng, fov_deg=120.0)
    poses = syn.random_poses(cam, 3, rng, planar=True)
    return calibrate_central_planar(syn.correspondences(cam, poses, True, rng, noise)), cam, poses


def central_planar_ba(noise, rng, n):
    cam = syn.random_camera("central", n, rng, fov_deg=120.0)
    poses = syn.random_poses(cam, 3, rng, planar=True)
    P = syn.correspondences(cam, poses, True, rng, noise)
    lin = calibrate_central_planar(P)
    return (refine_rays(P, lin).calibration if lin.ok else lin), cam, poses


def axial_3d(noise, rng, n):
    cam = syn.random_camera("axial", n, rng)
    poses = [syn.random_pose(rng) for _ in range(3)]
    return calibrate_axial(syn.correspondences(cam, poses, False, rng, noise)), cam, poses


def axial_3d_ba(noise, rng, n):
    cam = syn.random_camera("axial", n, rng)
    poses = [syn.random_pose(rng) for _ in range(3)]
    P = syn.correspondences(cam, poses, False, rng, noise)
    lin = calibrate_axial(P)
    return (refine_rays(P, lin).calibration if lin.ok else lin), cam, poses


def axial_stereo(noise, rng, n):
    cam, _, _ = syn.stereo_pair(n, rng)
    poses = [syn.random_pose(rng) for _ in range(3)]
    return calibrate_axial(syn.correspondences(cam, poses, False, rng, noise)), cam, poses


def _orient_like_truth(res, cam, poses):
    """Non-central rays from three points at arbitrary depths are lines: the data do not say
    which way the camera looks along them (``rays_from_points`` orients them from the first
    view's point to the last's). calibration_errors compares oriented directions, so each
    estimated direction is flipped to the truth's orientation first (the line is unchanged)."""
    if not res.ok:
        return res
    u = syn.truth_in_ref(cam, poses)[3]
    flip = np.einsum("ni,ni->n", u, res.directions) < 0
    return dataclasses.replace(res, directions=np.where(flip[:, None], -res.directions, res.directions))


def noncentral_2d(noise, rng, n):
    cam = syn.random_camera_2d("non-central", n, rng)
    poses = [syn.random_pose_2d(rng) for _ in range(3)]
    res = calibrate_noncentral_2d(syn.correspondences_2d(cam, poses, False, rng, noise))
    return _orient_like_truth(res, cam, poses), cam, poses


def noncentral_2d_linear(noise, rng, n):
    """Sect. 2.2: up to 4 candidates reproduce the tensor exactly (mirror x two translation
    roots); the one closest to the truth is scored (the data cannot choose)."""
    cam = syn.random_camera_2d("non-central", n, rng, fov_deg=90.0)
    poses = syn.random_poses_2d(cam, 3, rng, linear=True)
    cands = calibrate_noncentral_2d_linear(syn.correspondences_2d(cam, poses, True, rng, noise))
    R, t = syn.truth_in_ref(cam, poses)[:2]
    res = min(cands, key=lambda c: (np.abs(c.R_obj_from_ref - R).max()
                                    + np.abs(c.t_obj_from_ref - t).max()) if c.ok else np.inf)
    return _orient_like_truth(res, cam, poses), cam, poses


def noncentral_3d(noise, rng, n):
    cam = syn.random_camera("non-central", n, rng)
    poses = [syn.random_pose(rng) for _ in range(3)]
    res = calibrate_noncentral_3d(syn.correspondences(cam, poses, False, rng, noise))
    return _orient_like_truth(res, cam, poses), cam, poses


def noncentral_3d_ba(noise, rng, n):
    cam = syn.random_camera("non-central", n, rng)
    poses = [syn.random_pose(rng) for _ in range(3)]
    P = syn.correspondences(cam, poses, False, rng, noise)
    lin = calibrate_noncentral_3d(P)
    res = refine_rays(P, lin).calibration if lin.ok else lin
    return _orient_like_truth(res, cam, poses), cam, poses


def noncentral_planar(noise, rng, n):
    """Sect. 2.4: the mirror solution is chosen by camera_side +1 (the generator's objects face
    the camera with +Z); the rays come out oriented, no flip."""
    cam = syn.random_camera("non-central", n, rng, fov_deg=90.0)
    poses = syn.random_poses(cam, 3, rng, planar=True)
    return calibrate_noncentral_planar(syn.correspondences(cam, poses, True, rng, noise)), cam, poses


def noncentral_planar_ba(noise, rng, n):
    cam = syn.random_camera("non-central", n, rng, fov_deg=90.0)
    poses = syn.random_poses(cam, 3, rng, planar=True)
    P = syn.correspondences(cam, poses, True, rng, noise)
    lin = calibrate_noncentral_planar(P)
    res = refine_rays(P, lin).calibration if lin.ok else lin
    return _orient_like_truth(res, cam, poses), cam, poses


ENTRIES = [
    ("central 2D, 2 views (Sect. 3.1)", central_2d),
    ("central 3D, 2 views (Sect. 3.2)", central_3d),
    ("central 3D, 2 views + ray BA", central_3d_ba),
    ("central planar, 3 views (Sect. 3.3)", central_planar),
    ("central planar, 3 views + ray BA", central_planar_ba),
    ("axial 3D, 3 views (Sect. 5.2)", axial_3d),
    ("axial 3D, 3 views + ray BA", axial_3d_ba),
    ("axial stereo pair, 3 views (Sect. 5.2)", axial_stereo),
    ("non-central 2D, 3 views (Sect. 2.1.2)", noncentral_2d),
    ("non-central 2D, linear obj. (Sect. 2.2)", noncentral_2d_linear),
    ("non-central 3D, 3 views (Sect. 2.3)", noncentral_3d),
    ("non-central 3D, 3 views + ray BA", noncentral_3d_ba),
    ("non-central planar, 3 views (Sect. 2.4)", noncentral_planar),
    ("non-central planar, 3 views + ray BA", noncentral_planar_ba),
]


def run(entries, noises, trials, n, seed):
    rows = []
    for k, (name, fn) in enumerate(entries):
        for j, noise in enumerate(noises):
            errs, failed = [], 0
            for trial in range(trials):
                rng = np.random.default_rng([seed, k, j, trial])
                res, cam, poses = fn(noise, rng, n)
                if not res.ok:
                    failed += 1
                    continue
                errs.append(syn.calibration_errors(res, cam, poses))
            if errs:
                med = {key: float(np.median([e[key] for e in errs])) for key in errs[0]}
            else:
                med = {key: float("nan") for key in ("rot_deg", "trans", "ray_deg_median", "ray_deg")}
            rows.append((name, noise, med, failed))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--n", type=int, default=100, help="samples (rays) per camera")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rows = run(ENTRIES, NOISES, args.trials, args.n, args.seed)
    print(f"Generic calibration vs object-point noise: {args.trials} trials, {args.n} rays, "
          f"seed {args.seed}; medians over trials (rotation and translation: worst view)")
    head = f"{'algorithm':38s} {'noise m':>8s} {'rot deg':>9s} {'trans m':>9s} {'ray deg med':>11s} {'ray deg max':>11s} {'fail':>4s}"
    print(head)
    print("-" * len(head))
    last = None
    for name, noise, m, failed in rows:
        label = name if name != last else ""
        last = name
        print(f"{label:38s} {noise:8.0e} {m['rot_deg']:9.2e} {m['trans']:9.2e} "
              f"{m['ray_deg_median']:11.2e} {m['ray_deg']:11.2e} {failed:4d}")


if __name__ == "__main__":
    main()

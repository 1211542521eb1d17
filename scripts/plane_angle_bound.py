#!/usr/bin/env python3
"""Plane angles at the precision the geometry allows: the default chain (reconstruct, refine with
the calibration as a prior, measure-planes) against the Cramer-Rao bound of the full
maximum-likelihood problem.

Scene: three planar 6 x 8 grids (42 mm) meeting at a corner with non-perpendicular faces (the
angles between the normals are ANGLES below), seen by Puig et al.'s hyper-catadioptric camera
(omnisfm.sim.target_views) from 2 or 5 positions 40 cm from the corner.

Calibration: one simulated calibration of the camera (the lifted DLT + ML on two views of Puig et
al.'s three-plane calibration target at the same pixel noise) gives the covariance Sigma_cal of
(xi, fx, fy, cx, cy); every trial draws the calibration the pipeline is given as truth + a
N(0, Sigma_cal) sample and hands it Sigma_cal (calib.yaml's covariance block).

Bound: the Fisher information of the ML problem with the points on their planes, parameters the
intrinsics (with the calibration prior Lambda = Sigma_cal^-1), the poses of all views but the
first, three planes (normal: 2, offset: 1; the first plane's offset fixed for the scale) and two
in-plane coordinates per point: F = J^T J / sigma^2 + Lambda; Var(angle) >= g^T F^-1 g, g the
angle's gradient (analytic Jacobians of calib.camera.sphere.project_in_cam). The RMS point error
after a similarity alignment to the target is bounded by sqrt(tr(Q Cov_X Q^T) / N) with Q the
projection removing the similarity directions from the points, Cov_X from the same problem with
free points (no plane constraint: the reconstruction does not know the planes).

Pipeline: omnisfm.sfm.pipeline.run on the tracks with the defaults (sigma_px 1 a priori, the true
noise unknown to it: sigma0 estimated), then omnisfm.measure with the face labels. Reported per
configuration: RMS angle error / bound (goal <= 1.5), var(error / reported sigma) (goal 0.7-1.4)
over the trials, the mean reported sigma / bound, the estimated sigma0 / true noise.

    python3 scripts/plane_angle_bound.py [--trials 50] [--noise 0.5 1.0] [--views 2 5] [--modes prior free]
"""
from __future__ import annotations

import argparse
import logging
import sys
import time

import numpy as np

from calib import calibrate as C
from calib.camera import so3
from calib.camera.sphere import INTRINSIC_NAMES, project_in_cam
from calib.io.calibration import IntrinsicsCovariance
from calib.optim.blas import single_threaded_blas
from calib.sim.three_planes import look_at, puig_setup, simulate
from omnisfm import measure as M
from omnisfm.sfm import pipeline as P
from omnisfm.sfm import refine as RF
from omnisfm.sfm.tracks import Tracks
from omnisfm.sim.target_views import puig_sfm_camera, puig_sfm_poses, puig_sfm_target

ANGLES = {("a", "b"): 80.0, ("a", "c"): 100.0, ("b", "c"): 105.0}
NAMES = ("xi", "fx", "fy", "cx", "cy")
LABELS = ("a", "b", "c")


def view_poses(n_views: int, distance: float = 0.40, baseline: float = 0.15) -> dict:
    """2 views: Puig et al.'s pair; more: the centre of the pair and a ring of n-1 positions
    `baseline` / 2 around it, all looking at the corner."""
    if n_views == 2:
        return puig_sfm_poses(distance, baseline)
    diag = np.ones(3) / np.sqrt(3)
    side = np.cross(diag, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    up = np.cross(side, diag)
    half = np.arcsin(0.5 * baseline / distance)
    out = {"v0": look_at(distance * diag)}
    for k in range(n_views - 1):
        a = 2 * np.pi * k / (n_views - 1)
        axis = np.cos(a) * up + np.sin(a) * side  # rotate the diagonal about this axis
        out[f"v{k + 1}"] = look_at(distance * (so3.exp(half * axis) @ diag))
    return out


def simulated_calibration(noise: float, seed: int):
    """Sigma_cal of (xi, fx, fy, cx, cy) from one calibration at `noise` px (module docstring)."""
    cam = puig_sfm_camera()
    sim = puig_setup(xi=cam.xi, f=cam.fx, distance=0.45, noise_px=noise, n_images=2, size=cam.width, seed=seed)
    corr = sim.correspondences
    # puig_setup's camera is square with c at the centre; the covariance is what is used, in pixels
    res = C.run(C.CalibrationOptions(width=sim.camera.width, height=sim.camera.height), corr)
    assert res.estimated == NAMES, res.estimated
    return res.covariance


def _tangent(n):
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def fisher_bound(camera, poses: dict, points, labels, normals, noise: float, prior_cov, pairs=tuple(ANGLES)):
    """(angle bound {pair: 1-sigma deg} for the face pairs `pairs`, RMS point-error bound after
    similarity alignment with the points on their planes (units of `points`), the projection Q
    removing the similarity directions) of the ML problem with points on planes (module
    docstring)."""
    names = list(poses)
    params = camera.params
    iq = [INTRINSIC_NAMES.index(n) for n in NAMES]
    P_ = len(points)
    n_pose = 6 * (len(names) - 1)
    c_int, c_pose = 0, len(NAMES)
    c_plane = c_pose + n_pose
    c_pts = c_plane + 3 * len(LABELS)
    D = c_pts + 2 * P_
    tang = {lab: _tangent(normals[lab]) for lab in LABELS}
    rows = []
    for v, name in enumerate(names):
        R, t = poses[name]
        xc = points @ R.T + t
        pr = project_in_cam(params, xc, with_jacobians=True)
        ok = camera.in_image(pr.pixels) & pr.valid
        for i in np.flatnonzero(ok):
            J = np.zeros((2, D))
            J[:, c_int:c_int + 5] = pr.d_intrinsics[i][:, iq]
            dp = pr.d_point[i]  # d pixel / d x_cam
            if v > 0:
                o = c_pose + 6 * (v - 1)
                J[:, o:o + 3] = dp @ (-so3.skew(R @ points[i]))  # x_cam = exp(w) R X + t
                J[:, o + 3:o + 6] = dp
            k = LABELS.index(labels[i])
            u, w = tang[labels[i]]
            dX = dp @ R  # d pixel / d X_world
            o = c_plane + 3 * k
            # X = exp(om1 u + om2 w) X0 + dd n: d X / d om_j = e_j x X0
            J[:, o] = dX @ np.cross(u, points[i])
            J[:, o + 1] = dX @ np.cross(w, points[i])
            J[:, o + 2] = dX @ normals[labels[i]]
            J[:, c_pts + 2 * i] = dX @ u
            J[:, c_pts + 2 * i + 1] = dX @ w
            rows.append(J)
    J = np.vstack(rows)
    F = J.T @ J / noise ** 2
    F[c_int:c_int + 5, c_int:c_int + 5] += np.linalg.inv(prior_cov)
    keep = np.ones(D, bool)
    keep[c_plane + 2] = False  # scale: the first plane's offset
    cov = np.zeros((D, D))
    cov[np.ix_(keep, keep)] = np.linalg.inv(F[np.ix_(keep, keep)])
    out = {}
    for a, b in pairs:
        na, nb = normals[a], normals[b]
        th = np.arccos(np.clip(na @ nb, -1, 1))
        g = np.zeros(D)
        for lab, other in ((a, nb), (b, na)):
            u, w = tang[lab]
            o = c_plane + 3 * LABELS.index(lab)
            g[o] = -(other @ np.cross(u, normals[lab])) / np.sin(th)
            g[o + 1] = -(other @ np.cross(w, normals[lab])) / np.sin(th)
        out[(a, b)] = float(np.degrees(np.sqrt(g @ cov @ g)))
    # points: d X / d theta, then the similarity directions projected out
    JX = np.zeros((3 * P_, D))
    for i in range(P_):
        k = LABELS.index(labels[i])
        u, w = tang[labels[i]]
        o = c_plane + 3 * k
        JX[3 * i:3 * i + 3, o] = np.cross(u, points[i])
        JX[3 * i:3 * i + 3, o + 1] = np.cross(w, points[i])
        JX[3 * i:3 * i + 3, o + 2] = normals[labels[i]]
        JX[3 * i:3 * i + 3, c_pts + 2 * i] = u
        JX[3 * i:3 * i + 3, c_pts + 2 * i + 1] = w
    CX = JX @ cov @ JX.T
    G = np.zeros((3 * P_, 7))
    for i in range(P_):
        G[3 * i:3 * i + 3, :3] = np.eye(3)
        G[3 * i:3 * i + 3, 3:6] = -so3.skew(points[i])
        G[3 * i:3 * i + 3, 6] = points[i]
    Q = np.eye(3 * P_) - G @ np.linalg.pinv(G)
    return out, float(np.sqrt(np.trace(Q @ CX @ Q.T) / P_)), Q


def free_point_bound(camera, poses: dict, points, noise: float, prior_cov, Q) -> float:
    """RMS point-error bound after similarity alignment with free points (no plane constraint, as
    the reconstruction has them): F over intrinsics, poses but the first and points (3 each); the
    one remaining gauge direction (scale) is removed by the pseudo-inverse, then by Q."""
    names = list(poses)
    params = camera.params
    iq = [INTRINSIC_NAMES.index(n) for n in NAMES]
    P_ = len(points)
    c_pose = len(NAMES)
    c_pts = c_pose + 6 * (len(names) - 1)
    D = c_pts + 3 * P_
    F = np.zeros((D, D))
    for v, name in enumerate(names):
        R, t = poses[name]
        pr = project_in_cam(params, points @ R.T + t, with_jacobians=True)
        ok = camera.in_image(pr.pixels) & pr.valid
        for i in np.flatnonzero(ok):
            J = np.zeros((2, D))
            J[:, :5] = pr.d_intrinsics[i][:, iq]
            dp = pr.d_point[i]
            if v > 0:
                o = c_pose + 6 * (v - 1)
                J[:, o:o + 3] = dp @ (-so3.skew(R @ points[i]))
                J[:, o + 3:o + 6] = dp
            J[:, c_pts + 3 * i:c_pts + 3 * i + 3] = dp @ R
            F += J.T @ J
    F /= noise ** 2
    F[:5, :5] += np.linalg.inv(prior_cov)
    w, V = np.linalg.eigh(F)
    cov = (V[:, 1:] / w[1:]) @ V[:, 1:].T  # drop the scale direction
    CX = cov[c_pts:, c_pts:]
    return float(np.sqrt(np.trace(Q @ CX @ Q.T) / P_))


def run_trial(rng, camera, poses, points, labels, noise, cal_cov, mode: RF.IntrinsicsMode | None):
    """One noisy simulation through the default chain: (angle errors, reported sigmas (deg), RMS
    point error (m), sigma0 px) or None with the failure."""
    sim = simulate(camera, poses, noise, rng, points, labels)
    corr = sim.correspondences
    index = {tuple(p): i for i, p in enumerate(points)}
    track = np.array([index[tuple(p)] for p in corr.points])
    tracks = Tracks(corr.image.copy(), track, corr.pixels.copy(), corr.plane.copy())
    L = np.linalg.cholesky(cal_cov)
    p_cal = camera.params.copy()
    iq = [INTRINSIC_NAMES.index(n) for n in NAMES]
    p_cal[iq] += L @ rng.normal(size=5)
    cal = camera.with_params(p_cal)
    cov = IntrinsicsCovariance(NAMES, p_cal[iq], cal_cov)
    opts = P.PipelineOptions(mask=P.MaskMode.NONE, refine=RF.RefineOptions(intrinsics=mode),
                             measure=M.MeasureOptions())
    targ = {i: p for i, p in enumerate(points)}
    out = P.run(opts, P.PipelineInputs(camera=cal, camera_covariance=cov, tracks=tracks, target_points=targ,
                                       target_labels={i: str(l) for i, l in enumerate(labels)}))
    if not out.success:
        return None, out.message
    ang = {a.planes: a for a in out.measurements.angles}
    err = np.array([ang[k].deg - v for k, v in ANGLES.items()])
    sig = np.array([ang[k].sigma_deg for k in ANGLES])
    pe = out.measurements.point_errors_mm / 1000.0
    s0 = out.refinement.bundle.sigma0 * out.refinement.bundle.pixel_sigma
    return (err, sig, float(np.sqrt(np.mean(pe ** 2))), float(s0)), ""


@single_threaded_blas
def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--noise", type=float, nargs="+", default=[0.5, 1.0])
    ap.add_argument("--views", type=int, nargs="+", default=[2, 5])
    ap.add_argument("--modes", nargs="+", default=["default"], choices=["default", "prior", "fixed", "free"])
    ap.add_argument("--seed", type=int, default=13)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    t0 = time.perf_counter()
    camera = puig_sfm_camera()
    points, labels, normals = puig_sfm_target(ANGLES)
    print(f"# Plane angles against the Cramer-Rao bound: faces at {', '.join(f'{v:g}' for v in ANGLES.values())} deg, "
          f"{args.trials} trials per row, the pipeline's defaults (noise unknown to it)\n")
    print("| views | noise px | intrinsics | angle RMS error / bound (a-b, a-c, b-c) | bound deg | var(error / sigma) "
          "| mean sigma / bound | point RMS / bound | sigma0 / noise | failed |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for nv in args.views:
        poses = view_poses(nv)
        for k, (R, t) in poses.items():  # every face seen from its front
            Cc = -R.T @ t
            for lab in LABELS:
                assert np.all((Cc - points[labels == lab]) @ normals[lab] > 0), (k, lab)
        for noise in args.noise:
            cal_cov = simulated_calibration(noise, args.seed)
            bound, _, Q = fisher_bound(camera, poses, points, labels, normals, noise, cal_cov)
            pbound = free_point_bound(camera, poses, points, noise, cal_cov, Q)
            b = np.array([bound[k] for k in ANGLES])
            for mode_name in args.modes:
                mode = None if mode_name == "default" else RF.IntrinsicsMode(mode_name)
                rng = np.random.default_rng([args.seed, nv, int(noise * 100)])
                res, fails = [], []
                for _ in range(args.trials):
                    r, msg = run_trial(rng, camera, poses, points, labels, noise, cal_cov, mode)
                    (res.append(r) if r is not None else fails.append(msg))
                if not res:
                    print(f"| {nv} | {noise} | {mode_name} | all failed: {set(fails)} | | | | | | |")
                    continue
                e = np.array([r[0] for r in res])
                s = np.array([r[1] for r in res])
                rms = np.sqrt(np.mean(e ** 2, axis=0))
                z = e / s
                pe = np.sqrt(np.mean(np.array([r[2] for r in res]) ** 2))
                s0 = np.mean([r[3] for r in res])
                print(f"| {nv} | {noise} | {mode_name} | " + ", ".join(f"{v:.2f}" for v in rms / b)
                      + " | " + ", ".join(f"{v:.3f}" for v in b) + " | " + ", ".join(f"{v:.2f}" for v in z.var(axis=0))
                      + " | " + ", ".join(f"{v:.2f}" for v in s.mean(axis=0) / b)
                      + f" | {pe / pbound:.2f} | {s0 / noise:.3f} | {len(fails)} |", flush=True)
    print(f"\n{time.perf_counter() - t0:.0f} s (2 cores shared with other work)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

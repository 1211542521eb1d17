#!/usr/bin/env python3
"""Camera rigs in simulation through the incremental mapper (the scenes of
tests/omnisfm/sfm/test_rigs.py, omnisfm.sim.sequences.corridor_rig, 0.5 px noise, 16 frames):

- a dual-fisheye 360 camera: two back-to-back fisheyes (xi 1.1, f 300, 700 x 700: about 200 deg
  each) 3 cm apart, cam_from_rig of the rear one estimated (identity given, refine: true);
- a stereo rig of two catadioptric cameras 30 cm apart, cam_from_rig known (metric) and estimated.

An estimated cam_from_rig is estimated once from the frames, then a joint variable of every
adjustment (omnisfm.bundle.rig). Printed per seed: the frames' trajectory RMS and largest rotation
error after a similarity alignment, cam_from_rig against the truth (rotation, and translation
scaled by the alignment's scale), the scale (1 for a metric rig), wall time. Prints markdown.

Cost of the joint variable (--timing N): one bundle adjustment (Schur stepper) of the stereo rig's
N frames at the truth perturbed (poses 0.003 rad / 1 cm, points 1 cm, cam_from_rig 2 deg / 3 cm
off), with cam_from_rig a variable and held at the truth; the linearisation time of the rig
factors alone against the adjustment's wall time.

    python scripts/rig_simulation.py [--seeds 3 4 5] [--timing 40]   (--seeds alone: the timing only)
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib.camera.sphere import SphereCamera  # noqa: E402
from omnisfm.io.reconstruction import Rig, RigCamera  # noqa: E402
from omnisfm.sfm import incremental as RC  # noqa: E402
from omnisfm.sim.sequences import catadioptric_camera, corridor_rig, perturbed_rig_problem, rig_errors  # noqa: E402


def run(rs, rig):
    res = RC.run(RC.ReconstructOptions(sigma_px=0.5), rs.cameras, rs.scene.tracks(), image_camera=rs.image_camera,
                 rigs=rig, image_frame=rs.image_frame)
    if not res.success:
        return None
    rec = res.reconstruction
    return (rec, *rig_errors(rs, rec.frames), len(rec.images), len(rs.scene.poses))


def timing(n_frames: int, seed: int = 4) -> None:
    import gtsam

    from calib.camera import so3
    from omnisfm.bundle import adjust as B
    from omnisfm.bundle.factor import pose3_from_cam_from_world, pose_key
    from omnisfm.bundle.rig import rig_constraints

    cam = catadioptric_camera()
    R1 = Rotation.from_rotvec([0, np.radians(5), 0]).as_matrix()
    t1 = np.array([-0.3, 0.0, 0.01])
    rs = corridor_rig(n_frames, {0: cam, 1: cam}, {0: (np.eye(3), np.zeros(3)), 1: (R1, t1)}, seed=seed)
    sc = rs.scene
    prob, names, frames = perturbed_rig_problem(rs, seed + 100)
    C = [-R.T @ t for R, t in (sc.poses[n] for n in names)]
    far = int(np.argmax([np.linalg.norm(c - C[0]) for c in C]))
    opts = B.BundleOptions(free_intrinsics=(), pixel_sigma=0.5, outlier_threshold_px=None, compute_covariances=False,
                           scale_image=far, scale_distance=float(np.linalg.norm(C[far] - C[0])), max_iterations=50)
    print(f"\n{n_frames} frames ({len(names)} images, {len(sc.obs_point)} observations), one adjustment:\n")
    print("| cam_from_rig | iterations | wall s | rig factors | their linearisation ms | cam_from_rig error deg / mm |")
    print("|---|---|---|---|---|---|")
    for variable in (True, False):
        R0 = so3.exp(np.radians(2.0) * np.array([0.6, 0.0, 0.8])) @ R1 if variable else R1
        t0_ = t1 + np.array([0.02, -0.02, 0.01]) if variable else t1
        cons = rig_constraints([[(a, (np.eye(3), np.zeros(3))), (b, (R0, t0_), 1 if variable else None)]
                                for a, b in frames.values()], prob.poses, 1e-5, 1e-5)
        t0 = time.perf_counter()
        res = B.run(opts, prob, constraints=cons)
        wall = time.perf_counter() - t0
        free = np.ones(len(names), bool)
        free[0] = False
        g = cons(free)
        v = gtsam.Values()
        for i in range(1, len(names)):
            v.insert(pose_key(i), pose3_from_cam_from_world(*prob.poses[i]))
        v.insert(cons.variables)
        t0 = time.perf_counter()
        for _ in range(20):
            g.linearize(v)
        lin = (time.perf_counter() - t0) / 20
        err = "-"
        if variable:
            (R, t), = cons.cam_from_rig(res.constraint_values).values()
            err = f"{np.degrees(Rotation.from_matrix(R @ R1.T).magnitude()):.4f} / {1000 * np.linalg.norm(t - t1):.3f}"
        print(f"| {'variable (2 deg / 3 cm off)' if variable else 'held at the truth'} | {res.iterations} | {wall:.2f} "
              f"| {g.size()} | {1000 * lin:.2f} | {err} |", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="*", default=[3, 4, 5], help="seeds of the mapper part (none: skip)")
    ap.add_argument("--timing", type=int, default=40, help="frames of the timing part (0: skip)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    fish = SphereCamera(width=700, height=700, xi=1.1, fx=300, fy=300, cx=350, cy=350)
    R_back = Rotation.from_rotvec([0, np.pi, 0]).as_matrix()
    cata = catadioptric_camera()
    cases = [("dual fisheye", {0: fish, 1: fish}, {0: (np.eye(3), np.zeros(3)), 1: (R_back, np.array([0.0, 0.0, -0.03]))},
              True, "estimated"),
             ("stereo", {0: cata, 1: cata}, {0: (np.eye(3), np.zeros(3)), 1: (np.eye(3), np.array([-0.3, 0.0, 0.0]))},
              False, "known"),
             ("stereo", {0: cata, 1: cata}, {0: (np.eye(3), np.zeros(3)), 1: (np.eye(3), np.array([-0.3, 0.0, 0.0]))},
              False, "estimated")]
    if args.seeds:
        print("| rig | cam_from_rig | seed | images | scale | trajectory RMS mm | max rotation error deg "
              "| cam_from_rig rotation error deg | cam_from_rig translation error mm | time s |")
        print("|---|---|---|---|---|---|---|---|---|---|")
    for name, cams, truth, forward, mode in cases:
        for seed in args.seeds:
            rs = corridor_rig(16, cams, truth, forward=forward, seed=seed)
            right = RigCamera(*truth[1]) if mode == "known" else RigCamera(np.eye(3), np.zeros(3), True)
            rig = {0: Rig(0, {0: RigCamera(np.eye(3), np.zeros(3)), 1: right})}
            t0 = time.perf_counter()
            out = run(rs, rig)
            wall = time.perf_counter() - t0
            if out is None:
                print(f"| {name} | {mode} | {seed} | failed | | | | | | {wall:.1f} |")
                continue
            rec, s, traj, rot, n_reg, n_img = out
            est = rec.rigs[0].cameras[1]
            r_err = np.degrees(Rotation.from_matrix(est.R_cam_from_rig @ truth[1][0].T).magnitude())
            t_err = 1000 * np.linalg.norm(s * est.t_cam_from_rig - truth[1][1])
            print(f"| {name} | {mode} | {seed} | {n_reg}/{n_img} | {s:.5f} | {1000 * traj:.3f} | {rot:.4f} "
                  f"| {r_err:.4f} | {t_err:.3f} | {wall:.1f} |", flush=True)
    if args.timing:
        timing(args.timing)
    return 0


if __name__ == "__main__":
    sys.exit(main())

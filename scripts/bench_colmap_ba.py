"""Time COLMAP's global bundle adjustment under its two CPU linear solvers (run by hand, prints figures).

Why colmap-incremental grows faster than linearly above 1000 images (issue 15): COLMAP's
incremental pipeline builds its global bundle-adjustment options internally
(IncrementalPipelineOptions.get_global_bundle_adjustment), and the Ceres options pick the linear
solver by the number of images: DENSE_SCHUR up to 50, SPARSE_SCHUR (sparse Cholesky of the
reduced camera system) up to max_num_images_direct_sparse_cpu_solver = 1000, ITERATIVE_SCHUR
(conjugate gradients, Schur-Jacobi preconditioner) above. This script takes a mapped COLMAP model
(e.g. <workspace>/sparse_incremental of `omnisfm reconstruct --engine colmap-incremental` or of
scripts/bench_engines.py on a kept workspace), perturbs its frame poses and points (seed 0: a
rotation of `--rot-deg` and a translation of `--trans` times the mean camera spacing per frame,
points by the same fraction of their depth), and runs the pipeline's global bundle adjustment
(same options, the cameras fixed) on the first N images of the model with COLMAP's default
solver choice and with the direct sparse solver forced (threshold raised), printing the solver
Ceres used, its iterations, the final cost and the wall time, and the ratio of the times.

    python3 scripts/bench_colmap_ba.py MODEL_DIR [--images 1000 1500 2000] [--threads 2]

Timings depend on the machine's load (2 shared cores when measured).
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def perturbed(model_dir: str, n_images: int, rot_deg: float, trans: float, seed: int):
    import pycolmap

    rec = pycolmap.Reconstruction(model_dir)
    rng = np.random.default_rng(seed)
    frames = sorted(f for f in rec.frames if rec.frames[f].has_pose)
    centres = np.array([rec.frames[f].rig_from_world.inverse().translation for f in frames])
    spacing = float(np.median(np.linalg.norm(np.diff(centres, axis=0), axis=1)))
    for f in frames:
        fr = rec.frames[f]
        w = rng.normal(scale=np.deg2rad(rot_deg), size=3)
        dR = pycolmap.Rotation3d(w)
        dt = rng.normal(scale=trans * spacing, size=3)
        fr.rig_from_world = pycolmap.Rigid3d(dR, dt) * fr.rig_from_world
    for p in rec.points3D.values():
        p.xyz = p.xyz + rng.normal(scale=trans * spacing, size=3)
    images = sorted(i for i in rec.images if rec.images[i].has_pose)[:n_images]
    return rec, images


def run_ba(rec, images, options, direct: bool, threads: int):
    import pycolmap

    ba = options.get_global_bundle_adjustment()
    ba.ceres.solver_options.num_threads = threads
    if direct:
        ba.ceres.max_num_images_direct_sparse_cpu_solver = 10 ** 6
    config = pycolmap.BundleAdjustmentConfig()
    for i in images:
        config.add_image(i)
    for cam in {rec.images[i].camera_id for i in images}:
        config.set_constant_cam_intrinsics(cam)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.THREE_POINTS)
    t0 = time.perf_counter()
    summary = pycolmap.create_default_bundle_adjuster(ba, config, rec).solve()
    return time.perf_counter() - t0, summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", help="a COLMAP model folder (cameras.bin, images.bin, points3D.bin, ...)")
    ap.add_argument("--images", type=int, nargs="+", default=[1000, 1500, 2000])
    ap.add_argument("--rot-deg", type=float, default=0.05)
    ap.add_argument("--trans", type=float, default=0.01, help="perturbation, fraction of the camera spacing")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    import pycolmap

    pycolmap.logging.minloglevel = 2
    options = pycolmap.IncrementalPipelineOptions()
    print(f"global bundle adjustment of {args.model} (COLMAP's incremental pipeline options, cameras fixed), "
          f"perturbed by {args.rot_deg} deg and {args.trans} x the camera spacing, seed 0")
    for n in args.images:
        row = []
        for direct in (False, True):
            rec, images = perturbed(args.model, n, args.rot_deg, args.trans, seed=0)
            t, s = run_ba(rec, images, options, direct, args.threads)
            c = s.ceres_summary
            row.append(t)
            print(f"  {len(images):5d} images, {'direct sparse forced' if direct else 'COLMAP default     '}: "
                  f"{str(c.linear_solver_type_used).split('.')[-1]:16s} {c.num_successful_steps + c.num_unsuccessful_steps:3d} "
                  f"iterations, cost {c.initial_cost:.4g} -> {c.final_cost:.4g}, {t:7.1f} s", flush=True)
        print(f"        time ratio default / direct sparse: {row[0] / row[1]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

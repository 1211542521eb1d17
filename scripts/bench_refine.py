"""Benchmark omnisfm.bundle against pycolmap's bundle adjustment (run by hand, prints figures).

Scene (seed 7): 10 images of a sphere camera (xi 0.9, f 300 px, 1000 x 1000) near the origin
looking along world +Z, 2000 points in front of all of them, about 15000 observations, all with
z > 0, 1 px noise; initial values perturbed (poses 1 cm / 0.5 deg, points 5 cm, fx, fy +-1 %,
c +-3 px).

pycolmap uses its EUCM camera with beta = 1: alpha = xi / (1 + xi), fx_eucm = fx / (1 + xi)
(docs/conventions.md). The free intrinsics are fx, fy, cx, cy on both sides with xi (alpha) fixed: pycolmap
refines the EUCM extra parameters (alpha, beta) only together (refine_extra_params), so freeing xi
alone is not expressible there. Gauge: image 0 constant on both sides; scale by our camera
distance prior, left free in pycolmap (Ceres' LM damping handles the 1-dim null space); the
optimal cost is gauge independent. Both final states are re-scored with the same function
(1/2 sum |r|^2 from calib.camera.project_in_cam).

Wall times are medians over REPEATS runs (ours and pycolmap interleaved, after half a second of
untimed runs of each on the same problem; the machine may be shared),
`python scripts/bench_refine.py [REPEATS]`, default 5.

Part 2 adds observations with z < 0 (points behind the image planes, within the field of view),
which pycolmap's EUCM cannot project (img_from_cam is NaN for z < 0).

Part 3 (`python scripts/bench_refine.py [REPEATS] --sizes 10 100 400`): sequences of 10, 100 and
400 images of the catadioptric camera xi 0.93, f 285 driven around a corridor loop
(omnisfm.sim.sequences.corridor_loop, seed 2; each image sees the points within 5 m, so the
reduced camera system is block-sparse), a fifth of part 1's perturbation of poses and points (the
points are 1-5 m away), fx, fy, cx, cy free on both sides.
"without z < 0": only the observations whose rays are at least FRONT_MARGIN_DEG (5 deg) in front
of the image planes (points seen twice or more kept), so that none crosses z = 0 while the
optimisation moves it: pycolmap's EUCM drops the residual of an observation that does (at 400
images, 42 of 64836 with a margin of 0 made its problem a different one, and its optimum worse
by 1.4e-3 relative); the same problem for both, and both reach the same optimum (the relative
cost difference is printed). "with z < 0": all observations (about 40 % behind the image planes); pycolmap gets
the same problem but its EUCM cannot project z < 0 (it reports those residuals as failures), so
its optimum is not ours: the line reports both costs.
"""
from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from calib.camera import so3
from calib.camera.sphere import SphereCamera, project_in_cam
from omnisfm.bundle import adjust as bundle

SEED = 7
FRONT_MARGIN_DEG = 5.0
XI, F = 0.9, 300.0


def make_scene(rng, n_images=10, n_points=2000, target_obs=15000, behind=0):
    cam = SphereCamera(width=1000, height=1000, xi=XI, fx=F, fy=F, cx=500.0, cy=500.0)
    poses = []
    for _ in range(n_images):
        R = so3.exp(rng.normal(0, 0.1, 3))
        C = rng.uniform(-1.0, 1.0, 3)
        poses.append((R, -R @ C))
    X = np.column_stack([rng.uniform(-5, 5, n_points), rng.uniform(-5, 5, n_points), rng.uniform(3, 9, n_points)])
    if behind:
        # Points slightly behind the image planes (elevation -5 .. -25 deg from the xy plane).
        az = rng.uniform(-np.pi, np.pi, behind)
        el = np.radians(rng.uniform(-25, -5, behind))
        r = rng.uniform(4, 8, behind)
        X = np.vstack([X, np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)])])
    oi, op, uv, zc = [], [], [], []
    keep_p = min(1.0, target_obs / (n_images * n_points))
    for i, (R, t) in enumerate(poses):
        xc = X @ R.T + t
        pr = project_in_cam(cam.params, xc)
        ok = pr.valid & cam.in_image(pr.pixels)
        front = np.arange(len(X)) < n_points
        ok &= ~front | (xc[:, 2] > 0.1)
        ok &= ~front | (rng.random(len(X)) < keep_p)
        idx = np.flatnonzero(ok)
        oi.append(np.full(len(idx), i))
        op.append(idx)
        uv.append(pr.pixels[idx])
        zc.append(xc[idx, 2])
    oi, op, uv, zc = (np.concatenate(a) for a in (oi, op, uv, zc))
    uv = uv + rng.normal(0, 1.0, uv.shape)
    return cam, poses, X, oi, op, uv, zc


def perturb(rng, cam, poses, X, scale: float = 1.0):
    """Initial values: poses 1 cm / 0.5 deg, points 5 cm, fx, fy +-1 %, c +-3 px (times scale)."""
    cam0 = cam.replace(fx=cam.fx * (1 + rng.uniform(-0.01, 0.01)), fy=cam.fy * (1 + rng.uniform(-0.01, 0.01)),
                       cx=cam.cx + rng.uniform(-3, 3), cy=cam.cy + rng.uniform(-3, 3))
    poses0 = [poses[0]] + [(so3.exp(rng.normal(0, np.radians(0.5) * scale, 3)) @ R, t + rng.normal(0, 0.01 * scale, 3))
                           for R, t in poses[1:]]
    return cam0, poses0, X + rng.normal(0, 0.05 * scale, X.shape)


def score(cam, poses, X, oi, op, uv):
    """1/2 sum |r|^2 (pixels) and the RMS."""
    R = np.array([p[0] for p in poses])
    t = np.array([p[1] for p in poses])
    xc = np.einsum("mij,mj->mi", R[oi], X[op]) + t[oi]
    pr = project_in_cam(cam.params, xc)
    r = pr.pixels - uv
    return 0.5 * float(np.sum(r**2)), float(np.sqrt(np.mean(np.sum(r**2, axis=1))))


def run_ours(cam0, poses0, X0, oi, op, uv, free=("fx", "fy", "cx", "cy"), **kw):
    prob = bundle.BundleProblem(cameras=[cam0], poses=poses0, image_camera=np.zeros(len(poses0), int),
                                points_in_world=X0, obs_image=oi, obs_point=op, obs_pixels=uv)
    opts = bundle.BundleOptions(free_intrinsics=free, compute_covariances=False, relative_tolerance=1e-12, **kw)
    t = time.perf_counter()
    res = bundle.run(opts, prob)
    return res, time.perf_counter() - t


def run_pycolmap(cam0, poses0, X0, oi, op, uv, refine_xi=False):
    import pycolmap

    a = cam0.xi / (1 + cam0.xi)
    ecam = pycolmap.Camera(model="EUCM", width=cam0.width, height=cam0.height, camera_id=1,
                           params=[cam0.fx / (1 + cam0.xi), cam0.fy / (1 + cam0.xi), cam0.cx, cam0.cy, a, 1.0])
    t_build = time.perf_counter()
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(ecam)
    point2d_index = np.empty(len(oi), int)
    for i, (R, t) in enumerate(poses0):
        rows = np.flatnonzero(oi == i)
        point2d_index[rows] = np.arange(len(rows))
        im = pycolmap.Image(name=f"im{i}", camera_id=1, image_id=i + 1,
                            points2D=pycolmap.Point2DList([pycolmap.Point2D(uv[k]) for k in rows]))
        rec.add_image_with_trivial_frame(im, pycolmap.Rigid3d(pycolmap.Rotation3d(R), t))
    order = np.argsort(op, kind="stable")
    starts = np.searchsorted(op[order], np.arange(len(X0) + 1))
    pid_of = {}
    for j in range(len(X0)):
        ks = order[starts[j]:starts[j + 1]]
        if len(ks) < 2:
            continue
        track = pycolmap.Track([pycolmap.TrackElement(int(oi[k]) + 1, int(point2d_index[k])) for k in ks])
        pid_of[j] = rec.add_point3D(X0[j], track)
    t_build = time.perf_counter() - t_build
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = True
    opts.refine_principal_point = True
    opts.refine_extra_params = refine_xi
    opts.print_summary = False
    opts.ceres.solver_options.function_tolerance = 1e-12
    opts.ceres.solver_options.gradient_tolerance = 1e-12
    opts.ceres.solver_options.parameter_tolerance = 1e-12
    config = pycolmap.BundleAdjustmentConfig()
    for i in range(len(poses0)):
        config.add_image(i + 1)
    config.set_constant_rig_from_world_pose(1)
    t = time.perf_counter()
    ba = pycolmap.create_default_bundle_adjuster(opts, config, rec)
    summary = ba.solve()
    wall = time.perf_counter() - t
    p = rec.camera(1).params
    xi = p[4] / (1 - p[4])
    cam = cam0.replace(fx=p[0] * (1 + xi), fy=p[1] * (1 + xi), cx=p[2], cy=p[3], xi=xi)
    poses = []
    for i in range(len(poses0)):
        m = rec.image(i + 1).cam_from_world().matrix()
        poses.append((m[:, :3], m[:, 3]))
    X = X0.copy()
    for j, pid in pid_of.items():
        X[j] = rec.point3D(pid).xyz
    return cam, poses, X, wall, t_build, summary


def warm_up(*problem, seconds: float = 0.5) -> None:
    """Untimed runs of each on the problem, alternating, for `seconds` (at least one of each): the
    first runs of a process or after a change of problem size are slower for both (measured at 10
    images: the first three about 2x), code and data not yet in the caches and the CPU clock low."""
    t0 = time.perf_counter()
    while True:
        run_ours(*problem)
        try:
            run_pycolmap(*problem)
        except Exception:  # pragma: no cover - reported by the timed runs
            return
        if time.perf_counter() - t0 >= seconds:
            return


def main(repeats: int = 5):
    rng = np.random.default_rng(SEED)
    cam, poses, X, oi, op, uv, zc = make_scene(rng)
    cam0, poses0, X0 = perturb(rng, cam, poses, X)
    print(f"part 1: {len(poses)} images, {len(X)} points, {len(oi)} observations, "
          f"{np.mean(zc < 0) * 100:.1f} % with z < 0")
    c0, rms0 = score(cam0, poses0, X0, oi, op, uv)
    print(f"  initial cost {c0:.6g}, RMS {rms0:.3f} px")

    walls_ours, walls_pc = [], []
    warm_up(cam0, poses0, X0, oi, op, uv)
    for _ in range(repeats):
        res, w = run_ours(cam0, poses0, X0, oi, op, uv)
        walls_ours.append(w)
        try:
            pcam, pposes, pX, w_pc, t_build, summary = run_pycolmap(cam0, poses0, X0, oi, op, uv)
        except Exception as exc:  # pragma: no cover - reported, not hidden
            print(f"  pycolmap failed: {type(exc).__name__}: {exc}")
            return
        walls_pc.append(w_pc)
    wall_ours, wall_pc = statistics.median(walls_ours), statistics.median(walls_pc)
    c_ours, rms_ours = score(res.cameras[0], res.poses, res.points_in_world, oi, op, uv)
    print(f"  omnisfm.bundle : {wall_ours:7.3f} s wall (median of {repeats}: "
          f"{', '.join(f'{w:.3f}' for w in walls_ours)}), {res.iterations} iterations, cost {c_ours:.10g} "
          f"(graph error {res.final_cost:.10g}), RMS {rms_ours:.4f} px")
    c_pc, rms_pc = score(pcam, pposes, pX, oi, op, uv)
    print(f"  pycolmap BA    : {wall_pc:7.3f} s wall (median: {', '.join(f'{w:.3f}' for w in walls_pc)}; "
          f"+{t_build:.3f} s building the Reconstruction), "
          f"cost {c_pc:.10g}, RMS {rms_pc:.4f} px, termination {summary.termination_type}")
    print(f"  relative cost difference (ours - pycolmap) / pycolmap: {(c_ours - c_pc) / c_pc:+.3e}")
    print(f"  wall-time ratio ours / pycolmap (medians): {wall_ours / wall_pc:.2f}; per pair "
          f"{', '.join(f'{a / b:.2f}' for a, b in zip(walls_ours, walls_pc))}")
    res_g, wall_g = run_ours(cam0, poses0, X0, oi, op, uv, linear_solver=bundle.LinearSolver.GTSAM)
    print(f"  reference, LinearSolver.GTSAM (graph.linearize + multifrontal elimination): {wall_g:.3f} s, "
          f"cost {score(res_g.cameras[0], res_g.poses, res_g.points_in_world, oi, op, uv)[0]:.10g}")
    print(f"  intrinsics ours     fx {res.cameras[0].fx:.4f} fy {res.cameras[0].fy:.4f} "
          f"cx {res.cameras[0].cx:.4f} cy {res.cameras[0].cy:.4f}")
    print(f"  intrinsics pycolmap fx {pcam.fx:.4f} fy {pcam.fy:.4f} cx {pcam.cx:.4f} cy {pcam.cy:.4f}")

    print("part 2: the same scene plus points behind the image planes")
    rng = np.random.default_rng(SEED)
    cam, poses, X, oi, op, uv, zc = make_scene(rng, behind=600)
    cam0, poses0, X0 = perturb(rng, cam, poses, X)
    print(f"  {len(X)} points, {len(oi)} observations, {np.mean(zc < 0) * 100:.1f} % with z < 0")
    for free in (("fx", "fy", "cx", "cy"), ("xi", "fx", "fy", "cx", "cy")):
        walls = []
        for _ in range(repeats):
            res, w = run_ours(cam0, poses0, X0, oi, op, uv, free=free)
            walls.append(w)
        c_ours, rms_ours = score(res.cameras[0], res.poses, res.points_in_world, oi, op, uv)
        print(f"  omnisfm.bundle free {free}: {statistics.median(walls):.3f} s (median of {repeats}), "
              f"{res.iterations} iterations, cost {c_ours:.10g}, "
              f"RMS {rms_ours:.4f} px, xi {res.cameras[0].xi:.5f} (true {XI})")
    try:
        pcam, pposes, pX, wall_pc, _, summary = run_pycolmap(cam0, poses0, X0, oi, op, uv)
        c_pc, rms_pc = score(pcam, pposes, pX, oi, op, uv)
        print(f"  pycolmap BA on the same data: {wall_pc:.3f} s, cost {c_pc:.6g}, RMS {rms_pc:.4f} px, "
              f"termination {summary.termination_type} (z < 0 observations are not modelled)")
    except Exception as exc:
        print(f"  pycolmap BA on the same data failed: {type(exc).__name__}: {exc}")


def corridor_problem(n_images: int, behind: bool, seed: int = 2):
    """A corridor-loop sequence (module docstring, part 3): (camera, poses, X, oi, op, uv, z)."""
    from omnisfm.sim.sequences import corridor_loop

    sc = corridor_loop(n_images, seed=seed, noise_px=1.0)
    names = list(sc.poses)
    index = {n: i for i, n in enumerate(names)}
    poses = [sc.poses[n] for n in names]
    oi = np.array([index[n] for n in sc.obs_image], int)
    op = sc.obs_point.copy()
    R = np.array([p[0] for p in poses])
    t = np.array([p[1] for p in poses])
    xc = np.einsum("mij,mj->mi", R[oi], sc.points_in_world[op]) + t[oi]
    z = xc[:, 2]
    # without z < 0: rays at least FRONT_MARGIN_DEG in front of the image plane, so that no
    # observation crosses z = 0 during the optimisation (pycolmap's EUCM drops those residuals,
    # which would make its problem a different one)
    front = z > np.sin(np.radians(FRONT_MARGIN_DEG)) * np.linalg.norm(xc, axis=1)
    keep = np.ones(len(oi), bool) if behind else front
    cnt = np.bincount(op[keep], minlength=len(sc.points_in_world))
    keep &= cnt[op] >= 2
    remap = -np.ones(len(sc.points_in_world), int)
    used = np.unique(op[keep])
    remap[used] = np.arange(len(used))
    return sc.camera, poses, sc.points_in_world[used], oi[keep], remap[op[keep]], sc.obs_pixels[keep], z[keep]


def sizes_part(sizes, repeats: int):
    print(f"part 3: corridor sequences, fx, fy, cx, cy free, medians of {repeats} runs")
    for n in sizes:
        for behind in (False, True):
            rng = np.random.default_rng(SEED + n)
            cam, poses, X, oi, op, uv, zc = corridor_problem(n, behind)
            cam0, poses0, X0 = perturb(rng, cam, poses, X, scale=0.2)  # the corridor's points are 1-5 m away
            walls_ours, walls_pc = [], []
            warm_up(cam0, poses0, X0, oi, op, uv)
            for _ in range(repeats):
                res, w = run_ours(cam0, poses0, X0, oi, op, uv)
                walls_ours.append(w)
                pcam, pposes, pX, w_pc, t_build, summary = run_pycolmap(cam0, poses0, X0, oi, op, uv)
                walls_pc.append(w_pc)
            c_ours, _ = score(res.cameras[0], res.poses, res.points_in_world, oi, op, uv)
            c_pc, _ = score(pcam, pposes, pX, oi, op, uv)
            wo, wp = statistics.median(walls_ours), statistics.median(walls_pc)
            label = "with z < 0" if behind else "without z < 0"
            print(f"  {n} images {label}: {len(X)} points, {len(oi)} observations ({100 * np.mean(zc < 0):.0f} % z < 0); "
                  f"ours {wo:.3f} s ({res.iterations} iterations, cost {c_ours:.10g}), pycolmap {wp:.3f} s "
                  f"(cost {c_pc:.10g}, {summary.termination_type}); relative cost difference "
                  f"{(c_ours - c_pc) / c_pc:+.2e}")
            print(f"  {n} images {label}: wall-time ratio ours / pycolmap (medians): {wo / wp:.2f}", flush=True)


if __name__ == "__main__":
    args = sys.argv[1:]
    if "--sizes" in args:
        k = args.index("--sizes")
        sizes = [int(a) for a in args[k + 1:]]
        sizes_part(sizes, int(args[0]) if k > 0 else 3)
    else:
        main(int(args[0]) if args else 5)

"""Benchmark the reconstruction engines side by side (run by hand, prints figures).

Part 1, synthetic tracks (omnisfm.sim.sequences.corridor_loop, seed 1, the scene of
scripts/bench_reconstruct.py): the catadioptric camera xi 0.93, f 285, 1224 x 1024, driven once
around a corridor loop whose length grows with the number of images (0.25 m per image), 0.5 px
noise, 5 % of the observations replaced by uniformly random pixels (seed 1). Sizes 50, 400, 1000,
2000 images by default.

Part 2, a rendered sequence (calib.sim.textured_scene, seed 0): a catadioptric camera (400 x 400,
xi 0.9, f 125 px, mirror rim and central blind spot masked) moving along a textured 6 x 3 x 2.5 m
room; features, matching, mapping from the images. With --rendered-fisheye, the front lens of a
dual-fisheye 360 camera (400 x 400, 190 deg) moving along the same room (one lens: the COLMAP
engines take one camera).

Engines: native (omnisfm.sfm.incremental), colmap-incremental, colmap-global,
colmap-hierarchical (omnisfm.sfm.colmap_engine; sequential pairs, 10 neighbours, above 30
images). Per engine and size: registered images, points, trajectory RMS after a similarity
alignment to the truth (metres, and as a ratio to the native engine's where both ran), wall
time of the reconstruction stage (features, matching, verification, mapping) and, with
--refine, of the GTSAM refinement; then the growth exponent of each engine's wall time over the
sizes (least-squares slope of log time against log images), also of the process's CPU time
(all threads), which depends less on the machine's load than the wall time.

    python3 scripts/bench_engines.py [--sizes 50 400 1000 2000] [--engines ...] [--native-max 400]
                                     [--rendered 60] [--refine] [--refine-max N] [--verification colmap|rays]
                                     [--verification-check N]

Timings depend on the machine's load (2 shared cores when measured).
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from omnisfm.geometry.similarity import similarity_align  # noqa: E402
from omnisfm.sfm import colmap_engine as CE  # noqa: E402
from omnisfm.sfm import incremental as RC  # noqa: E402
from omnisfm.sfm import pipeline as P  # noqa: E402
from omnisfm.sfm import refine as RF  # noqa: E402
from omnisfm.sim.sequences import catadioptric_camera, corridor_loop  # noqa: E402

ENGINES = ["native", "colmap-incremental", "colmap-global", "colmap-hierarchical"]


def trajectory_rms(rec, poses) -> float:
    names = [n for n in rec.images if n in poses]
    if len(names) < 3:
        return float("nan")
    est = np.array([rec.images[n].center_in_world for n in names])
    true = np.array([-R.T @ t for R, t in (poses[n] for n in names)])
    s, R, t = similarity_align(est, true)
    return float(np.sqrt(np.mean(np.sum((s * est @ R.T + t - true) ** 2, axis=1))))


def run_engine(engine: str, camera, poses, *, tracks=None, images=None, mask=None, refine=False,
               verification=CE.Verification.RAYS, workdir: Path) -> dict:
    opts = P.PipelineOptions(engine=P.Engine(engine), refine=RF.RefineOptions() if refine else None,
                             mask=P.MaskMode.GIVEN if mask is not None else P.MaskMode.NONE,
                             matching=P.MatchingOptions(window=10) if images is not None else P.MatchingOptions(),
                             colmap=CE.ColmapOptions(verification=verification))
    ws = workdir / engine
    shutil.rmtree(ws, ignore_errors=True)
    t0, c0 = time.perf_counter(), time.process_time()
    stage_s = [None]

    def progress(stage, done, total):  # the reconstruction stage ends where the refinement starts
        if stage == "refine" and stage_s[0] is None:
            stage_s[0] = time.perf_counter() - t0

    out = P.run(opts, P.PipelineInputs(camera=camera, tracks=tracks, images=images, mask=mask,
                                       workspace=None if engine == "native" else str(ws)), progress=progress)
    total = time.perf_counter() - t0
    cpu = time.process_time() - c0  # this process's CPU time, all threads: less sensitive to the machine's load
    rec = out.reconstruction.reconstruction if out.reconstruction is not None else None
    row = {"engine": engine, "ok": out.success, "message": out.message[:90], "cpu_s": cpu,
           "time_s": stage_s[0] if (refine and stage_s[0] is not None) else total,
           "refine_s": total - stage_s[0] if (refine and stage_s[0] is not None) else None,
           "registered": len(rec.images) if rec is not None else 0,
           "points": len(rec.track_ids) if rec is not None else 0,
           "rms_m": trajectory_rms(rec, poses) if rec is not None else float("nan"),
           "rms_refined_m": trajectory_rms(out.final, poses) if (refine and out.final is not None) else None}
    return row


def verification_check(n_images: int, workdir: Path) -> None:
    """Both verifications on the same matches (tracks of corridor_loop, 5 % outliers): inlier
    matches kept and outlier matches accepted against the truth, and their wall time."""
    from omnisfm.sfm import colmap_db as DB

    cam = catadioptric_camera()
    scene = corridor_loop(n_images, camera=cam, seed=1)
    tracks = scene.tracks(0.05, np.random.default_rng(1))
    clean = {(i, int(p)) for i, p, a, b in zip(scene.obs_image, scene.obs_point, scene.obs_pixels, tracks.pixels)
             if np.array_equal(a, b)}
    print(f"geometric verification on the matches of {n_images} images (corridor loop, 5 % outlier observations):")
    for v in CE.Verification:
        ws = workdir / f"verify-{v.value}"
        shutil.rmtree(ws, ignore_errors=True)
        res = CE.run(CE.ColmapOptions(verification=v), cam, ws, tracks=tracks)
        db = DB.read_database(ws / DB.DB_NAME)
        side = DB.read_sidecar(ws / DB.SIDECAR_NAME)
        name = {i: n for n, i in db.image_ids.items()}
        good_kept = good_all = bad_kept = bad_all = 0
        for (i1, i2), m in db.matches.items():
            a, b = name[i1], name[i2]
            good = np.array([(a, int(side[a].track[x])) in clean and (b, int(side[b].track[y])) in clean for x, y in m])
            tv = db.two_views.get((i1, i2))
            inl = set(map(tuple, tv.inliers.tolist())) if tv is not None else set()
            kept = np.array([tuple(r) in inl for r in m.tolist()])
            good_kept += int((good & kept).sum())
            good_all += int(good.sum())
            bad_kept += int((~good & kept).sum())
            bad_all += int((~good).sum())
        t = res.reconstruction.summary["timings"]["verification_s"] if res.reconstruction else float("nan")
        print(f"  {v.value:7s} inlier matches kept {good_kept}/{good_all} ({100 * good_kept / good_all:.2f} %), "
              f"outlier matches accepted {bad_kept}/{bad_all} ({100 * bad_kept / max(bad_all, 1):.2f} %), "
              f"{len(db.matches)} pairs in {t:.1f} s", flush=True)


def print_rows(rows, n_images):
    native = next((r for r in rows if r["engine"] == "native" and r["ok"]), None)
    for r in rows:
        ratio = (f"{r['rms_m'] / native['rms_m']:.2f}x native" if native is not None and r is not native
                 and np.isfinite(r["rms_m"]) else "")
        extra = ""
        if r["refine_s"] is not None:
            extra = f", refinement {r['refine_s']:.1f} s -> RMS {r['rms_refined_m'] * 1e3:.2f} mm"
            if native is not None and r is not native and native["rms_refined_m"]:
                extra += f" ({r['rms_refined_m'] / native['rms_refined_m']:.2f}x native refined)"
        print(f"  {r['engine']:20s} registered {r['registered']:5d}/{n_images:<5d} points {r['points']:7d} "
              f"trajectory RMS {r['rms_m'] * 1e3:8.2f} mm {ratio:>14s}  time {r['time_s']:8.1f} s "
              f"(CPU {r['cpu_s']:8.1f} s){extra}"
              + ("" if r["ok"] else f"  FAILED: {r['message']}"), flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[50, 400, 1000, 2000])
    ap.add_argument("--engines", nargs="+", default=ENGINES, choices=ENGINES)
    ap.add_argument("--native-max", type=int, default=400, help="largest size the native engine runs on")
    ap.add_argument("--rendered", type=int, default=60, help="frames of the rendered sequence (0: skip)")
    ap.add_argument("--rendered-fisheye", type=int, default=0,
                    help="frames of the rendered dual-fisheye sequence, its front lens alone (0: skip)")
    ap.add_argument("--refine", action="store_true", help="also run and time the GTSAM refinement")
    ap.add_argument("--refine-max", type=int, default=10 ** 9, help="refine only up to this many images")
    ap.add_argument("--verification", choices=[v.value for v in CE.Verification], default="colmap")
    ap.add_argument("--verification-check", type=int, default=0, metavar="N",
                    help="compare both verifications on N images first (0: skip)")
    args = ap.parse_args(argv)
    import pycolmap

    pycolmap.logging.minloglevel = 2  # COLMAP's own log: errors only
    verification = CE.Verification(args.verification)
    cam = catadioptric_camera()
    times: dict[str, list[tuple[int, float]]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-engines-") as tmp:
        workdir = Path(tmp)
        if args.verification_check:
            verification_check(args.verification_check, workdir)
        print(f"synthetic corridor-loop tracks, catadioptric xi 0.93 f 285, 5 % outliers, "
              f"verification {verification.value}")
        for n in args.sizes:
            scene = corridor_loop(n, camera=cam, seed=1)
            tracks = scene.tracks(0.05, np.random.default_rng(1))
            print(f"{n} images, {len(tracks)} observations ({len(tracks) / n:.0f} per image)", flush=True)
            rows = []
            for e in args.engines:
                if e == "native" and n > args.native_max:
                    continue
                rows.append(run_engine(e, cam, scene.poses, tracks=tracks, refine=args.refine and n <= args.refine_max,
                                       verification=verification, workdir=workdir))
                if rows[-1]["ok"]:
                    times.setdefault(e, []).append((n, rows[-1]["time_s"], rows[-1]["cpu_s"]))
            print_rows(rows, n)
        print("growth exponent (slope of log time against log images) of the wall time and of the CPU time:")
        for e, pts in times.items():
            if len(pts) >= 2:
                x = np.log([p[0] for p in pts])
                wall = np.polyfit(x, np.log([p[1] for p in pts]), 1)[0]
                cpu = np.polyfit(x, np.log([p[2] for p in pts]), 1)[0]
                print(f"  {e:20s} wall {wall:.2f}, CPU {cpu:.2f} over {', '.join(str(p[0]) for p in pts)} images"
                      + ("  (goal <= 1.2)" if e != "native" else ""))
        if args.rendered:
            from calib.camera.sphere import SphereCamera
            from calib.sim.textured_scene import catadioptric_sequence, make_room

            S = 400
            rcam = SphereCamera(width=S, height=S, xi=0.9, fx=S / 3.2, fy=S / 3.2, cx=S / 2, cy=S / 2)
            vv, uu = np.mgrid[0:S, 0:S]
            r = np.hypot(uu - S / 2, vv - S / 2)
            mask = (r < 0.48 * S) & (r > 0.08 * S)
            t0 = time.perf_counter()
            images, poses = catadioptric_sequence(rcam, make_room(length=6.0, width=3.0, height=2.5, seed=0),
                                                  args.rendered, mask=mask)
            print(f"rendered sequence: {args.rendered} frames of a textured room, 400 x 400 catadioptric "
                  f"(rendered in {time.perf_counter() - t0:.1f} s)", flush=True)
            rows = [run_engine(e, rcam, poses, images=images, mask=mask, refine=args.refine,
                               verification=verification, workdir=workdir) for e in args.engines]
            print_rows(rows, args.rendered)
        if args.rendered_fisheye:
            from calib.sim.textured_scene import dual_fisheye_cameras, dual_fisheye_sequence, make_room
            from omnisfm.geometry.equirect import equirect_for_camera

            fcam, R_back = dual_fisheye_cameras(size=400, fov_deg=190.0)
            t0 = time.perf_counter()
            front, _, poses, _ = dual_fisheye_sequence(fcam, R_back, make_room(length=6.0, width=3.0, height=2.5,
                                                                               seed=0), args.rendered_fisheye)
            vv, uu = np.mgrid[0:400, 0:400]
            circle = np.hypot(uu - 200, vv - 200) <= 0.48 * 400
            _, share = equirect_for_camera(fcam, circle)
            print(f"rendered sequence, the front lens of a dual-fisheye 360 camera (400 x 400, 190 deg): "
                  f"{args.rendered_fisheye} frames (rendered in {time.perf_counter() - t0:.1f} s); visible rays "
                  f"within 30 deg of x / y / z: {share[0]:.3f} / {share[1]:.3f} / {share[2]:.3f}", flush=True)
            rows = [run_engine(e, fcam, poses, images=front, mask=circle, refine=args.refine,
                               verification=verification, workdir=workdir) for e in args.engines]
            print_rows(rows, args.rendered_fisheye)
    return 0


if __name__ == "__main__":
    sys.exit(main())

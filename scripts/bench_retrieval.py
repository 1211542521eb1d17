#!/usr/bin/env python3
"""Which pairs to match in an unordered set: retrieval against exhaustive and sequential matching
(run by hand, prints a markdown table).

A rendered catadioptric sequence along a long textured room (calib.sim.textured_scene, seed 0,
40 x 3 x 2.5 m by default, the path its middle half, so that frames far apart share little; the
camera of scripts/bench_engines.py part 2: 400 x 400, xi 0.9, mirror rim and blind spot masked),
its frames in shuffled order and renamed in it (seed 5) so that neighbours in the list are not
neighbours in space,
through the COLMAP engine (incremental mapper, COLMAP's SIFT and verification) with the pairs
chosen by EXHAUSTIVE (every pair: the reference), SEQUENTIAL (10 list neighbours: meaningless on a
shuffled set) and RETRIEVAL (omnisfm.sfm.retrieval, 20 neighbours); and the frames in their
recorded order with AUTO (sequential together with retrieval). Per run: pairs matched, verified
pairs, the share of the exhaustive run's verified pairs that were matched (recall), registered
frames, trajectory RMS after a similarity alignment to the truth, wall time.

    python3 scripts/bench_retrieval.py [--frames 40] [--length 40]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calib.camera.sphere import SphereCamera  # noqa: E402
from calib.sim.textured_scene import catadioptric_sequence, make_room  # noqa: E402
from omnisfm.geometry.similarity import similarity_align  # noqa: E402
from omnisfm.sfm import colmap_db as DB  # noqa: E402
from omnisfm.sfm import colmap_engine as CE  # noqa: E402


def trajectory_rms(rec, poses) -> float:
    names = list(rec.images)
    est = np.array([rec.images[n].center_in_world for n in names])
    true = np.array([-R.T @ t for R, t in (poses[n] for n in names)])
    s, R, t = similarity_align(est, true)
    return float(np.sqrt(np.mean(np.sum((s * est @ R.T + t - true) ** 2, axis=1))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--length", type=float, default=40.0, help="room length in metres (the path is its middle half)")
    args = ap.parse_args(argv)
    S = 400
    cam = SphereCamera(width=S, height=S, xi=0.9, fx=S / 3.2, fy=S / 3.2, cx=S / 2, cy=S / 2)
    vv, uu = np.mgrid[0:S, 0:S]
    r = np.hypot(uu - S / 2, vv - S / 2)
    mask = (r < 0.48 * S) & (r > 0.08 * S)
    images, poses = catadioptric_sequence(cam, make_room(length=args.length, width=3.0, height=2.5, seed=0),
                                          args.frames,
                                          mask=mask)
    names = list(images)
    order = np.random.default_rng(5).permutation(len(names))
    # renamed in the shuffled order: COLMAP's sequential matcher orders the images by name
    shuffled = {f"photo{m:04d}.png": images[names[k]] for m, k in enumerate(order)}
    poses = {**poses, **{f"photo{m:04d}.png": poses[names[k]] for m, k in enumerate(order)}}
    frame_of = {**{n: n for n in names}, **{f"photo{m:04d}.png": names[k] for m, k in enumerate(order)}}
    runs = [("shuffled", "exhaustive", shuffled, CE.Matcher.EXHAUSTIVE),
            ("shuffled", "sequential", shuffled, CE.Matcher.SEQUENTIAL),
            ("shuffled", "retrieval", shuffled, CE.Matcher.RETRIEVAL),
            ("recorded", "auto (sequential + retrieval)", images, CE.Matcher.AUTO)]
    print(f"# {args.frames} rendered frames along the middle half of a textured room {args.length:g} x 3 x 2.5 m, "
          f"COLMAP engine (incremental)\n")
    print("| order | pairs chosen by | pairs matched | verified pairs | recall of the exhaustive run's verified pairs "
          "| registered | trajectory RMS (mm) | wall (s) |")
    print("|---|---|---|---|---|---|---|---|")
    reference = None
    for order_name, label, ims, matcher in runs:
        with tempfile.TemporaryDirectory() as ws:
            t0 = time.perf_counter()
            res = CE.run(CE.ColmapOptions(matcher=matcher), cam, Path(ws), images=ims, mask=mask)
            wall = time.perf_counter() - t0
            db = DB.read_database(Path(ws) / "database.db")
        id_name = {i: frame_of[n] for n, i in db.image_ids.items()}  # pairs compared by frame
        matched = {frozenset((id_name[a], id_name[b])) for (a, b) in db.matches}
        verified = {frozenset((id_name[a], id_name[b])) for (a, b), g in db.two_views.items()
                    if len(g.inliers) >= CE.ColmapOptions().min_matches}
        if reference is None:
            reference = verified
        recall = len(verified & reference) / max(len(reference), 1)
        reg = len(res.reconstruction.images) if res.success else 0
        rms = 1000 * trajectory_rms(res.reconstruction, poses) if res.success else float("nan")
        print(f"| {order_name} | {label} | {len(matched)} | {len(verified)} | {recall:.3f} | {reg}/{len(ims)} | "
              f"{rms:.2f} | {wall:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

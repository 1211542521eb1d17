"""Scaling benchmark of the incremental mapper (omnisfm.sfm.incremental), run by hand.

Scenes (omnisfm.sim.sequences.corridor_loop, seed 1): the catadioptric camera xi 0.93, f 285,
1224 x 1024, driven once around a corridor loop whose length grows with the number of images
(0.25 m per image), 0.5 px noise, 5 % of the observations replaced by uniformly random pixels;
tracks of about 25 images, about 40 % of the observations behind the image plane (z < 0).

For each size: registered images, the share of the tracks with two or more inlier observations
that are kept as a point (a point holding two or more of the track's inlier observations),
outlier observations accepted, trajectory error (RMS camera centre error after a similarity
alignment, omnisfm.geometry.similarity, relative to the loop length), point error (median
after the same alignment), wall time of the mapper, and the growth exponent of wall time over
the sizes (least-squares slope of log time against log images).

    python scripts/bench_reconstruct.py [SIZES ...]      # default 50 200 400 1000
"""
from __future__ import annotations

import sys
import time

import numpy as np

from omnisfm.geometry.similarity import similarity_align
from omnisfm.sfm import incremental as RC
from omnisfm.sim.sequences import corridor_loop, loop_length

SEED = 1
OUTLIERS = 0.05
STEP = 0.25


def evaluate(scene, tracks, outlier, res) -> dict:
    """Figures of one run against the truth (module docstring)."""
    rec = res.reconstruction
    names = list(rec.images)
    Ce = np.array([rec.images[k].center_in_world for k in names])
    Ct = np.array([-scene.poses[k][0].T @ scene.poses[k][1] for k in names])
    s, R, t = similarity_align(Ce, Ct)
    traj = float(np.sqrt(np.mean(np.sum((s * Ce @ R.T + t - Ct) ** 2, axis=1))))
    # map reconstructed observations back to the input ones (same image and pixel)
    key = {(str(i), float(u), float(v)): k for k, (i, (u, v)) in enumerate(zip(tracks.image, tracks.pixels))}
    src = np.array([key[(str(i), float(u), float(v))] for i, (u, v) in zip(rec.obs_image, rec.obs_pixels)], int)
    inl = ~outlier[src]
    true_track = tracks.track[src]
    # a track is kept when one point holds two or more of its inlier observations
    pair = np.unique(np.column_stack([rec.obs_track[inl], true_track[inl]]), axis=0, return_counts=True)
    kept = np.unique(pair[0][pair[1] >= 2][:, 1])
    n_inl = np.bincount(tracks.track[~outlier], minlength=tracks.track.max() + 1)
    eligible = np.flatnonzero(n_inl >= 2)
    share = len(np.intersect1d(kept, eligible)) / max(len(eligible), 1)
    # point error: each point against the true point of the track holding most of its observations
    index = rec.point_index()
    votes = {}
    for p, tr in zip(rec.obs_track[inl], true_track[inl]):
        votes.setdefault(int(p), []).append(int(tr))
    pid = np.array([p for p in rec.track_ids if int(p) in votes], int)
    truth = np.array([np.bincount(votes[int(p)]).argmax() for p in pid], int)
    Xe = rec.points_in_world[[index[int(p)] for p in pid]]
    perr = np.linalg.norm(s * Xe @ R.T + t - scene.points_in_world[truth], axis=1)
    a, b = loop_length(len(scene.poses), STEP, 12.0)
    return {"registered": len(names), "images": len(scene.poses), "share": share, "eligible": len(eligible),
            "points": len(rec.track_ids), "outlier_obs": int((~inl).sum()), "obs": len(src),
            "traj_m": traj, "traj_rel": traj / (4 * (a + b)), "point_med_m": float(np.median(perr)),
            "point_p90_m": float(np.percentile(perr, 90))}


def main(sizes):
    rows = []
    for n in sizes:
        scene = corridor_loop(n, step=STEP, seed=SEED)
        rng = np.random.default_rng(SEED)
        tracks = scene.tracks(outlier_fraction=OUTLIERS, rng=rng)
        outlier = np.any(tracks.pixels != scene.obs_pixels, axis=1)
        z = np.concatenate([(scene.points_in_world[scene.obs_point[scene.obs_image == k]] @ Rk.T + tk)[:, 2]
                            for k, (Rk, tk) in scene.poses.items()])
        t0 = time.perf_counter()
        res = RC.run(RC.ReconstructOptions(sigma_px=0.5), scene.camera, tracks)
        wall = time.perf_counter() - t0
        if not res.success:
            print(f"{n} images: FAILED {res.message}")
            continue
        ev = evaluate(scene, tracks, outlier, res)
        st = res.stats
        print(f"{n:5d} images, {len(tracks)} observations ({100 * np.mean(z < 0):.0f} % z < 0, "
              f"{100 * outlier.mean():.1f} % outliers), {ev['eligible']} tracks with >= 2 inliers: "
              f"registered {ev['registered']}/{ev['images']}, tracks kept {100 * ev['share']:.1f} %, "
              f"points {ev['points']}, outlier observations accepted {ev['outlier_obs']} of {ev['obs']}, "
              f"trajectory RMS {1000 * ev['traj_m']:.2f} mm ({100 * ev['traj_rel']:.4f} % of the loop), "
              f"point error median {1000 * ev['point_med_m']:.2f} mm (90 %: {1000 * ev['point_p90_m']:.2f} mm), "
              f"wall {wall:.1f} s (local BA {st['local_ba']} x {st['local_ba_s']:.1f} s, global BA "
              f"{st['global_ba']} x {st['global_ba_s']:.1f} s, triangulation {st['triangulation_s']:.1f} s, "
              f"registration {st['registration_s']:.1f} s)", flush=True)
        rows.append((n, wall))
    if len(rows) >= 2:
        x = np.log([r[0] for r in rows])
        y = np.log([r[1] for r in rows])
        slope = np.polyfit(x, y, 1)[0]
        pairs = ", ".join(f"{rows[k][0]}->{rows[k + 1][0]}: {np.log(rows[k + 1][1] / rows[k][1]) / np.log(rows[k + 1][0] / rows[k][0]):.2f}"
                          for k in range(len(rows) - 1))
        print(f"growth exponent of wall time over {[r[0] for r in rows]} images: {slope:.2f} (pairwise {pairs})")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [50, 200, 400, 1000])

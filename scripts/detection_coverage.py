#!/usr/bin/env python3
"""ArUco marker coverage of the ChArUco detection (calib.detect) on rendered catadioptric images
of the default target: per image size / focal length / xi / supersampling and view, the fully
visible markers (calib.sim.render.visible_markers: whole outline in the image, inside the mirror
rim and outside the blind spot by 4 px, unoccluded), the ids of those the detector missed,
false ids (detected ids of markers not visible at all, not even partly, or not on the target)
and misplaced ones (reported more than half a marker side from the marker, or twice), then
totals.

Views: the three of scripts/rendered_calibration.py, then --random-views more (camera centre
near the target's diagonal, random distance and roll about the optical axis; seeded).
Rendering as in that script (blur 0.6 px, noise 2 grey levels, vignetting 0.15, mirror rim at
0.49 and blind spot at 0.05 of the image size).

    python scripts/detection_coverage.py                          # 800/240, 1000/300, 1300/400 x xi 0.8, 0.9, 1.0
    python scripts/detection_coverage.py --configs 800:240:0.9 --supersample 2 8 --random-views 3
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from calib.camera import so3
from calib.camera.sphere import SphereCamera
from calib.detect import detect_image
from calib.targets.definitions import load_target
from calib.sim.render import render, visible_markers
from calib.sim.three_planes import look_at

BENCH_CENTRES = ([1, 1, 1.1], [1.15, 0.95, 1], [0.9, 1.2, 1])


def views(n_random: int, seed: int):
    """(name, R, t): the benchmark's three views, then n_random random ones."""
    out = []
    for k, c in enumerate(BENCH_CENTRES):
        out.append((f"v{k}",) + look_at(0.45 * np.array(c, float) / np.linalg.norm(c)))
    rng = np.random.default_rng(1000 + seed)
    for k in range(n_random):
        d = np.abs(np.ones(3) + rng.normal(0, 0.15, 3))
        R, t = look_at(rng.uniform(0.4, 0.52) * d / np.linalg.norm(d))
        Rz = so3.rot_z(rng.uniform(-np.pi, np.pi))
        out.append((f"r{k}", Rz @ R, Rz @ t))
    return out


def marker_truth(cam, target, R, t) -> dict:
    """id -> (projected marker centre, mean projected side) of every ChArUco marker."""
    out = {}
    for face in target.faces:
        if face.kind != "charuco":
            continue
        board = face.charuco_board()
        for mid, obj in zip(np.asarray(board.getIds()).ravel(), board.getObjPoints()):
            X = np.asarray(obj, float).reshape(4, 3) @ face.R_target_from_face.T + face.t_target_from_face
            px, _ = cam.project_world(X, R, t)
            out[int(mid)] = (px.mean(axis=0), np.linalg.norm(px - np.roll(px, 1, axis=0), axis=1).mean())
    return out


def view_image(size: int, f: float, xi: float, supersample: int, R, t, seed: int, target):
    """(camera, rendered image) of one view."""
    cam = SphereCamera(width=size, height=size, xi=xi, fx=f, fy=f, cx=size / 2 + 2.3, cy=size / 2 - 1.7)
    img = render(cam, target, R, t, supersample=supersample, blur_sigma=0.6, noise_sigma=2.0, vignetting=0.15,
                 mirror_radius=0.49 * size, blind_radius=0.05 * size, seed=seed)
    return cam, img


def coverage(det, cam, R, t, target):
    """(fully visible ids, missed ids, false ids, misplaced ids) of a detection: false ids are
    reported ids of markers not even partly visible (or not on the target), misplaced ones are
    reported more than half a marker side from the marker's true place (or twice)."""
    rim, blind = 0.49 * cam.width, 0.05 * cam.width
    found = set(int(m) for m in det.marker_ids)
    vis = visible_markers(cam, target, R, t, rim, blind, margin_px=4.0)
    partly = visible_markers(cam, target, R, t, rim, blind, partly=True)
    truth = marker_truth(cam, target, R, t)
    ids = [int(m) for m in det.marker_ids]
    misplaced = sorted(set(m for m, c in zip(ids, det.marker_corners) if m in partly and (
        ids.count(m) > 1 or np.linalg.norm(c.mean(axis=0) - truth[m][0]) > 0.5 * truth[m][1])))
    return vis, sorted(vis - found), sorted(found - partly), misplaced


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--configs", nargs="+", default=[f"{s}:{f}:{xi}" for s, f in ((800, 240), (1000, 300), (1300, 400))
                                                      for xi in (0.8, 0.9, 1.0)],
                    help="SIZE:F:XI (image size and focal length in px, xi)")
    ap.add_argument("--supersample", type=int, nargs="+", default=[2], help="samples per pixel and axis (2, 8)")
    ap.add_argument("--random-views", type=int, default=0, help="random views in addition to the three")
    ap.add_argument("--seed", type=int, default=1, help="noise seed (view k: 10 * seed + k) and random views")
    args = ap.parse_args(argv)
    target = load_target("corner-charuco")
    vs = views(args.random_views, args.seed)
    tot_vis = tot_miss = tot_false = 0
    for ss in args.supersample:
        for cfg in args.configs:
            size, f, xi = cfg.split(":")
            n_vis = n_miss = n_false = 0
            for k, (name, R, t) in enumerate(vs):
                cam, img = view_image(int(size), float(f), float(xi), ss, R, t, 10 * args.seed + k, target)
                vis, missed, false, misplaced = coverage(detect_image(img, target), cam, R, t, target)
                n_vis, n_miss, n_false = n_vis + len(vis), n_miss + len(missed), n_false + len(false) + len(misplaced)
                print(f"{size} px f {f} xi {xi} ss {ss} {name}: {len(vis)} fully visible, missed {missed}, "
                      f"false ids {false}, misplaced {misplaced}", flush=True)
            print(f"== {size} px f {f} xi {xi} ss {ss}: missed {n_miss} of {n_vis}, false or misplaced {n_false}",
                  flush=True)
            tot_vis, tot_miss, tot_false = tot_vis + n_vis, tot_miss + n_miss, tot_false + n_false
    print(f"total: missed {tot_miss} of {tot_vis} fully visible markers, false or misplaced ids {tot_false}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

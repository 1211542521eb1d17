#!/usr/bin/env python3
"""Calibration of the real planar-board image sets in ../shared/datasets (issue 3: every planar set
calibrates with no input beyond its board size), side by side with cv2.omnidir.calibrate on
exactly the same corners. Prints markdown.

Per set: checkerboard detection with the inline target (default automatic mirror mask),
calib.image_calibration (radial-tangential distortion, outlier-corner rejection), the
no-distortion fit on the same final corners, and cv2.omnidir.calibrate (with distortion; also
without, for the no-distortion row) on the same final corners, each (image, board) one view.

RMS: everywhere sqrt(mean |r|^2) over corners, |r| the pixel distance between a detected corner
and its reprojection. cv2.omnidir.calibrate returns exactly that (internal::estimateUncertainties
in modules/calib3d/src/omnidir.cpp sums ex^2 + ey^2 over the points, divides by the number of
points, takes the square root), but only over the views that passed its own initialisation (the
`idx` output). So its RMS is recomputed here with our camera model from its K, xi, D and per-view
poses: "its views" (must equal its return value; a check of the model and the bookkeeping) and
"all corners" (the views cv2 left out get poses re-fitted to its intrinsics, which can only lower
their error). Ours is also given on cv2's views, so both are compared on the same corners.

    python scripts/real_datasets.py [SET ...]          (default: all sets)

Sets: mei_para, opencv_omnidir_cata (square size unknown: 0.03 m is used; it scales the poses
only), ocamcalib_vmr, ocamcalib_fisheye190, ocamcalib_ladybug, JY_left, JY_right
(opencv_fisheye_stereo_JY, each camera calibrated alone).
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from calib import calibrate as C
from calib import image_calibration as IC
from calib.camera.sphere import N_INTRINSICS, SphereCamera
from calib.io.correspondences import Correspondences
from calib.omnidir_baseline import planar_views
from calib.dlt.planar import planar_pose_from_rays, plane_frame
from calib.io.manifest import data_root

DATASETS = data_root()

# name, folder (relative to DATASETS), inline target (inner corners COLSxROWS, square in metres)
SETS = [
    ("mei_para", "mei_para", "checkerboard:8x6:0.042"),
    ("opencv_omnidir_cata", "opencv_omnidir_cata", "checkerboard:9x6:0.03"),  # square size unknown
    ("ocamcalib_vmr", "ocamcalib_vmr", "checkerboard:7x6:0.03"),
    ("ocamcalib_fisheye190", "ocamcalib_fisheye190", "checkerboard:7x6:0.03"),
    ("ocamcalib_ladybug", "ocamcalib_ladybug", "checkerboard:8x5:0.03"),
    ("JY_left", "opencv_fisheye_stereo_JY/left", "checkerboard:8x6:0.0244"),
    ("JY_right", "opencv_fisheye_stereo_JY/right", "checkerboard:8x6:0.0244"),
]
PARAMS = ("xi", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")


@dataclass
class CvFit:
    success: bool
    camera: SphereCamera | None = None
    rms_returned: float = np.nan  # cv2's own return value (its views)
    rms_its_views: float = np.nan  # recomputed with our model from its poses
    rms_all: float = np.nan  # all corners, poses of the views it dropped re-fitted
    used: list[str] | None = None  # image names of the views it used
    n_views: int = 0
    message: str = ""


def rms(err2: np.ndarray) -> float:
    return float(np.sqrt(np.mean(err2))) if len(err2) else np.nan


def corner_errors2(camera: SphereCamera, points: np.ndarray, pixels: np.ndarray, R, t) -> np.ndarray:
    px, valid = camera.project_world(points, R, t)
    e2 = np.sum((px - pixels) ** 2, axis=1)
    e2[~valid] = np.inf
    return e2


def fit_pose(camera: SphereCamera, points: np.ndarray, pixels: np.ndarray):
    """cam_from_target for fixed intrinsics: ray-based planar DLT, then pose-only LM."""
    xy, R_tp, o = plane_frame(points)
    rays, ok = camera.unproject(pixels)
    pose = planar_pose_from_rays(rays[ok], xy[ok]) if ok.sum() >= 4 else None
    if pose is None:
        return None
    R = pose[0] @ R_tp.T
    t = pose[1] - R @ o
    view = C._View("v", points, pixels)
    _, poses, _, _ = C.refine([view], camera, [(R, t)], np.zeros(N_INTRINSICS, bool), max_iterations=50)
    return poses[0]


def run_cv2(corr: Correspondences, width: int, height: int, distortion: bool) -> CvFit:
    """cv2.omnidir.calibrate on the (image, board) views of corr, RMS recomputed as described."""
    obj, img = planar_views(corr, min_points=1)
    groups = []  # (image name, row indices) in the order of planar_views
    for name, idx in corr.by_image().items():
        planes = corr.plane[idx]
        for label in dict.fromkeys(planes):
            groups.append((name, idx[planes == label]))
    flags = cv2.omnidir.CALIB_FIX_SKEW
    if not distortion:
        flags |= (cv2.omnidir.CALIB_FIX_K1 | cv2.omnidir.CALIB_FIX_K2 | cv2.omnidir.CALIB_FIX_P1
                  | cv2.omnidir.CALIB_FIX_P2)
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-8)
    try:
        ret, K, xi, D, rvecs, tvecs, idx = cv2.omnidir.calibrate(obj, img, (width, height), None, None, None, flags,
                                                                  criteria)
    except cv2.error as e:
        return CvFit(False, message=str(e).strip().splitlines()[-1], n_views=len(obj))
    xi, D = float(np.ravel(xi)[0]), np.ravel(D)
    try:
        cam = SphereCamera(width=width, height=height, xi=xi, fx=float(K[0, 0]), fy=float(K[1, 1]),
                           cx=float(K[0, 2]), cy=float(K[1, 2]), skew=float(K[0, 1]), k1=float(D[0]),
                           k2=float(D[1]), p1=float(D[2]), p2=float(D[3]))
    except ValueError as e:
        return CvFit(False, rms_returned=float(ret), message=f"invalid result ({e})", n_views=len(obj))
    used = [int(i) for i in np.ravel(idx)] if idx is not None else []
    e2_its, e2_all = [], []
    for k, (name, rows) in enumerate(groups):
        P3 = obj[k].reshape(-1, 3)  # cv2's own frame of the board (Z = 0)
        px = img[k].reshape(-1, 2)
        if k in used:
            j = used.index(k)
            R, _ = cv2.Rodrigues(np.asarray(rvecs[j], float).reshape(3))
            e2 = corner_errors2(cam, P3, px, R, np.asarray(tvecs[j], float).reshape(3))
            e2_its.append(e2)
        else:
            pose = fit_pose(cam, P3, px)
            e2 = corner_errors2(cam, P3, px, *pose) if pose is not None else np.full(len(px), np.inf)
        e2_all.append(e2)
    e2_its = np.concatenate(e2_its) if e2_its else np.zeros(0)
    return CvFit(True, cam, float(ret), rms(e2_its), rms(np.concatenate(e2_all)), [groups[k][0] for k in used],
                 len(obj), f"{len(used)} of {len(obj)} views used")


def ours_on(result: C.CalibrationResult, corr: Correspondences, images) -> float:
    """Our RMS over the corners of the given images."""
    e2 = []
    for name, idx in corr.by_image().items():
        if name in images:
            im = result.images[name]
            e2.append(corner_errors2(result.camera, corr.points[idx], corr.pixels[idx], im.R_cam_from_world,
                                     im.t_cam_from_world))
    return rms(np.concatenate(e2)) if e2 else np.nan


def fmt(v: float, s: float | None = None) -> str:
    if v is None or not np.isfinite(v):
        return "-"
    a = abs(v)
    d = 2 if a >= 100 else 3 if a >= 1 else 4
    out = f"{v:.{d}f}"
    if s is not None and np.isfinite(s):
        out += f" ± {s:.2g}"
    return out


def param_cells(camera: SphereCamera | None, std: dict | None) -> list[str]:
    if camera is None:
        return ["-"] * len(PARAMS)
    return [fmt(getattr(camera, n), (std or {}).get(n)) if (std is None or n in std or getattr(camera, n) != 0)
            else "0 (fixed)" for n in PARAMS]


def calibrate_set(name: str, folder: Path, target: str) -> dict:
    t0 = time.perf_counter()
    out = dict(name=name, target=target, folder=folder)
    try:
        ic = IC.run(IC.ImageCalibrationOptions(distortion=C.Distortion.RADTAN), folder, target)
    except Exception as e:  # report, do not stop the other sets
        out["error"] = f"{type(e).__name__}: {e}"
        out["time"] = time.perf_counter() - t0
        return out
    corr = ic.correspondences
    cam = ic.result.camera
    w, h = cam.width, cam.height
    out.update(ic=ic, n_total=len(ic.detection.images), n_used=len(corr.by_image()), n_corners=len(corr),
               n_detected=int(sum(d.n_corners for d in ic.detection.images if d.status == "ok")))
    out["none"] = C.run(C.CalibrationOptions(width=w, height=h, distortion=C.Distortion.NONE), corr)
    out["time_ours"] = time.perf_counter() - t0
    out["cv"] = run_cv2(corr, w, h, distortion=True)
    out["cv_none"] = run_cv2(corr, w, h, distortion=False)
    out["time"] = time.perf_counter() - t0
    return out


def report(s: dict) -> list[str]:
    L = [f"## {s['name']}", "", f"`{s['folder'].relative_to(DATASETS)}`, target `{s['target']}`"
         + (" (square size unknown: 0.03 m assumed; it scales the poses only)" if s["name"] == "opencv_omnidir_cata"
            else ""), ""]
    if "error" in s:
        return L + [f"**omnisfm failed**: {s['error']}", ""]
    ic = s["ic"]
    r, rn, cv, cvn = ic.result, s["none"], s["cv"], s["cv_none"]
    L.append(f"Images used {s['n_used']} / {s['n_total']}, corners {s['n_corners']} "
             f"(detected {s['n_detected']}, rejected as outliers {len(ic.rejected)}); "
             f"mask: {ic.detection.mask}; "
             f"time: omnisfm {s['time_ours']:.1f} s (detection included), total {s['time']:.1f} s.")
    L.append("")
    L.append("| fit | views | corners | RMS px | " + " | ".join(PARAMS) + " |")
    L.append("|---|---|---|---|" + "---|" * len(PARAMS))
    nv = s["n_used"]
    L.append(f"| omnisfm radtan | {nv} | {s['n_corners']} | {r.rms_px:.4f} | "
             + " | ".join(param_cells(r.camera, r.std)) + " |")
    L.append(f"| omnisfm no distortion | {nv} | {s['n_corners']} | {rn.rms_px:.4f} | "
             + " | ".join(param_cells(rn.camera, rn.std)) + " |")
    for label, c in (("cv2.omnidir radtan", cv), ("cv2.omnidir no distortion", cvn)):
        if c.success:
            n_its = sum(len(idx) for k, idx in ic.correspondences.by_image().items() if k in c.used)
            L.append(f"| {label} | {len(c.used)} / {c.n_views} | {n_its} | {c.rms_returned:.4f} (returned, its views); "
                     f"{c.rms_its_views:.4f} (recomputed, its views); {c.rms_all:.4f} (all corners) | "
                     + " | ".join(param_cells(c.camera, {})) + " |")
        else:
            L.append(f"| {label} | - | - | failed: {c.message} |" + " - |" * len(PARAMS))
    L.append("")
    if cv.success and len(cv.used) < nv:
        dropped = sorted(set(ic.correspondences.by_image()) - set(cv.used))
        L.append(f"cv2.omnidir (radtan) left out {', '.join(dropped)} (its initialisation rejected them); "
                 f"omnisfm radtan on cv2's {len(cv.used)} views: RMS {ours_on(r, ic.correspondences, cv.used):.4f} px.")
        L.append("")
    if ic.unusable:
        L.append("Unusable images: " + "; ".join(f"{k}: {v}" for k, v in sorted(ic.unusable.items())) + ".")
    else:
        L.append("Unusable images: none.")
    warn = [w for w in r.warnings if "correlated" not in w]
    n_corr = sum("correlated" in w for w in r.warnings)
    if n_corr:
        warn.append(f"{n_corr} pairs of intrinsics correlated above {C.CORRELATION_WARNING}")
    if warn:
        L.append("")
        L.append("omnisfm warnings (radtan): " + "; ".join(warn) + ".")
    L.append("")
    return L


def summary(sets: list[dict]) -> list[str]:
    L = ["## Summary", "",
         "RMS px, sqrt(mean |r|^2) over the same corners (after omnisfm's outlier rejection); cv2 recomputed with "
         "our model, views it dropped re-fitted; ratio = omnisfm / cv2 (target <= 1).", "",
         "| set | images | corners | omnisfm radtan | cv2.omnidir radtan (all corners) | ratio | cv2 returned (its views) "
         "| omnisfm on cv2's views | omnisfm none | cv2 none |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for s in sets:
        if "error" in s:
            L.append(f"| {s['name']} | - | - | failed | | | | | | |")
            continue
        r, cv, cvn = s["ic"].result, s["cv"], s["cv_none"]
        if cv.success:
            ratio = r.rms_px / cv.rms_all
            cvs = (f"{cv.rms_all:.4f} | {ratio:.4f} | {cv.rms_returned:.4f} ({len(cv.used)}/{cv.n_views}) | "
                   f"{ours_on(r, s['ic'].correspondences, cv.used):.4f}")
        else:
            cvs = f"failed ({cv.message}) | - | - | -"
        L.append(f"| {s['name']} | {s['n_used']}/{s['n_total']} | {s['n_corners']} | {r.rms_px:.4f} | {cvs} | "
                 f"{s['none'].rms_px:.4f} | {cvn.rms_all if cvn.success else float('nan'):.4f} |")
    L.append("")
    return L


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sets", nargs="*", help="set names (default: all)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    known = {n for n, _, _ in SETS}
    for n in args.sets:
        if n not in known:
            ap.error(f"unknown set {n} (known: {', '.join(sorted(known))})")
    if not DATASETS.is_dir():
        print(f"no datasets folder {DATASETS}", file=sys.stderr)
        return 1
    results = []
    print("# Real planar-board datasets: omnisfm vs cv2.omnidir.calibrate\n")
    for name, sub, target in SETS:
        if args.sets and name not in args.sets:
            continue
        folder = DATASETS / sub
        if not folder.is_dir():
            print(f"## {name}\n\nmissing folder {folder}\n")
            continue
        s = calibrate_set(name, folder, target)
        results.append(s)
        print("\n".join(report(s)), flush=True)
    print("\n".join(summary(results)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

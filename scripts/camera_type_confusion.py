#!/usr/bin/env python3
"""Confusion matrices of the generic camera-type detection (calib.generic.camera_type): synthetic
central, axial and non-central cameras, planar and 3D calibration objects, object-point noise
equivalent to 0.1 px.

Noise: a camera of focal length f = 300 px (a typical fisheye / catadioptric image of about
1000 px) sees an error of 0.1 px as an angle of 0.1 / 300 rad; at the objects' distance of 1 m
(synthetic.random_poses distance 1.0; 3D object points at depths 0.3-2 m) that is 0.1 / 300 m =
0.33 mm, the standard deviation of the isotropic Gaussian noise put on every object point (in the
plane for a planar object).

Cameras (calib.generic.dense.SYNTHETIC_CAMERAS), all with ray origins spread over centimetres so
that the type matters at this noise: central = random central bundle; axial = alternately a
stereo pair 10 cm apart seen as one camera and a random axial bundle (origins within 20 cm along a
line); non-central = random non-central bundle (origins in a 20 cm cube). A second table runs the
catadioptric cameras (a pinhole on / 4 cm off the axis of a prolate spheroidal mirror of radius
5 cm), whose rays miss a single centre by about a millimetre (their caustic) and an axis by a few
tenths of a millimetre: at 0.1 px they are near the limit of what three views of 100 samples can
tell, and are reported apart.
Each run: 100 samples, 3 views, seed = run index.

    python3 scripts/camera_type_confusion.py [--cameras 20] [--samples 100] [--noise-px 0.1]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from calib.generic.camera_type import MODELS, detect_camera_type
from calib.generic.dense import synthetic_correspondences

FOCAL_PX = 300.0
DISTANCE_M = 1.0
MAIN = {"central": ("central",), "axial": ("axial-stereo", "axial-random"), "non-central": ("non-central-random",)}
MIRROR = {"axial": ("axial-mirror",), "non-central": ("non-central-mirror",)}


def run(groups, n_cameras, n_samples, noise, planar, seed0):
    conf = {k: {m: 0 for m in MODELS} for k in groups}
    per_name = {}
    for kind, names in groups.items():
        for i in range(n_cameras):
            name = names[i % len(names)]
            rng = np.random.default_rng(seed0 + i)
            P, _, _ = synthetic_correspondences(name, n_samples, 3, rng, planar=planar, noise=noise,
                                                distance=DISTANCE_M)
            v = detect_camera_type(P).verdict
            conf[kind][v] += 1
            per_name.setdefault(name, {m: 0 for m in MODELS})[v] += 1
    return conf, per_name


def show(title, conf, per_name):
    print(f"\n{title}")
    print(f"| true \\ detected | {' | '.join(MODELS)} |")
    print("|---|" + "---|" * len(MODELS))
    for k, row in conf.items():
        print(f"| {k} | {' | '.join(str(row[m]) for m in MODELS)} |")
    print("per camera: " + "; ".join(f"{nm}: " + ", ".join(f"{m} {c}" for m, c in row.items() if c)
                                     for nm, row in per_name.items()))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, default=20, help="cameras of each type per object")
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--noise-px", type=float, default=0.1)
    ap.add_argument("--mirror-cameras", type=int, default=10, help="0 to skip the catadioptric table")
    a = ap.parse_args()
    noise = a.noise_px / FOCAL_PX * DISTANCE_M
    print(f"noise {a.noise_px} px at f {FOCAL_PX:.0f} px and {DISTANCE_M} m -> {1e3 * noise:.3f} mm on the "
          f"object points; {a.samples} samples, 3 views, {a.cameras} cameras per type")
    t0 = time.time()
    for planar in (True, False):
        obj = "planar" if planar else "3D"
        conf, per = run(MAIN, a.cameras, a.samples, noise, planar, 1000)
        show(f"{obj} objects (rows: true type, columns: verdict)", conf, per)
        if a.mirror_cameras:
            conf, per = run(MIRROR, a.mirror_cameras, a.samples, noise, planar, 2000)
            show(f"{obj} objects, catadioptric cameras (5 cm mirror)", conf, per)
    print(f"\n{time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()

"""The one-command demo on embedded data: render, calibrate, reconstruct, refine, measure.

For each of two cameras (a catadioptric one with its mirror disc and blind spot, and a fisheye
with radial distortion) the default three-plane ChArUco target is rendered from several positions
with the project's renderer; the camera is calibrated from the rendered images; the target is
reconstructed from the detected corners of the views (rays, essential matrix, triangulation,
registration), refined jointly, and its plane angles measured. Every estimate is compared with
the truth. Nothing is downloaded.
"""
from __future__ import annotations

import logging
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from calib import calibrate as C
from calib import image_calibration as IC
from calib.camera.sphere import SphereCamera
from calib.targets.definitions import DEFAULT_TARGET, load_target
from calib.sim.render import render
from calib.sim.three_planes import look_at
from omnisfm import measure as M
from omnisfm.sfm import incremental as RC
from omnisfm.sfm import pipeline as P
from omnisfm.sfm import refine as RF
from omnisfm.sfm.tracks import Tracks

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class DemoOptions:
    quick: bool = False
    seed: int = 0


@dataclass(frozen=True)
class CameraCase:
    """One camera of the demo: its true model, the distortion model the calibration estimates, and
    the mirror and blind-spot radii (px) of a catadioptric image, None for a fisheye."""
    name: str
    camera: SphereCamera
    distortion: C.Distortion
    mirror_radius: float | None
    blind_radius: float | None


@dataclass
class CaseResult:
    case: CameraCase
    calibration: IC.ImageCalibration
    refined: RF.RefineResult
    measurements: M.Measurements
    images: dict[str, np.ndarray]
    rows: list[tuple[str, float, float]] = field(default_factory=list)  # (quantity, truth, estimate)


def cases(quick: bool) -> list[CameraCase]:
    size = 600 if quick else 800
    s = size / 800
    return [
        CameraCase("catadioptric", SphereCamera(width=size, height=size, xi=0.9, fx=230 * s, fy=230 * s, cx=size / 2 + 3,
                                                cy=size / 2 - 2), C.Distortion.NONE, 0.49 * size, 0.05 * size),
        CameraCase("fisheye", SphereCamera(width=size, height=size, xi=0.75, fx=260 * s, fy=260 * s, cx=size / 2 - 4,
                                           cy=size / 2 + 2, k1=-0.08, k2=0.01), C.Distortion.RADIAL, None, None),
    ]


def view_centres(n: int, distance: float = 0.45) -> list[np.ndarray]:
    """Camera centres around the target's diagonal, 10 to 16 degrees off it."""
    diag = np.ones(3) / np.sqrt(3)
    a = np.cross(diag, [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(diag, a)
    out = []
    for k in range(n):
        phi = 2 * np.pi * k / n
        off = np.radians(10 + 6 * (k % 2))
        d = np.cos(off) * diag + np.sin(off) * (np.cos(phi) * a + np.sin(phi) * b)
        out.append(distance * d)
    return out


def run_case(case: CameraCase, options: DemoOptions, workdir: Path, progress=None) -> CaseResult:
    """Render one camera's views, calibrate from them, and run the pipeline on the detected
    corners as tracks (a corner id is a track id)."""
    target = load_target(DEFAULT_TARGET)
    n_views = 3 if options.quick else 5
    folder = workdir / case.name
    folder.mkdir(parents=True, exist_ok=True)
    images = {}
    for k, C0 in enumerate(view_centres(n_views)):
        R, t = look_at(C0, up=(0.0, 0.0, 1.0))
        name = f"view{k}.png"
        img = render(case.camera, target, R, t, supersample=2 if options.quick else 3, blur_sigma=0.6,
                     noise_sigma=2.0, vignetting=0.15, mirror_radius=case.mirror_radius,
                     blind_radius=case.blind_radius, seed=options.seed * 100 + k)
        cv2.imwrite(str(folder / name), img)
        images[name] = img
        if progress:
            progress(f"{case.name}: render", k + 1, n_views)
    copts = C.CalibrationOptions(width=case.camera.width, height=case.camera.height, distortion=case.distortion)
    cal = IC.run(IC.ImageCalibrationOptions(calibration=copts), folder, target)
    corr = cal.correspondences
    tracks = Tracks(corr.image.copy(), cal.corner_ids.astype(int), corr.pixels.copy(), corr.plane.copy())
    popts = P.PipelineOptions(mask=P.MaskMode.NONE, reconstruct=RC.ReconstructOptions(sigma_px=0.5, seed=options.seed),
                              refine=RF.RefineOptions(free_intrinsics=(), pixel_sigma=0.5), measure=M.MeasureOptions())
    inputs = P.PipelineInputs(camera=cal.result.camera, tracks=tracks,
                              target_points={int(i): p for i, p in zip(target.ids, target.points)},
                              target_labels={int(i): str(lab) for i, lab in zip(target.ids, target.labels)})
    out = P.run(popts, inputs)
    if not out.success:
        raise RuntimeError(f"{case.name}: {out.message}")
    ref, meas = out.refinement, out.measurements
    res = CaseResult(case, cal, ref, meas, images)
    est = cal.result.camera
    for n in ("xi", "fx", "fy", "cx", "cy") + (("k1", "k2") if case.distortion is not C.Distortion.NONE else ()):
        res.rows.append((n, getattr(case.camera, n), getattr(est, n)))
    res.rows.append(("calibration RMS px", 0.0, cal.result.rms_px))
    for a in meas.angles:
        res.rows.append((f"angle {a.planes[0]}-{a.planes[1]} deg", 90.0, a.deg))
    res.rows.append(("mean point error mm", 0.0, float(meas.point_errors_mm.mean())))
    return res


def run(options: DemoOptions, out_dir, progress: Callable[[str, int, int], None] | None = None) -> list[CaseResult]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    with tempfile.TemporaryDirectory(dir=out) as tmp:
        for case in cases(options.quick):
            results.append(run_case(case, options, Path(tmp), progress))
            if progress:
                progress(f"{case.name}: done", 1, 1)
    return results

"""The reconstruction pipeline: images or tracks -> reconstruction -> refined reconstruction ->
measurements, each step after the first optional. It only chains the stages
(:mod:`omnisfm.sfm.features`, :mod:`omnisfm.sfm.incremental`, :mod:`omnisfm.sfm.refine`,
:mod:`omnisfm.measure`); the command line, the demo and the scripts call it.

Bad input (both or neither of images and tracks, images of another size than the calibration, a
mask of the wrong size) raises :class:`calib.errors.InputError`. A stage that fails on valid input
(no image pair with enough verified matches, no initial pair, a refinement that does not
converge) ends the run with ``success`` False, the failing stage's message, and the results of the
stages before it.
"""
from __future__ import annotations

import enum
import logging
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from calib.camera.sphere import SphereCamera
from calib.errors import InputError
from calib.io.calibration import IntrinsicsCovariance
from omnisfm import measure as M
from omnisfm.io.reconstruction import Reconstruction
from omnisfm.sfm import colmap_engine as CE
from omnisfm.sfm import incremental as RC
from omnisfm.sfm import refine as RF
from omnisfm.sfm.features import MatchingOptions, MatchingReport, match_images
from omnisfm.sfm.masks import scene_mask
from omnisfm.sfm.tracks import Tracks

__all__ = ["MaskMode", "Engine", "PipelineOptions", "PipelineInputs", "PipelineResult", "run"]

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]


class MaskMode(enum.Enum):
    """Where the scene is visible in images: found from the images (mirror disc, image circle or
    the rim of a moving catadioptric camera), the whole image, or the mask given in the inputs."""
    AUTO = "auto"
    NONE = "none"
    GIVEN = "given"


class Engine(enum.Enum):
    """Which mapper reconstructs: the project's incremental mapper on rays (NATIVE), one of
    COLMAP's mappers on the rays' equirectangular pixels (omnisfm.sfm.colmap_engine), or COLMAP
    chosen by the number of images (COLMAP: incremental up to COLMAP_GLOBAL_FROM images, global
    above)."""
    NATIVE = "native"
    COLMAP = "colmap"
    COLMAP_INCREMENTAL = "colmap-incremental"
    COLMAP_GLOBAL = "colmap-global"
    COLMAP_HIERARCHICAL = "colmap-hierarchical"


COLMAP_GLOBAL_FROM = 1000

_COLMAP_MAPPERS = {Engine.COLMAP_INCREMENTAL: CE.Mapper.INCREMENTAL, Engine.COLMAP_GLOBAL: CE.Mapper.GLOBAL,
                   Engine.COLMAP_HIERARCHICAL: CE.Mapper.HIERARCHICAL}


def colmap_mapper(engine: Engine, n_images: int) -> CE.Mapper | None:
    """The COLMAP mapper an engine runs on n_images images (None for the native engine)."""
    if engine is Engine.NATIVE:
        return None
    if engine is Engine.COLMAP:
        return CE.Mapper.GLOBAL if n_images >= COLMAP_GLOBAL_FROM else CE.Mapper.INCREMENTAL
    return _COLMAP_MAPPERS[engine]


@dataclass(frozen=True, kw_only=True)
class PipelineOptions:
    matching: MatchingOptions = MatchingOptions()
    mask: MaskMode = MaskMode.AUTO
    engine: Engine = Engine.NATIVE
    reconstruct: RC.ReconstructOptions = RC.ReconstructOptions()
    colmap: CE.ColmapOptions = CE.ColmapOptions()  # with a COLMAP engine (its mapper is set by `engine`)
    refine: RF.RefineOptions | None = RF.RefineOptions()  # None: no joint refinement
    measure: M.MeasureOptions | None = None  # None: no measurement


@dataclass(frozen=True)
class PipelineInputs:
    """One calibrated camera and either its images (name -> (H, W[, 3]) uint8, in the order they
    were taken) or 2D tracks. Several cameras: `camera` {camera id: SphereCamera} with
    `image_camera` {image: camera id} (`camera_covariance` and `mask` then per camera id, or
    one for all); `rigs` {rig id: omnisfm.io.reconstruction.Rig} and `image_frame` {image: frame
    id}: the images of one frame were taken at one instant by the cameras of one rig
    (omnisfm.sfm.incremental and omnisfm.sfm.colmap_engine take them; with images, the features
    of each image are taken with its camera's mask and every pair of images is matched, those of
    one frame included). `mask` (H, W) bool with MaskMode.GIVEN; `target_points` (track id ->
    (3,) metres) and `target_labels` (track id -> face) for measuring against a known target.
    `camera_covariance`: the calibration's Gaussian on the intrinsics (calib.yaml's covariance);
    the reconstruction carries it (Reconstruction.camera_prior) and the refinement takes it as its
    prior (omnisfm.sfm.refine.IntrinsicsMode)."""
    camera: SphereCamera | dict[int, SphereCamera]
    camera_covariance: IntrinsicsCovariance | dict[int, IntrinsicsCovariance] | None = None
    images: dict[str, np.ndarray] | None = None
    tracks: Tracks | None = None
    mask: np.ndarray | None = None
    target_points: dict[int, np.ndarray] | None = None
    target_labels: dict[int, str] | None = None
    workspace: str | None = None  # COLMAP engines: the folder of the COLMAP database (None: a temporary one)
    image_camera: dict[str, int] | None = None  # several cameras: image -> camera id
    rigs: dict | None = None  # rig id -> omnisfm.io.reconstruction.Rig
    image_frame: dict[str, str] | None = None  # with rigs: image -> frame id

    @property
    def cameras(self) -> dict[int, SphereCamera]:
        """{camera id: SphereCamera} (camera id 0 for a single camera)."""
        return dict(self.camera) if isinstance(self.camera, dict) else {0: self.camera}

    def camera_of(self, image: str) -> int:
        """The camera id of an image."""
        if self.image_camera is None:
            if isinstance(self.camera, dict) and len(self.camera) != 1:
                raise InputError("several cameras need image_camera (image -> camera id)")
            return next(iter(self.cameras))
        if image not in self.image_camera or self.image_camera[image] not in self.cameras:
            raise InputError(f"image {image} has no camera among {sorted(self.cameras)}")
        return self.image_camera[image]


@dataclass(frozen=True)
class PipelineResult:
    success: bool
    message: str  # the last stage's message, or why the run stopped
    tracks: Tracks | None = None
    matching: MatchingReport | None = None  # with images
    mask: np.ndarray | None = None  # (H, W) bool, where features were taken
    mask_description: str = ""
    reconstruction: RC.ReconstructResult | None = None
    refinement: RF.RefineResult | None = None
    measurements: M.Measurements | None = None

    @property
    def final(self) -> Reconstruction | None:
        """The refined reconstruction when there is one, else the incremental one."""
        if self.refinement is not None and self.refinement.success:
            return self.refinement.reconstruction
        return None if self.reconstruction is None else self.reconstruction.reconstruction


def _mask(options: PipelineOptions, inputs: PipelineInputs):
    """The scene mask: (H, W) bool or None, and its description; with several cameras {camera
    id: mask or None}."""
    if isinstance(inputs.camera, dict):
        out, desc = {}, []
        for cid, cam in inputs.cameras.items():
            given = inputs.mask.get(cid) if isinstance(inputs.mask, dict) else inputs.mask
            images = None if inputs.images is None else \
                {n: im for n, im in inputs.images.items() if inputs.camera_of(n) == cid}
            out[cid], d = _mask(options, replace(inputs, camera=cam, mask=given, images=images, image_camera=None))
            desc.append(f"camera {cid}: {d}")
        return out, "; ".join(desc)
    h, w = inputs.camera.height, inputs.camera.width
    if options.mask is MaskMode.NONE:
        return None, "no mask"
    if options.mask is MaskMode.GIVEN:
        if inputs.mask is None:
            raise InputError("the mask mode is 'given' but no mask was given")
        m = np.asarray(inputs.mask)
        if m.shape != (h, w):
            raise InputError(f"the mask is {m.shape[1] if m.ndim > 1 else '?'} x {m.shape[0]}, the camera {w} x {h}")
        return m.astype(bool), "given"
    if inputs.images is None:
        return None, "no images to find a mask in"
    return scene_mask(inputs.images)


def _check(inputs: PipelineInputs) -> None:
    if (inputs.images is None) == (inputs.tracks is None):
        raise InputError("give exactly one of images and tracks")
    if inputs.images is not None:
        if not inputs.images:
            raise InputError("no images")
        for name, im in inputs.images.items():
            cam = inputs.cameras[inputs.camera_of(name)]
            h, w = im.shape[:2]
            if (w, h) != (cam.width, cam.height):
                raise InputError(f"image {name} is {w} x {h} but the calibration is for {cam.width} x {cam.height}")


def run(options: PipelineOptions, inputs: PipelineInputs, progress: Progress | None = None) -> PipelineResult:
    """Run the chain; progress(stage, done, total) with stage one of "features", "matching",
    "registration" (and the incremental stage's own), "refine" (iterations)."""
    _check(inputs)
    mask, mask_desc = _mask(options, inputs)
    if mask is not None:
        log.info("mask: %s", mask_desc)
    several = isinstance(inputs.camera, dict) or inputs.rigs is not None
    report = None
    n_images = len(inputs.images) if inputs.images is not None else len(inputs.tracks.image_names())
    mapper = colmap_mapper(options.engine, n_images)
    if mapper is not None:
        rec, tracks = _run_colmap(options, inputs, mask, mapper, progress)
        partial = dict(tracks=tracks, mask=mask, mask_description=mask_desc, reconstruction=rec)
        if not rec.success:
            return PipelineResult(False, f"reconstruction failed: {rec.message}", **partial)
        return _finish(options, inputs, rec, partial, progress)
    names = inputs.tracks.image_names() if inputs.images is None else list(inputs.images)
    if several:
        cam_of = {n: inputs.camera_of(n) for n in names}
        masks = {n: mask.get(cam_of[n]) if isinstance(mask, dict) else mask for n in names}
        cameras = {n: inputs.cameras[cam_of[n]] for n in names}
    else:
        masks = None if mask is None else {n: mask for n in names}
        cameras = inputs.camera
    if inputs.images is not None:  # features per image with its camera's mask, every pair matched
        tracks, report = match_images(options.matching, cameras, inputs.images, masks, progress=progress)
        if len(tracks) == 0:
            why = "; ".join(report.reasons()[:3])
            return PipelineResult(False, f"no image pair has enough verified matches ({why})", tracks, report,
                                  mask, mask_desc)
    else:
        tracks = inputs.tracks
    if several:
        rec = RC.run(options.reconstruct, inputs.cameras, tracks, masks, progress=progress, image_camera=cam_of,
                     rigs=inputs.rigs, image_frame=inputs.image_frame if inputs.rigs else None)
    else:
        rec = RC.run(options.reconstruct, inputs.camera, tracks, masks, progress=progress)
    partial = dict(tracks=tracks, matching=report, mask=mask, mask_description=mask_desc, reconstruction=rec)
    if not rec.success:
        return PipelineResult(False, f"reconstruction failed: {rec.message}", **partial)
    return _finish(options, inputs, rec, partial, progress)


def _run_colmap(options: PipelineOptions, inputs: PipelineInputs, mask, mapper: CE.Mapper, progress):
    """A COLMAP engine in the inputs' workspace (or a temporary folder)."""
    import tempfile

    copts = replace(options.colmap, mapper=mapper)
    kw = dict(tracks=inputs.tracks, images=inputs.images, mask=mask, progress=progress)
    if isinstance(inputs.camera, dict) or inputs.rigs is not None:
        names = inputs.tracks.image_names() if inputs.tracks is not None else list(inputs.images)
        kw.update(image_camera={n: inputs.camera_of(n) for n in names}, rigs=inputs.rigs,
                  image_frame=inputs.image_frame if inputs.rigs else None)
    if inputs.workspace is not None:
        return CE.run(copts, inputs.camera, inputs.workspace, **kw), inputs.tracks
    with tempfile.TemporaryDirectory(prefix="omnisfm-colmap-") as ws:
        return CE.run(copts, inputs.camera, ws, **kw), inputs.tracks


def _finish(options: PipelineOptions, inputs: PipelineInputs, rec: RC.ReconstructResult, partial: dict,
            progress) -> PipelineResult:
    """Refinement and measurement after a successful reconstruction stage."""
    cov = inputs.camera_covariance
    priors = {} if cov is None else {c: cov.get(c) if isinstance(cov, dict) else cov for c in rec.reconstruction.cameras}
    priors = {c: p for c, p in priors.items() if p is not None}
    if priors:
        recon = replace(rec.reconstruction, camera_prior=priors)
        rec = replace(rec, reconstruction=recon)
        partial = {**partial, "reconstruction": rec}
    refined = None
    if options.refine is not None:
        it_progress = None
        if progress is not None:
            def it_progress(iteration: int, cost: float) -> None:
                progress("refine", iteration, options.refine.max_iterations)
        refined = RF.run(options.refine, rec.reconstruction, progress=it_progress)
        for w in refined.warnings:
            log.warning(w)
        if not refined.success:
            return PipelineResult(False, f"refinement failed: {refined.message}", **partial, refinement=refined)
    meas = None
    final = rec.reconstruction if refined is None else refined.reconstruction
    if options.measure is not None:
        meas = M.run(options.measure, final, inputs.target_points, inputs.target_labels,
                     joint=None if refined is None else refined.joint)
    message = rec.message if refined is None else f"{rec.message}; {refined.message}"
    return PipelineResult(True, message, **partial, refinement=refined, measurements=meas)

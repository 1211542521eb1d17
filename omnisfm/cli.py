"""The `omnisfm` command. It only parses arguments, builds options and calls the stages.

Errors in the input (calib.errors.InputError) end with a one-line message on stderr and exit
status 2; no output file is written then (every file is written atomically). Any other exception
is a bug: a short message saying so and exit status 1 (the traceback with --debug).
"""
from __future__ import annotations

import logging
import sys
from pathlib import Path

import click
import numpy as np

log = logging.getLogger("omnisfm")


def _fail(msg: str):
    from calib.errors import InputError

    raise InputError(msg)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("-v", "--verbose", count=True, help="More log output (-v info, -vv debug).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors.")
@click.option("--debug", is_flag=True, help="Show the traceback of an internal error.")
def cli(verbose: int, quiet: bool, debug: bool):
    """Calibration and structure from motion for omnidirectional (catadioptric, fisheye) cameras."""
    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s: %(message)s", stream=sys.stderr)


def _display_available() -> bool:
    import os

    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") or sys.platform in ("darwin", "win32"))


def _open_viewer(rrd) -> None:
    """Spawn the rerun viewer on a recording (the viewer ships with rerun-sdk)."""
    import shutil
    import subprocess

    viewer = shutil.which("rerun")
    if viewer is None:
        _fail("the rerun viewer is not installed (it comes with rerun-sdk)")
    if not _display_available():
        _fail(f"no display to open the viewer on; copy {rrd} to a machine with one and run `rerun {rrd}`")
    subprocess.Popen([viewer, str(rrd)])
    click.echo(f"opened {rrd} in the rerun viewer")


def rerun_options(func):
    """--rerun FILE.rrd (write a recording) and --rerun-spawn (open it in the viewer; without
    --rerun the recording goes to a temporary file)."""
    import functools
    import tempfile

    @click.option("--rerun", "rrd_path", type=click.Path(dir_okay=False), help="Write a rerun recording.")
    @click.option("--rerun-spawn", "rrd_spawn", is_flag=True, help="Open the recording in the rerun viewer.")
    @functools.wraps(func)
    def wrapper(*args, rrd_path=None, rrd_spawn=False, **kwargs):
        if rrd_spawn and not _display_available():
            _fail("--rerun-spawn needs a display; use --rerun FILE.rrd and open it elsewhere")
        if rrd_spawn and rrd_path is None:
            rrd_path = str(Path(tempfile.mkdtemp(prefix="omnisfm_")) / f"{func.__name__}.rrd")
        result = func(*args, rrd_path=rrd_path, **kwargs)
        if rrd_spawn:
            _open_viewer(rrd_path)
        return result

    return wrapper


def sigma_options(func):
    """--sigma-px S (the pixel noise assumed a priori) and --sigma-known (take S as the true noise:
    covariances from S; otherwise they are scaled by the a-posteriori sigma0 estimated from the
    residuals, and S only starts the thresholds)."""
    func = click.option("--sigma-known", is_flag=True,
                        help="--sigma-px is the known pixel noise: report covariances for it instead of scaling "
                             "them by the sigma0 estimated from the residuals.")(func)
    return click.option("--sigma-px", default=1.0, show_default=True, type=float,
                        help="Pixel noise sigma assumed a priori (thresholds start from it; covariances follow "
                             "the estimated sigma0 unless --sigma-known).")(func)


def intrinsics_options(func):
    """--intrinsics prior|fixed|free and --refine-intrinsics (the names freed by `free`)."""
    func = click.option("--refine-intrinsics", default="xi,fx,fy,cx,cy", show_default=True,
                        help="With --intrinsics free: the intrinsics the refinement may move (comma separated).")(func)
    return click.option("--intrinsics", type=click.Choice(["prior", "fixed", "free"]), default=None,
                        help="Refinement of the intrinsics: prior (free, with the calibration's covariance as a "
                             "prior; the default when calib.yaml has a covariance), fixed (held at the "
                             "calibration), free (--refine-intrinsics free, no prior; the default otherwise).")(func)


def _iteration_progress(label: str):
    """A progress callback printing the cost per iteration on stderr when it is a terminal."""
    if not sys.stderr.isatty():
        return None

    def report(iteration: int, cost: float):
        click.echo(f"\r{label}: iteration {iteration:3d}  cost {cost:.6g}   ", err=True, nl=False)

    return report


def _end_progress(progress):
    if progress is not None:
        click.echo("", err=True)


@cli.command()
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--xi", default=0.96, show_default=True, type=float)
@click.option("--f", "focal", default=360.0, show_default=True, type=float, help="Focal length fx = fy (px).")
@click.option("--distance", default=0.45, show_default=True, type=float, help="Camera to target corner (m).")
@click.option("--rotation", default=0.0, show_default=True, type=float, help="Turn away from the diagonal (deg).")
@click.option("--noise", default=1.0, show_default=True, type=float, help="Gaussian pixel noise sigma (px).")
@click.option("--images", "n_images", default=1, show_default=True, type=click.IntRange(1, 100))
@click.option("--size", default=1000, show_default=True, type=click.IntRange(16, 20000), help="Square image size (px).")
@click.option("--k1", default=0.0, type=float)
@click.option("--k2", default=0.0, type=float)
@click.option("--p1", default=0.0, type=float)
@click.option("--p2", default=0.0, type=float)
@click.option("--tilt-x", default=0.0, type=float, help="rad")
@click.option("--tilt-y", default=0.0, type=float, help="rad")
@click.option("--seed", default=0, show_default=True, type=int)
@rerun_options
def simulate(out_dir, xi, focal, distance, rotation, noise, n_images, size, k1, k2, p1, p2, tilt_x, tilt_y, seed,
             rrd_path):
    """Simulate Puig et al.'s three-plane target: DIR/correspondences.csv and DIR/truth.yaml."""
    import yaml

    from calib.io.correspondences import write_csv
    from calib.io.atomic import atomic_write_text
    from calib.io.calibration import camera_to_dict
    from calib.sim.three_planes import puig_setup

    if not (distance > 0 and noise >= 0 and focal > 0 and xi >= 0):
        _fail("need --distance > 0, --noise >= 0, --f > 0 and --xi >= 0")
    sim = puig_setup(xi=xi, f=focal, distance=distance, noise_px=noise, n_images=n_images, rotation_deg=rotation,
                     size=size, seed=seed, k1=k1, k2=k2, p1=p1, p2=p2, tilt_x=tilt_x, tilt_y=tilt_y)
    counts = {k: len(v) for k, v in sim.correspondences.by_image().items()}
    if min(counts.values(), default=0) < 20:
        _fail(f"too few target points fall inside the image ({counts}); change --f, --xi or --distance")
    truth = camera_to_dict(sim.camera)
    truth["noise_px"] = noise
    truth["seed"] = seed
    truth["images"] = {name: {"R_cam_from_world": R.tolist(), "t_cam_from_world": t.tolist(), "n_points": counts[name]}
                       for name, (R, t) in sim.poses.items()}
    out = Path(out_dir)
    if rrd_path:
        from omnisfm.viz import log as viz

        with viz.recording(rrd_path) as rec:
            viz.log_correspondences(rec, sim.correspondences, sim.poses)
    write_csv(out / "correspondences.csv", sim.correspondences)
    atomic_write_text(out / "truth.yaml", yaml.safe_dump(truth, sort_keys=False))
    click.echo(f"wrote {out / 'correspondences.csv'} ({len(sim.correspondences)} points in {n_images} image(s)) "
               f"and {out / 'truth.yaml'}")


@cli.command()
@click.option("--correspondences", "corr_path", type=click.Path(dir_okay=False),
              help="CSV with header image,plane,X,Y,Z,u,v.")
@click.option("--image-size", nargs=2, type=int, metavar="W H", help="Image size (with --correspondences).")
@click.option("--images", "images_dir", type=click.Path(file_okay=False), help="Folder of images of the target.")
@click.option("--target", "target_spec", default=None,
              help="Target name, YAML file or inline spec (with --images; default corner-charuco).")
@click.option("--mask", "mask_path", type=click.Path(dir_okay=False), help="Mirror mask image (with --images).")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="calib.yaml to write.")
@click.option("--distortion", type=click.Choice(["none", "radial", "radtan"]), default="none", show_default=True)
@click.option("--tilt", is_flag=True, help="Estimate the tilt R_p (not with radtan).")
@click.option("--skew", "est_skew", is_flag=True, help="Estimate the skew.")
@click.option("--robust", is_flag=True, help="Robust loss (Huber unless --robust-loss says otherwise).")
@click.option("--robust-loss", type=click.Choice(["huber", "cauchy"]), default="huber", show_default=True)
@click.option("--robust-scale", type=float, default=2.0, show_default=True, help="Robust loss scale (px).")
@click.option("--report", "report_dir", type=click.Path(file_okay=False), help="Folder for the report figures (PNG).")
@click.option("--fix", "fix_specs", multiple=True, metavar="NAME=VALUE",
              help="Hold an intrinsic at a value, not estimated (repeatable), e.g. --fix xi=1 --fix k2=0.")
@sigma_options
@rerun_options
def calibrate(corr_path, image_size, images_dir, target_spec, mask_path, out_path, distortion, tilt, est_skew, robust,
              robust_loss, robust_scale, report_dir, fix_specs, sigma_px, sigma_known, rrd_path):
    """Calibrate from 3D-2D correspondences, or from images of a target."""
    from calib import calibrate as C
    from calib.io.correspondences import read_csv
    from calib.io.calibration import write_calibration

    fixed = _parse_fix(fix_specs)
    if (corr_path is None) == (images_dir is None):
        _fail("give exactly one of --correspondences and --images")
    if robust_scale <= 0:
        _fail("--robust-scale must be positive")
    loss = C.Loss(robust_loss) if robust else C.Loss.LINEAR
    progress = _iteration_progress("calibrate")
    detection = None
    if corr_path:
        if image_size is None:
            _fail("--image-size W H is needed with --correspondences")
        if target_spec or mask_path:
            _fail("--target and --mask go with --images")
        w, h = image_size
        if w <= 0 or h <= 0:
            _fail(f"image size must be positive, got {w} x {h}")
        corr = read_csv(corr_path)
        corr.validate(w, h)
        options = C.CalibrationOptions(width=w, height=h, distortion=C.Distortion(distortion), tilt=tilt,
                                       skew=est_skew, loss=loss, loss_scale_px=robust_scale, fixed=fixed,
                                       sigma_px=sigma_px, sigma_known=sigma_known)
        result = C.run(options, corr, progress=progress)
    else:
        from calib import image_calibration as IC
        from calib.targets.definitions import DEFAULT_TARGET, load_target

        target = load_target(target_spec or DEFAULT_TARGET)
        mask = _read_mask(mask_path) if mask_path else None
        sizes = _first_image_size(images_dir)
        options = C.CalibrationOptions(width=sizes[0], height=sizes[1], distortion=C.Distortion(distortion),
                                       tilt=tilt, skew=est_skew, loss=loss, loss_scale_px=robust_scale, fixed=fixed,
                                       sigma_px=sigma_px, sigma_known=sigma_known)
        detection = IC.run(IC.ImageCalibrationOptions(calibration=options), images_dir, target, mask=mask,
                           progress=_stage_progress("calibrate"))
        result, corr = detection.result, detection.correspondences
    _end_progress(progress)
    if rrd_path:
        from omnisfm.viz import log as viz

        images = None
        if images_dir:
            import cv2

            images = {d.name: cv2.imread(d.path, cv2.IMREAD_COLOR) for d in detection.detection.images
                      if d.status == "ok" and d.name in result.images}
        with viz.recording(rrd_path) as rec:
            viz.log_calibration(rec, result, corr, images=images)
    if report_dir:
        from omnisfm.viz.report import write_calibration_report

        write_calibration_report(report_dir, result, corr)
    write_calibration(out_path, result)
    if detection is not None:
        for name, why in detection.unusable.items():
            click.echo(f"  image {name} not used: {why}")
        for r in detection.rejected:
            click.echo(f"  rejected corner {r.corner_id} of image {r.image}: {r.error_px:.2f} px")
    _print_calibration(result)
    click.echo(f"wrote {out_path}" + (f" and {rrd_path}" if rrd_path else ""))


def _parse_fix(specs) -> dict[str, float]:
    """--fix NAME=VALUE (repeatable) to {name: value}."""
    out = {}
    for spec in specs:
        name, sep, value = spec.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            _fail(f"--fix takes NAME=VALUE (e.g. xi=1.0 or k2=0), got {spec!r}")
    return out


def _read_mask(path):
    import cv2

    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if m is None:
        _fail(f"cannot read mask image {path}")
    return m > 127


def _first_image_size(folder) -> tuple[int, int]:
    """(W, H) of the images of a folder (the detector checks that they all agree)."""
    import cv2

    from calib.io.images import list_images

    p = Path(folder)
    if not p.is_dir():
        _fail(f"image folder {folder} does not exist")
    for f in list_images(p):
        img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if img is not None:
            return img.shape[1], img.shape[0]
    _fail(f"no readable image in {folder}")


@cli.command()
@click.option("--images", "images_dir", required=True, type=click.Path(file_okay=False))
@click.option("--target", "target_spec", default=None, help="Target name, YAML file or inline spec.")
@click.option("--mask", "mask_path", type=click.Path(dir_okay=False), help="Mirror mask image.")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="Correspondence CSV.")
@click.option("--pictures", "pictures_dir", type=click.Path(file_okay=False),
              help="Folder for one picture per image of what was detected (default: next to --out).")
@rerun_options
def detect(images_dir, target_spec, mask_path, out_path, pictures_dir, rrd_path):
    """Detect the target's corners in images and write the correspondence CSV."""
    import cv2

    from calib.io.atomic import atomic_folder
    from calib.io.correspondences import write_csv
    from calib.detect import detect_images, draw_detections
    from calib.targets.definitions import DEFAULT_TARGET, load_target

    target = load_target(target_spec or DEFAULT_TARGET)
    corr, report = detect_images(images_dir, target, mask=_read_mask(mask_path) if mask_path else None)
    if len(corr) == 0:
        _fail(f"nothing detected in {images_dir} ({'; '.join(report.lines()[:3])})")
    pics = Path(pictures_dir) if pictures_dir else Path(out_path).with_name(Path(out_path).stem + "_detections")
    with atomic_folder(pics) as tmp:
        for d in report.images:
            if d.status == "ok":
                img = cv2.imread(d.path, cv2.IMREAD_COLOR)
                cv2.imwrite(str(tmp / (Path(d.name).stem + ".png")), draw_detections(img, d))
        if rrd_path:
            from omnisfm.viz import log as viz

            imgs = {d.name: cv2.imread(d.path, cv2.IMREAD_COLOR) for d in report.images if d.status == "ok"}
            with viz.recording(rrd_path) as rec:
                viz.log_correspondences(rec, corr, images=imgs)
        write_csv(out_path, corr)
    click.echo(str(report))
    click.echo(f"wrote {out_path} ({len(corr)} corners) and {pics}")


@cli.group()
def target():
    """Calibration targets."""


@target.command("render")
@click.argument("name", required=False)
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="PNG to write.")
@click.option("--dpi", default=150, show_default=True, type=click.IntRange(30, 1200))
def target_render(name, out_path, dpi):
    """Write a printable image of a target's boards (with the face layout)."""
    from calib.targets.definitions import DEFAULT_TARGET, load_target, render_printable

    t = load_target(name or DEFAULT_TARGET)
    path = render_printable(t, out_path, dpi)
    click.echo(f"wrote {path}")


@target.command("list")
def target_list():
    """The targets shipped with omnisfm."""
    from calib.targets.definitions import shipped_targets

    for n in shipped_targets():
        click.echo(n)


def _print_calibration(result) -> None:
    cam = result.camera
    click.echo(f"RMS {result.rms_px:.3f} px, sigma0 {result.sigma0_px:.3f} px ({result.redundancy} degrees of "
               f"freedom; 1-sigma {'from the given --sigma-px' if result.sigma_known else 'scaled by sigma0'}) over "
               f"{sum(im.n_points for im in result.images.values())} points "
               f"in {len(result.images)} image(s), {result.iterations} iterations")
    for name in ("xi", "fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "tilt_x", "tilt_y"):
        if name in result.std:
            click.echo(f"  {name:7s} {getattr(cam, name):12.6g}  +- {result.std[name]:.3g}")
        elif name in result.fixed:
            click.echo(f"  {name:7s} {getattr(cam, name):12.6g}  (fixed)")
    for sug in result.suggestions:
        flags = " ".join(f"--fix {k}={v:.6g}" for k, v in sug.fix.items())
        click.echo(f"  suggestion: {flags} decorrelates {', '.join(sug.group)}; calibration re-run with them fixed: "
                   + (f"RMS {sug.rms_px:.4f} px" if np.isfinite(sug.rms_px) else f"failed ({sug.message})"))
    for name, im in result.images.items():
        click.echo(f"  image {name}: {im.n_points} points, RMS {im.rms_px:.3f} px")
    if result.warnings:
        click.echo(f"  {len(result.warnings)} warning(s), shown above")


def _stage_progress(label: str):
    """A progress callback (stage, done, total) drawing one line on stderr when it is a terminal."""
    if not sys.stderr.isatty():
        return None

    def report(stage: str, done: int, total: int):
        click.echo(f"\r{label}: {stage} {done}/{total}   ", err=True, nl=False)

    return report


@cli.command()
@click.option("--calib", "calib_path", required=True, multiple=True,
              help="calib.yaml of the camera; several cameras: --calib FOLDER=calib.yaml once per camera, the "
                   "track images named FOLDER/... or the images in the subfolders FOLDER of --images (camera ids "
                   "0, 1, ... in that order).")
@click.option("--rig", "rig_path", type=click.Path(dir_okay=False),
              help="rigs.yaml (README, file formats; camera ids as above): images of one file name in the "
                   "cameras' folders form a frame.")
@click.option("--tracks", "tracks_path", type=click.Path(dir_okay=False), help="CSV image,track,u,v[,plane].")
@click.option("--images", "images_dir", type=click.Path(file_okay=False),
              help="Folder of images (SIFT matching); several cameras: a subfolder per camera.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Reconstruction folder.")
@sigma_options
@click.option("--threshold-deg", type=float, help="Angular inlier threshold (default: from --sigma-px).")
@click.option("--min-angle-deg", default=1.0, show_default=True, type=float, help="Minimum triangulation angle.")
@click.option("--mask", "mask_spec", default="auto", show_default=True,
              help="With --images: where the scene is visible: auto (mirror disc or image circle when found), "
                   "none, or a mask image file.")
@click.option("--guided", is_flag=True, help="With --images: add matches consistent with each pair's pose.")
@click.option("--engine", type=click.Choice(["native", "colmap", "colmap-incremental", "colmap-global", "colmap-hierarchical"]),
              default="native", show_default=True,
              help="Mapper: the native one on rays, or COLMAP's on the rays' equirectangular pixels "
                   "(colmap: incremental or global by the number of images).")
@click.option("--workspace", "workspace_dir", type=click.Path(file_okay=False),
              help="COLMAP engines: folder of the COLMAP database, reused by a second run (default: OUT.colmap).")
@click.option("--no-refine", is_flag=True, help="Skip the joint refinement at the end.")
@intrinsics_options
@rerun_options
@click.option("--seed", default=0, show_default=True, type=int)
def reconstruct(calib_path, rig_path, tracks_path, images_dir, out_dir, sigma_px, sigma_known, threshold_deg,
                min_angle_deg, mask_spec, guided, engine, workspace_dir, no_refine, intrinsics, refine_intrinsics,
                rrd_path, seed):
    """Reconstruct cameras and points from 2D tracks or from images."""
    from calib.io.calibration import read_calibration
    from omnisfm.io import reconstruction as recon_io
    from omnisfm.sfm import incremental as RC
    from omnisfm.sfm import pipeline as P
    from omnisfm.sfm.features import MatchingOptions, read_image_folder

    if (tracks_path is None) == (images_dir is None):
        _fail("give exactly one of --tracks and --images")
    if sigma_px <= 0 or (threshold_deg is not None and threshold_deg <= 0) or min_angle_deg < 0:
        _fail("--sigma-px and --threshold-deg must be positive, --min-angle-deg not negative")
    if len(calib_path) > 1 or rig_path:
        from omnisfm.sfm import colmap_engine as CE

        mode = {"auto": P.MaskMode.AUTO, "none": P.MaskMode.NONE}.get(mask_spec, P.MaskMode.GIVEN)
        options = P.PipelineOptions(
            matching=MatchingOptions(seed=seed, guided=guided), mask=mode if images_dir else P.MaskMode.NONE,
            engine=P.Engine(engine),
            colmap=CE.ColmapOptions(sigma_px=sigma_px, max_angular_error_deg=threshold_deg, seed=seed),
            reconstruct=RC.ReconstructOptions(max_angular_error_deg=threshold_deg,
                                              min_triangulation_angle_deg=min_angle_deg, sigma_px=sigma_px,
                                              sigma_known=sigma_known, seed=seed),
            refine=None if no_refine else _refine_options(intrinsics, refine_intrinsics, None, 2.0, 4.0, sigma_px,
                                                          sigma_known))
        _reconstruct_cameras(calib_path, rig_path, tracks_path, images_dir, out_dir, options,
                             workspace_dir or str(out_dir).rstrip("/\\") + ".colmap",
                             _read_mask(mask_spec) if mode is P.MaskMode.GIVEN else None)
        return
    calib_path = calib_path[0]
    camera, calib_doc = read_calibration(calib_path)
    camera_cov = calib_doc.get("covariance")
    if intrinsics == "prior" and camera_cov is None:
        _fail(f"--intrinsics prior needs the calibration's covariance, which {calib_path} lacks (re-run omnisfm "
              "calibrate, or use --intrinsics fixed or free)")
    tracks = images = mask = None
    if tracks_path:
        from omnisfm.sfm.tracks import read_tracks_csv

        tracks = read_tracks_csv(tracks_path)
    else:
        images = read_image_folder(images_dir)
    mode = {"auto": P.MaskMode.AUTO, "none": P.MaskMode.NONE}.get(mask_spec, P.MaskMode.GIVEN)
    if mode is P.MaskMode.GIVEN:
        mask = _read_mask(mask_spec)
    from omnisfm.sfm import colmap_engine as CE

    engine = P.Engine(engine)
    workspace = None
    if engine is not P.Engine.NATIVE:
        import pycolmap

        pycolmap.logging.minloglevel = 0 if logging.getLogger().isEnabledFor(logging.DEBUG) else 2  # COLMAP's own log
        workspace = workspace_dir or str(out_dir).rstrip("/\\") + ".colmap"
    options = P.PipelineOptions(
        matching=MatchingOptions(seed=seed, guided=guided), mask=mode, engine=engine,
        colmap=CE.ColmapOptions(sigma_px=sigma_px, max_angular_error_deg=threshold_deg, seed=seed),
        reconstruct=RC.ReconstructOptions(max_angular_error_deg=threshold_deg, min_triangulation_angle_deg=min_angle_deg,
                                          sigma_px=sigma_px, sigma_known=sigma_known, seed=seed),
        refine=None if no_refine else _refine_options(intrinsics, refine_intrinsics, None, 2.0, 4.0, sigma_px,
                                                      sigma_known))
    progress = _stage_progress("reconstruct")
    result = P.run(options, P.PipelineInputs(camera=camera, camera_covariance=camera_cov, images=images, tracks=tracks,
                                             mask=mask, workspace=workspace),
                   progress=progress)
    _end_progress(progress)
    if not result.success:
        _fail(result.message)
    rec = result.reconstruction.reconstruction
    refined = result.refinement
    if rrd_path:
        from omnisfm.viz import log as viz

        with viz.recording(rrd_path) as rr_rec:
            viz.log_reconstruction(rr_rec, rec, images=images, registration_order=result.reconstruction.registration_order)
            if refined is not None:
                viz.log_refinement(rr_rec, rec, refined)
    final = result.final
    recon_io.write(out_dir, final)
    _print_reconstruction(final, result.reconstruction.message)
    if refined is not None:
        _print_refinement(refined)
    click.echo(f"wrote {out_dir}" + (f" and {rrd_path}" if rrd_path else ""))


def _refine_options(mode: str | None, free: str, robust: str | None, robust_scale: float, outlier_px: float | None,
                    sigma_px: float, sigma_known: bool):
    from omnisfm.bundle import adjust as B
    from omnisfm.sfm import refine as RF

    names = tuple(n.strip() for n in free.split(",") if n.strip())
    return RF.RefineOptions(intrinsics=None if mode is None else RF.IntrinsicsMode(mode), free_intrinsics=names,
                            loss=B.Loss(robust) if robust else B.Loss.LINEAR, loss_scale_px=robust_scale,
                            outlier_threshold_px=outlier_px, pixel_sigma=sigma_px, sigma_known=sigma_known)


def _refine(rec, options):
    from omnisfm.sfm import refine as RF

    progress = _iteration_progress("refine")
    res = RF.run(options, rec, progress=progress)
    _end_progress(progress)
    if not res.success:
        _fail(f"refinement failed: {res.message}")
    for w in res.warnings:
        log.warning(w)
    return res


def _print_refinement(res) -> None:
    click.echo(res.message)
    rec = res.reconstruction
    for cid, cam in rec.cameras.items():
        std = rec.camera_std.get(cid, {})
        if std:
            click.echo(f"  camera {cid}: " + ", ".join(f"{n} {getattr(cam, n):.6g} +- {s:.2g}" for n, s in std.items()))
        ag = res.agreement.get(cid)
        if ag:
            click.echo(f"  camera {cid} against the calibration (moved, in calibration sigmas): "
                       + ", ".join(f"{n} {v:+.2f}" for n, v in ag["moved_sigmas"].items())
                       + f"; Mahalanobis^2 {ag['mahalanobis2']:.2f} (99 % quantile {ag['quantile']:.2f}, "
                         f"{ag['dof']} dof): {'agrees' if ag['agree'] else 'DISAGREES'}")


@cli.command()
@click.argument("recon_dir", type=click.Path(file_okay=False))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Refined reconstruction.")
@intrinsics_options
@click.option("--robust", type=click.Choice(["huber", "cauchy"]), help="Robust loss.")
@click.option("--robust-scale", default=2.0, show_default=True, type=float, help="Robust loss scale (px).")
@click.option("--outlier-px", default=4.0, show_default=True, type=float,
              help="Remove observations above this error after convergence and refine again (0: off).")
@sigma_options
@rerun_options
def refine(recon_dir, out_dir, intrinsics, refine_intrinsics, robust, robust_scale, outlier_px, sigma_px, sigma_known,
           rrd_path):
    """Jointly refine poses, points and intrinsics (GTSAM factor graph, full field of view)."""
    from omnisfm.io import reconstruction as recon_io

    if robust_scale <= 0 or sigma_px <= 0 or outlier_px < 0:
        _fail("--robust-scale and --sigma-px must be positive, --outlier-px not negative")
    rec = recon_io.read(recon_dir)
    res = _refine(rec, _refine_options(intrinsics, refine_intrinsics, robust, robust_scale, outlier_px or None,
                                       sigma_px, sigma_known))
    if rrd_path:
        from omnisfm.viz import log as viz

        with viz.recording(rrd_path) as rr_rec:
            viz.log_refinement(rr_rec, rec, res)
    recon_io.write(out_dir, res.reconstruction)
    _print_refinement(res)
    click.echo(f"wrote {out_dir}" + (f" and {rrd_path}" if rrd_path else ""))


def _reconstruct_cameras(calib_specs, rig_path, tracks_path, images_dir, out_dir, options, workspace, mask) -> None:
    """Several cameras and rigs through the pipeline (omnisfm.sfm.pipeline with cameras per image,
    rigs and frames, then the refinement with the rig constraints): --calib FOLDER=calib.yaml per
    camera (camera ids 0, 1, ... in that order); with --tracks the images are named FOLDER/FILE,
    with --images the folder has a subfolder FOLDER per camera; the images of one FILE name in
    the cameras' folders form a frame of the rig file. options: PipelineOptions; workspace: of
    the COLMAP engines; mask: the given mask (MaskMode.GIVEN) for every camera."""
    import yaml

    from calib.io.calibration import read_calibration
    from omnisfm.io import reconstruction as recon_io
    from omnisfm.sfm import pipeline as P
    from omnisfm.sfm.features import read_image_folder
    from omnisfm.sfm.tracks import read_tracks_csv

    cams, covs, folders = {}, {}, {}
    for k, spec in enumerate(calib_specs):
        folder, sep, path = spec.partition("=")
        if not sep:
            folder, path = "", spec
        if len(calib_specs) > 1 and not folder:
            _fail(f"--calib {spec}: with several cameras give FOLDER=calib.yaml")
        cams[k], doc = read_calibration(path)
        covs[k] = doc.get("covariance")
        folders[folder] = k
    tracks = images = None
    if tracks_path:
        tracks = read_tracks_csv(tracks_path)
        names = tracks.image_names()
    else:
        images = {}
        for folder in folders:
            sub = Path(images_dir) / folder
            images.update({f"{folder}/{n}" if folder else n: im for n, im in read_image_folder(sub).items()})
        names = list(images)
    image_camera, image_frame = {}, {}
    for name in names:
        folder, _, rest = name.rpartition("/")
        if folder not in folders:
            _fail(f"image {name}: no --calib for its folder {folder!r}")
        image_camera[name] = folders[folder]
        image_frame[name] = rest
    rigs = None
    if rig_path:
        try:
            doc = yaml.safe_load(Path(rig_path).read_text())
        except (OSError, yaml.YAMLError) as e:
            _fail(f"cannot read {rig_path}: {e}")
        rigs = recon_io.rigs_from_dict(doc, rig_path)
        unknown = sorted({c for r in rigs.values() for c in r.cameras if c not in cams})
        if unknown:
            _fail(f"{rig_path}: camera ids {unknown} are not among the {len(cams)} --calib cameras")
    refine_opts = options.refine
    if refine_opts is not None and refine_opts.intrinsics is not None and refine_opts.intrinsics.value == "prior" \
            and any(c is None for c in covs.values()):
        _fail("--intrinsics prior needs every calibration's covariance (re-run omnisfm calibrate, or use "
              "--intrinsics fixed or free)")
    if options.engine is not P.Engine.NATIVE:
        import pycolmap

        pycolmap.logging.minloglevel = 0 if logging.getLogger().isEnabledFor(logging.DEBUG) else 2
    progress = _stage_progress("reconstruct")
    result = P.run(options, P.PipelineInputs(camera=cams, camera_covariance=covs, tracks=tracks, images=images,
                                             mask=mask, image_camera=image_camera, rigs=rigs,
                                             image_frame=image_frame if rigs else None,
                                             workspace=None if options.engine is P.Engine.NATIVE else workspace),
                   progress=progress)
    _end_progress(progress)
    if not result.success:
        _fail(result.message)
    recon_io.write(out_dir, result.final)
    _print_reconstruction(result.final, result.reconstruction.message)
    if result.refinement is not None:
        _print_refinement(result.refinement)
    if result.final.frames:
        click.echo(f"  frames {len(result.final.frames)}, rigs {len(result.final.rigs)}")
    click.echo(f"wrote {out_dir}")


def _print_reconstruction(rec, message: str) -> None:
    n_obs = rec.n_obs
    click.echo(message)
    click.echo(f"  images registered {len(rec.images)}, points {len(rec.track_ids)}, "
               f"mean track length {n_obs.mean() if len(n_obs) else 0:.2f}, "
               f"RMS angular error {np.sqrt(np.mean(rec.error_deg ** 2)) if len(n_obs) else 0:.4f} deg"
               + (f", mapper's sigma0 {rec.summary['sigma0_px']:.3f} px" if "sigma0_px" in rec.summary else ""))


@cli.command("export-colmap")
@click.argument("recon_dir", type=click.Path(file_okay=False))
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="COLMAP model folder.")
@click.option("--text", is_flag=True, help="Write the text format (cameras.txt, images.txt, points3D.txt).")
def export_colmap(recon_dir, out_dir, text):
    """Write a reconstruction as a COLMAP model (EUCM cameras) through pycolmap."""
    from calib.io.atomic import atomic_folder
    from omnisfm.io import colmap as colmap_export
    from omnisfm.io import reconstruction as recon_io

    rec = recon_io.read(recon_dir)
    out = Path(out_dir)
    with atomic_folder(out) as tmp:
        report = colmap_export.export(rec, tmp, text=text)
    for line in report.lines():
        click.echo(line)
    click.echo(f"wrote {out}")


@cli.command("measure-planes")
@click.argument("recon_dir", type=click.Path(file_okay=False))
@click.option("--target", "target_spec", help="Known target (name, YAML file or inline spec): track ids = corner ids.")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), help="measurements.yaml to write.")
@click.option("--distance", "distances", multiple=True, metavar="TRACK_A,TRACK_B", help="Distance between two tracks.")
@click.option("--sigma-known", is_flag=True,
              help="Take the points' covariances as exact (do not scale them by the planarity sigma0).")
@rerun_options
def measure_planes(recon_dir, target_spec, out_path, distances, sigma_known, rrd_path):
    """Fit the planes of a reconstructed target or scene and measure the angles between them."""
    import yaml

    from calib.io.atomic import atomic_write_text
    from omnisfm import measure as M
    from omnisfm.io import reconstruction as recon_io

    rec = recon_io.read(recon_dir)
    pairs = []
    for d in distances:
        try:
            a, b = (int(v) for v in d.split(","))
        except ValueError:
            _fail(f"--distance takes TRACK_A,TRACK_B (integers), got {d!r}")
        pairs.append((a, b))
    target_points = target_labels = None
    if target_spec:
        from calib.targets.definitions import load_target

        tg = load_target(target_spec)
        target_points = {int(i): p for i, p in zip(tg.ids, tg.points)}
        target_labels = {int(i): str(lab) for i, lab in zip(tg.ids, tg.labels)}
    from omnisfm.sfm import refine as RF

    # the joint covariance of the points at the reconstruction's state (correlations through the
    # poses and intrinsics), with the intrinsics treated as the refinement treats them by default
    joint = RF.joint_point_covariance(rec, RF.RefineOptions(sigma_known=sigma_known)) if rec.point_covariances is not None \
        else None
    res = M.run(M.MeasureOptions(distances=tuple(pairs), sigma_known=sigma_known), rec, target_points, target_labels,
                joint=joint)
    if rrd_path:
        from omnisfm.viz import log as viz

        with viz.recording(rrd_path) as rr_rec:
            viz.log_reconstruction(rr_rec, rec, n_ray_tracks=0)
            viz.log_measurements(rr_rec, rec, res)
    if out_path:
        atomic_write_text(out_path, yaml.safe_dump(res.as_dict(), sort_keys=False))
    unit = "mm" if res.alignment else "units"
    click.echo(f"{len(res.planes)} planes ({res.scale})" + (
        f"; planarity sigma0 {res.sigma0:.3f} (chi^2 / dof with the points' covariances"
        f"{', not applied: --sigma-known' if sigma_known else ', scales the sigmas'})" if np.isfinite(res.sigma0)
        else "; no point covariances: each plane's noise from its residuals"))
    for p in res.planes:
        click.echo(f"  {p.label}: {p.n_points} points, planarity RMS {p.rms:.4g} {unit}")
    for a in res.angles:
        click.echo(f"  angle {a.planes[0]}-{a.planes[1]}: {a.deg:.3f} +- {a.sigma_deg:.3f} deg")
    if res.point_errors_mm is not None:
        e = res.point_errors_mm
        click.echo(f"  point errors after similarity alignment: mean {e.mean():.3f} mm, max {e.max():.3f} mm")
    for d in res.distances:
        click.echo(f"  distance {d.tracks[0]}-{d.tracks[1]}: {d.value:.4g} {d.unit}")
    if out_path:
        click.echo(f"wrote {out_path}")


@cli.command()
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--quick", is_flag=True, help="A reduced setting (fewer views, smaller images).")
@click.option("--seed", default=0, show_default=True, type=int)
def demo(out_dir, quick, seed):
    """Render the default target through a catadioptric and a fisheye camera, calibrate,
    reconstruct, refine, measure, and compare every estimate with the truth."""
    import time

    import yaml

    from calib.io.atomic import atomic_write_text
    from calib.io.calibration import write_calibration
    from omnisfm import demo as D
    from omnisfm.io import reconstruction as recon_io
    from omnisfm.viz import log as viz

    t0 = time.perf_counter()
    out = Path(out_dir)
    results = D.run(D.DemoOptions(quick=quick, seed=seed), out, progress=_stage_progress("demo"))
    _end_progress(_stage_progress("demo"))
    rrd = out / "demo.rrd"
    with viz.recording(rrd) as rec:
        for r in results:
            with viz.namespace(rec, r.case.name):
                viz.log_calibration(rec, r.calibration.result, r.calibration.correspondences)
                viz.log_reconstruction(rec, r.refined.reconstruction, images=r.images)
                viz.log_measurements(rec, r.refined.reconstruction, r.measurements)
    table = {}
    for r in results:
        write_calibration(out / r.case.name / "calib.yaml", r.calibration.result)
        recon_io.write(out / r.case.name / "recon", r.refined.reconstruction)
        atomic_write_text(out / r.case.name / "measurements.yaml", yaml.safe_dump(r.measurements.as_dict(), sort_keys=False))
        click.echo(f"\n{r.case.name} ({len(r.images)} rendered views, {len(r.calibration.correspondences)} corners)")
        click.echo(f"  {'quantity':30s} {'truth':>10s} {'estimate':>12s} {'error':>10s}")
        for q, truth, est in r.rows:
            click.echo(f"  {q:30s} {truth:10.4f} {est:12.4f} {est - truth:+10.4f}")
        table[r.case.name] = [{"quantity": q, "truth": float(t), "estimate": float(e)} for q, t, e in r.rows]
    atomic_write_text(out / "demo_table.yaml", yaml.safe_dump(table, sort_keys=False))
    click.echo(f"\nwrote {out} (recording {rrd}; open it with `omnisfm view {rrd}`) in {time.perf_counter() - t0:.0f} s")


@cli.command()
@click.argument("path", type=click.Path())
@click.option("--save", "save_path", type=click.Path(dir_okay=False), help="Write the recording instead of opening it.")
def view(path, save_path):
    """Open a recording (.rrd), or log a calibration (calib.yaml), generic camera (.npz) or reconstruction folder and open it."""
    import tempfile

    from omnisfm.viz import log as viz

    p = Path(path)
    if not p.exists():
        _fail(f"{path} does not exist")
    if p.is_file() and p.suffix == ".rrd":
        rrd = p
    else:
        rrd = Path(save_path) if save_path else Path(tempfile.mkdtemp(prefix="omnisfm_view_")) / "view.rrd"
        with viz.recording(rrd) as rec:
            if p.is_dir():
                from omnisfm.io import reconstruction as recon_io

                viz.log_reconstruction(rec, recon_io.read(p))
            elif p.suffix == ".npz":
                from calib.generic.camera import GenericCamera

                viz.log_generic_camera(rec, GenericCamera.load(p))
            else:
                from calib.io.calibration import read_calibration

                cam, d = read_calibration(p)
                viz.log_calibration_file(rec, cam, d)
    if save_path:
        click.echo(f"wrote {rrd}")
        return
    _open_viewer(rrd)


# ------------------------------------------------------------- generic calibration (Ramalingam and Sturm 2017)

def _read_generic(corr_path):
    from calib.generic.io import read_correspondences

    return read_correspondences(corr_path)


@cli.command("camera-type")
@click.option("--correspondences", "corr_path", required=True, type=click.Path(dir_okay=False),
              help="CSV sample,view,X,Y,Z (the points each pixel sees, each in its view's object frame, m).")
def camera_type(corr_path):
    """Tell whether the camera is central, axial or non-central; the last line is the verdict alone."""
    from calib.generic.camera_type import detect_camera_type

    corr = _read_generic(corr_path)
    res = detect_camera_type(corr.points, pixels=corr.pixels if corr.has_pixels else None)
    click.echo(f"{res.n_samples} samples, {res.n_views} views, {'planar' if res.planar else '3D'} object; "
               f"noise estimate {1e3 * res.sigma:.4g} mm (non-central model); {res.n_residuals} residuals")
    click.echo(f"  {'model':12s} {'linear':>7s} {'rank r/n':>9s} {'min sv':>9s} {'params':>7s} {'RMS mm':>9s} {'BIC':>12s}")
    for e in res.evidence:
        rank = f"{e.null_dim}/{e.n_coefficients}" if e.n_coefficients else "-"
        click.echo(f"  {e.model:12s} {'ok' if e.linear_ok else 'failed':>7s} {rank:>9s} {e.smallest_sv:9.2e} "
                   f"{e.n_params:7d} {1e3 * e.rms:9.4f} {e.bic:12.1f}")
    click.echo("  (rank: null-space dimension of the model's linear tensor; BIC = RSS / sigma^2 + params log(residuals), "
               "smallest wins)")
    click.echo(res.verdict)


@cli.command("calibrate-generic")
@click.option("--correspondences", "corr_path", required=True, type=click.Path(dir_okay=False),
              help="CSV sample,view,X,Y,Z[,u,v].")
@click.option("--model", required=True, type=click.Choice(["central", "axial", "non-central"]))
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="camera.npz to write.")
def calibrate_generic(corr_path, model, out_path):
    """Calibrate a generic (ray-based) camera and write its ray table (.npz)."""
    from calib.generic.camera import GenericCamera
    from calib.generic.camera_type import calibrate_model

    corr = _read_generic(corr_path)
    cal = calibrate_model(corr.points, model, pixels=corr.pixels if corr.has_pixels else None)
    if not cal.ok:
        _fail(f"the {model} calibration failed: {cal.reason}")
    cam = GenericCamera(pixels=corr.pixels, origins=cal.origins, directions=cal.directions, kind=cal.kind)
    cam.save(out_path)
    from scipy.spatial.transform import Rotation

    click.echo(f"{model} camera from {len(corr.samples)} samples in {len(corr.views)} views; RMS point-ray "
               f"distance {1e3 * cal.rms_distance:.4g} mm (frame: view {corr.views[0]}'s object frame)")
    for v, R, t in zip(corr.views, cal.R_obj_from_ref, cal.t_obj_from_ref):
        rv = np.degrees(Rotation.from_matrix(R).as_rotvec())
        click.echo(f"  view {v}: R_obj_from_ref rotation vector {np.round(rv, 4).tolist()} deg, "
                   f"t_obj_from_ref {np.round(t, 6).tolist()} m")
    if cal.centre is not None:
        click.echo(f"  centre {np.round(cal.centre, 6).tolist()} m")
    if cal.axis_dir is not None:
        click.echo(f"  axis through {np.round(cal.axis_point, 6).tolist()} m along {np.round(cal.axis_dir, 6).tolist()}")
    click.echo(f"wrote {out_path}")


@cli.command("generic-correspondences")
@click.option("--images", "images_dir", required=True, type=click.Path(file_okay=False),
              help="Images of a board seen by a static camera (one board pose each).")
@click.option("--target", "target_spec", default=None, help="Target name, YAML file or inline spec.")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="CSV sample,view,X,Y,Z,u,v.")
@click.option("--step", default=10.0, show_default=True, type=float, help="Pixel grid spacing (px).")
@click.option("--views", "n_views", default=3, show_default=True, type=click.IntRange(3, 50),
              help="Number of images used (those whose boards overlap most).")
@click.option("--method", type=click.Choice(["homography", "barycentric"]), default="homography", show_default=True)
def generic_correspondences(images_dir, target_spec, out_path, step, n_views, method):
    """For a pixel grid, the board points each pixel sees in several images (dense correspondences)."""
    from calib.detect import detect_images
    from calib.generic.dense import DenseOptions, dense_from_detections
    from calib.generic.io import write_correspondences
    from calib.targets.definitions import DEFAULT_TARGET, load_target

    corr, report = detect_images(images_dir, load_target(target_spec or DEFAULT_TARGET))
    if len(corr) == 0:
        _fail(f"nothing detected in {images_dir}")
    w, h = _first_image_size(images_dir)
    dense = dense_from_detections(corr, w, h, DenseOptions(step=step, n_views=n_views, method=method))
    write_correspondences(out_path, dense.points, pixels=dense.pixels)
    click.echo(f"{report.n_usable} image(s) with detections; views {', '.join(dense.names)}: "
               f"{len(dense.pixels)} samples on a {step:g} px grid")
    click.echo(f"wrote {out_path}")


def main(argv=None) -> int:
    """Entry point: run the command. Bad input: one line, exit status 2. Anything else is a bug:
    one line saying so, exit status 1, the traceback with --debug."""
    from calib.errors import InputError

    args = list(sys.argv[1:] if argv is None else argv)
    try:
        cli.main(args=args, prog_name="omnisfm", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        return 1
    except click.exceptions.Exit as e:
        return e.exit_code
    except click.ClickException as e:
        e.show()
        return 2
    except InputError as e:
        msg = " ".join(str(e).split()) or type(e).__name__
        click.echo(f"omnisfm: error: {msg}", err=True)
        return 2
    except Exception as e:  # a bug in omnisfm, not in the input
        if "--debug" in args:
            raise
        msg = " ".join(str(e).split())
        click.echo(f"omnisfm: internal error (a bug in omnisfm, please report it): {type(e).__name__}: {msg} "
                   f"(run with --debug for the traceback)", err=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

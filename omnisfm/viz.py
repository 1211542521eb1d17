"""Visualisation: logs the results of every stage to a rerun recording (.rrd).

This module only reads results; no computation imports it. Entity layout (3D in metres, the world
or target frame at `world`; cameras as ChildFromParent transforms, i.e. cam_from_world):

    world/target/points                Points3D of the calibration target, coloured by face
    world/cameras/<image>              Transform3D cam_from_world + axis glyph (360-degree cameras
                                       have no meaningful frustum)
    images/<image>/measured            Points2D, the detected / given pixels
    images/<image>/reprojected         Points2D, the calibrated model's projections
    images/<image>/residuals           Arrows2D from measured to reprojected
    plots/calibration/cost             Scalars on the `iteration` timeline
    plots/calibration/rms_px/<image>   per-image RMS (one Scalars value)
    world/points                       Points3D of a reconstruction, with colours
    world/rays/<track>                 LineStrips3D from each camera centre to the point (a few tracks)
    images/<image>/image               the image (when given), keypoints at images/<image>/keypoints
    registration (timeline)            world/cameras/<image> appear in registration order
"""
from __future__ import annotations

import os
import re
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

FACE_COLOURS = np.array([[230, 80, 60], [70, 170, 90], [60, 110, 220], [220, 180, 50], [160, 90, 200], [90, 200, 210]],
                        dtype=np.uint8)


def entity_name(name: str) -> str:
    """A rerun-safe path component for an image or track name."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", str(name)) or "_"


@contextmanager
def recording(path, application_id: str = "omnisfm"):
    """A rerun RecordingStream written to `path` atomically: the file appears only when the block
    finishes without an error."""
    import rerun as rr

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    rec = rr.RecordingStream(application_id)
    rec.save(tmp, default_blueprint=default_blueprint())
    try:
        rec.log("world", rr.ViewCoordinates.RDF, static=True)
        yield rec
        rec.flush()
        rec.disconnect()
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@contextmanager
def namespace(rec, name: str):
    """Log under `name/` (several cases in one recording): wraps rec.log for the block."""
    original = rec.log
    prefix = entity_name(name)

    def log(path, *args, **kwargs):
        return original(f"{prefix}/{path}", *args, **kwargs)

    rec.log = log
    try:
        yield rec
    finally:
        rec.log = original


def default_blueprint():
    """3D view on the left; the images and the plots stacked on the right."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="3D", origin="/"),
            rrb.Vertical(rrb.Spatial2DView(name="images", origin="/", contents=["+ /**/images/**"]),
                         rrb.TimeSeriesView(name="plots", origin="/", contents=["+ /**/plots/**"]),
                         row_shares=[2, 1]),
            column_shares=[3, 2]),
        collapse_panels=True)


def log_calibration_file(rec, camera, doc: dict) -> None:
    """Log a calib.yaml: each image's camera pose and the camera's ray bundle over a pixel grid."""
    import rerun as rr

    for name, im in (doc.get("images") or {}).items():
        log_camera_pose(rec, f"world/cameras/{entity_name(name)}", np.array(im["R_cam_from_world"]),
                        np.array(im["t_cam_from_world"]))
    u, v = np.meshgrid(np.linspace(0, camera.width - 1, 25), np.linspace(0, camera.height - 1, 25))
    rays, ok = camera.unproject(np.c_[u.ravel(), v.ravel()])
    rec.log("camera/rays", rr.Arrows3D(vectors=0.2 * rays[ok], colors=[90, 160, 255]), static=True)


def face_colours(labels) -> np.ndarray:
    """A colour per point from its face label (unlabelled points grey)."""
    labels = np.asarray(labels, dtype=object)
    out = np.full((len(labels), 3), 180, dtype=np.uint8)
    for i, lab in enumerate(sorted({str(v) for v in labels if str(v)})):
        out[labels == lab] = FACE_COLOURS[i % len(FACE_COLOURS)]
    return out


def log_camera_pose(rec, path: str, R_cam_from_world, t_cam_from_world, axis_length: float = 0.05) -> None:
    import rerun as rr

    rec.log(path, rr.Transform3D(translation=np.asarray(t_cam_from_world, float),
                                 mat3x3=np.asarray(R_cam_from_world, float),
                                 relation=rr.TransformRelation.ChildFromParent),
            rr.TransformAxes3D(axis_length=axis_length))


def log_calibration(rec, result, correspondences) -> None:
    """Log a calib.calibrate.CalibrationResult with the correspondences it came from."""
    import rerun as rr

    corr = correspondences
    uniq, first = np.unique(corr.points.round(9), axis=0, return_index=True)
    rec.log("world/target/points", rr.Points3D(uniq, colors=face_colours(corr.plane[first]), radii=0.004), static=True)
    cam = result.camera
    for name, idx in corr.by_image().items():
        im = result.images[name]
        ent = entity_name(name)
        log_camera_pose(rec, f"world/cameras/{ent}", im.R_cam_from_world, im.t_cam_from_world)
        measured = corr.pixels[idx]
        reproj, _ = cam.project_world(corr.points[idx], im.R_cam_from_world, im.t_cam_from_world)
        rec.log(f"images/{ent}/measured", rr.Points2D(measured, colors=[40, 200, 40], radii=2.0), static=True)
        rec.log(f"images/{ent}/reprojected", rr.Points2D(reproj, colors=[230, 50, 50], radii=1.5), static=True)
        rec.log(f"images/{ent}/residuals", rr.Arrows2D(origins=measured, vectors=reproj - measured, colors=[250, 200, 0]),
                static=True)
        rec.log(f"plots/calibration/rms_px/{ent}", rr.Scalars([im.rms_px]), static=True)
    for i, cost in enumerate(result.cost_history):
        rec.set_time("iteration", sequence=i)
        rec.log("plots/calibration/cost", rr.Scalars([cost]))
    rec.reset_time()


def log_reconstruction(rec, recon, *, images: dict | None = None, registration_order=None,
                       n_ray_tracks: int = 5, prefix: str = "world") -> None:
    """Log an omnisfm.reconstruction.Reconstruction: cameras in registration order (timeline
    `registration`), the point cloud, ray bundles of a few long tracks and the images with their
    observations."""
    import rerun as rr

    order = list(registration_order or recon.images)
    rec.log(f"{prefix}/points", rr.Points3D(recon.points_in_world, colors=recon.colors, radii=0.01), static=True)
    index = recon.point_index()
    for step, name in enumerate(order):
        im = recon.images[name]
        rec.set_time("registration", sequence=step)
        log_camera_pose(rec, f"{prefix}/cameras/{entity_name(name)}", im.R_cam_from_world, im.t_cam_from_world,
                        axis_length=0.1)
    rec.reset_time()
    n_obs = recon.n_obs
    for t in recon.track_ids[np.argsort(-n_obs)][:n_ray_tracks]:
        X = recon.points_in_world[index[int(t)]]
        ims = recon.obs_image[recon.obs_track == t]
        strips = [[recon.images[str(i)].center_in_world, X] for i in ims if str(i) in recon.images]
        rec.log(f"{prefix}/rays/{int(t)}", rr.LineStrips3D(strips, colors=[255, 160, 0]), static=True)
    for name in order:
        ent = entity_name(name)
        sel = recon.obs_image == name
        if images is not None and name in images:
            img = images[name]
            rec.log(f"images/{ent}/image", rr.Image(img[..., ::-1] if img.ndim == 3 else img), static=True)
        rec.log(f"images/{ent}/keypoints", rr.Points2D(recon.obs_pixels[sel], colors=[40, 220, 40], radii=2.0),
                static=True)


def log_refinement(rec, before, refined, n_ellipsoids: int = 50) -> None:
    """Log a refinement: the scene before (world/before) and after (world/points, cameras), the
    cost per iteration (plots/refinement/cost on the `refinement_iteration` timeline), per-point
    residual colours (world/residuals: green 0 to red >= 1 deg) and covariance ellipsoids
    (3 sigma) for a sample of points."""
    import rerun as rr

    after = refined.reconstruction
    rec.log("world/before/points", rr.Points3D(before.points_in_world, colors=[150, 150, 150], radii=0.006), static=True)
    for name, im in before.images.items():
        log_camera_pose(rec, f"world/before/cameras/{entity_name(name)}", im.R_cam_from_world, im.t_cam_from_world,
                        axis_length=0.05)
    log_reconstruction(rec, after, n_ray_tracks=0)
    e = np.clip(after.error_deg / 1.0, 0, 1)
    colors = np.c_[255 * e, 255 * (1 - e), np.full(len(e), 40)].astype(np.uint8)
    rec.log("world/residuals", rr.Points3D(after.points_in_world, colors=colors, radii=0.008), static=True)
    hist = after.summary.get("refinement", {}).get("cost_history", [])
    for i, c in enumerate(hist):
        rec.set_time("refinement_iteration", sequence=i)
        rec.log("plots/refinement/cost", rr.Scalars([c]))
    rec.reset_time()
    cov = refined.point_covariances
    if cov is not None and len(cov):
        idx = np.linspace(0, len(cov) - 1, min(n_ellipsoids, len(cov))).astype(int)
        half, quats = [], []
        for c in cov[idx]:
            w, V = np.linalg.eigh(0.5 * (c + c.T))
            if np.linalg.det(V) < 0:
                V[:, 0] *= -1
            from scipy.spatial.transform import Rotation

            half.append(3 * np.sqrt(np.clip(w, 0, None)))
            quats.append(Rotation.from_matrix(V).as_quat())
        rec.log("world/covariance", rr.Ellipsoids3D(centers=after.points_in_world[idx], half_sizes=half,
                                                    quaternions=quats, colors=[90, 160, 255]), static=True)


def log_measurements(rec, recon, meas) -> None:
    """Log fitted planes as meshes (world/planes/<label>) with their angles as labels, and the
    points coloured by plane (world/planes/points). Planes are drawn in the reconstruction frame."""
    import rerun as rr

    X = recon.points_in_world
    index = recon.point_index()
    colours = np.full((len(X), 3), 170, dtype=np.uint8)
    if meas.alignment:  # the measurement frame is the target's; draw in the reconstruction's
        pass
    for k, p in enumerate(meas.planes):
        idx = np.array([index[int(t)] for t in p.track_ids])
        colours[idx] = FACE_COLOURS[k % len(FACE_COLOURS)]
        P = X[idx]
        c = P.mean(axis=0)
        _, _, Vt = np.linalg.svd(P - c)
        u, v = Vt[0], Vt[1]
        a = np.abs((P - c) @ u).max()
        b = np.abs((P - c) @ v).max()
        corners = np.array([c - a * u - b * v, c + a * u - b * v, c + a * u + b * v, c - a * u + b * v])
        text = ", ".join(f"{an['planes'][1] if an['planes'][0] == p.label else an['planes'][0]} "
                         f"{an['deg']:.2f}+-{an['sigma_deg']:.2f} deg" for an in meas.angles if p.label in an["planes"])
        rec.log(f"world/planes/{entity_name(p.label)}",
                rr.Mesh3D(vertex_positions=corners, triangle_indices=[[0, 1, 2], [0, 2, 3]],
                          vertex_colors=np.repeat(FACE_COLOURS[k % len(FACE_COLOURS)][None], 4, axis=0)),
                static=True)
        rec.log(f"world/planes/{entity_name(p.label)}/label",
                rr.Points3D([c], labels=[f"{p.label}: {text}"], radii=0.001), static=True)
    rec.log("world/planes/points", rr.Points3D(X, colors=colours, radii=0.006), static=True)
    if meas.point_errors_mm is not None:
        rec.log("plots/measurement/point_error_mm", rr.Scalars([float(meas.point_errors_mm.mean())]), static=True)


def read_entities(path) -> dict[str, int]:
    """Entity paths of a recording with the number of rows (log calls) of each; for tests and the
    `view` command's summary."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream():
        ent = str(chunk.entity_path)
        counts[ent] = counts.get(ent, 0) + chunk.num_rows
    return counts

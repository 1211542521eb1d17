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

import re
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from calib.camera.sphere import angle_between_deg
from calib.io.atomic import atomic_path

FACE_COLOURS = np.array([[230, 80, 60], [70, 170, 90], [60, 110, 220], [220, 180, 50], [160, 90, 200], [90, 200, 210]],
                        dtype=np.uint8)


def entity_name(name: str) -> str:
    """A rerun-safe path component for an image or track name."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", str(name)) or "_"


@contextmanager
def recording(path, application_id: str = "omnisfm"):
    """A rerun RecordingStream written to `path` atomically: the file appears only when the block
    finishes without an error. At the end a blueprint laid out for what was logged is sent
    (`blueprint_for`)."""
    import rerun as rr

    with atomic_path(path) as tmp:
        rec = rr.RecordingStream(application_id)
        rec.save(str(tmp))
        logged: list[str] = []
        original = rec.log

        def log(entity, *args, **kwargs):
            logged.append(str(entity))
            return original(entity, *args, **kwargs)

        rec.log = log
        rec.log("world", rr.ViewCoordinates.RDF, static=True)
        yield rec
        rec.send_blueprint(blueprint_for(logged), make_active=True, make_default=True)
        rec.flush()
        rec.disconnect()


def blueprint_for(paths: list[str]):
    """One column per logged case (a top-level namespace holding a `world`, or the root): its 3D
    view on top, the first image with its points, and its plots (each plot under plots/ gets its
    own time series view), so the recording opens readable."""
    import rerun.blueprint as rrb

    roots = ("world", "images", "plots", "camera", "summary")
    prefixes = []
    for p in paths:
        parts = p.strip("/").split("/")
        if parts == ["world"]:
            continue  # the view coordinates logged up front
        pre = "" if parts[0] in roots else parts[0]
        if pre not in prefixes:
            prefixes.append(pre)
    columns = []
    for pre in prefixes:
        root = f"/{pre}" if pre else ""
        mine = [p.strip("/") for p in paths if (p.strip("/").startswith(pre + "/") if pre else
                                                 p.strip("/").split("/")[0] in roots)]
        rel = [m[len(pre) + 1:] if pre else m for m in mine]
        views = [rrb.Spatial3DView(name=f"{pre or 'scene'} 3D", origin=f"{root}/world")]
        images = list(dict.fromkeys("/".join(r.split("/")[:2]) for r in rel if r.startswith("images/")))
        if images:
            views.append(rrb.Spatial2DView(name=f"{pre + ' ' if pre else ''}{images[0].split('/')[1]}",
                                           origin=f"{root}/{images[0]}"))
        plots = list(dict.fromkeys("/".join(r.split("/")[:3]) for r in rel if r.startswith("plots/")))
        series = [rrb.TimeSeriesView(name=pl.split("/", 1)[1], origin=f"{root}/{pl}") for pl in plots
                  if pl.endswith("cost")]
        bars = [rrb.BarChartView(name=pl.split("/", 1)[1], origin=f"{root}/{pl}") for pl in plots
                if pl.endswith("rms_px")]
        texts = [rrb.TextDocumentView(name=r.split("/")[1], origin=f"{root}/{r}")
                 for r in dict.fromkeys(r for r in rel if r.startswith("summary/"))]
        extra = series + bars + texts
        if extra:
            views.append(rrb.Tabs(*extra) if len(extra) > 1 else extra[0])
        shares = [3] + [2] * (len(views) - 1)
        columns.append(rrb.Vertical(*views, row_shares=shares))
    timeline = "iteration" if any(p.strip("/").endswith("cost") for p in paths) else None
    return rrb.Blueprint(rrb.Horizontal(*columns) if len(columns) > 1 else columns[0],
                         rrb.TimePanel(timeline=timeline, state="collapsed"), collapse_panels=True)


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


def log_calibration_file(rec, camera, doc: dict) -> None:
    """Log a calib.yaml: each image's camera pose and the camera's ray bundle over a pixel grid."""
    import rerun as rr

    for name, im in (doc.get("images") or {}).items():
        log_camera_pose(rec, f"world/cameras/{entity_name(name)}", np.array(im["R_cam_from_world"]),
                        np.array(im["t_cam_from_world"]))
    u, v = np.meshgrid(np.linspace(0, camera.width - 1, 25), np.linspace(0, camera.height - 1, 25))
    rays, ok = camera.unproject(np.c_[u.ravel(), v.ravel()])
    rec.log("camera/rays", rr.Arrows3D(vectors=0.2 * rays[ok], colors=[90, 160, 255]), static=True)


def log_generic_camera(rec, camera, max_rays: int = 2000, length: float = 0.2) -> None:
    """Log a generic camera (calib.generic.camera.GenericCamera): its rays as arrows of `length`
    metres from their origins (at most `max_rays`, evenly subsampled), coloured by segment, at
    camera/rays; the origins as points at camera/origins."""
    import rerun as rr

    idx = np.linspace(0, camera.n - 1, min(camera.n, max_rays)).astype(int)
    seg = camera.segments[idx]
    colours = FACE_COLOURS[seg % len(FACE_COLOURS)]
    rec.log("camera/rays", rr.Arrows3D(origins=camera.origins[idx], vectors=length * camera.directions[idx],
                                       colors=colours), static=True)
    rec.log("camera/origins", rr.Points3D(camera.origins[idx], colors=colours, radii=0.002), static=True)
    rec.log("camera/kind", rr.TextDocument(f"generic camera: {camera.kind}, {camera.n} rays"), static=True)


def error_colours(err: np.ndarray, full_scale: float) -> np.ndarray:
    """Green (0) to red (>= full_scale) colours for non-negative errors."""
    e = np.clip(np.asarray(err, float) / full_scale, 0, 1)
    return np.c_[255 * e, 255 * (1 - e), np.full(len(e), 40)].astype(np.uint8)


def track_colours(track_ids) -> np.ndarray:
    """A stable, well-spread colour per track id (golden-ratio hue walk)."""
    import colorsys

    h = (np.asarray(track_ids, dtype=float) * 0.618033988749895) % 1.0
    return np.array([colorsys.hsv_to_rgb(x, 0.85, 0.95) for x in h]).reshape(-1, 3).__mul__(255).astype(np.uint8)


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


def log_calibration(rec, result, correspondences, images: dict | None = None) -> None:
    """Log a calib.calibrate.CalibrationResult with the correspondences it came from (and the
    images, name -> array, when calibrating from images)."""
    import rerun as rr

    corr = correspondences
    for name, img in (images or {}).items():
        rec.log(f"images/{entity_name(name)}/image", rr.Image(img[..., ::-1] if img.ndim == 3 else img), static=True)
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
        # ray-angle error map: angle between each measured pixel's ray and the ray to its target point
        rays, ok = cam.unproject(measured)
        to_point = corr.points[idx] @ np.asarray(im.R_cam_from_world).T + np.asarray(im.t_cam_from_world)
        ang = np.zeros(len(idx))
        ang[ok] = angle_between_deg(rays[ok], to_point[ok])
        rec.log(f"images/{ent}/ray_error_deg", rr.Points2D(measured, colors=error_colours(ang, 0.1), radii=3.0,
                                                          labels=[f"{a:.3f} deg" for a in ang]), static=True)
    rec.log("plots/calibration/rms_px", rr.BarChart([result.images[n].rms_px for n in corr.by_image()]), static=True)
    rec.log("summary/calibration", rr.TextDocument(_calibration_text(result), media_type="text/markdown"), static=True)
    for i, cost in enumerate(result.cost_history):
        rec.set_time("iteration", sequence=i)
        rec.log("plots/calibration/cost", rr.Scalars([cost]))
    rec.reset_time()


def _calibration_text(result) -> str:
    cam = result.camera
    lines = [f"**calibration**: RMS {result.rms_px:.3f} px over {len(result.images)} image(s)", ""]
    lines += [f"- {n} = {getattr(cam, n):.6g} +- {s:.2g}" for n, s in result.std.items()]
    lines += [f"- image {n}: RMS {im.rms_px:.3f} px" for n, im in result.images.items()]
    return "\n".join(lines)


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
        # the same track has the same colour in every image: matches read across the image views
        rec.log(f"images/{ent}/keypoints", rr.Points2D(recon.obs_pixels[sel], colors=track_colours(recon.obs_track[sel]),
                                                       radii=2.5, class_ids=recon.obs_track[sel].astype(np.uint16)),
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
    rec.log("world/residuals", rr.Points3D(after.points_in_world, colors=error_colours(after.error_deg, 1.0), radii=0.008),
            static=True)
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
        text = ", ".join(f"{an.planes[1] if an.planes[0] == p.label else an.planes[0]} "
                         f"{an.deg:.2f}+-{an.sigma_deg:.2f} deg" for an in meas.angles if p.label in an.planes)
        colour = FACE_COLOURS[k % len(FACE_COLOURS)]
        rec.log(f"world/planes/{entity_name(p.label)}",
                rr.Mesh3D(vertex_positions=corners, triangle_indices=[[0, 1, 2], [0, 2, 3]],
                          albedo_factor=[*(int(c) for c in colour), 70]), static=True)
        rec.log(f"world/planes/{entity_name(p.label)}/outline",
                rr.LineStrips3D([np.vstack([corners, corners[:1]])], colors=colour, radii=0.0015), static=True)
        rec.log(f"world/planes/{entity_name(p.label)}/label",
                rr.Points3D([c], labels=[f"{p.label}: {text}"], radii=0.001), static=True)
    rec.log("world/planes/points", rr.Points3D(X, colors=colours, radii=0.006), static=True)
    lines = [f"**planes** ({meas.scale})", ""]
    lines += [f"- {a.planes[0]}-{a.planes[1]}: {a.deg:.3f} +- {a.sigma_deg:.3f} deg" for a in meas.angles]
    if meas.point_errors_mm is not None:
        lines.append(f"- point errors after alignment: mean {meas.point_errors_mm.mean():.3f} mm, "
                     f"max {meas.point_errors_mm.max():.3f} mm")
    rec.log("summary/measurement", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)


def log_correspondences(rec, corr, poses: dict | None = None, images: dict | None = None) -> None:
    """Log 3D-2D correspondences (simulated or detected): the target points, the pixels per image
    (images/<image>/measured, labelled by face), the images when given and camera poses when
    known."""
    import rerun as rr

    uniq, first = np.unique(corr.points.round(9), axis=0, return_index=True)
    rec.log("world/target/points", rr.Points3D(uniq, colors=face_colours(corr.plane[first]), radii=0.004), static=True)
    for name, idx in corr.by_image().items():
        ent = entity_name(name)
        if images is not None and name in images:
            img = images[name]
            rec.log(f"images/{ent}/image", rr.Image(img[..., ::-1] if img.ndim == 3 else img), static=True)
        rec.log(f"images/{ent}/measured", rr.Points2D(corr.pixels[idx], colors=face_colours(corr.plane[idx]), radii=2.0),
                static=True)
        if poses is not None and name in poses:
            log_camera_pose(rec, f"world/cameras/{ent}", *poses[name])


def read_instances(path) -> dict[str, int]:
    """Per entity, the number of instances in its last row that has positions, vectors or
    scalars (points of a cloud, arrows of a bundle, bars of a chart); for tests."""
    from rerun.chunk import RrdReader

    out: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        for name in rb.schema.names:
            if name.endswith((":positions", ":vectors", ":values", ":vertex_positions", ":centers")):
                col = rb.column(name)
                for i in range(len(col) - 1, -1, -1):
                    if col[i].is_valid:
                        v = col[i].as_py()
                        # a tensor (bar chart values) is one struct per row: count its elements
                        tensor = v and isinstance(v[0], dict) and "shape" in v[0]
                        out[str(chunk.entity_path)] = int(np.prod(v[0]["shape"])) if tensor else len(v)
                        break
    return out


def read_entities(path) -> dict[str, int]:
    """Entity paths of a recording with the number of rows (log calls) of each; for tests and the
    `view` command's summary."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream():
        ent = str(chunk.entity_path)
        counts[ent] = counts.get(ent, 0) + chunk.num_rows
    return counts

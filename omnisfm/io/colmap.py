"""Export a reconstruction as a COLMAP model through pycolmap.

Cameras become COLMAP's EUCM model with beta = 1, which is exactly the sphere model without
distortion (docs/conventions.md): alpha = xi / (1 + xi), fx_eucm = fx / (1 + xi), fy_eucm = fy / (1 + xi),
same cx, cy. What COLMAP cannot represent is left out and reported, never silently changed:
  - distortion (k1, k2, p1, p2), tilt and skew are dropped (the exported camera is then an
    approximation; the report names the parameters);
  - observations with z <= 0 in the camera frame are dropped, since COLMAP's EUCM does not project
    them (img_from_cam is NaN there), and points left with fewer than two observations too.
Each point's error (COLMAP's Point3D.error, what its summary averages) is, as COLMAP defines it,
the mean reprojection error in pixels of its exported observations, here through the project's
own camera model (equal to COLMAP's own where the exported camera is exact).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from omnisfm.io.reconstruction import Reconstruction


@dataclass(frozen=True)
class ExportReport:
    n_images: int
    n_points: int
    n_observations: int
    dropped_observations_behind: int
    dropped_points: int
    approximations: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        out = [f"exported {self.n_images} images, {self.n_points} points, {self.n_observations} observations"]
        if self.dropped_observations_behind:
            out.append(f"left out {self.dropped_observations_behind} observations with z <= 0 "
                       "(COLMAP's EUCM cannot project them)")
        if self.dropped_points:
            out.append(f"left out {self.dropped_points} points with fewer than two remaining observations")
        out += self.approximations
        return out


def eucm_params(camera) -> list[float]:
    """[fx, fy, cx, cy, alpha, beta] of the EUCM camera equal to the sphere model without distortion."""
    a = 1.0 + camera.xi
    return [camera.fx / a, camera.fy / a, camera.cx, camera.cy, camera.xi / a, 1.0]


def point_reprojection_errors(recon: Reconstruction) -> np.ndarray:
    """Reprojection error (px) of every observation (M,) through the reconstruction's own
    sphere-model cameras (with their distortion and tilt): |project(R X + t) - uv|; NaN for an
    observation of an unknown image or point, or one the model cannot project."""
    index = recon.point_index()
    err = np.full(len(recon.obs_track), np.nan)
    for name, im in recon.images.items():
        sel = np.flatnonzero((recon.obs_image == name) & np.isin(recon.obs_track, recon.track_ids))
        if len(sel) == 0:
            continue
        X = recon.points_in_world[[index[int(t)] for t in recon.obs_track[sel]]]
        px, ok = recon.cameras[im.camera].project_world(X, im.R_cam_from_world, im.t_cam_from_world)
        err[sel] = np.where(ok, np.linalg.norm(px - recon.obs_pixels[sel], axis=1), np.nan)
    return err


def export(recon: Reconstruction, out_dir, text: bool = False) -> ExportReport:
    """Write recon to out_dir as a COLMAP model (binary, or text with text=True)."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    approximations = []
    cam_ids = {}
    for k, (cid, cam) in enumerate(sorted(recon.cameras.items())):
        cam_ids[cid] = k + 1
        lost = [n for n in ("skew", "k1", "k2", "p1", "p2", "tilt_x", "tilt_y") if getattr(cam, n) != 0]
        if lost:
            approximations.append(f"camera {cid}: {', '.join(lost)} not representable in EUCM, dropped "
                                  "(the exported camera is an approximation)")
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model="EUCM", width=cam.width, height=cam.height,
                                                        camera_id=k + 1, params=eucm_params(cam)))
    index = recon.point_index()
    keep = np.zeros(len(recon.obs_track), dtype=bool)
    for name, im in recon.images.items():
        sel = np.flatnonzero(recon.obs_image == name)
        X = recon.points_in_world[[index[int(t)] for t in recon.obs_track[sel]]].reshape(-1, 3)
        z = (X @ im.R_cam_from_world.T + im.t_cam_from_world)[:, 2]
        keep[sel[z > 0]] = True
    n_behind = int((~keep).sum())
    obs_by_track: dict[int, list[int]] = {}
    for k in np.flatnonzero(keep):
        obs_by_track.setdefault(int(recon.obs_track[k]), []).append(k)
    usable = {t: ks for t, ks in obs_by_track.items() if len(ks) >= 2}
    image_ids = {name: i + 1 for i, name in enumerate(recon.images)}
    p2d_index = {}
    for name, im in recon.images.items():
        rows = [k for ks in usable.values() for k in ks if recon.obs_image[k] == name]
        for j, k in enumerate(rows):
            p2d_index[k] = j
        img = pycolmap.Image(name=str(name), camera_id=cam_ids[im.camera], image_id=image_ids[name],
                             points2D=pycolmap.Point2DList([pycolmap.Point2D(recon.obs_pixels[k]) for k in rows]))
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(im.R_cam_from_world),
                                                               im.t_cam_from_world))
    n_obs = 0
    errors = point_reprojection_errors(recon)
    for t, ks in usable.items():
        track = pycolmap.Track([pycolmap.TrackElement(image_ids[str(recon.obs_image[k])], p2d_index[k]) for k in ks])
        i = index[t]
        pid = rec.add_point3D(recon.points_in_world[i], track, recon.colors[i].astype(np.uint8))
        rec.point3D(pid).error = float(np.mean([errors[k] for k in ks]))
        n_obs += len(ks)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (rec.write_text if text else rec.write)(str(out))
    return ExportReport(len(recon.images), len(usable), n_obs, n_behind, len(recon.track_ids) - len(usable),
                        approximations)

"""A reconstruction (cameras, registered images, points with tracks) and its folder format.

Folder layout (all text; every file written atomically; the folder is replaced as a whole):

    cameras.yaml       {cameras: {<id>: <calibration mapping as in calib.yaml>}}; optional
                       `std` per camera (1-sigma of refined intrinsics)
    images.csv         image,qw,qx,qy,qz,tx,ty,tz,camera
                       cam_from_world as a Hamilton unit quaternion (qw >= 0) and translation in
                       metres, as in COLMAP's images.txt; registered images only
    points.csv         track,X,Y,Z,n_obs,error_deg,r,g,b,plane[,cxx,cxy,cxz,cyy,cyz,czz]
                       world-frame point (metres), number of observations, RMS angular error of
                       its rays in degrees, colour, face label ('' when none), and after a
                       refinement the point's covariance (world units^2)
    observations.csv   image,track,u,v   the pixels of every track in registered images
    summary.yaml       counts, order of registration and stage-specific figures (optional)

The scale is arbitrary unless a stage fixes it (e.g. from a known distance).
"""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from calib.camera.sphere import SphereCamera
from calib.errors import InputError
from calib.io.atomic import atomic_folder
from calib.io.calibration import camera_from_dict, camera_to_dict

IMAGES_HEADER = ("image", "qw", "qx", "qy", "qz", "tx", "ty", "tz", "camera")
POINTS_HEADER = ("track", "X", "Y", "Z", "n_obs", "error_deg", "r", "g", "b", "plane")
OBS_HEADER = ("image", "track", "u", "v")
COV_COLUMNS = ("cxx", "cxy", "cxz", "cyy", "cyz", "czz")


@dataclass(frozen=True)
class ImagePose:
    camera: int
    R_cam_from_world: np.ndarray
    t_cam_from_world: np.ndarray

    @property
    def center_in_world(self) -> np.ndarray:
        return -self.R_cam_from_world.T @ self.t_cam_from_world


@dataclass
class Reconstruction:
    cameras: dict[int, SphereCamera]
    images: dict[str, ImagePose]
    track_ids: np.ndarray  # (P,) int
    points_in_world: np.ndarray  # (P, 3)
    colors: np.ndarray  # (P, 3) uint8
    error_deg: np.ndarray  # (P,)
    plane: np.ndarray  # (P,) object str
    obs_image: np.ndarray  # (M,) object str
    obs_track: np.ndarray  # (M,) int
    obs_pixels: np.ndarray  # (M, 2)
    summary: dict = field(default_factory=dict)
    camera_std: dict[int, dict[str, float]] = field(default_factory=dict)
    point_covariances: np.ndarray | None = None  # (P, 3, 3) when known

    def __post_init__(self):
        P, M = len(self.track_ids), len(self.obs_track)
        shapes = (self.points_in_world.shape, self.colors.shape, self.error_deg.shape, self.plane.shape,
                  self.obs_image.shape, self.obs_pixels.shape)
        if shapes != ((P, 3), (P, 3), (P,), (P,), (M,), (M, 2)):
            raise InputError(f"inconsistent reconstruction arrays: {P} tracks, {M} observations, shapes {shapes}")

    @property
    def n_obs(self) -> np.ndarray:
        """Observations per point, (P,)."""
        counts = dict(zip(*np.unique(self.obs_track, return_counts=True)))
        return np.array([counts.get(int(t), 0) for t in self.track_ids], dtype=int)

    def point_index(self) -> dict[int, int]:
        return {int(t): i for i, t in enumerate(self.track_ids)}


def quat_from_R(R: np.ndarray) -> np.ndarray:
    """Hamilton (w, x, y, z) with w >= 0."""
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return -q if q[0] < 0 else q


def R_from_quat(q) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    n = np.sqrt(w * w + x * x + y * y + z * z)
    if not np.isfinite(n) or abs(n - 1) > 1e-3:
        raise InputError(f"quaternion ({w}, {x}, {y}, {z}) is not a unit quaternion")
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def _csv_text(header, rows) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue()


def write(path, recon: Reconstruction) -> None:
    """Write the folder atomically: into a temporary sibling folder, then swap it in."""
    with atomic_folder(path) as tmp:
        cams = {}
        for cid, cam in recon.cameras.items():
            cams[int(cid)] = camera_to_dict(cam)
            if cid in recon.camera_std:
                cams[int(cid)]["std"] = {k: float(v) for k, v in recon.camera_std[cid].items()}
        (tmp / "cameras.yaml").write_text(yaml.safe_dump({"cameras": cams}, sort_keys=False))
        rows = []
        for name, im in recon.images.items():
            q = quat_from_R(im.R_cam_from_world)
            rows.append([name, *(repr(float(v)) for v in q), *(repr(float(v)) for v in im.t_cam_from_world), im.camera])
        (tmp / "images.csv").write_text(_csv_text(IMAGES_HEADER, rows))
        n_obs = recon.n_obs
        rows = [[int(t), *(repr(float(v)) for v in X), int(n), f"{float(e):.6g}", *(int(c) for c in col), pl]
                for t, X, n, e, col, pl in zip(recon.track_ids, recon.points_in_world, n_obs, recon.error_deg,
                                               recon.colors, recon.plane)]
        header = POINTS_HEADER
        if recon.point_covariances is not None:
            header = POINTS_HEADER + COV_COLUMNS
            iu = np.triu_indices(3)
            rows = [row + [f"{float(v):.9g}" for v in c[iu]] for row, c in zip(rows, recon.point_covariances)]
        (tmp / "points.csv").write_text(_csv_text(header, rows))
        rows = [[im, int(t), repr(float(uv[0])), repr(float(uv[1]))]
                for im, t, uv in zip(recon.obs_image, recon.obs_track, recon.obs_pixels)]
        (tmp / "observations.csv").write_text(_csv_text(OBS_HEADER, rows))
        if recon.summary:
            (tmp / "summary.yaml").write_text(yaml.safe_dump(_plain(recon.summary), sort_keys=False))


def _plain(obj):
    """Numpy scalars and arrays to plain YAML types."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _read_csv(path: Path, header: tuple[str, ...]) -> list[dict]:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            missing = [c for c in header if c not in (reader.fieldnames or [])]
            if missing:
                raise InputError(f"{path}: missing column(s) {', '.join(missing)}")
            return list(reader)
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read {path}: {getattr(e, 'strerror', None) or e}") from None


def read(path) -> Reconstruction:
    """Read a reconstruction folder; InputError with a one-line message when it is not one."""
    path = Path(path)
    if not path.is_dir():
        raise InputError(f"reconstruction folder {path} does not exist")
    try:
        cams_doc = yaml.safe_load((path / "cameras.yaml").read_text())
        cameras, stds = {}, {}
        for cid, d in (cams_doc or {}).get("cameras", {}).items():
            cameras[int(cid)] = camera_from_dict(d, f"{path / 'cameras.yaml'} camera {cid}")
            if "std" in d:
                stds[int(cid)] = dict(d["std"])
    except (OSError, yaml.YAMLError, AttributeError, ValueError) as e:
        raise InputError(f"cannot read {path / 'cameras.yaml'}: {e}") from None
    if not cameras:
        raise InputError(f"{path / 'cameras.yaml'} has no cameras")
    try:
        images = {}
        for row in _read_csv(path / "images.csv", IMAGES_HEADER[:8]):
            cid = int(row.get("camera") or next(iter(cameras)))
            if cid not in cameras:
                raise InputError(f"{path / 'images.csv'}: image {row['image']} uses unknown camera {cid}")
            R = R_from_quat([row[k] for k in ("qw", "qx", "qy", "qz")])
            images[row["image"]] = ImagePose(cid, R, np.array([float(row[k]) for k in ("tx", "ty", "tz")]))
        prow = _read_csv(path / "points.csv", POINTS_HEADER[:6])
        orow = _read_csv(path / "observations.csv", OBS_HEADER) if (path / "observations.csv").exists() else []
        track_ids = np.array([int(r["track"]) for r in prow], dtype=int)
        pts = np.array([[float(r[k]) for k in ("X", "Y", "Z")] for r in prow]).reshape(-1, 3)
        colors = np.array([[int(r.get(k) or 128) for k in ("r", "g", "b")] for r in prow], dtype=np.uint8).reshape(-1, 3)
        err = np.array([float(r["error_deg"]) for r in prow])
        plane = np.array([r.get("plane") or "" for r in prow], dtype=object)
        cov = None
        if prow and all(c in prow[0] for c in COV_COLUMNS):
            cov = np.zeros((len(prow), 3, 3))
            iu = np.triu_indices(3)
            for i, r in enumerate(prow):
                cov[i][iu] = [float(r[c]) for c in COV_COLUMNS]
                cov[i] = cov[i] + np.triu(cov[i], 1).T
        obs_image = np.array([r["image"] for r in orow], dtype=object)
        obs_track = np.array([int(r["track"]) for r in orow], dtype=int)
        obs_px = np.array([[float(r["u"]), float(r["v"])] for r in orow]).reshape(-1, 2)
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"{path}: malformed reconstruction file ({e})") from None
    summary = {}
    if (path / "summary.yaml").exists():
        summary = yaml.safe_load((path / "summary.yaml").read_text()) or {}
    return Reconstruction(cameras, images, track_ids, pts, colors, err, plane, obs_image, obs_track, obs_px,
                          summary, stds, cov)

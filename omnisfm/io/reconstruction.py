"""A reconstruction (cameras, registered images, points with tracks) and its folder format.

Folder layout (all text; every file written atomically; the folder is replaced as a whole):

    cameras.yaml       {cameras: {<id>: <calibration mapping as in calib.yaml>}}; optional
                       `std` per camera (1-sigma of refined intrinsics) and `prior`: the
                       calibration's Gaussian on the intrinsics {parameters: [names],
                       values: [the calibrated values], matrix: n x n covariance}, the prior
                       of every refinement (calib.io.calibration.IntrinsicsCovariance)
    images.csv         image,qw,qx,qy,qz,tx,ty,tz,camera
                       cam_from_world as a Hamilton unit quaternion (qw >= 0) and translation in
                       metres, as in COLMAP's images.txt; registered images only
    points.csv         track,X,Y,Z,n_obs,error_deg,r,g,b,plane[,cxx,cxy,cxz,cyy,cyz,czz]
                       world-frame point (metres), number of observations, RMS angular error of
                       its rays in degrees, colour, face label ('' when none), and after a
                       refinement the point's covariance (world units^2)
    observations.csv   image,track,u,v   the pixels of every track in registered images
    summary.yaml       counts, order of registration and stage-specific figures (optional)
    rigs.yaml          (only with rigs) {rigs: {<rig id>: {ref_camera: <camera id>, cameras:
                       {<camera id>: {R_cam_from_rig: 3x3, t_cam_from_rig: [x, y, z],
                       refine: bool}}}}}: x_cam = R_cam_from_rig x_rig + t_cam_from_rig
                       (metres); the reference camera's cam_from_rig is the identity; refine
                       says whether a bundle adjustment may change it (estimated, not known
                       from a calibration)
    frames.csv         (only with rigs) frame,rig,qw,qx,qy,qz,tx,ty,tz   rig_from_world of
                       every frame (images taken at the same instant by the cameras of one rig)
                       as a Hamilton unit quaternion and translation (metres)

Rigs and frames: images.csv then has a tenth column `frame` (empty for an image in no frame).
An image of frame f taken by camera c of rig g has cam_from_world = cam_from_rig(g, c) o
rig_from_world(f) (`Reconstruction.rig_residuals` measures the deviation); images.csv still
holds every image's cam_from_world, so readers that know nothing of rigs see the same poses.
One image per camera in a frame.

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
from calib.io.calibration import IntrinsicsCovariance, camera_from_dict, camera_to_dict

IMAGES_HEADER = ("image", "qw", "qx", "qy", "qz", "tx", "ty", "tz", "camera")
FRAME_COLUMN = "frame"  # tenth column of images.csv when the reconstruction has frames
FRAMES_HEADER = ("frame", "rig", "qw", "qx", "qy", "qz", "tx", "ty", "tz")
POINTS_HEADER = ("track", "X", "Y", "Z", "n_obs", "error_deg", "r", "g", "b", "plane")
OBS_HEADER = ("image", "track", "u", "v")
COV_COLUMNS = ("cxx", "cxy", "cxz", "cyy", "cyz", "czz")


@dataclass(frozen=True)
class ImagePose:
    """A registered image: its camera id, cam_from_world (x_cam = R X_world + t, metres) and the
    frame it belongs to (None when it is in no rig frame)."""

    camera: int
    R_cam_from_world: np.ndarray
    t_cam_from_world: np.ndarray
    frame: str | None = None

    @property
    def center_in_world(self) -> np.ndarray:
        return -self.R_cam_from_world.T @ self.t_cam_from_world


@dataclass(frozen=True)
class RigCamera:
    """One camera of a rig: x_cam = R_cam_from_rig x_rig + t_cam_from_rig (metres); refine: a
    bundle adjustment may change it (estimated rather than calibrated)."""

    R_cam_from_rig: np.ndarray
    t_cam_from_rig: np.ndarray
    refine: bool = False


@dataclass(frozen=True)
class Rig:
    """Cameras fixed to one another: camera id -> RigCamera; ref_camera's cam_from_rig is the
    identity (the rig frame is that camera's frame)."""

    ref_camera: int
    cameras: dict[int, RigCamera]


@dataclass(frozen=True)
class Frame:
    """Images taken at one instant by the cameras of rig `rig`: rig_from_world (x_rig = R X_world
    + t, metres) and images (camera id -> image name)."""

    rig: int
    R_rig_from_world: np.ndarray
    t_rig_from_world: np.ndarray
    images: dict[int, str]


def compose(R_b_from_a, t_b_from_a, R_a_from_w, t_a_from_w) -> tuple[np.ndarray, np.ndarray]:
    """b_from_w = b_from_a o a_from_w: (R_ba R_aw, R_ba t_aw + t_ba)."""
    R_ba, R_aw = np.asarray(R_b_from_a, float), np.asarray(R_a_from_w, float)
    return R_ba @ R_aw, R_ba @ np.asarray(t_a_from_w, float) + np.asarray(t_b_from_a, float)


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
    rigs: dict[int, Rig] = field(default_factory=dict)  # rig id -> Rig
    frames: dict[str, Frame] = field(default_factory=dict)  # frame id -> Frame
    camera_prior: dict[int, IntrinsicsCovariance] = field(default_factory=dict)  # the calibrations' Gaussians

    def __post_init__(self):
        P, M = len(self.track_ids), len(self.obs_track)
        shapes = (self.points_in_world.shape, self.colors.shape, self.error_deg.shape, self.plane.shape,
                  self.obs_image.shape, self.obs_pixels.shape)
        if shapes != ((P, 3), (P, 3), (P,), (P,), (M,), (M, 2)):
            raise InputError(f"inconsistent reconstruction arrays: {P} tracks, {M} observations, shapes {shapes}")
        for rid, rig in self.rigs.items():
            bad = [c for c in rig.cameras if c not in self.cameras]
            if bad or rig.ref_camera not in rig.cameras:
                raise InputError(f"rig {rid}: cameras {bad} unknown or reference camera {rig.ref_camera} not in the rig")
        for fid, fr in self.frames.items():
            if fr.rig not in self.rigs:
                raise InputError(f"frame {fid} uses unknown rig {fr.rig}")
            for c, name in fr.images.items():
                im = self.images.get(name)
                if c not in self.rigs[fr.rig].cameras or im is None or im.camera != c or im.frame != fid:
                    raise InputError(f"frame {fid}: image {name} is not a registered image of camera {c} "
                                     f"of rig {fr.rig} in that frame")
        for name, im in self.images.items():
            if im.frame is not None and self.frames.get(im.frame, None) is None:
                raise InputError(f"image {name} belongs to unknown frame {im.frame}")

    def image_pose_from_frame(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """cam_from_world of a frame's image from the rig: cam_from_rig o rig_from_world."""
        im = self.images[name]
        fr = self.frames[im.frame]
        rc = self.rigs[fr.rig].cameras[im.camera]
        return compose(rc.R_cam_from_rig, rc.t_cam_from_rig, fr.R_rig_from_world, fr.t_rig_from_world)

    def rig_residuals(self) -> dict[str, tuple[float, float]]:
        """Per image in a frame: (rotation deg, translation metres) between its cam_from_world and
        cam_from_rig o rig_from_world (zero when the reconstruction is rig-consistent)."""
        out = {}
        for name, im in self.images.items():
            if im.frame is None:
                continue
            R, t = self.image_pose_from_frame(name)
            ang = Rotation.from_matrix(R.T @ im.R_cam_from_world).magnitude()
            out[name] = (float(np.degrees(ang)), float(np.linalg.norm(t - im.t_cam_from_world)))
        return out

    def with_consistent_frames(self) -> "Reconstruction":
        """A copy in which every frame's rig_from_world is its reference camera's image's (else its
        first image's) cam_from_world composed with (cam_from_rig)^-1, and every image of the
        frame has cam_from_world = cam_from_rig o rig_from_world (rig_residuals then zero)."""
        from dataclasses import replace

        images, frames = dict(self.images), {}
        for fid, fr in self.frames.items():
            rig = self.rigs[fr.rig]
            c = rig.ref_camera if rig.ref_camera in fr.images else next(iter(fr.images))
            im, rc = self.images[fr.images[c]], rig.cameras[c]
            R = rc.R_cam_from_rig.T @ im.R_cam_from_world
            t = rc.R_cam_from_rig.T @ (im.t_cam_from_world - rc.t_cam_from_rig)
            frames[fid] = Frame(fr.rig, R, t, dict(fr.images))
            for cc, name in fr.images.items():
                Rc, tc = compose(rig.cameras[cc].R_cam_from_rig, rig.cameras[cc].t_cam_from_rig, R, t)
                images[name] = ImagePose(cc, Rc, tc, fid)
        return replace(self, images=images, frames=frames)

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
            if cid in recon.camera_prior:
                cams[int(cid)]["prior"] = recon.camera_prior[cid].as_dict(with_values=True)
        (tmp / "cameras.yaml").write_text(yaml.safe_dump({"cameras": cams}, sort_keys=False))
        rows = []
        with_frames = bool(recon.frames)
        for name, im in recon.images.items():
            q = quat_from_R(im.R_cam_from_world)
            rows.append([name, *(repr(float(v)) for v in q), *(repr(float(v)) for v in im.t_cam_from_world), im.camera]
                        + ([im.frame or ""] if with_frames else []))
        (tmp / "images.csv").write_text(_csv_text(IMAGES_HEADER + ((FRAME_COLUMN,) if with_frames else ()), rows))
        if recon.rigs:
            (tmp / "rigs.yaml").write_text(yaml.safe_dump(rigs_to_dict(recon.rigs), sort_keys=False))
        if recon.frames:
            rows = [[fid, fr.rig, *(repr(float(v)) for v in quat_from_R(fr.R_rig_from_world)),
                     *(repr(float(v)) for v in fr.t_rig_from_world)] for fid, fr in recon.frames.items()]
            (tmp / "frames.csv").write_text(_csv_text(FRAMES_HEADER, rows))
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


def rigs_to_dict(rigs: dict[int, Rig]) -> dict:
    """The rigs.yaml document of `rigs` (module docstring)."""
    out = {}
    for rid, rig in rigs.items():
        cams = {int(c): {"R_cam_from_rig": np.asarray(rc.R_cam_from_rig, float).tolist(),
                         "t_cam_from_rig": np.asarray(rc.t_cam_from_rig, float).tolist(), "refine": bool(rc.refine)}
                for c, rc in rig.cameras.items()}
        out[int(rid)] = {"ref_camera": int(rig.ref_camera), "cameras": cams}
    return {"rigs": out}


def rigs_from_dict(doc, where: str) -> dict[int, Rig]:
    """Rigs from a rigs.yaml document; InputError naming `where` when it is malformed.

    A camera without R_cam_from_rig / t_cam_from_rig gets the identity with refine: true (to be
    estimated); the reference camera must have the identity (it is set so when omitted). Other
    keys of a camera entry (e.g. `calib`, `images` of an input rig file) are ignored here."""
    rigs = {}
    try:
        for rid, d in ((doc or {}).get("rigs") or {}).items():
            cams = {}
            for cid, cd in (d.get("cameras") or {}).items():
                cd = cd or {}
                known = "R_cam_from_rig" in cd and "t_cam_from_rig" in cd
                R = np.array(cd.get("R_cam_from_rig", np.eye(3)), float).reshape(3, 3)
                t = np.array(cd.get("t_cam_from_rig", np.zeros(3)), float).reshape(3)
                if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))) or abs(np.linalg.det(R) - 1) > 1e-6 \
                        or np.abs(R.T @ R - np.eye(3)).max() > 1e-6:
                    raise InputError(f"{where}: rig {rid} camera {cid}: R_cam_from_rig is not a rotation")
                cams[int(cid)] = RigCamera(R, t, bool(cd.get("refine", not known)))
            ref = int(d.get("ref_camera", next(iter(cams)) if cams else -1))
            if ref not in cams:
                raise InputError(f"{where}: rig {rid}: reference camera {ref} is not one of its cameras")
            r = cams[ref]
            if np.abs(r.R_cam_from_rig - np.eye(3)).max() > 1e-9 or np.abs(r.t_cam_from_rig).max() > 1e-12:
                raise InputError(f"{where}: rig {rid}: the reference camera's cam_from_rig must be the identity")
            cams[ref] = RigCamera(np.eye(3), np.zeros(3), False)
            rigs[int(rid)] = Rig(ref, cams)
    except (AttributeError, TypeError, ValueError) as e:
        raise InputError(f"{where}: malformed rig file ({e})") from None
    return rigs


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
        cameras, stds, priors = {}, {}, {}
        for cid, d in (cams_doc or {}).get("cameras", {}).items():
            cameras[int(cid)] = camera_from_dict(d, f"{path / 'cameras.yaml'} camera {cid}")
            if "std" in d:
                stds[int(cid)] = dict(d["std"])
            if d.get("prior") is not None:
                priors[int(cid)] = IntrinsicsCovariance.from_dict(d["prior"], cameras[int(cid)],
                                                                  f"{path / 'cameras.yaml'} camera {cid}")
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
            images[row["image"]] = ImagePose(cid, R, np.array([float(row[k]) for k in ("tx", "ty", "tz")]),
                                             row.get(FRAME_COLUMN) or None)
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
    rigs, frames = {}, {}
    if (path / "rigs.yaml").exists():
        try:
            rigs = rigs_from_dict(yaml.safe_load((path / "rigs.yaml").read_text()), str(path / "rigs.yaml"))
        except (OSError, yaml.YAMLError) as e:
            raise InputError(f"cannot read {path / 'rigs.yaml'}: {e}") from None
    if (path / "frames.csv").exists():
        try:
            for row in _read_csv(path / "frames.csv", FRAMES_HEADER):
                R = R_from_quat([row[k] for k in ("qw", "qx", "qy", "qz")])
                frames[row["frame"]] = Frame(int(row["rig"]), R, np.array([float(row[k]) for k in ("tx", "ty", "tz")]), {})
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"{path / 'frames.csv'}: malformed ({e})") from None
        for name, im in images.items():
            if im.frame is not None and im.frame in frames:
                frames[im.frame].images[im.camera] = name
    return Reconstruction(cameras, images, track_ids, pts, colors, err, plane, obs_image, obs_track, obs_px,
                          summary, stds, cov, rigs, frames, priors)

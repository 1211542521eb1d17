"""The COLMAP database of a project folder (pycolmap.Database) and its sidecar.

One folder (the workspace) holds:

    database.db     COLMAP's SQLite database: one EQUIRECTANGULAR camera per calibration
                    (params [W, H]; see omnisfm.geometry.equirect), a trivial rig and one frame
                    per image (or, with the project's rigs, the rigs and frames of
                    :func:`write_rigs`), images, keypoints as the equirectangular pixels of the
                    observations' unit rays (float32), SIFT descriptors (uint8) when features
                    come from images, matches and two-view geometries
    keypoints.npz   the project's side of every keypoint, in the database's keypoint order:
                    `<image>/pixels` (K, 2) the original pixels, `<image>/colors` (K, 3) uint8,
                    `<image>/track` (K,) int the input track id (-1 for detected features)

so nothing of the original observation is lost in the float32, equirectangular copy. Image ids
are 1..N in the order the images were written; camera, rig and frame ids as listed in the
database.
"""
from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from calib.io.atomic import atomic_write_bytes
from omnisfm.geometry.equirect import EquirectMap

__all__ = ["DB_NAME", "SIDECAR_NAME", "ImageKeypoints", "TwoView", "DatabaseContents", "open_database",
           "write_camera", "write_image", "write_rigs", "write_two_view", "read_database", "write_sidecar", "read_sidecar",
           "rootsift_uint8"]

DB_NAME = "database.db"
SIDECAR_NAME = "keypoints.npz"


@dataclass(frozen=True)
class ImageKeypoints:
    """The project's side of one image's keypoints."""
    pixels: np.ndarray  # (K, 2) original pixels
    colors: np.ndarray  # (K, 3) uint8
    track: np.ndarray  # (K,) int, input track id or -1


@dataclass(frozen=True)
class TwoView:
    """A verified pair: inlier matches (L, 2) into the two images' keypoints and the relative pose
    of the virtual equirectangular cameras, cam2_from_cam1 (None when not estimated)."""
    inliers: np.ndarray
    R_cam2_from_cam1: np.ndarray | None
    t_cam2_from_cam1: np.ndarray | None
    config: str  # COLMAP's TwoViewGeometryConfiguration name


@dataclass(frozen=True)
class DatabaseContents:
    cameras: dict[int, tuple[str, int, int, list[float]]]  # id -> (model, width, height, params)
    image_ids: dict[str, int]  # name -> image id
    image_camera: dict[str, int]  # name -> camera id
    keypoints: dict[int, np.ndarray]  # image id -> (K, 2) float32
    descriptors: dict[int, np.ndarray]  # image id -> (K, 128) uint8 (images that have them)
    matches: dict[tuple[int, int], np.ndarray]  # (id1, id2) -> (L, 2)
    two_views: dict[tuple[int, int], TwoView]


@contextlib.contextmanager
def open_database(path):
    """pycolmap.Database.open(path), closed on exit."""
    import pycolmap

    db = pycolmap.Database.open(str(path))
    try:
        yield db
    finally:
        db.close()


def write_camera(db, eq: EquirectMap) -> int:
    """An EQUIRECTANGULAR camera (params [W, H]: COLMAP crashes on an empty list) and its trivial
    rig; returns the camera id."""
    import pycolmap

    cam = pycolmap.Camera(model="EQUIRECTANGULAR", width=eq.width, height=eq.height,
                          params=[float(eq.width), float(eq.height)])
    cid = db.write_camera(cam)
    rig = pycolmap.Rig()
    rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cid))
    db.write_rig(rig)
    return cid


def _rig_of_camera(db, camera_id: int) -> int:
    import pycolmap

    rig = db.read_rig_with_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_id))
    return rig.rig_id


def write_image(db, name: str, camera_id: int, eq_pixels: np.ndarray, descriptors: np.ndarray | None = None) -> int:
    """One image in its own frame of the camera's rig, with its keypoints (K, 2) and, if given,
    descriptors (K, 128) uint8; returns the image id."""
    import pycolmap

    frame = pycolmap.Frame()
    frame.rig_id = _rig_of_camera(db, camera_id)
    image = pycolmap.Image(name=name, camera_id=camera_id)
    image_id = db.write_image(image)
    frame.add_data_id(pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, camera_id), image_id))
    frame_id = db.write_frame(frame)
    image = db.read_image(image_id)
    image.frame_id = frame_id
    db.update_image(image)
    db.write_keypoints(image_id, np.asarray(eq_pixels, np.float32).reshape(-1, 2))
    if descriptors is not None:
        db.write_descriptors(image_id, pycolmap.FeatureDescriptors(
            pycolmap.FeatureExtractorType.SIFT, np.ascontiguousarray(descriptors, dtype=np.uint8)))
    return image_id


def write_rigs(db, rigs: list[tuple[int, list[tuple[int, tuple[np.ndarray, np.ndarray] | None]]]],
               frames: list[tuple[int, list[tuple[int, int]]]]) -> tuple[list[int], list[int]]:
    """Replace the database's rigs and frames: `rigs` [(reference camera id, [(camera id,
    sensor_from_rig (R (3, 3), t (3,)) or None when unknown), ...]), ...], every camera of the
    database in exactly one rig; `frames` [(index into rigs, [(camera id, image id), ...]), ...],
    every image in exactly one frame (its frame_id updated). Returns the rigs' and the frames'
    ids, in order."""
    import pycolmap

    def sensor(cid):
        return pycolmap.sensor_t(pycolmap.SensorType.CAMERA, int(cid))

    db.clear_frames()
    db.clear_rigs()
    rig_ids = []
    for ref, others in rigs:
        rig = pycolmap.Rig()
        rig.add_ref_sensor(sensor(ref))
        for cid, pose in others:
            rig.add_sensor(sensor(cid), None if pose is None else
                           pycolmap.Rigid3d(pycolmap.Rotation3d(np.asarray(pose[0], float)), np.asarray(pose[1], float)))
        rig_ids.append(db.write_rig(rig))
    frame_ids = []
    for r, members in frames:
        frame = pycolmap.Frame()
        frame.rig_id = rig_ids[r]
        for cid, image_id in members:
            frame.add_data_id(pycolmap.data_t(sensor(cid), int(image_id)))
        fid = db.write_frame(frame)
        for _, image_id in members:
            image = db.read_image(int(image_id))
            image.frame_id = fid
            db.update_image(image)
        frame_ids.append(fid)
    return rig_ids, frame_ids


def write_two_view(db, id1: int, id2: int, inliers: np.ndarray, R: np.ndarray, t: np.ndarray) -> None:
    """A calibrated two-view geometry of the virtual cameras: E = [t]x R, cam2_from_cam1 = (R, t)."""
    import pycolmap

    tvg = pycolmap.TwoViewGeometry()
    tvg.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
    tvg.inlier_matches = np.ascontiguousarray(inliers, dtype=np.uint32).reshape(-1, 2)
    tvg.cam2_from_cam1 = pycolmap.Rigid3d(pycolmap.Rotation3d(np.asarray(R, float)), np.asarray(t, float))
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]], float)
    tvg.E = tx @ R
    db.write_two_view_geometry(id1, id2, tvg)


def read_database(path) -> DatabaseContents:
    """Everything the project writes, read back through pycolmap."""
    import pycolmap

    with open_database(path) as db:
        cameras = {c.camera_id: (c.model.name, c.width, c.height, [float(p) for p in c.params])
                   for c in db.read_all_cameras()}
        images = db.read_all_images()
        image_ids = {im.name: im.image_id for im in images}
        image_camera = {im.name: im.camera_id for im in images}
        keypoints = {im.image_id: np.asarray(db.read_keypoints(im.image_id))[:, :2] for im in images}
        descriptors = {im.image_id: np.asarray(db.read_descriptors(im.image_id).data)
                       for im in images if db.exists_descriptors(im.image_id)}
        pair_ids, mats = db.read_all_matches()
        matches = {pycolmap.pair_id_to_image_pair(p): np.asarray(m) for p, m in zip(pair_ids, mats)}
        pair_ids, tvgs = db.read_two_view_geometries()
        two_views = {}
        for p, g in zip(pair_ids, tvgs):
            pose = g.cam2_from_cam1
            two_views[pycolmap.pair_id_to_image_pair(p)] = TwoView(
                np.asarray(g.inlier_matches), None if pose is None else np.asarray(pose.rotation.matrix()),
                None if pose is None else np.asarray(pose.translation),
                pycolmap.TwoViewGeometryConfiguration(g.config).name)
    return DatabaseContents(cameras, image_ids, image_camera, keypoints, descriptors, matches, two_views)


def write_sidecar(path, keypoints: dict[str, ImageKeypoints]) -> None:
    """keypoints.npz atomically (see the module docstring)."""
    arrays = {}
    for name, k in keypoints.items():
        arrays[f"{name}/pixels"] = k.pixels
        arrays[f"{name}/colors"] = k.colors
        arrays[f"{name}/track"] = k.track
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def read_sidecar(path) -> dict[str, ImageKeypoints]:
    path = Path(path)
    if not path.exists():
        return {}
    with np.load(path, allow_pickle=False) as z:
        names = sorted({k.rsplit("/", 1)[0] for k in z.files})
        return {n: ImageKeypoints(z[f"{n}/pixels"], z[f"{n}/colors"], z[f"{n}/track"]) for n in names}


def rootsift_uint8(descriptors: np.ndarray) -> np.ndarray:
    """OpenCV SIFT descriptors (K, 128) float -> COLMAP's uint8 form: L1-root normalisation
    (Arandjelovic and Zisserman 2012), then x 512 clipped to 255, as COLMAP stores its own."""
    d = np.maximum(np.asarray(descriptors, float), 0.0)
    d = np.sqrt(d / np.maximum(d.sum(axis=1, keepdims=True), 1e-12))
    return np.clip(np.rint(d * 512.0), 0, 255).astype(np.uint8)

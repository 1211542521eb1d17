"""The COLMAP engine: a reconstruction stage that runs COLMAP's mappers on unit rays.

`run(options, camera, workspace, tracks=... | images=..., mask=None, progress=None, image_camera=None,
rigs=None, image_frame=None) -> omnisfm.sfm.incremental.ReconstructResult`, so that the pipeline chains the project's refinement
(omnisfm.sfm.refine, the true sphere model) after it exactly as after the native mapper.

1. The bridge: every observation is lifted to its unit ray by the sphere model and stored in the
   workspace's COLMAP database (omnisfm.sfm.colmap_db) as the pixel of a virtual
   equirectangular camera (omnisfm.geometry.equirect) whose poles lie where the camera sees
   least. The original pixels stay in the sidecar.
2. Keypoints: with tracks, one keypoint per observation; with images, SIFT inside the scene mask
   of the original omnidirectional image: COLMAP's (pycolmap.FeatureExtractor, the default) or OpenCV's
   (Extractor.OPENCV: omnisfm.sfm.features.detect_features), descriptors in COLMAP's RootSIFT
   uint8 form.
3. Matches: with tracks, the pairs sharing enough tracks; with images, COLMAP's matcher on the stored
   descriptors (exhaustive for small sets; above, the sequential pairs together with those of an
   image retrieval, omnisfm.sfm.retrieval, or the retrieval's alone for an unordered set: COLMAP's
   loop detection and vocabulary-tree matcher need a vocabulary file that COLMAP downloads at run
   time, so they are not used), its own geometric verification skipped.
4. Geometric verification: COLMAP's own on the virtual camera (Verification.COLMAP, the
   default), its pixel threshold the angle of 3 sigma; or the project's relative pose on the rays
   (Verification.RAYS: omnisfm.geometry.relative_pose, RANSAC with an angular inlier test,
   weighted by the pixel noise), written as CALIBRATED two-view geometries of the virtual
   cameras. (scripts/bench_engines.py --verification-check compares the two: RAYS accepts fewer
   outlier matches, COLMAP is an order of magnitude faster; the mapper filters what is left.)
5. Mapping: COLMAP's incremental, global (GLOMAP) or hierarchical mapper with the camera fixed
   (the equirectangular camera has no free parameter, and focal / extra refinement is off). The
   largest model becomes the project's Reconstruction: cam_from_world = R_eq_from_cam^T
   eq_from_world, points and their tracks, observations in the ORIGINAL pixels, one sphere
   camera. With tracks, a point takes the id of the input track most of its observations belong
   to and keeps only that track's observations (COLMAP may merge tracks through an accepted
   outlier match). After the global mapper, whose rotation averaging trusts the pairs' relative
   rotations, an image whose pose explains fewer than half of its 2D-3D correspondences through
   the verified matches is re-posed by the absolute pose on rays when that explains at least
   twice as many (ColmapOptions.relocalise; `_relocalise`): a repetitive pattern, e.g. a
   checkerboard seen in every image, gives pairs whose inliers all lie on it and agree on one
   wrong relative rotation, which then outvote the right ones.
   Above 1000 images the incremental mapper is COLMAP's pipeline driven from Python
   (`_incremental_mapping`), the same steps, so that its global bundle adjustments keep the
   direct sparse Schur solver up to ColmapOptions.ba_direct_max_images images (COLMAP's own
   pipeline switches to iterative Schur at 1000 and does not expose the threshold).

6. Several cameras and rigs: one virtual camera per sphere camera, each with its own pole
   rotation; the project's rigs become COLMAP rigs (the reference sensor the rig's reference
   camera's virtual camera, sensor_from_rig the pole rotations composed with cam_from_rig:
   _RigLayout) and the images of one instant COLMAP frames, as COLMAP's rig support and its
   panorama pipeline (pycolmap/panorama.py) set them up. A known cam_from_rig is held by the
   mapper; when one is to be estimated (rig file `refine: true`), COLMAP's own workflow for
   unknown rig poses is followed: a first run with every camera in a rig of its own, cam_from_rig
   the mean over the frames of that model, then the run with the rigs and sensor_from_rig refined
   (the incremental mapper holds the rigs whose every cam_from_rig is known, constant_rigs; the
   global mapper's options refine every rig's; a known camera in a rig with an estimated one is
   refined too). The Reconstruction then holds the rigs and frames as the
   native mapper writes them (omnisfm.io.reconstruction).

Resumable: every step reads the database first and does only what is missing (keypoints of images
not yet written, pairs not yet matched or verified); the mapped model is kept in
`<workspace>/sparse_<mapper>` and reused by a second run with the same mapper on the same
database contents (images and verified pairs).
"""
from __future__ import annotations

import enum
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from calib.camera.rays import lift_pixels, ray_covariances
from calib.camera.sphere import SphereCamera
from calib.errors import InputError
from calib.io.atomic import atomic_write_text
from omnisfm.geometry.equirect import EquirectMap, equirect_for_camera
from omnisfm.bundle.rig import mean_cam_from_rig
from omnisfm.geometry.relative_pose import RelativePoseOptions, estimate_relative_pose
from omnisfm.io.reconstruction import Frame, ImagePose, Reconstruction, Rig, RigCamera
from omnisfm.sfm import colmap_db as DB
from omnisfm.sfm.features import FeatureOptions, detect_features
from omnisfm.sfm.incremental import ReconstructResult
from omnisfm.sfm.retrieval import RetrievalOptions, retrieval_pairs
from omnisfm.sfm.refine import angular_rms_deg
from omnisfm.sfm.tracks import Tracks

__all__ = ["Mapper", "Matcher", "Extractor", "Verification", "ColmapOptions", "run"]

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]


class Mapper(enum.Enum):
    INCREMENTAL = "incremental"
    GLOBAL = "global"
    HIERARCHICAL = "hierarchical"


class Extractor(enum.Enum):
    """SIFT in the original images: COLMAP's (pycolmap.FeatureExtractor, on the CPU; the default: more points
    and observations on the real sets, scripts/real_engines.py) or OpenCV's
    (omnisfm.sfm.features.detect_features, as the native engine)."""
    OPENCV = "opencv"
    COLMAP = "colmap"


class Verification(enum.Enum):
    """Geometric verification of the matches: the project's relative pose on the rays (RAYS), or
    COLMAP's own on the virtual equirectangular camera (COLMAP, faster; threshold in its pixels)."""
    RAYS = "rays"
    COLMAP = "colmap"


class Matcher(enum.Enum):
    """Which image pairs are matched: all (EXHAUSTIVE), each image with the next
    `sequential_overlap` ones (SEQUENTIAL), each image with its `retrieval.neighbours` most
    similar ones by a bag of visual words (RETRIEVAL, omnisfm.sfm.retrieval: for unordered sets),
    or AUTO: with images, exhaustive up to `exhaustive_max_images` images and above sequential
    together with retrieval (which finds the loop closures of a video, the part COLMAP's loop
    detection would); with tracks, every pair that shares at least `min_matches` tracks (the
    tracks already say which images see the same points, loop closures included)."""
    AUTO = "auto"
    EXHAUSTIVE = "exhaustive"
    SEQUENTIAL = "sequential"
    RETRIEVAL = "retrieval"


@dataclass(frozen=True, kw_only=True)
class ColmapOptions:
    mapper: Mapper = Mapper.INCREMENTAL
    matcher: Matcher = Matcher.AUTO
    verification: Verification = Verification.COLMAP
    extractor: Extractor = Extractor.COLMAP
    exhaustive_max_images: int = 30  # AUTO: exhaustive up to this many images, else sequential
    sequential_overlap: int = 10
    retrieval: RetrievalOptions = RetrievalOptions()
    features: FeatureOptions = FeatureOptions()
    sigma_px: float = 1.0  # pixel noise; the verification threshold is 3 sigma on the sphere
    max_angular_error_deg: float | None = None  # verification threshold (None: from sigma_px)
    min_matches: int = 15  # verified matches a pair needs
    max_reprojection_px: float = 4.0  # COLMAP's filter threshold, in virtual equirectangular pixels
    init_min_tri_angle_deg: float = 8.0  # COLMAP's initial pair (its default 16 suits perspective sets)
    relocalise: bool = True  # global mapper: re-pose images that disagree with their matches (module docstring, 5)
    # incremental mapper: its global bundle adjustments use the direct sparse Schur solver up to this
    # many registered images (COLMAP's pipeline switches to iterative Schur above 1000; _incremental_mapping)
    ba_direct_max_images: int = 5000
    num_threads: int = 2
    seed: int = 0

    def __post_init__(self):
        if self.sequential_overlap < 1 or self.min_matches < 5 or self.sigma_px <= 0:
            raise InputError("sequential_overlap >= 1, min_matches >= 5 and sigma_px > 0 are required")


def _sigma_rad(camera: SphereCamera, sigma_px: float) -> float:
    return (1.0 + camera.xi) * sigma_px / (0.5 * (camera.fx + camera.fy))


def _threshold_deg(cameras: dict[int, SphereCamera], options: ColmapOptions) -> float:
    """The verification's angular threshold: given, or 3 sigma (the largest over the cameras)."""
    if options.max_angular_error_deg is not None:
        return float(options.max_angular_error_deg)
    return float(np.degrees(3 * max(_sigma_rad(c, options.sigma_px) for c in cameras.values())))


# -- 1-2: images and keypoints ---------------------------------------------------------------

def _keypoints_from_tracks(cameras, image_camera, tracks: Tracks,
                           masks) -> dict[str, tuple[DB.ImageKeypoints, np.ndarray, None]]:
    out = {}
    for name in tracks.image_names():
        sel = np.flatnonzero(tracks.image == name)
        c = image_camera[name]
        rays, ok = lift_pixels(cameras[c], tracks.pixels[sel], masks.get(c))
        sel = sel[ok]
        cols = (tracks.colors[sel] if tracks.colors is not None else np.full((len(sel), 3), 160)).astype(np.uint8)
        out[name] = (DB.ImageKeypoints(tracks.pixels[sel], cols, tracks.track[sel].astype(int)), rays[ok], None)
    return out


def _keypoints_from_image(camera, image, mask, options: FeatureOptions, extractor: Extractor):
    if extractor is Extractor.COLMAP:
        return _colmap_sift(camera, image, mask, options)
    f = detect_features(image, mask, options)
    rays, ok = lift_pixels(camera, f.pixels, mask)
    kp = DB.ImageKeypoints(f.pixels[ok], f.colors[ok], np.full(int(ok.sum()), -1, dtype=int))
    return kp, rays[ok], DB.rootsift_uint8(f.descriptors[ok])


def _colmap_sift(camera, image, mask, options: FeatureOptions):
    """COLMAP's SIFT (pycolmap.FeatureExtractor, CPU) of the grey image, keypoints inside the mask; COLMAP's
    pixel origin is the corner of the top-left pixel, the project's its centre (-0.5)."""
    import cv2
    import pycolmap

    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    fo = pycolmap.FeatureExtractionOptions()
    fo.sift.max_num_features = options.max_features
    fo.num_threads = 1
    kps, desc = pycolmap.FeatureExtractor.create(fo, pycolmap.Device.cpu).extract_from_uint8_array(
        np.ascontiguousarray(grey, dtype=np.uint8))
    px = np.asarray(pycolmap.keypoints_to_matrix(kps), float).reshape(-1, 4)[:, :2] - 0.5
    rays, ok = lift_pixels(camera, px, mask)
    iu = np.clip(np.rint(px[ok, 0]).astype(int), 0, grey.shape[1] - 1)
    iv = np.clip(np.rint(px[ok, 1]).astype(int), 0, grey.shape[0] - 1)
    col = np.repeat(grey[iv, iu][:, None], 3, axis=1) if image.ndim == 2 else image[iv, iu][:, ::-1]
    d = np.asarray(desc.data, dtype=np.uint8).reshape(-1, 128)[ok]  # COLMAP's own RootSIFT uint8
    return DB.ImageKeypoints(px[ok], col.astype(np.uint8), np.full(int(ok.sum()), -1, dtype=int)), rays[ok], d


def _covisible_pairs(names: list[str], tracks: Tracks, min_shared: int) -> list[tuple[str, str]]:
    """Image pairs sharing at least min_shared tracks (sparse image x track incidence, A A^T)."""
    from scipy import sparse

    index = {n: i for i, n in enumerate(names)}
    _, tcol = np.unique(tracks.track, return_inverse=True)
    rows = np.array([index[str(n)] for n in tracks.image])
    A = sparse.csr_matrix((np.ones(len(rows)), (rows, tcol)), shape=(len(names), int(tcol.max()) + 1))
    C = sparse.triu(A @ A.T, k=1).tocoo()
    keep = C.data >= min_shared
    return sorted((names[i], names[j]) for i, j in zip(C.row[keep], C.col[keep]))


def _pairs(names: list[str], matcher: Matcher, options: ColmapOptions) -> list[tuple[str, str]]:
    if matcher is Matcher.EXHAUSTIVE:
        return [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]
    w = options.sequential_overlap
    return [(names[i], names[j]) for i in range(len(names)) for j in range(i + 1, min(len(names), i + 1 + w))]


def _matcher(options: ColmapOptions, n_images: int) -> Matcher:
    """The matcher for images (AUTO above exhaustive_max_images stays AUTO: sequential and retrieval)."""
    if options.matcher is not Matcher.AUTO:
        return options.matcher
    return Matcher.EXHAUSTIVE if n_images <= options.exhaustive_max_images else Matcher.AUTO


# -- the stage ---------------------------------------------------------------------------------

def run(options: ColmapOptions, camera: SphereCamera | dict[int, SphereCamera], workspace, *,
        tracks: Tracks | None = None, images: dict[str, np.ndarray] | None = None,
        mask: np.ndarray | dict[int, np.ndarray] | None = None, progress: Progress | None = None,
        image_camera: dict[str, int] | None = None, rigs: dict[int, Rig] | None = None,
        image_frame: dict[str, str] | None = None) -> ReconstructResult:
    """Features -> database -> matches -> verification on rays -> COLMAP mapper -> Reconstruction
    (see the module docstring). progress(stage, done, total) with stage "features", "matching",
    "verification", "mapping".

    camera: one SphereCamera for every image, or {camera id: SphereCamera} with image_camera
    {image: camera id}; mask: one (H, W) bool for every camera or {camera id: mask}. rigs {rig id:
    omnisfm.io.reconstruction.Rig} over those camera ids and image_frame {image: frame id}: the
    images of one frame are one COLMAP frame of the rig (module docstring, 6)."""
    import pycolmap

    if (tracks is None) == (images is None):
        raise InputError("give exactly one of tracks and images")
    ws = Path(workspace)
    ws.mkdir(parents=True, exist_ok=True)
    db_path, side_path = ws / DB.DB_NAME, ws / DB.SIDECAR_NAME
    timings: dict[str, float] = {}
    cameras = dict(camera) if isinstance(camera, dict) else {0: camera}
    cam_ids = sorted(cameras)
    names = tracks.image_names() if tracks is not None else list(images)
    if image_camera is None:
        if len(cameras) != 1:
            raise InputError("several cameras need image_camera (image -> camera id)")
        image_camera = {n: cam_ids[0] for n in names}
    unknown = [n for n in names if image_camera.get(n) not in cameras]
    if unknown:
        raise InputError(f"image {unknown[0]} has no camera among {cam_ids}")
    masks = dict(mask) if isinstance(mask, dict) else {c: mask for c in cam_ids}
    eqs, pole_share = {}, {}
    for c in cam_ids:
        eqs[c], pole_share[c] = equirect_for_camera(cameras[c], masks.get(c))
    layout = _RigLayout(rigs, cameras, image_camera, image_frame, names) if rigs else None
    if len(names) < 2:
        return ReconstructResult(False, f"need at least two images, got {len(names)}", None)
    matcher = _matcher(options, len(names)) if (images is not None or options.matcher is not Matcher.AUTO) \
        else Matcher.AUTO

    # 1-2. keypoints (only the images the database does not hold yet)
    t0 = time.perf_counter()
    sidecar = DB.read_sidecar(side_path)
    rays: dict[str, np.ndarray] = {}
    with DB.open_database(db_path) as db:
        cams = sorted(db.read_all_cameras(), key=lambda cc: cc.camera_id)
        if cams:
            want = [("EQUIRECTANGULAR", eqs[c].width, eqs[c].height) for c in cam_ids]
            have = [(cc.model.name, cc.width, cc.height) for cc in cams]
            if have != want:
                got = ", ".join(f"{m} {w} x {h}" for m, w, h in have)
                raise InputError(f"{db_path} was made for other cameras ({got}); use another workspace")
            colmap_cam = {c: cc.camera_id for c, cc in zip(cam_ids, cams)}
        else:
            colmap_cam = {c: DB.write_camera(db, eqs[c]) for c in cam_ids}
        present = {im.name: im.image_id for im in db.read_all_images()}
        from_tracks = _keypoints_from_tracks(cameras, image_camera, tracks, masks) if tracks is not None else None
        for k, name in enumerate(names):
            c = image_camera[name]
            if name in present and name in sidecar:
                kp = sidecar[name]
                r, ok = lift_pixels(cameras[c], kp.pixels, None)
                rays[name] = r
            else:
                if name in present:
                    raise InputError(f"{db_path} holds image {name} but {side_path} does not; use a fresh workspace")
                kp, r, desc = (from_tracks[name] if from_tracks is not None
                               else _keypoints_from_image(cameras[c], images[name], masks.get(c), options.features,
                                                          options.extractor))
                present[name] = DB.write_image(db, name, colmap_cam[c],
                                               eqs[c].pixels_from_rays(r) if len(r) else np.zeros((0, 2)), desc)
                sidecar[name] = kp
                rays[name] = r
            if progress:
                progress("features", k + 1, len(names))
    DB.write_sidecar(side_path, sidecar)
    timings["features_s"] = time.perf_counter() - t0
    ids = {n: present[n] for n in names}

    # 3. matches
    t0 = time.perf_counter()
    if tracks is not None:
        pairs = (_covisible_pairs(names, tracks, options.min_matches) if matcher in (Matcher.AUTO, Matcher.RETRIEVAL)
                 else _pairs(names, matcher, options))
        _matches_from_tracks(db_path, names, ids, sidecar, pairs, options, progress)
    else:
        _colmap_match(db_path, matcher, options, names, ids, ws)
    timings["matching_s"] = time.perf_counter() - t0

    # 4. verification on rays
    t0 = time.perf_counter()
    if options.verification is Verification.COLMAP:
        n_verified = _verify_colmap(db_path, ws, cameras, eqs, options)
    else:
        n_verified = _verify(db_path, cameras, eqs, image_camera, names, ids, rays, options, progress)
    timings["verification_s"] = time.perf_counter() - t0
    if n_verified == 0:
        return ReconstructResult(False, "no image pair has enough verified matches", None)

    # 5. mapping (6. with rigs: COLMAP's rigs and frames; unknown cam_from_rig from a first run without them)
    t0 = time.perf_counter()
    model_dir = ws / f"sparse_{options.mapper.value}"
    inputs = f"{len(names)} images, {n_verified} pairs"
    convert = dict(cameras=cameras, eqs=eqs, sidecar=sidecar, colmap_cam=colmap_cam)
    if layout is not None:
        cam_from_rig = layout.given
        if layout.unknown:
            layout.write(db_path, colmap_cam, eqs, ids, None)
            first = _map(db_path, ws, ws / f"sparse_{options.mapper.value}_without_rigs", options, len(names),
                         progress, inputs + "; without rigs")
            if first is None:
                return ReconstructResult(False, f"COLMAP's {options.mapper.value} mapper reconstructed nothing "
                                                "(first run, without rigs)", None)
            estimated, why = layout.estimate(_convert(first, **convert)[0])
            if why:
                return ReconstructResult(False, why, None)
            cam_from_rig = {**cam_from_rig, **estimated}
        desc, constant = layout.write(db_path, colmap_cam, eqs, ids, cam_from_rig)
        model = _map(db_path, ws, model_dir, options, len(names), progress, f"{inputs}; rigs {desc}",
                     refine_rigs=bool(layout.unknown), constant_rigs=constant)
    else:
        model = _map(db_path, ws, model_dir, options, len(names), progress, inputs)
    timings["mapping_s"] = time.perf_counter() - t0
    if model is None:
        return ReconstructResult(False, f"COLMAP's {options.mapper.value} mapper reconstructed nothing", None)
    recon, obs_kp = _convert(model, **convert)
    relocalised = {}
    if options.mapper is Mapper.GLOBAL and options.relocalise:
        t0 = time.perf_counter()
        recon, relocalised = _relocalise(recon, obs_kp, db_path, ids, rays, eqs, sidecar, layout, options)
        timings["relocalise_s"] = time.perf_counter() - t0
    if layout is not None:
        recon = layout.attach(recon, model, colmap_cam, eqs)
    if tracks is not None and tracks.plane.any():
        label = {int(t): str(pl) for t, pl in zip(tracks.track, tracks.plane) if pl}
        recon.plane[:] = [label.get(int(t), "") for t in recon.track_ids]
    order = list(recon.images)
    unregistered = {n: f"not registered by COLMAP's {options.mapper.value} mapper" for n in names if n not in recon.images}
    eq_summary = {int(c): {"width": eqs[c].width, "height": eqs[c].height,
                           "pole_axis": int(np.argmax(np.abs(eqs[c].R_eq_from_cam[1]))),
                           "near_pole_share": [float(v) for v in pole_share[c]]} for c in cam_ids}
    recon.summary.update({"engine": f"colmap-{options.mapper.value}", "matcher": matcher.value,
                          "equirect": eq_summary[cam_ids[0]] if len(cam_ids) == 1 else eq_summary,
                          "verified_pairs": int(n_verified), "timings": timings, "relocalised": relocalised,
                          "registration_order": order, "unregistered": unregistered})
    msg = (f"COLMAP {options.mapper.value}: registered {len(order)} of {len(names)} images, "
           f"{len(recon.track_ids)} points" + (f", {len(recon.frames)} frames" if recon.frames else ""))
    return ReconstructResult(True, msg, recon, order, unregistered)


class _RigLayout:
    """The project's rigs and frames as COLMAP's (module docstring, 6).

    COLMAP's rig frame is its reference sensor's: the virtual camera of the reference camera r.
    With x_eq_c = R_eq_c x_c (omnisfm.geometry.equirect) and the project's rig frame the real
    reference camera's, the virtual camera c's sensor_from_rig is

        R = R_eq_c R_cam_from_rig R_eq_r^T,    t = R_eq_c t_cam_from_rig

    and back, cam_from_rig = (R_eq_c^T R R_eq_r, R_eq_c^T t), rig_from_world = R_eq_r^T
    (COLMAP's rig_from_world)."""

    def __init__(self, rigs: dict[int, Rig], cameras, image_camera, image_frame, names):
        self.rigs = rigs
        self.rig_of: dict[int, int] = {}
        for rid, rig in rigs.items():
            for c in rig.cameras:
                if c not in cameras:
                    raise InputError(f"rig {rid}: camera {c} is not one of the cameras {sorted(cameras)}")
                if c in self.rig_of:
                    raise InputError(f"camera {c} is in two rigs")
                self.rig_of[c] = rid
        # cam_from_rig known (from the rig file) and to be estimated, per non-reference camera
        self.given = {c: (rc.R_cam_from_rig, rc.t_cam_from_rig) for rid, rig in rigs.items()
                      for c, rc in rig.cameras.items() if c != rig.ref_camera and not rc.refine}
        self.unknown = [c for rid, rig in rigs.items() for c, rc in rig.cameras.items()
                        if c != rig.ref_camera and rc.refine]
        self.frames: dict[str, dict[int, str]] = {}  # frame id -> camera -> image
        self.frame_rig: dict[str, int] = {}
        self.image_frame: dict[str, str] = {}
        for n in names:
            c = image_camera[n]
            f = (image_frame or {}).get(n)
            if f is None or c not in self.rig_of:
                continue
            f = str(f)
            members = self.frames.setdefault(f, {})
            if c in members or self.frame_rig.setdefault(f, self.rig_of[c]) != self.rig_of[c]:
                raise InputError(f"frame {f}: its images must be of distinct cameras of one rig")
            members[c] = n
            self.image_frame[n] = f
        self.image_camera = image_camera
        self.names = names

    def write(self, db_path, colmap_cam, eqs, ids, cam_from_rig) -> tuple[str, set[int]]:
        """COLMAP's rigs and frames into the database: with cam_from_rig {camera: (R, t)} (every
        non-reference rig camera) the project's rigs, with None every camera in a rig of its own
        and every image in a frame of its own. Returns a description of the layout and the COLMAP
        ids of the project's rigs whose every cam_from_rig is known."""
        cam_ids = sorted(colmap_cam)
        rigs, index, known = [], {}, []
        if cam_from_rig is not None:
            for rid, rig in self.rigs.items():
                if not any(c in self.unknown for c in rig.cameras):
                    known.append(len(rigs))
                ref = rig.ref_camera
                R_ref = eqs[ref].R_eq_from_cam
                others = []
                for c in rig.cameras:
                    if c != ref:
                        R, t = cam_from_rig[c]
                        R_c = eqs[c].R_eq_from_cam
                        others.append((colmap_cam[c], (R_c @ R @ R_ref.T, R_c @ np.asarray(t, float))))
                index.update({c: len(rigs) for c in rig.cameras})
                rigs.append((colmap_cam[ref], others))
        for c in cam_ids:
            if c not in index:
                index[c] = len(rigs)
                rigs.append((colmap_cam[c], []))
        frames, done = [], set()
        if cam_from_rig is not None:
            for f, members in self.frames.items():
                frames.append((index[next(iter(members))], [(colmap_cam[c], ids[n]) for c, n in members.items()]))
                done.update(members.values())
        for n in self.names:
            if n not in done:
                c = self.image_camera[n]
                frames.append((index[c], [(colmap_cam[c], ids[n])]))
        with DB.open_database(db_path) as db:
            rig_ids, _ = DB.write_rigs(db, rigs, frames)
        if cam_from_rig is None:
            return "none", set()
        return ("; ".join(f"{c}: " + " ".join(f"{v:.9g}" for v in np.r_[np.ravel(R), t])
                          for c, (R, t) in sorted(cam_from_rig.items())) + f"; {len(self.frames)} frames",
                {int(rig_ids[k]) for k in known})

    def estimate(self, recon: Reconstruction) -> tuple[dict, str]:
        """cam_from_rig of the cameras to be estimated from a reconstruction without rigs: over the
        frames where the camera's and the reference camera's images are registered, the rotation
        nearest to the mean of cam_from_world o (ref_from_world)^-1 and the mean translation.
        Returns ({camera: (R, t)}, '') or ({}, why not)."""
        out = {}
        for c in self.unknown:
            ref = self.rigs[self.rig_of[c]].ref_camera
            pairs = []
            for members in self.frames.values():
                a, b = recon.images.get(members.get(c, "")), recon.images.get(members.get(ref, ""))
                if a is not None and b is not None:
                    pairs.append(((a.R_cam_from_world, a.t_cam_from_world), (b.R_cam_from_world, b.t_cam_from_world)))
            if not pairs:
                return {}, (f"camera {c}: no frame with its image and the reference camera {ref}'s registered "
                            "(needed to estimate its cam_from_rig)")
            out[c] = mean_cam_from_rig(pairs)
        return out, ""

    def attach(self, recon: Reconstruction, model, colmap_cam, eqs) -> Reconstruction:
        """The rigs (cam_from_rig as COLMAP left it) and the frames with a registered image into the
        project's reconstruction (class docstring)."""
        import pycolmap

        by_name = {im.name: im for im in model.images.values()}
        out_rigs = {}
        for rid, rig in self.rigs.items():
            ref = rig.ref_camera
            R_ref = eqs[ref].R_eq_from_cam
            cams = {}
            for c, rc in rig.cameras.items():
                if c == ref:
                    cams[c] = RigCamera(np.eye(3), np.zeros(3), False)
                    continue
                some = [by_name[n] for f, m in self.frames.items() for cc, n in m.items()
                        if cc == c and n in recon.images]
                if not some:
                    cams[c] = rc
                    continue
                crig = model.rigs[model.frames[some[0].frame_id].rig_id]
                S = crig.sensor_from_rig(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, colmap_cam[c]))
                R_c = eqs[c].R_eq_from_cam
                cams[c] = RigCamera(R_c.T @ np.asarray(S.rotation.matrix()) @ R_ref,
                                    R_c.T @ np.asarray(S.translation), rc.refine)
            out_rigs[rid] = Rig(ref, cams)
        frames, images = {}, dict(recon.images)
        for f, members in self.frames.items():
            reg = {c: n for c, n in members.items() if n in recon.images}
            if not reg:
                continue
            rid = self.frame_rig[f]
            fr = model.frames[by_name[next(iter(reg.values()))].frame_id]
            pose = fr.rig_from_world
            R_ref = eqs[self.rigs[rid].ref_camera].R_eq_from_cam
            frames[f] = Frame(rid, R_ref.T @ np.asarray(pose.rotation.matrix()), R_ref.T @ np.asarray(pose.translation),
                              reg)
            for n in reg.values():
                images[n] = replace(images[n], frame=f)
        return self.metric(replace(recon, images=images, rigs=out_rigs, frames=frames))

    def metric(self, recon: Reconstruction) -> Reconstruction:
        """The reconstruction scaled so that the known cam_from_rig keep their given baselines (the
        mean ratio over the known cameras with a baseline): COLMAP's mapper normalises the scale
        of its model, known rigs included, when some rig is refined."""
        ratios = [np.linalg.norm(t) / np.linalg.norm(recon.rigs[self.rig_of[c]].cameras[c].t_cam_from_rig)
                  for c, (_, t) in self.given.items()
                  if np.linalg.norm(t) > 0 and np.linalg.norm(recon.rigs[self.rig_of[c]].cameras[c].t_cam_from_rig) > 0]
        if not ratios or abs(np.mean(ratios) - 1.0) < 1e-12:
            return recon
        k = float(np.mean(ratios))
        images = {n: replace(im, t_cam_from_world=k * im.t_cam_from_world) for n, im in recon.images.items()}
        frames = {f: replace(fr, t_rig_from_world=k * fr.t_rig_from_world) for f, fr in recon.frames.items()}
        rigs = {rid: Rig(rig.ref_camera, {c: replace(rc, t_cam_from_rig=k * rc.t_cam_from_rig)
                                          for c, rc in rig.cameras.items()}) for rid, rig in recon.rigs.items()}
        return replace(recon, images=images, frames=frames, rigs=rigs, points_in_world=k * recon.points_in_world)


def _matches_from_tracks(db_path, names, ids, sidecar, pairs, options: ColmapOptions, progress) -> None:
    """Raw matches of each pair: the keypoints of the same input track."""
    with DB.open_database(db_path) as db:
        for k, (a, b) in enumerate(pairs):
            ia, ib = ids[a], ids[b]
            if not db.exists_matches(ia, ib):
                _, ka, kb = np.intersect1d(sidecar[a].track, sidecar[b].track, assume_unique=True, return_indices=True)
                if len(ka) >= options.min_matches:
                    m = np.column_stack([ka, kb]) if ia < ib else np.column_stack([kb, ka])
                    db.write_matches(min(ia, ib), max(ia, ib), m.astype(np.uint32))
            if progress and (k % 100 == 0 or k + 1 == len(pairs)):
                progress("matching", k + 1, len(pairs))


def _colmap_match(db_path, matcher: Matcher, options: ColmapOptions, names: list[str], ids: dict[str, int],
                  ws: Path) -> None:
    """COLMAP's matcher on the stored descriptors, its own verification skipped (done on rays).
    RETRIEVAL and AUTO (above exhaustive_max_images): the pairs of omnisfm.sfm.retrieval (with AUTO
    also the sequential ones) matched by COLMAP's matcher from a pair list (`<workspace>/pairs.txt`)."""
    import pycolmap

    mopts = pycolmap.FeatureMatchingOptions()
    mopts.num_threads = options.num_threads
    mopts.skip_geometric_verification = True
    mopts.sift.max_ratio = options.features.ratio
    mopts.sift.cross_check = options.features.mutual
    if matcher is Matcher.EXHAUSTIVE:
        pycolmap.match_exhaustive(str(db_path), matching_options=mopts, device=pycolmap.Device.cpu)
    elif matcher in (Matcher.RETRIEVAL, Matcher.AUTO):
        with DB.open_database(db_path) as db:
            desc = [np.asarray(db.read_descriptors(ids[n]).data) if db.exists_descriptors(ids[n]) else np.zeros((0, 128))
                    for n in names]
        pairs = {(names[i], names[j]) for i, j in retrieval_pairs(desc, options.retrieval)}
        if matcher is Matcher.AUTO:
            pairs |= set(_pairs(names, Matcher.SEQUENTIAL, options))
        log.info("retrieval: %d image pairs to match", len(pairs))
        pair_file = ws / "pairs.txt"
        atomic_write_text(pair_file, "".join(f"{a} {b}\n" for a, b in sorted(pairs)))
        popts = pycolmap.ImportedPairingOptions()
        popts.match_list_path = str(pair_file)
        pycolmap.match_image_pairs(str(db_path), matching_options=mopts, pairing_options=popts,
                                   device=pycolmap.Device.cpu)
    else:
        popts = pycolmap.SequentialPairingOptions()
        popts.overlap = options.sequential_overlap
        popts.quadratic_overlap = False
        popts.loop_detection = False  # needs a vocabulary tree file: not available offline
        popts.num_threads = options.num_threads
        pycolmap.match_sequential(str(db_path), matching_options=mopts, pairing_options=popts,
                                  device=pycolmap.Device.cpu)


def _verify(db_path, cameras, eqs: dict[int, EquirectMap], image_camera, names, ids, rays, options: ColmapOptions,
            progress) -> int:
    """The project's relative pose on rays for every matched pair without a two-view geometry."""
    by_id = {ids[n]: n for n in names}
    thr = _threshold_deg(cameras, options)
    rng = np.random.default_rng(options.seed)
    rel_opts = RelativePoseOptions(max_angular_error_deg=thr, ransac=replace(RelativePoseOptions().ransac, seed=rng),
                                   min_inliers=options.min_matches)
    covs = {n: ray_covariances(cameras[image_camera[n]], r, options.sigma_px) for n, r in rays.items()}
    import pycolmap

    with DB.open_database(db_path) as db:
        pair_ids, mats = db.read_all_matches()
        done_ids, _ = db.read_two_view_geometry_num_inliers()
        done = set(int(p) for p in done_ids)
        n_ok = sum(1 for p, n in zip(*db.read_two_view_geometry_num_inliers()) if n > 0)
        todo = [(p, m) for p, m in zip(pair_ids, mats) if int(p) not in done]
        for k, (p, m) in enumerate(todo):
            i1, i2 = pycolmap.pair_id_to_image_pair(p)
            a, b = by_id.get(i1), by_id.get(i2)
            m = np.asarray(m, dtype=int).reshape(-1, 2)
            if a is None or b is None:
                continue
            ok = False
            if len(m) >= options.min_matches:
                rel = estimate_relative_pose(rays[a][m[:, 0]], rays[b][m[:, 1]], rel_opts,
                                             covariances=(covs[a][m[:, 0]], covs[b][m[:, 1]]))
                if rel.success and rel.n_inliers >= options.min_matches:
                    # virtual cameras: R' = R_eq2 R R_eq1^T, t' = R_eq2 t
                    Ra, Rb = eqs[image_camera[a]].R_eq_from_cam, eqs[image_camera[b]].R_eq_from_cam
                    DB.write_two_view(db, i1, i2, m[rel.inlier_mask], Rb @ rel.R_cam2_from_cam1 @ Ra.T,
                                      Rb @ rel.t_cam2_from_cam1)
                    ok = True
            if not ok:
                db.write_two_view_geometry(i1, i2, pycolmap.TwoViewGeometry())  # UNDEFINED: tried, failed
            n_ok += ok
            if progress and (k % 50 == 0 or k + 1 == len(todo)):
                progress("verification", k + 1, len(todo))
    return n_ok


def _verify_colmap(db_path, ws: Path, cameras, eqs: dict[int, EquirectMap], options: ColmapOptions) -> int:
    """COLMAP's verification (calibrated, on the virtual cameras) of the matched pairs without a
    two-view geometry; the angular threshold becomes equirectangular pixels (COLMAP takes one
    threshold: with several cameras, the mean of theirs)."""
    import pycolmap

    with DB.open_database(db_path) as db:
        names = {im.image_id: im.name for im in db.read_all_images()}
        pair_ids, _ = db.read_num_matches()
        done = set(int(p) for p in db.read_two_view_geometry_num_inliers()[0])
    todo = [pycolmap.pair_id_to_image_pair(p) for p in pair_ids if int(p) not in done]
    if todo:
        pairs = ws / "pairs_to_verify.txt"
        pairs.write_text("".join(f"{names[a]} {names[b]}\n" for a, b in todo))
        thr = np.radians(_threshold_deg(cameras, options))
        vo = pycolmap.TwoViewGeometryOptions()
        vo.ransac.max_error = float(np.mean([thr / e.radians_per_pixel() for e in eqs.values()]))
        vo.ransac.random_seed = options.seed
        vo.min_num_inliers = options.min_matches
        vo.compute_relative_pose = True
        pycolmap.verify_matches(str(db_path), str(pairs), vo)
    with DB.open_database(db_path) as db:
        return sum(1 for n in db.read_two_view_geometry_num_inliers()[1] if n > 0)


def _map(db_path, ws: Path, model_dir: Path, options: ColmapOptions, n_images: int, progress, inputs: str,
         refine_rigs: bool = False, constant_rigs: set[int] = frozenset()):
    """The chosen COLMAP mapper with the cameras fixed; the largest model (pycolmap.Reconstruction),
    read back from model_dir when a previous run wrote it from the same database contents
    (`inputs`, kept in model_dir/inputs.txt). The rigs' sensor_from_rig are refined with
    refine_rigs, else held (incremental: Mapper.ba_refine_sensor_from_rig, and with it the
    constant_rigs (COLMAP rig ids) held; global: the refine_sensor_from_rig of rotation averaging,
    global positioning and bundle adjustment, for every rig)."""
    import pycolmap

    stamp = model_dir / "inputs.txt"
    if (model_dir / "images.bin").exists() and stamp.exists() and stamp.read_text() == inputs:
        log.info("reusing the mapped model in %s", model_dir)
        return pycolmap.Reconstruction(str(model_dir))
    out = ws / f"mapper_{options.mapper.value}"
    out.mkdir(exist_ok=True)
    inc = pycolmap.IncrementalPipelineOptions()
    inc.ba_refine_focal_length = False
    inc.ba_refine_principal_point = False
    inc.ba_refine_extra_params = False
    inc.mapper.abs_pose_refine_focal_length = False
    inc.mapper.abs_pose_refine_extra_params = False
    inc.mapper.filter_max_reproj_error = options.max_reprojection_px
    # "forward motion" (along the virtual camera's e_z) is no degeneracy for rays on the sphere
    inc.mapper.init_max_forward_motion = 1.0
    inc.mapper.init_min_tri_angle = options.init_min_tri_angle_deg
    inc.min_num_matches = options.min_matches
    inc.num_threads = options.num_threads
    inc.random_seed = options.seed
    inc.extract_colors = False
    inc.ba_refine_sensor_from_rig = refine_rigs
    inc.constant_rigs = set(constant_rigs)
    if progress:
        progress("mapping", 0, n_images)
    if options.mapper is Mapper.INCREMENTAL:
        count = [2]

        def next_image():
            count[0] += 1
            if progress:
                progress("mapping", min(count[0], n_images), n_images)

        if n_images > _PIPELINE_DIRECT_MAX_IMAGES and options.ba_direct_max_images > _PIPELINE_DIRECT_MAX_IMAGES:
            models = _incremental_mapping(db_path, inc, options.ba_direct_max_images, next_image)
            for i, m in models.items():  # as pycolmap.incremental_mapping writes them
                (out / str(i)).mkdir(exist_ok=True)
                m.write(str(out / str(i)))
        else:
            models = pycolmap.incremental_mapping(str(db_path), str(ws), str(out), inc,
                                                  next_image_callback=next_image)
    elif options.mapper is Mapper.GLOBAL:
        g = pycolmap.GlobalPipelineOptions()
        g.min_num_matches = options.min_matches
        g.num_threads = options.num_threads
        g.random_seed = options.seed
        g.mapper.bundle_adjustment.refine_focal_length = False
        g.mapper.bundle_adjustment.refine_principal_point = False
        g.mapper.bundle_adjustment.refine_extra_params = False
        g.mapper.bundle_adjustment.ceres.use_gpu = False
        g.mapper.global_positioning.use_gpu = False
        for o in (g.mapper, g.mapper.rotation_averaging, g.mapper.global_positioning, g.mapper.bundle_adjustment):
            o.refine_sensor_from_rig = refine_rigs
        models = pycolmap.global_mapping(str(db_path), str(ws), str(out), g)
    else:
        h = pycolmap.HierarchicalPipelineOptions()
        h.incremental_options = inc
        h.num_threads = options.num_threads
        h.num_workers = 1
        models = pycolmap.hierarchical_mapping(str(db_path), str(ws), str(out), h)
    if progress:
        progress("mapping", n_images, n_images)
    if not models:
        return None
    best = max(models.values(), key=lambda r: r.num_reg_images())
    if len(models) > 1:
        log.info("COLMAP made %d models; keeping the largest (%d images)", len(models), best.num_reg_images())
    model_dir.mkdir(exist_ok=True)
    best.write(str(model_dir))
    stamp.write_text(inputs)
    return best


# COLMAP's own max_num_images_direct_sparse_cpu_solver, which IncrementalPipelineOptions cannot change
_PIPELINE_DIRECT_MAX_IMAGES = 1000


def _incremental_mapping(db_path, inc, max_direct_images: int, next_image) -> dict:
    """COLMAP's incremental pipeline (IncrementalPipeline::Run, ReconstructSubModel and Reconstruct
    of COLMAP 4.2, controllers/incremental_pipeline.cc) driven from Python through
    pycolmap.IncrementalMapper, the same steps in the same order with the same options `inc`, but
    for one thing: its global bundle adjustments solve the reduced camera system with Ceres's
    direct sparse Schur solver (sparse Cholesky) up to `max_direct_images` registered images.
    COLMAP's pipeline builds its global options internally and switches at 1000 images to
    ITERATIVE_SCHUR (conjugate gradients with the Schur-Jacobi preconditioner, Agarwal et al.
    2010), whose iterations grow with the length of a sequence: a loop of thousands of images
    is a poorly conditioned chain. The sensor_from_rig of the database's rigs must be known
    (the engine writes them so, module docstring 6). Returns {index: pycolmap.Reconstruction}
    as pycolmap.incremental_mapping; next_image() is called after each registered image."""
    import pycolmap

    S = pycolmap.IncrementalPipelineStatus
    ba_global = inc.get_global_bundle_adjustment()
    ba_global.ceres.max_num_images_direct_sparse_cpu_solver = max_direct_images
    ba_local, tri = inc.get_local_bundle_adjustment(), inc.get_triangulation()
    manager = pycolmap.ReconstructionManager()
    with pycolmap.Database.open(str(db_path)) as db:
        pipe = pycolmap.IncrementalPipeline(inc, db, manager)
    cache = pipe.database_cache
    if cache.num_images() == 0:
        return {}
    mapper = pycolmap.IncrementalMapper(cache)
    mopts = inc.get_mapper()
    flags = ([True] if inc.structure_less_registration_only
             else [False, True] if inc.structure_less_registration_fallback else [False])

    def refine_globally():
        mapper.iterative_global_refinement(inc.ba_global_max_refinements, inc.ba_global_max_refinement_change,
                                           mopts, ba_global, tri)
        mapper.filter_frames(mopts)

    def register_next(rec) -> int | None:
        for structure_less in flags:
            for trial, image_id in enumerate(mapper.find_next_images(mopts, structure_less=structure_less)):
                if (mapper.register_next_structure_less_image(mopts, image_id) if structure_less
                        else mapper.register_next_image(mopts, image_id)):
                    return image_id
                if trial >= 30 and rec.num_reg_images() < inc.min_model_size:  # COLMAP's kMinNumInitialRegTrials
                    break
        return None

    def sub_model(rec):
        mapper.begin_reconstruction(rec)
        if rec.num_reg_frames() == 0:
            status = pipe.initialize_reconstruction(mapper, mopts, rec)
            if status != S.SUCCESS:
                return status
        ba_frames, ba_points = rec.num_reg_frames(), rec.num_points3D()
        ok = prev_ok = True
        while ok or prev_ok:
            prev_ok = ok
            image_id = register_next(rec)
            ok = image_id is not None
            if ok:
                for data_id in rec.images[image_id].frame.image_ids:
                    mapper.triangulate_image(tri, data_id.id)
                mapper.iterative_local_refinement(inc.ba_local_max_refinements, inc.ba_local_max_refinement_change,
                                                  mopts, ba_local, tri, image_id)
                if pipe.check_run_global_refinement(rec, ba_frames, ba_points):
                    refine_globally()
                    ba_frames, ba_points = rec.num_reg_frames(), rec.num_points3D()
                next_image()
            if mapper.num_shared_reg_images() >= inc.max_model_overlap:
                break
            if not ok and prev_ok:
                refine_globally()
        if rec.num_reg_frames() > 0 and rec.num_reg_frames() != ba_frames and rec.num_points3D() != ba_points:
            refine_globally()
        return S.SUCCESS

    def reconstruct() -> bool:  # True: stop
        for _ in range(inc.init_num_trials):
            idx = manager.add()
            rec = manager.get(idx)
            status = sub_model(rec)
            if status in (S.NO_INITIAL_PAIR, S.BAD_INITIAL_PAIR):
                mapper.end_reconstruction(True)
                manager.delete(idx)
                if status == S.NO_INITIAL_PAIR:
                    return False
                continue
            total = mapper.num_total_reg_images()
            n_reg = rec.num_reg_images()
            if (inc.multiple_models and manager.size() > 1 and n_reg < inc.min_model_size) or n_reg == 0:
                mapper.end_reconstruction(True)
                manager.delete(idx)
            else:
                rec.update_point_3d_errors()
                mapper.end_reconstruction(False)
                pycolmap.align_reconstruction_to_orig_rig_scales(cache.rigs, rec)
            if (not inc.multiple_models or manager.size() >= inc.max_num_models
                    or total >= cache.num_images() - 1):
                return True
        return False

    n = cache.num_images()
    if not reconstruct():
        for _ in range(2):  # COLMAP's two relaxations of the initial pair's constraints
            if mapper.num_total_reg_images() == n:
                break
            mopts.init_min_num_inliers = int(mopts.init_min_num_inliers / 2)
            mapper.reset_initialization_stats()
            if reconstruct() or mapper.num_total_reg_images() == n:
                break
            mopts.init_min_tri_angle /= 2
            mapper.reset_initialization_stats()
            if reconstruct():
                break
    return {i: manager.get(i) for i in range(manager.size())}


def _relocalise(recon: Reconstruction, obs_kp: np.ndarray, db_path, ids: dict[str, int], rays: dict[str, np.ndarray],
                eqs: dict[int, EquirectMap], sidecar: dict[str, DB.ImageKeypoints], layout,
                options: ColmapOptions) -> tuple[Reconstruction, dict]:
    """Re-pose the images whose global-mapper pose disagrees with their verified matches (module
    docstring, 5): per registered image (not in a frame of several images), the 2D-3D
    correspondences (its keypoint, the point of the keypoint it is matched to in another image,
    by the two-view inlier matches; per keypoint the point most of its matches give); when the
    pose explains fewer than half of them within COLMAP's filter angle (max_reprojection_px
    equirectangular pixels), the absolute pose on rays (omnisfm.geometry.absolute_pose) is
    estimated, and it replaces the pose, with its inliers as the image's observations, when it
    has at least min_matches and twice as many inliers (points left with fewer than two
    observations are dropped). Returns the reconstruction and
    {image: [inliers before, after]} of the replaced poses."""
    import pycolmap

    from omnisfm.geometry.absolute_pose import (AbsolutePoseOptions, absolute_angular_errors,
                                                estimate_absolute_pose)

    by_id = {v: k for k, v in ids.items()}
    point_of = {n: np.full(len(sidecar[n].pixels), -1, dtype=int) for n in recon.images}  # keypoint -> point
    for n in recon.images:
        sel = recon.obs_image == n
        point_of[n][obs_kp[sel]] = recon.obs_track[sel]
    votes: dict[str, list[np.ndarray]] = {n: [] for n in recon.images}
    with DB.open_database(db_path) as db:
        pair_ids, tvgs = db.read_two_view_geometries()
    for p, g in zip(pair_ids, tvgs):
        a, b = (by_id.get(i) for i in pycolmap.pair_id_to_image_pair(p))
        m = np.asarray(g.inlier_matches, dtype=int).reshape(-1, 2)
        if a not in point_of or b not in point_of or not len(m):
            continue
        for n, o, kn, ko in ((a, b, m[:, 0], m[:, 1]), (b, a, m[:, 1], m[:, 0])):
            t = point_of[o][ko]
            votes[n].append(np.column_stack([kn[t >= 0], t[t >= 0]]))
    index = recon.point_index()
    images, replaced = dict(recon.images), {}
    keep = np.ones(len(recon.obs_track), bool)
    add_im, add_tr, add_px = [], [], []
    framed = set() if layout is None else {n for m in layout.frames.values() if len(m) > 1 for n in m.values()}
    for n, vs in votes.items():
        vs = np.vstack(vs) if vs else np.zeros((0, 2), int)
        if n in framed or len(vs) < options.min_matches:
            continue
        pairs, counts = np.unique(vs, axis=0, return_counts=True)
        best = {}
        for (k, t), c in zip(pairs, counts):  # per keypoint the point most matches give
            if c > best.get(int(k), (0, 0))[1]:
                best[int(k)] = (int(t), int(c))
        kps = np.array(list(best))
        X = recon.points_in_world[[index[best[k][0]] for k in kps]]
        im = images[n]
        r = rays[n][kps]
        thr = options.max_reprojection_px * eqs[im.camera].radians_per_pixel()
        n_now = int((absolute_angular_errors(im.R_cam_from_world, im.t_cam_from_world, r, X) < thr).sum())
        if n_now >= 0.5 * len(kps):
            continue
        res = estimate_absolute_pose(r, X, AbsolutePoseOptions(
            max_angular_error_deg=float(np.degrees(thr)), min_inliers=options.min_matches,
            ransac=replace(AbsolutePoseOptions().ransac, seed=options.seed)))
        if not res.success or res.n_inliers < max(options.min_matches, 2 * n_now):
            continue
        log.info("%s: the global mapper's pose explains %d of %d matched points, the absolute pose %d: re-posed",
                 n, n_now, len(kps), res.n_inliers)
        images[n] = replace(im, R_cam_from_world=res.R_cam_from_world, t_cam_from_world=res.t_cam_from_world)
        replaced[n] = [n_now, int(res.n_inliers)]
        keep &= recon.obs_image != n
        seen = set()
        for k in kps[res.inlier_mask]:
            t = best[int(k)][0]
            if t not in seen:  # one observation of a point per image
                seen.add(t)
                add_im.append(n)
                add_tr.append(t)
                add_px.append(sidecar[n].pixels[int(k)])
    if not replaced:
        return recon, replaced
    obs_im = np.concatenate([recon.obs_image[keep], np.array(add_im, dtype=object)])
    obs_tr = np.concatenate([recon.obs_track[keep], np.array(add_tr, dtype=int)])
    obs_px = np.vstack([recon.obs_pixels[keep], np.array(add_px, float).reshape(-1, 2)])
    tids, counts = np.unique(obs_tr, return_counts=True)
    pts = np.isin(recon.track_ids, tids[counts >= 2])
    obs = np.isin(obs_tr, recon.track_ids[pts])
    obs_im, obs_tr, obs_px = obs_im[obs], obs_tr[obs], obs_px[obs]
    X = recon.points_in_world[pts]
    err = angular_rms_deg(recon.cameras, images, recon.track_ids[pts], X, obs_im, obs_tr, obs_px)
    return replace(recon, images=images, track_ids=recon.track_ids[pts], points_in_world=X, colors=recon.colors[pts],
                   plane=recon.plane[pts], error_deg=err, obs_image=obs_im, obs_track=obs_tr, obs_pixels=obs_px), replaced


def _convert(model, cameras: dict[int, SphereCamera], eqs: dict[int, EquirectMap],
             sidecar: dict[str, DB.ImageKeypoints], colmap_cam: dict[int, int]) -> tuple[Reconstruction, np.ndarray]:
    """A COLMAP model of the virtual cameras -> the project's Reconstruction (original pixels;
    no rigs and frames: _RigLayout.attach adds them) and the keypoint index of each of its
    observations, (M,) int."""
    cam_of = {v: k for k, v in colmap_cam.items()}
    images, names_by_id = {}, {}
    for image_id, im in model.images.items():
        if not im.has_pose:
            continue
        pose = im.cam_from_world()
        c = cam_of[im.camera_id]
        R, t = eqs[c].cam_from_eq(np.asarray(pose.rotation.matrix()), np.asarray(pose.translation))
        images[im.name] = ImagePose(c, R, t)
        names_by_id[image_id] = im.name
    pts, tids, cols, obs_im, obs_tr, obs_px, obs_kp = [], [], [], [], [], [], []
    used: set[int] = set()
    next_id = 1 + max([int(k.track.max()) for k in sidecar.values() if len(k.track)] + [0])
    # longest first: when COLMAP split an input track, its largest part keeps the input id
    for pid, p in sorted(model.points3D.items(), key=lambda kv: -kv[1].track.length()):
        elems = [(names_by_id[e.image_id], e.point2D_idx) for e in p.track.elements if e.image_id in names_by_id]
        if len(elems) < 2:
            continue
        inputs = [int(sidecar[n].track[k]) for n, k in elems]
        ids, counts = np.unique([i for i in inputs if i >= 0], return_counts=True) if any(i >= 0 for i in inputs) \
            else (np.zeros(0, int), np.zeros(0, int))
        if len(ids) and int(ids[np.argmax(counts)]) not in used:
            tid = int(ids[np.argmax(counts)])  # the input track most of its observations belong to
            # observations of other input tracks that COLMAP merged into it are not the same point
            elems = [e for e, i in zip(elems, inputs) if i == tid]
            if len(elems) < 2:
                continue
        else:
            tid, next_id = next_id, next_id + 1
        used.add(tid)
        tids.append(tid)
        pts.append(np.asarray(p.xyz, float))
        cols.append(np.mean([sidecar[n].colors[k] for n, k in elems], axis=0))
        for n, k in elems:
            obs_im.append(n)
            obs_tr.append(tid)
            obs_px.append(sidecar[n].pixels[k])
            obs_kp.append(k)
    tids_a = np.array(tids, dtype=int)
    X = np.array(pts, float).reshape(-1, 3)
    obs_im_a, obs_tr_a = np.array(obs_im, dtype=object), np.array(obs_tr, dtype=int)
    obs_px_a = np.array(obs_px, float).reshape(-1, 2)
    cameras = dict(cameras)
    err = angular_rms_deg(cameras, images, tids_a, X, obs_im_a, obs_tr_a, obs_px_a)
    return (Reconstruction(cameras, images, tids_a, X, np.rint(np.array(cols).reshape(-1, 3)).astype(np.uint8), err,
                           np.full(len(tids_a), "", dtype=object), obs_im_a, obs_tr_a, obs_px_a, summary={}),
            np.array(obs_kp, dtype=int))

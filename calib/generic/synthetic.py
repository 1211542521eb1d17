"""Synthetic cameras and calibration data for the generic calibration (Ramalingam and Sturm 2017).

A camera here is a bundle of rays, ``RayCamera``: origins (n, d) and unit directions (n, d) in
the camera frame (d = 3, or 2 for the 2D cameras of Sects. 2.1, 2.2 and 3.1), and its kind,
"central" | "axial" | "non-central" (Sect. 1.2). A calibration object seen in view v has the pose
(R_obj_from_cam, t_obj_from_cam): x_obj = R_obj_from_cam @ x_cam + t_obj_from_cam (metres).

``correspondences`` gives, for each ray i and view v, the object point seen along ray i, in view
v's object frame: points (n, V, d), the input of every generic calibration algorithm. For a 3D
object, a point at a random depth along the ray (object points in general position); for a planar
object, the intersection with the object plane Z = 0 (so column 2 is exactly 0); for a linear 2D
object (Sect. 2.2), the intersection with the line Y = 0 (column 1 exactly 0).

Generators: ``random_camera`` / ``random_camera_2d`` (random ray bundles of a given kind),
``random_pose`` / ``random_pose_2d`` (one object pose in front of the camera),
``random_poses`` / ``random_poses_2d`` (V poses such that every ray meets every plane or line in
front of its origin, by rejection), ``sphere_camera_to_rays`` (the rays of a calib.camera sphere
model at given pixels: central), ``stereo_pair`` (two sphere cameras rigidly linked: axial, the
axis through both centres), ``misaligned_catadioptric`` (a pinhole looking at a spheroidal
mirror; on the mirror's axis: axial, off the axis: non-central).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from calib.camera import SphereCamera, angle_between_deg
from calib.errors import InputError

__all__ = [
    "RayCamera",
    "random_camera",
    "random_camera_2d",
    "random_pose",
    "random_pose_2d",
    "random_poses",
    "random_poses_2d",
    "correspondences",
    "correspondences_2d",
    "sphere_camera_to_rays",
    "stereo_pair",
    "misaligned_catadioptric",
    "rot2",
    "truth_in_ref",
    "calibration_errors",
]

KINDS = ("central", "axial", "non-central")


@dataclass(frozen=True)
class RayCamera:
    """A camera as a bundle of rays in the camera frame.

    origins (n, d), directions (n, d) unit (d = 3, or 2 for 2D cameras), kind in KINDS.
    centre (d,): the common point of a central camera's rays (None otherwise).
    axis_point (3,), axis_dir (3,) unit: a point and the direction of the line that meets all
    rays of an axial camera (None otherwise).
    """

    origins: np.ndarray
    directions: np.ndarray
    kind: str
    centre: np.ndarray | None = None
    axis_point: np.ndarray | None = None
    axis_dir: np.ndarray | None = None

    def __post_init__(self):
        o = np.asarray(self.origins, float)
        d = np.asarray(self.directions, float)
        if o.ndim != 2 or o.shape[1] not in (2, 3) or d.shape != o.shape:
            raise InputError(f"RayCamera: origins and directions must both be (n, 2|3), got "
                             f"{o.shape} and {d.shape}")
        if self.kind not in KINDS:
            raise InputError(f"RayCamera: kind must be one of {KINDS}, got {self.kind!r}")
        if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
            raise InputError(f"RayCamera: origins {o.shape} / directions {d.shape} not finite")
        nrm = np.linalg.norm(d, axis=1)
        if np.any(np.abs(nrm - 1.0) > 1e-9):
            raise InputError(f"RayCamera: directions {d.shape} must be unit vectors")
        object.__setattr__(self, "origins", o)
        object.__setattr__(self, "directions", d / nrm[:, None])

    @property
    def n(self) -> int:
        return int(len(self.origins))

    @property
    def dim(self) -> int:
        return int(self.origins.shape[1])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _directions_in_cone(n: int, rng, fov_deg: float, axis=(0.0, 0.0, 1.0)) -> np.ndarray:
    """n unit directions uniform on the spherical cap of full opening fov_deg around axis."""
    half = np.radians(fov_deg) / 2.0
    cos_min = np.cos(half)
    z = rng.uniform(cos_min, 1.0, n)
    phi = rng.uniform(0.0, 2 * np.pi, n)
    r = np.sqrt(np.maximum(0.0, 1 - z * z))
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    a = _unit(np.asarray(axis, float))
    if np.allclose(a, [0, 0, 1]):
        return d
    R = Rotation.align_vectors([a], [[0.0, 0.0, 1.0]])[0].as_matrix()
    return d @ R.T


def random_camera(kind: str, n: int, rng, *, fov_deg: float = 240.0) -> RayCamera:
    """A random ray bundle of n rays (camera frame, metres).

    central: one centre (random, within 5 cm of the origin), directions uniform over a cap of
    full opening ``fov_deg`` around +z (the default 240 deg includes rays with z < 0);
    axial: origins on one line (a random point within 5 cm of the origin, a random unit
    direction, positions within +-0.1 m along it), directions as above;
    non-central: origins uniform in a 0.2 m cube centred at the origin, directions as above.
    Use fov_deg < 180 for planar objects (a plane cannot be met in front by rays spanning more
    than a half-space of directions).
    """
    if kind not in KINDS:
        raise InputError(f"random_camera: kind must be one of {KINDS}, got {kind!r}")
    n = int(n)
    if n < 1:
        raise InputError(f"random_camera: n must be >= 1, got {n}")
    if not (0 < fov_deg <= 360):
        raise InputError(f"random_camera: fov_deg must be in (0, 360], got {fov_deg}")
    d = _directions_in_cone(n, rng, fov_deg)
    if kind == "central":
        c = rng.uniform(-0.05, 0.05, 3)
        return RayCamera(np.tile(c, (n, 1)), d, "central", centre=c)
    if kind == "axial":
        p = rng.uniform(-0.05, 0.05, 3)
        a = _unit(rng.normal(size=3))
        s = rng.uniform(-0.1, 0.1, n)
        return RayCamera(p + s[:, None] * a, d, "axial", axis_point=p, axis_dir=a)
    o = rng.uniform(-0.1, 0.1, (n, 3))
    return RayCamera(o, d, "non-central")


def rot2(angle: float) -> np.ndarray:
    """2D rotation matrix (2, 2) of angle radians (counter-clockwise)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def random_camera_2d(kind: str, n: int, rng, *, fov_deg: float = 240.0) -> RayCamera:
    """A random 2D ray bundle (rays in the plane): origins (n, 2), unit directions (n, 2) with
    angles uniform within +-fov_deg/2 of +y. central: one centre within 5 cm of the origin;
    non-central: origins uniform in a 0.2 m square. (Axial has no meaning in 2D.)"""
    if kind not in ("central", "non-central"):
        raise InputError(f"random_camera_2d: kind must be 'central' or 'non-central', got {kind!r}")
    n = int(n)
    if n < 1:
        raise InputError(f"random_camera_2d: n must be >= 1, got {n}")
    half = np.radians(fov_deg) / 2.0
    ang = np.pi / 2 + rng.uniform(-half, half, n)
    d = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    if kind == "central":
        c = rng.uniform(-0.05, 0.05, 2)
        return RayCamera(np.tile(c, (n, 1)), d, "central", centre=c)
    return RayCamera(rng.uniform(-0.1, 0.1, (n, 2)), d, "non-central")


def random_pose(rng, distance: float = 1.0, *, max_tilt_deg: float = 45.0,
                view_dir=(0.0, 0.0, 1.0), max_lateral: float = 0.3):
    """One object pose (R_obj_from_cam (3, 3), t_obj_from_cam (3,)).

    The object's origin is at ``distance`` (metres) along ``view_dir`` from the camera origin,
    shifted laterally by up to ``max_lateral * distance``; its Z axis makes an angle of at most
    ``max_tilt_deg`` with -view_dir (its plane Z = 0 roughly faces the camera), and it is rotated
    about that axis by a uniform random angle.
    """
    a = _unit(np.asarray(view_dir, float))
    origin = distance * a
    lateral = rng.uniform(-max_lateral, max_lateral, 3) * distance
    lateral -= a * (lateral @ a)
    origin = origin + lateral
    z_obj = _directions_in_cone(1, rng, 2 * max_tilt_deg, axis=-a)[0]
    R_align = Rotation.align_vectors([z_obj], [[0.0, 0.0, 1.0]])[0].as_matrix()
    R_cam_from_obj = R_align @ Rotation.from_rotvec([0, 0, rng.uniform(0, 2 * np.pi)]).as_matrix()
    R_obj_from_cam = R_cam_from_obj.T
    return R_obj_from_cam, -R_obj_from_cam @ origin


def random_pose_2d(rng, distance: float = 1.0, *, max_tilt_deg: float = 45.0,
                   max_lateral: float = 0.3):
    """One 2D object pose (R_obj_from_cam (2, 2), t_obj_from_cam (2,)): the object's origin at
    ``distance`` along +y shifted along x by up to ``max_lateral * distance``, its X axis (the
    line Y = 0 of a linear object) within ``max_tilt_deg`` of the camera's x axis (sign random)."""
    origin = np.array([rng.uniform(-max_lateral, max_lateral) * distance, distance])
    ang = np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg)) + (np.pi if rng.random() < 0.5 else 0.0)
    R_cam_from_obj = rot2(ang)
    R_obj_from_cam = R_cam_from_obj.T
    return R_obj_from_cam, -R_obj_from_cam @ origin


def _plane_depths(camera: RayCamera, R_obj_from_cam, t_obj_from_cam, axis: int) -> np.ndarray:
    """Depth along each ray to the object's plane (3D, axis 2) or line (2D, axis 1); NaN when the
    ray is (nearly) parallel to it."""
    o = camera.origins @ np.asarray(R_obj_from_cam).T + np.asarray(t_obj_from_cam)
    d = camera.directions @ np.asarray(R_obj_from_cam).T
    with np.errstate(all="ignore"):
        lam = -o[:, axis] / d[:, axis]
    lam[np.abs(d[:, axis]) < 1e-12] = np.nan
    return lam


def _poses_ok(camera, pose, axis, distance, min_cos) -> bool:
    R, t = pose
    lam = _plane_depths(camera, R, t, axis)
    if not np.all(np.isfinite(lam)) or np.any(lam <= 0.05 * distance) or np.any(lam > 20 * distance):
        return False
    d = camera.directions @ np.asarray(R).T
    return bool(np.all(np.abs(d[:, axis]) >= min_cos))


def random_poses(camera: RayCamera, n_views: int, rng, *, planar: bool, distance: float = 1.0,
                 max_tries: int = 10000, min_cos: float = 0.1, **pose_kw):
    """n_views poses from ``random_pose`` (keyword options passed on). For a planar object,
    poses are rejected until every ray meets the plane Z = 0 in front of its origin, at a depth in
    (0.05, 20) * distance, with |cos| of the incidence angle >= min_cos. Raises InputError when no
    such pose is found in max_tries draws (e.g. a field of view over 180 degrees)."""
    return _draw_poses(camera, n_views, rng, 3, planar, random_pose, "random_poses", "plane", distance,
                       max_tries, min_cos, pose_kw)


def random_poses_2d(camera: RayCamera, n_views: int, rng, *, linear: bool, distance: float = 1.0,
                    max_tries: int = 10000, min_cos: float = 0.1, **pose_kw):
    """As ``random_poses`` for 2D cameras: for a linear object every ray must meet the line Y = 0
    in front of its origin."""
    return _draw_poses(camera, n_views, rng, 2, linear, random_pose_2d, "random_poses_2d", "line", distance,
                       max_tries, min_cos, pose_kw)


def _draw_poses(camera, n_views, rng, dim, flat, draw, where, what, distance, max_tries, min_cos, pose_kw):
    if camera.dim != dim:
        raise InputError(f"{where}: need a {dim}D camera, got dim {camera.dim}")
    poses = []
    for _ in range(int(n_views)):
        for _try in range(max_tries):
            pose = draw(rng, distance, **pose_kw)
            if not flat or _poses_ok(camera, pose, dim - 1, distance, min_cos):
                poses.append(pose)
                break
        else:
            raise InputError(f"{where}: no {what} pose met all {camera.n} rays in front in {max_tries} tries")
    return poses


def _check_poses(poses, d: int, where: str):
    out = []
    for k, pose in enumerate(poses):
        try:
            R, t = pose
        except (TypeError, ValueError):
            raise InputError(f"{where}: pose {k} must be a pair (R, t)") from None
        R = np.asarray(R, float)
        t = np.asarray(t, float)
        if R.shape != (d, d) or t.shape != (d,):
            raise InputError(f"{where}: pose {k} must be R ({d}, {d}), t ({d},), got {R.shape}, {t.shape}")
        out.append((R, t))
    if not out:
        raise InputError(f"{where}: need at least one pose")
    return out


def _correspondences(camera: RayCamera, poses, flat: bool, rng, noise: float, where: str,
                     depth_range) -> np.ndarray:
    d = camera.dim
    poses = _check_poses(poses, d, where)
    noise = float(noise)
    if not noise >= 0:
        raise InputError(f"{where}: noise must be >= 0, got {noise}")
    n, V = camera.n, len(poses)
    out = np.empty((n, V, d))
    axis = d - 1
    for v, (R, t) in enumerate(poses):
        if flat:
            lam = _plane_depths(camera, R, t, axis)
            if not np.all(np.isfinite(lam)) or np.any(lam <= 0):
                bad = int(np.count_nonzero(~(np.isfinite(lam) & (lam > 0))))
                raise InputError(f"{where}: {bad} of {n} rays do not meet the object of view {v} in "
                                 f"front of their origin")
        else:
            lam = rng.uniform(depth_range[0], depth_range[1], n)
        X = camera.origins + lam[:, None] * camera.directions
        P = X @ R.T + t
        if flat:
            P[:, axis] = 0.0
        out[:, v] = P
    if noise > 0:
        eps = rng.normal(scale=noise, size=out.shape)
        if flat:
            eps[:, :, axis] = 0.0
        out += eps
    return out


def correspondences(camera: RayCamera, poses, planar: bool, rng, noise: float = 0.0, *,
                    depth_range=(0.3, 2.0)) -> np.ndarray:
    """Object points (n, V, 3): for ray i and view v, the point of the object seen along ray i,
    in view v's object frame (x_obj = R_obj_from_cam x_cam + t_obj_from_cam for each pose).

    3D object: the point at a depth uniform in ``depth_range`` (metres) along the ray, drawn
    independently per ray and view. Planar object: the intersection with the plane Z = 0 (column
    2 exactly 0); InputError if a ray does not meet a plane in front of its origin.
    noise: standard deviation (metres) of isotropic Gaussian noise on the object points (within
    the plane for a planar object).
    """
    if camera.dim != 3:
        raise InputError(f"correspondences: need a 3D camera, got origins {camera.origins.shape}")
    return _correspondences(camera, poses, bool(planar), rng, noise, "correspondences", depth_range)


def correspondences_2d(camera: RayCamera, poses_2d, linear: bool, rng, noise: float = 0.0, *,
                       depth_range=(0.3, 2.0)) -> np.ndarray:
    """2D object points (n, V, 2) in each view's object frame, as ``correspondences``. linear: a
    linear calibration object (Sect. 2.2), the line Y = 0 of its frame (column 1 exactly 0);
    otherwise a 2D object with points at random depths along the rays."""
    if camera.dim != 2:
        raise InputError(f"correspondences_2d: need a 2D camera, got origins {camera.origins.shape}")
    return _correspondences(camera, poses_2d, bool(linear), rng, noise, "correspondences_2d",
                            depth_range)


def sphere_camera_to_rays(cam: SphereCamera, pixels: np.ndarray):
    """The rays of a calib.camera sphere-model camera at pixels (n, 2): (RayCamera, valid (n,)).
    The RayCamera holds the valid pixels' rays only: central, centre at the camera-frame origin,
    directions from SphereCamera.unproject (the physical q+ branch)."""
    px = np.asarray(pixels, float)
    if px.ndim != 2 or px.shape[1] != 2:
        raise InputError(f"sphere_camera_to_rays: pixels must be (n, 2), got {px.shape}")
    rays, ok = cam.unproject(px)
    if not np.any(ok):
        raise InputError(f"sphere_camera_to_rays: none of the {len(px)} pixels has a ray")
    n = int(np.count_nonzero(ok))
    return RayCamera(np.zeros((n, 3)), rays[ok], "central", centre=np.zeros(3)), ok


def _grid_pixels(cam: SphereCamera, n: int, rng, margin: float = 0.05) -> np.ndarray:
    lo = np.array([margin * cam.width, margin * cam.height])
    hi = np.array([(1 - margin) * cam.width, (1 - margin) * cam.height])
    return rng.uniform(lo, hi, (n, 2))


def stereo_pair(n: int, rng, *, baseline: float = 0.2, cams: tuple[SphereCamera, SphereCamera] | None = None,
                R_cam2_from_cam1: np.ndarray | None = None):
    """A rigid pair of two central sphere cameras seen as ONE camera (Sect. 1: a stereo system is a
    single, axial, camera; the axis joins the two centres).

    n rays in total (n // 2 from camera 1, the rest from camera 2) at random pixels of each image.
    Frame: camera 1's frame. Camera 2's centre is at ``baseline`` (metres) along a random unit
    direction; R_cam2_from_cam1 defaults to a random rotation of up to 30 deg.
    Default cameras: 640x480 pinholes with mild distortion (xi 0) for camera 1 and a fisheye-like
    sphere camera (xi 0.9) for camera 2.
    Returns (RayCamera kind "axial", pixels (n, 2), camera index (n,) in {0, 1}).
    """
    n = int(n)
    if n < 4:
        raise InputError(f"stereo_pair: need n >= 4 rays, got {n}")
    if cams is None:
        cams = (SphereCamera(width=640, height=480, xi=0.0, fx=500, fy=500, cx=320, cy=240, k1=-0.05),
                SphereCamera(width=640, height=480, xi=0.9, fx=300, fy=300, cx=320, cy=240))
    if R_cam2_from_cam1 is None:
        rv = _unit(rng.normal(size=3)) * np.radians(rng.uniform(0, 30))
        R_cam2_from_cam1 = Rotation.from_rotvec(rv).as_matrix()
    R21 = np.asarray(R_cam2_from_cam1, float)
    c2 = baseline * _unit(rng.normal(size=3))  # camera 2's centre in camera 1's frame
    counts = (n // 2, n - n // 2)
    origins, dirs, pix, idx = [], [], [], []
    for k, (cam, m) in enumerate(zip(cams, counts)):
        got = 0
        while got < m:
            px = _grid_pixels(cam, 2 * (m - got) + 4, rng)
            rays, ok = cam.unproject(px)
            px, rays = px[ok][: m - got], rays[ok][: m - got]
            if k == 1:
                rays = rays @ R21  # R_cam1_from_cam2 = R21^T, applied to row vectors
            origins.append(np.tile(c2 if k else np.zeros(3), (len(rays), 1)))
            dirs.append(rays)
            pix.append(px)
            idx.append(np.full(len(rays), k))
            got += len(rays)
    rc = RayCamera(np.concatenate(origins), np.concatenate(dirs), "axial",
                   axis_point=np.zeros(3), axis_dir=_unit(c2))
    return rc, np.concatenate(pix), np.concatenate(idx)


def misaligned_catadioptric(n: int, rng, *, offset: float = 0.02, mirror_radius: float = 0.05,
                            axial_ratio: float = 1.0, mirror_distance: float = 0.15,
                            fov_deg: float | None = None) -> RayCamera:
    """A pinhole looking at a spheroidal mirror (an ellipsoid of revolution about the z axis):
    the camera's rays are the rays reflected off the mirror.

    Mirror: (x^2 + y^2) / a^2 + (z - D)^2 / c^2 = 1 with a = ``mirror_radius``,
    c = ``axial_ratio`` * a, D = ``mirror_distance`` (metres). Pinhole at (offset, 0, 0); its rays
    are directions uniform within a cone towards the mirror centre that meets the mirror (full
    opening ``fov_deg``, default 95 % of the cone tangent to the mirror's inscribed sphere). Each
    reflected ray starts at its hit point, direction d - 2 (d.n) n (n the unit normal).
    offset = 0 (pinhole on the axis of revolution): axial, the axis being the z axis (Sect. 4:
    a surface of revolution seen from a point on its axis). offset != 0: non-central (the
    misaligned catadioptric configuration of Sect. 4) -- except for a spherical mirror
    (axial_ratio = 1, the default, kept as first published), which is axial for any pinhole
    position (its normals all pass through the sphere's centre, so every reflected ray meets the
    line through the pinhole and the centre). For a non-central camera pass offset != 0 AND
    axial_ratio != 1 (e.g. 0.6)."""
    n = int(n)
    if n < 1:
        raise InputError(f"misaligned_catadioptric: n must be >= 1, got {n}")
    a_ = float(mirror_radius)
    c_ = float(axial_ratio) * a_
    if not (a_ > 0 and c_ > 0 and max(a_, c_) < mirror_distance):
        raise InputError(f"misaligned_catadioptric: need 0 < mirror_radius, axial_ratio * mirror_radius "
                         f"< mirror_distance, got {mirror_radius}, {axial_ratio}, {mirror_distance}")
    pin = np.array([float(offset), 0.0, 0.0])
    centre = np.array([0.0, 0.0, float(mirror_distance)])
    to_c = centre - pin
    dist = np.linalg.norm(to_c)
    r_in = min(a_, c_)
    tangent_half = np.degrees(np.arcsin(r_in / dist))
    cone = 2 * 0.95 * tangent_half if fov_deg is None else float(fov_deg)
    if cone >= 2 * tangent_half:
        raise InputError(f"misaligned_catadioptric: fov_deg {cone} exceeds the mirror's "
                         f"{2 * tangent_half:.3f} deg")
    d = _directions_in_cone(n, rng, cone, axis=to_c / dist)
    scale = np.array([a_, a_, c_])
    p_s = (pin - centre) / scale           # the mirror is the unit sphere in scaled coordinates
    d_s = d / scale
    A = np.einsum("ni,ni->n", d_s, d_s)
    B = d_s @ p_s
    C = p_s @ p_s - 1.0
    s = (-B - np.sqrt(B * B - A * C)) / A  # first hit
    hit = pin + s[:, None] * d
    nrm = _unit((hit - centre) / scale**2)
    refl = _unit(d - 2 * np.einsum("ni,ni->n", d, nrm)[:, None] * nrm)
    if offset == 0:
        return RayCamera(hit, refl, "axial", axis_point=pin, axis_dir=np.array([0.0, 0.0, 1.0]))
    if axial_ratio == 1:
        return RayCamera(hit, refl, "axial", axis_point=pin, axis_dir=to_c / dist)
    return RayCamera(hit, refl, "non-central")


def truth_in_ref(camera: RayCamera, poses):
    """The true motions and rays in the reference frame (view 0's object frame), for comparison
    with a calibration: (R_obj_from_ref (V, d, d), t_obj_from_ref (V, d), origins (n, d),
    directions (n, d), centre (d,) or None, axis_point (3,) or None, axis_dir (3,) or None).
    R_obj_from_ref[v] = R_obj_from_cam[v] R_obj_from_cam[0]^T, t likewise."""
    d = camera.dim
    poses = _check_poses(poses, d, "truth_in_ref")
    R0, t0 = poses[0]
    R_cam_from_ref = R0.T
    t_cam_from_ref = -R0.T @ t0
    R = np.stack([Rv @ R_cam_from_ref for Rv, _ in poses])
    t = np.stack([Rv @ t_cam_from_ref + tv for Rv, tv in poses])
    o = camera.origins @ R0.T + t0
    u = camera.directions @ R0.T
    c = None if camera.centre is None else R0 @ camera.centre + t0
    ap = None if camera.axis_point is None else R0 @ camera.axis_point + t0
    ad = None if camera.axis_dir is None else R0 @ camera.axis_dir
    return R, t, o, u, c, ap, ad


def _rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angles (V,) of Ra[v]^T Rb[v] in degrees (2D or 3D rotations), accurate at small angles."""
    D = np.einsum("vji,vjk->vik", Ra, Rb)
    if D.shape[1] == 2:
        return np.degrees(np.abs(np.arctan2(D[:, 1, 0], D[:, 0, 0])))
    return np.degrees(np.linalg.norm(Rotation.from_matrix(D).as_rotvec(), axis=1))


def calibration_errors(result, camera: RayCamera, poses, *, oriented: bool = True) -> dict:
    """Errors of a calibration result (a GenericCalibration with ok True) against the truth, both
    in the reference frame: rot_deg (max over views of the rotation angle of R_true^T R_est),
    trans (max |t_true - t_est|, metres), ray_deg (max angle between true and estimated ray
    directions), ray_deg_median, ray_offset (max distance from a true ray origin to the estimated
    line, metres), centre (|C_true - C_est| for central results of central cameras, else NaN).
    oriented=False compares rays as lines (angle min(a, 180 - a)), for algorithms whose ray
    orientation is not determined by the data."""
    R, t, o, u, c, _, _ = truth_in_ref(camera, poses)
    Re, te = np.asarray(result.R_obj_from_ref), np.asarray(result.t_obj_from_ref)
    if Re.shape != R.shape or np.asarray(result.directions).shape != u.shape:
        raise InputError(f"calibration_errors: result R {Re.shape}, rays {np.asarray(result.directions).shape} "
                         f"vs truth {R.shape}, {u.shape}")
    ue, oe = np.asarray(result.directions), np.asarray(result.origins)
    if u.shape[1] == 2:
        cross = u[:, 0] * ue[:, 1] - u[:, 1] * ue[:, 0]
        ang = np.degrees(np.abs(np.arctan2(cross, np.einsum("ni,ni->n", u, ue))))
    else:
        ang = angle_between_deg(u, ue)
    if not oriented:
        ang = np.minimum(ang, 180.0 - ang)
    w = o - oe
    off = np.linalg.norm(w - np.einsum("ni,ni->n", w, ue)[:, None] * ue, axis=1)
    centre_err = float("nan")
    if c is not None and getattr(result, "centre", None) is not None:
        centre_err = float(np.linalg.norm(np.asarray(result.centre) - c))
    return {"rot_deg": float(_rotation_angle_deg(R, Re).max()),
            "trans": float(np.linalg.norm(t - te, axis=1).max()),
            "ray_deg": float(ang.max()), "ray_deg_median": float(np.median(ang)),
            "ray_offset": float(off.max()), "centre": centre_err}

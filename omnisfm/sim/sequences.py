"""Synthetic image sequences: a camera driven around a corridor loop (long tracks, points behind
the image plane), for the mapper's tests and its scaling benchmark.

The corridor is a rectangular ring of width `width` (metres) and height `height` around a
rectangular inner block; its centre line has perimeter `n_images * step`, aspect 2:1 (at least
`min_perimeter`). Points lie uniformly (`density` per square metre) on the outer walls, the inner
block's walls, the floor and the ceiling. The camera (sphere model, optical axis up, as a
catadioptric camera with the mirror above it) moves along the centre line at `camera_height`
with its x axis along the direction of travel, small random tilts (`tilt_sigma` rad) and
centre jitter (`jitter` m). A point is seen when it is within `max_distance`, the line of sight
does not cross the inner block, the angle between the line of sight and the surface normal is
below `max_incidence_deg` (features are not matched at grazing angles), and it projects inside
the image. Observations: projection plus Gaussian pixel noise `noise_px`. With the axis up,
the floor and the walls below the camera are seen with z < 0 (behind the image plane).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.camera import so3
from calib.camera.sphere import SphereCamera, project_in_cam
from omnisfm.sim.scenes import Scene

__all__ = ["RigSequence", "catadioptric_camera", "corridor_loop", "corridor_rig", "loop_length", "rig_errors",
           "perturbed_rig_problem"]


def catadioptric_camera() -> SphereCamera:
    """The catadioptric camera of the scaling benchmark: xi 0.93, f 285, 1224 x 1024."""
    return SphereCamera(width=1224, height=1024, xi=0.93, fx=285.0, fy=285.0, cx=612.0, cy=512.0)


def loop_length(n_images: int, step: float, min_perimeter: float) -> tuple[float, float]:
    """(a, b): half extents of the centre line's rectangle (a = 2 b) of perimeter
    max(n_images * step, min_perimeter)."""
    per = max(n_images * step, min_perimeter)
    b = per / 12.0
    return 2.0 * b, b


def _centre_line(s: np.ndarray, a: float, b: float):
    """Points (N, 2) and unit directions (N, 2) at arc length s along the rectangle [-a, a] x [-b, b]
    travelled anticlockwise from (-a, -b)."""
    per = 4 * (a + b)
    s = np.mod(s, per)
    corners = np.array([[-a, -b], [a, -b], [a, b], [-a, b], [-a, -b]])
    lengths = np.array([2 * a, 2 * b, 2 * a, 2 * b])
    ends = np.cumsum(lengths)
    k = np.searchsorted(ends, s, side="right").clip(0, 3)
    start = np.r_[0, ends[:-1]][k]
    d = (corners[k + 1] - corners[k]) / lengths[k][:, None]
    return corners[k] + d * (s - start)[:, None], d


def _surface_points(rng, a, b, width, height, density):
    """Points (P, 3) and unit normals (P, 3) pointing into the corridor."""
    pts, nrm = [], []

    def rect_walls(ha, hb, inward):
        # four vertical walls of the rectangle [-ha, ha] x [-hb, hb]; normal sign: inward (+1 points to the centre)
        for (x0, y0, x1, y1, n) in ((-ha, -hb, ha, -hb, (0, 1)), (ha, -hb, ha, hb, (-1, 0)),
                                    (ha, hb, -ha, hb, (0, -1)), (-ha, hb, -ha, -hb, (1, 0))):
            L = np.hypot(x1 - x0, y1 - y0)
            k = rng.poisson(density * L * height)
            u = rng.uniform(0, 1, k)
            z = rng.uniform(0, height, k)
            pts.append(np.column_stack([x0 + u * (x1 - x0), y0 + u * (y1 - y0), z]))
            nrm.append(np.tile(np.array([n[0], n[1], 0.0]) * inward, (k, 1)))

    rect_walls(a + width / 2, b + width / 2, 1.0)  # outer walls face inwards
    rect_walls(a - width / 2, b - width / 2, -1.0)  # the inner block's walls face outwards
    area = (2 * a + width) * (2 * b + width) - (2 * a - width) * (2 * b - width)
    for z, nz in ((0.0, 1.0), (height, -1.0)):
        k = rng.poisson(density * area)
        xy = rng.uniform([-a - width / 2, -b - width / 2], [a + width / 2, b + width / 2], (3 * k, 2))
        inner = (np.abs(xy[:, 0]) < a - width / 2) & (np.abs(xy[:, 1]) < b - width / 2)
        xy = xy[~inner][:k]
        pts.append(np.column_stack([xy, np.full(len(xy), z)]))
        nrm.append(np.tile([0.0, 0.0, nz], (len(xy), 1)))
    return np.vstack(pts), np.vstack(nrm)


def _crosses_box(p0: np.ndarray, p1: np.ndarray, ha: float, hb: float) -> np.ndarray:
    """Whether the 2D segments p0 -> p1 ((N, 2) each) pass through the open box |x| < ha, |y| < hb
    (Liang-Barsky clipping)."""
    d = p1 - p0
    t0 = np.zeros(len(p0))
    t1 = np.ones(len(p0))
    for k, h in ((0, ha), (1, hb)):
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = (-h - p0[:, k]) / d[:, k]
            tb = (h - p0[:, k]) / d[:, k]
        lo = np.where(d[:, k] == 0, np.where(np.abs(p0[:, k]) < h, -np.inf, np.inf), np.minimum(ta, tb))
        hi = np.where(d[:, k] == 0, np.where(np.abs(p0[:, k]) < h, np.inf, -np.inf), np.maximum(ta, tb))
        t0, t1 = np.maximum(t0, lo), np.minimum(t1, hi)
    return t1 - t0 > 1e-9


def corridor_loop(n_images: int, *, camera: SphereCamera | None = None, step: float = 0.25, width: float = 1.6,
                  height: float = 2.5, camera_height: float = 1.2, density: float = 6.0, max_distance: float = 5.0,
                  max_incidence_deg: float = 75.0, min_perimeter: float = 12.0, tilt_sigma: float = 0.03,
                  jitter: float = 0.02, noise_px: float = 0.5, seed: int = 0) -> Scene:
    """A camera driven once around a corridor loop (module docstring): a Scene whose track ids are
    the point indices; every point kept is seen at least twice."""
    rng = np.random.default_rng(seed)
    cam = camera or catadioptric_camera()
    a, b = loop_length(n_images, step, min_perimeter)
    s = np.arange(n_images) * (4 * (a + b) / max(n_images, 1))
    c2, d2 = _centre_line(s, a, b)
    X, N = _surface_points(rng, a, b, width, height, density)
    poses = {}
    oi, op, uv = [], [], []
    box = (a - width / 2, b - width / 2)
    for i in range(n_images):
        C = np.r_[c2[i], camera_height] + rng.normal(0, jitter, 3)
        ex = np.r_[d2[i], 0.0]
        ez = np.array([0.0, 0.0, 1.0])
        R_wc = np.column_stack([ex, np.cross(ez, ex), ez]) @ so3.exp(rng.normal(0, tilt_sigma, 3))
        R, t = R_wc.T, -R_wc.T @ C
        name = f"img{i:04d}"
        poses[name] = (R, t)
        idx, px = _observe(rng, cam, R, t, X, N, box, max_distance, max_incidence_deg, noise_px)
        oi += [name] * len(idx)
        op.append(idx)
        uv.append(px)
    return _seen_twice(Scene, cam, X, poses, oi, op, uv, noise_px)


def _observe(rng, cam, R, t, X, N, box, max_distance, max_incidence_deg, noise_px):
    """Indices of the points camera (R, t) sees (module docstring) and their noisy pixels."""
    C = -R.T @ t
    v = X - C
    dist = np.linalg.norm(v, axis=1)
    near = np.flatnonzero(dist < max_distance)
    facing = -np.einsum("ij,ij->i", v[near], N[near]) / dist[near] > np.cos(np.radians(max_incidence_deg))
    near = near[facing]
    near = near[~_crosses_box(np.tile(C[:2], (len(near), 1)), X[near, :2], *box)]
    pr = project_in_cam(cam.params, X[near] @ R.T + t)
    noisy = pr.pixels + rng.normal(0, noise_px, pr.pixels.shape)
    ok = pr.valid & cam.in_image(pr.pixels) & cam.in_image(noisy)
    return near[ok], noisy[ok]


def _seen_twice(make, cam, X, poses, oi, op, uv, noise_px):
    """The Scene of the points seen at least twice (renumbered)."""
    op = np.concatenate(op)
    uv = np.vstack(uv)
    oi = np.array(oi, dtype=object)
    seen = np.bincount(op, minlength=len(X)) >= 2
    remap = -np.ones(len(X), int)
    remap[seen] = np.arange(int(seen.sum()))
    keep = seen[op]
    return make(cam, X[seen], poses, oi[keep], remap[op[keep]], uv[keep], noise_px)


@dataclass(frozen=True)
class RigSequence:
    """A rig driven around the corridor loop: `scene` holds every image's observations and true
    cam_from_world (scene.camera is camera 0's); cameras {id: SphereCamera}, image_camera {image:
    id}, image_frame {image: frame id}, cam_from_rig {id: (R, t)}, rig_from_world {frame id: (R, t)}."""

    scene: Scene
    cameras: dict
    image_camera: dict
    image_frame: dict
    cam_from_rig: dict
    rig_from_world: dict


def corridor_rig(n_frames: int, cameras: dict, cam_from_rig: dict, *, forward: bool = False, step: float = 0.25,
                 width: float = 1.6, height: float = 2.5, rig_height: float = 1.2, density: float = 6.0,
                 max_distance: float = 5.0, max_incidence_deg: float = 75.0, min_perimeter: float = 12.0,
                 tilt_sigma: float = 0.03, jitter: float = 0.02, noise_px: float = 0.5, seed: int = 0) -> RigSequence:
    """A rig of cameras {id: SphereCamera} with cam_from_rig {id: (R, t)} driven around the corridor
    loop (as `corridor_loop`, one frame per position). The rig frame: x along the direction of
    travel and z up (forward False), or z along the travel and y down (forward True: a camera with
    cam_from_rig = identity looks ahead)."""
    rng = np.random.default_rng(seed)
    a, b = loop_length(n_frames, step, min_perimeter)
    s = np.arange(n_frames) * (4 * (a + b) / max(n_frames, 1))
    c2, d2 = _centre_line(s, a, b)
    X, N = _surface_points(rng, a, b, width, height, density)
    box = (a - width / 2, b - width / 2)
    poses, rig_poses, image_camera, image_frame = {}, {}, {}, {}
    oi, op, uv = [], [], []
    for f in range(n_frames):
        C = np.r_[c2[f], rig_height] + rng.normal(0, jitter, 3)
        ex = np.r_[d2[f], 0.0]
        ez = np.array([0.0, 0.0, 1.0])
        if forward:
            R_wr = np.column_stack([np.cross(-ez, ex), -ez, ex])
        else:
            R_wr = np.column_stack([ex, np.cross(ez, ex), ez])
        R_wr = R_wr @ so3.exp(rng.normal(0, tilt_sigma, 3))
        R_rw, t_rw = R_wr.T, -R_wr.T @ C
        fid = f"frame{f:04d}"
        rig_poses[fid] = (R_rw, t_rw)
        for cid, cam in cameras.items():
            Rc, tc = cam_from_rig[cid]
            R, t = Rc @ R_rw, Rc @ t_rw + tc
            name = f"cam{cid}/{f:04d}"
            poses[name] = (R, t)
            image_camera[name] = cid
            image_frame[name] = fid
            idx, px = _observe(rng, cam, R, t, X, N, box, max_distance, max_incidence_deg, noise_px)
            oi += [name] * len(idx)
            op.append(idx)
            uv.append(px)
    scene = _seen_twice(Scene, cameras[next(iter(cameras))], X, poses, oi, op, uv, noise_px)
    return RigSequence(scene, dict(cameras), image_camera, image_frame, dict(cam_from_rig), rig_poses)


def rig_errors(rs: RigSequence, frames: dict) -> tuple[float, float, float]:
    """Reconstructed frames {frame id: omnisfm.io.reconstruction.Frame} (rig_from_world) against
    the truth of `rs`: the similarity s R x + t that best aligns their rig centres to the true ones
    (omnisfm.geometry.similarity), and (s, RMS centre error after it in metres, largest rotation
    error in degrees)."""
    from scipy.spatial.transform import Rotation

    from omnisfm.geometry.similarity import similarity_align

    fids = list(frames)
    Ce = np.array([-frames[f].R_rig_from_world.T @ frames[f].t_rig_from_world for f in fids])
    Ct = np.array([-rs.rig_from_world[f][0].T @ rs.rig_from_world[f][1] for f in fids])
    s, R, t = similarity_align(Ce, Ct)
    traj = float(np.sqrt(np.mean(np.sum((s * Ce @ R.T + t - Ct) ** 2, axis=1))))
    rot = max(float(np.degrees(Rotation.from_matrix(frames[f].R_rig_from_world @ R.T @ rs.rig_from_world[f][0].T)
                               .magnitude())) for f in fids)
    return float(s), traj, rot


def perturbed_rig_problem(rs: RigSequence, seed: int, pose_sigma: float = 0.003, translation_sigma: float = 0.01,
                          point_sigma: float = 0.01):
    """The bundle problem (omnisfm.bundle.problem.BundleProblem) of a rig sequence at the truth with
    every pose but the first image's rotated by N(0, pose_sigma) rad per axis and moved by
    N(0, translation_sigma) m, the points moved by N(0, point_sigma) m (numpy Generator seeded by
    `seed`). Returns (problem, image names in problem order, {frame id: [problem image indices]})."""
    from omnisfm.bundle.problem import BundleProblem

    sc = rs.scene
    names = list(sc.poses)
    rng = np.random.default_rng(seed)
    poses = [sc.poses[names[0]]] + [(so3.exp(rng.normal(0, pose_sigma, 3)) @ R, t + rng.normal(0, translation_sigma, 3))
                                    for R, t in (sc.poses[n] for n in names[1:])]
    index = {n: i for i, n in enumerate(names)}
    cam_ids = list(rs.cameras)
    problem = BundleProblem(cameras=[rs.cameras[c] for c in cam_ids], poses=poses,
                            image_camera=np.array([cam_ids.index(rs.image_camera[n]) for n in names]),
                            points_in_world=sc.points_in_world + rng.normal(0, point_sigma, sc.points_in_world.shape),
                            obs_image=np.array([index[n] for n in sc.obs_image]), obs_point=sc.obs_point,
                            obs_pixels=sc.obs_pixels)
    frames: dict = {}
    for n in names:
        frames.setdefault(rs.image_frame[n], []).append(index[n])
    return problem, names, frames

"""Synthetic multi-view scenes for reconstruction and refinement tests and benchmarks.

Points lie all around the cameras (directions uniform on the sphere, distances in [near, far]
metres), so with a wide-angle sphere-model camera about half of the observations have z < 0.
Cameras sit near the origin (centres Gaussian with `spread` metres) with random orientations.
Observations: projection through the sphere model, Gaussian pixel noise, kept when inside the image
and the model's domain.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.camera import so3
from calib.camera.sphere import SphereCamera, project_in_cam


@dataclass(frozen=True)
class Scene:
    camera: SphereCamera
    points_in_world: np.ndarray  # (P, 3)
    poses: dict[str, tuple[np.ndarray, np.ndarray]]  # image -> (R_cam_from_world, t_cam_from_world)
    obs_image: np.ndarray  # (M,) object str
    obs_point: np.ndarray  # (M,) int, index into points_in_world (also the track id)
    obs_pixels: np.ndarray  # (M, 2), noisy
    noise_px: float

    def tracks(self, outlier_fraction: float = 0.0, rng: np.random.Generator | None = None):
        """The observations as omnisfm Tracks (track id = point index); optionally replace a
        fraction of them by uniformly random pixels."""
        from omnisfm.sfm.tracks import Tracks

        px = self.obs_pixels.copy()
        if outlier_fraction > 0:
            rng = rng or np.random.default_rng(0)
            bad = rng.random(len(px)) < outlier_fraction
            px[bad] = rng.uniform([0, 0], [self.camera.width - 1, self.camera.height - 1], size=(int(bad.sum()), 2))
        return Tracks(self.obs_image.copy(), self.obs_point.copy(), px, np.full(len(px), "", dtype=object))


def perturb_rays(rays: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Rotate each unit ray (N, 3) by a Gaussian tangent vector, sigma radians per tangent axis."""
    a = np.eye(3)[np.argmin(np.abs(rays), axis=1)]
    b1 = np.cross(rays, a)
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    b2 = np.cross(rays, b1)
    n = rng.normal(scale=sigma, size=(len(rays), 2))
    th = np.linalg.norm(n, axis=1, keepdims=True)
    v = (n[:, :1] * b1 + n[:, 1:] * b2) / np.maximum(th, 1e-300)
    return np.cos(th) * rays + np.sin(th) * v


def default_camera(xi: float = 0.9, f: float = 300.0, size: int = 1000) -> SphereCamera:
    return SphereCamera(width=size, height=size, xi=xi, fx=f, fy=f, cx=size / 2, cy=size / 2)


def random_scene(camera: SphereCamera, *, n_points: int = 500, n_images: int = 5, near: float = 2.0,
                 far: float = 8.0, spread: float = 0.5, noise_px: float = 1.0, seed: int = 0,
                 rotation_sigma: float = 0.5) -> Scene:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n_points, 3))
    P = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(near, far, size=(n_points, 1))
    poses = {}
    for i in range(n_images):
        R = so3.exp(rng.normal(size=3) * rotation_sigma)
        C = rng.normal(size=3) * spread
        poses[f"im{i:02d}"] = (R, -R @ C)
    img, idx, uv = [], [], []
    for name, (R, t) in poses.items():
        px, ok = camera.project_world(P, R, t)
        ok &= camera.in_image(px)
        noisy = px + rng.normal(scale=noise_px, size=px.shape)
        ok &= camera.in_image(noisy)
        k = np.flatnonzero(ok)
        img += [name] * len(k)
        idx.append(k)
        uv.append(noisy[k])
    return Scene(camera, P, poses, np.array(img, dtype=object), np.concatenate(idx), np.vstack(uv), noise_px)


def behind_fraction(scene: Scene) -> float:
    """Share of the observations with z < 0 in the camera frame."""
    z = [(scene.points_in_world[scene.obs_point[scene.obs_image == n]] @ R.T + t)[:, 2]
         for n, (R, t) in scene.poses.items()]
    return float(np.mean(np.concatenate(z) < 0))


@dataclass(frozen=True)
class RayViews:
    """Exact rays of points seen by V central cameras: x_cam = R_cam_from_world X + t."""
    R_cams_from_world: np.ndarray  # (V, 3, 3)
    t_cams_from_world: np.ndarray  # (V, 3)
    centres_in_world: np.ndarray  # (V, 3)
    points_in_world: np.ndarray  # (N, 3)
    rays_in_cams: np.ndarray  # (N, V, 3) unit


def random_ray_views(rng: np.random.Generator, n_points: int, n_views: int, *, near: float = 2.0,
                     far: float = 8.0, first_at_origin: bool = False, rotation_sigma: float | None = None,
                     unit_baseline: bool = False, around_first: bool = False) -> RayViews:
    """Random cameras and points all around them (directions uniform on the sphere, distances
    uniform in [near, far]), so that about half of the rays have z < 0.

    Cameras (all but the first when `first_at_origin`, which is then the world frame): rotations
    uniform on SO(3), or exp of a Gaussian rotation vector with `rotation_sigma` rad per axis;
    centres Gaussian (unit length with `unit_baseline`). Points around the world origin, or around
    the first camera's centre with `around_first`. Draw order: rotations, centres, directions,
    distances (one generator, so a seed fixes the scene)."""
    from scipy.spatial.transform import Rotation

    k = n_views - 1 if first_at_origin else n_views
    if rotation_sigma is None:
        R = Rotation.random(k, random_state=int(rng.integers(1 << 31))).as_matrix().reshape(k, 3, 3)
    else:
        R = np.array([Rotation.from_rotvec(rng.normal(size=3) * rotation_sigma).as_matrix() for _ in range(k)])
    C = rng.normal(size=(k, 3))
    if unit_baseline:
        C /= np.linalg.norm(C, axis=1, keepdims=True)
    if first_at_origin:
        R, C = np.concatenate([np.eye(3)[None], R]), np.concatenate([np.zeros((1, 3)), C])
    t = -np.einsum("vij,vj->vi", R, C)
    d = rng.normal(size=(n_points, 3))
    X = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(near, far, size=(n_points, 1))
    if around_first:
        X = X @ R[0] + C[0]  # R_0^T d + C_0: the directions are in the first camera's frame
    P = np.einsum("vij,nj->nvi", R, X) + t
    return RayViews(R, t, C, X, P / np.linalg.norm(P, axis=2, keepdims=True))


def observed_scene(seed: int, n_images: int = 5, n_points: int = 300, xi: float = 0.9, f: float = 300.0):
    """A bundle-adjustment scene: a 1000 x 1000 sphere camera (xi, f), n_images poses (yaw uniform,
    tilt 0.15 rad, centres within 1 m, 0.3 m in height) and points 4-8 m away between -32 and 30
    degrees of elevation, so that about 40 % of the observations have z < 0. Returns (camera,
    poses [(R_cam_from_world, t_cam_from_world)], points_in_world (P, 3), obs_image (M,),
    obs_point (M,), exact pixels (M, 2), z < 0 mask (M,)); every point is seen at least twice."""
    rng = np.random.default_rng(seed)
    cam = SphereCamera(width=1000, height=1000, xi=xi, fx=f, fy=f, cx=500.0, cy=500.0)
    poses = []
    for _ in range(n_images):
        R_wc = so3.rot_z(rng.uniform(-np.pi, np.pi)) @ so3.exp(rng.normal(0, 0.15, 3))
        C = rng.uniform(-1, 1, 3) * np.array([1.0, 1.0, 0.3])
        poses.append((R_wc.T, -R_wc.T @ C))
    az = rng.uniform(-np.pi, np.pi, n_points)
    el = np.radians(rng.uniform(-32, 30, n_points))
    r = rng.uniform(4, 8, n_points)
    X = np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)])
    oi, op, uv, zneg = [], [], [], []
    for i, (R, t) in enumerate(poses):
        xc = X @ R.T + t
        pr = project_in_cam(cam.params, xc)
        idx = np.flatnonzero(pr.valid & cam.in_image(pr.pixels))
        oi.append(np.full(len(idx), i))
        op.append(idx)
        uv.append(pr.pixels[idx])
        zneg.append(xc[idx, 2] < 0)
    oi, op, uv, zneg = (np.concatenate(a) for a in (oi, op, uv, zneg))
    seen = np.bincount(op, minlength=n_points) >= 2
    keep = seen[op]
    remap = -np.ones(n_points, int)
    remap[seen] = np.arange(seen.sum())
    return cam, poses, X[seen], oi[keep], remap[op[keep]], uv[keep], zneg[keep]

"""Rendered image sequences of a textured room, with the true poses: the image -> features ->
matches -> mapping -> refinement chain measured against the truth.

The room is the axis-aligned box [0, L] x [-W/2, W/2] x [-H/2, H/2] (metres, world frame) seen
from inside. Each of its six faces carries a procedurally generated texture (seeded numpy
Generator): band-pass noise at three scales pushed through a steep sigmoid (blobs and sharp
edges, which SIFT finds at many scales) plus random rectangles and discs, `texels_per_metre`
texels per metre, grey levels 0..255. Every output pixel is lifted to its ray by the exact
inverse of the sphere model (SphereCamera.unproject), the ray is intersected with the box (the
nearest face along the ray: from inside, exactly one), and the texture is sampled bilinearly;
`supersample` x `supersample` samples per pixel are averaged. Pixels whose ray is invalid, or
outside `mask` (H, W) bool, are `outside_level`.

Cameras: `catadioptric_sequence` moves a sphere-model catadioptric camera (axis vertical,
world +z, as a mirror camera on a robot) along the room; `dual_fisheye_sequence` moves a 360
camera made of two back-to-back fisheyes (the second rotated by pi about its y axis, both centres
at the rig centre). Both return the images and the true cam_from_world poses.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calib.camera import so3
from calib.camera.sphere import SphereCamera

__all__ = ["Room", "make_room", "render_room", "catadioptric_sequence", "dual_fisheye_sequence",
           "dual_fisheye_cameras"]


@dataclass(frozen=True)
class Room:
    size: tuple[float, float, float]  # L, W, H metres
    textures: tuple[np.ndarray, ...]  # 6 float32 (rows, cols) grey textures: -x, +x, -y, +y, -z, +z
    texels_per_metre: float

    @property
    def lo(self) -> np.ndarray:
        L, W, H = self.size
        return np.array([0.0, -W / 2, -H / 2])

    @property
    def hi(self) -> np.ndarray:
        L, W, H = self.size
        return np.array([L, W / 2, H / 2])


# face k = 2 * axis + (0 for the low side, 1 for the high side); texture axes: the other two world axes
_TEX_AXES = {0: (1, 2), 1: (0, 2), 2: (0, 1)}


def _texture(rows: int, cols: int, rng: np.random.Generator) -> np.ndarray:
    from scipy.ndimage import gaussian_filter

    img = np.zeros((rows, cols), np.float32)
    for sigma, w in ((1.5, 0.5), (4.0, 1.0), (10.0, 1.0)):
        n = gaussian_filter(rng.normal(size=(rows, cols)).astype(np.float32), sigma)
        img += w * n / (n.std() + 1e-9)
    img = 255.0 / (1.0 + np.exp(-2.5 * img / (img.std() + 1e-9)))
    for _ in range(max(1, rows * cols // 4000)):
        r, c = rng.integers(0, rows), rng.integers(0, cols)
        h, w = rng.integers(3, 25, size=2)
        level = float(rng.choice([20.0, 235.0]))
        if rng.random() < 0.5:
            img[r:r + h, c:c + w] = level
        else:
            yy, xx = np.ogrid[:rows, :cols]
            img[(yy - r) ** 2 + (xx - c) ** 2 < (h / 2) ** 2] = level
    return img.astype(np.float32)


def make_room(length: float = 8.0, width: float = 4.0, height: float = 3.0, texels_per_metre: float = 80.0,
              seed: int = 0) -> Room:
    rng = np.random.default_rng(seed)
    size = (length, width, height)
    tex = []
    for axis in range(3):
        a, b = _TEX_AXES[axis]
        for _side in range(2):
            tex.append(_texture(int(np.ceil(size[b] * texels_per_metre)) + 2,
                                int(np.ceil(size[a] * texels_per_metre)) + 2, rng))
    return Room(size, tuple(tex), texels_per_metre)


def _sample(room: Room, C: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Grey level seen along world-frame directions d (N, 3) from C (3,) inside the room."""
    lo, hi = room.lo, room.hi
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.where(d > 0, hi, lo)
        t = (bound - C) / d
    t = np.where(np.isfinite(t) & (t > 0), t, np.inf)
    axis = np.argmin(t, axis=1)
    tt = t[np.arange(len(d)), axis]
    P = C + tt[:, None] * d
    out = np.zeros(len(d), np.float32)
    for ax in range(3):
        a, b = _TEX_AXES[ax]
        for side in range(2):
            sel = np.flatnonzero((axis == ax) & ((d[:, ax] > 0) == bool(side)))
            if len(sel) == 0:
                continue
            tex = room.textures[2 * ax + side]
            x = (P[sel, a] - lo[a]) * room.texels_per_metre
            y = (P[sel, b] - lo[b]) * room.texels_per_metre
            x0 = np.clip(np.floor(x).astype(int), 0, tex.shape[1] - 2)
            y0 = np.clip(np.floor(y).astype(int), 0, tex.shape[0] - 2)
            fx = np.clip(x - x0, 0, 1)
            fy = np.clip(y - y0, 0, 1)
            out[sel] = ((1 - fx) * (1 - fy) * tex[y0, x0] + fx * (1 - fy) * tex[y0, x0 + 1]
                        + (1 - fx) * fy * tex[y0 + 1, x0] + fx * fy * tex[y0 + 1, x0 + 1])
    return out


def render_room(camera: SphereCamera, room: Room, R_cam_from_world, t_cam_from_world, *, supersample: int = 1,
                mask: np.ndarray | None = None, outside_level: int = 0) -> np.ndarray:
    """(H, W) uint8 image of the room (see the module docstring)."""
    R = np.asarray(R_cam_from_world, float)
    C = -R.T @ np.asarray(t_cam_from_world, float)
    h, w = camera.height, camera.width
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    acc = np.zeros(h * w, np.float64)
    valid = np.zeros(h * w, bool)
    vv, uu = np.mgrid[0:h, 0:w]
    for dy in offs:
        for dx in offs:
            px = np.column_stack([uu.ravel() + dx, vv.ravel() + dy]).astype(float)
            rays, ok = camera.unproject(px)
            val = np.zeros(len(px), np.float32)
            if ok.any():
                val[ok] = _sample(room, C, rays[ok] @ R)
            acc += val
            valid |= ok
    img = (acc / supersample ** 2).reshape(h, w)
    keep = valid.reshape(h, w) if mask is None else valid.reshape(h, w) & mask
    img = np.where(keep, img, outside_level)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _path(room: Room, n: int, i: int) -> np.ndarray:
    L, W, H = room.size
    s = i / max(n - 1, 1)
    return np.array([0.25 * L + 0.5 * L * s, 0.25 * W * np.sin(2 * np.pi * s), 0.1 * H * np.cos(3 * s)])


def catadioptric_sequence(camera: SphereCamera, room: Room, n_frames: int, *, supersample: int = 1,
                          mask: np.ndarray | None = None):
    """Frames of a catadioptric camera (optical axis world +z, slowly turning about it) moving
    along the middle half of the room. Returns (images name -> (H, W) uint8, poses name ->
    (R_cam_from_world, t_cam_from_world))."""
    images, poses = {}, {}
    for i in range(n_frames):
        C = _path(room, n_frames, i)
        R_world_from_cam = so3.exp(np.array([0.03 * np.sin(i / 3), 0.03 * np.cos(i / 4), 0.2 * i / max(n_frames, 1)]))
        R = R_world_from_cam.T
        name = f"frame{i:04d}.png"
        poses[name] = (R, -R @ C)
        images[name] = render_room(camera, room, R, -R @ C, supersample=supersample, mask=mask)
    return images, poses


def dual_fisheye_cameras(size: int = 480, fov_deg: float = 190.0) -> tuple[SphereCamera, np.ndarray]:
    """One lens of a dual-fisheye 360 camera (sphere model, xi 1, the image circle of radius
    0.48 size at fov_deg / 2 off axis) and R_cam2_from_cam1 of the back lens (pi about y)."""
    th = np.radians(fov_deg / 2)
    xi = 1.0
    f = 0.48 * size / (np.sin(th) / (np.cos(th) + xi))
    cam = SphereCamera(width=size, height=size, xi=xi, fx=f, fy=f, cx=size / 2, cy=size / 2)
    return cam, so3.exp(np.array([0.0, np.pi, 0.0]))


def dual_fisheye_sequence(camera: SphereCamera, R_back_from_front: np.ndarray, room: Room, n_frames: int, *,
                          supersample: int = 1):
    """Frames of a dual-fisheye 360 camera (front lens looking along the room's +y wall
    normal, i.e. sideways) moving along the room. Returns (front images, back images, poses of
    the front lens, poses of the back lens), images name -> (H, W) uint8, poses name ->
    (R_cam_from_world, t_cam_from_world)."""
    r = 0.48 * camera.width
    vv, uu = np.mgrid[0:camera.height, 0:camera.width]
    circle = (uu - camera.cx) ** 2 + (vv - camera.cy) ** 2 <= r * r
    R_front_base = so3.exp(np.array([np.pi / 2, 0.0, 0.0]))  # cam_from_world: camera z = world +y
    front, back, pf, pb = {}, {}, {}, {}
    for i in range(n_frames):
        C = _path(room, n_frames, i)
        yaw = so3.exp(np.array([0.03 * np.sin(i / 3), 0.03 * np.cos(i / 4), 0.2 * i / max(n_frames, 1)]))
        R_front = R_front_base @ yaw.T
        R_back = R_back_from_front @ R_front
        name = f"frame{i:04d}.png"
        pf[name] = (R_front, -R_front @ C)
        pb[name] = (R_back, -R_back @ C)
        front[name] = render_room(camera, room, *pf[name], supersample=supersample, mask=circle)
        back[name] = render_room(camera, room, *pb[name], supersample=supersample, mask=circle)
    return front, back, pf, pb

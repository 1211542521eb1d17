"""Render what a sphere-model camera sees of a textured calibration target (synthetic images).

Every output pixel is sampled `supersample` x `supersample` times at regularly spaced points
inside the pixel (pixel (0, 0) covers [-0.5, 0.5]^2). Each sample is lifted to a ray with the
exact inverse of the camera model (SphereCamera.unproject: Newton undistortion to 1e-12, then
the sphere lift), the ray is intersected with every face of the target (each face a
textured rectangle, the sheet of calib.targets.Face.extent, in the target frame) and the nearest
hit gives the texel (nearest texel of a texture whose texel boundaries lie on the square
boundaries, so square edges are exact). Rays that hit nothing see the background: a plain grey
level or a smooth low-contrast pattern of the ray direction ("texture"). Faces are visible from
both sides (seen from behind, a board appears mirrored).

Then, in this order: the catadioptric mask per sample (outside the mirror circle and inside the
central blind disc the image is `outside_level`), averaging of the samples, Gaussian blur
(`blur_sigma` px), vignetting (gain 1 - vignetting * (r / r_ref)^2, r from the mask centre,
r_ref the mirror radius or the half diagonal), Gaussian sensor noise (`noise_sigma` grey levels,
numpy Generator seeded by `seed`) and rounding to uint8. Fully deterministic for a given seed.

Texture grey levels 0 (black) and 255 (white) map to `black` and `white`.
"""
from __future__ import annotations

import numpy as np

from calib.camera.sphere import SphereCamera
from calib.targets.definitions import Target, load_target


class _FaceTex:
    def __init__(self, face, px_per_square: int):
        self.face = face
        self.R = np.asarray(face.R_target_from_face, float)
        self.t = np.asarray(face.t_target_from_face, float)
        self.tex, self.x0, self.y0, self.tpm = face.texture(px_per_square)
        self.h, self.w = self.tex.shape
        self.flat = self.tex.ravel().astype(np.float32)


def trace(camera: SphereCamera, target: Target, R_cam_from_target, t_cam_from_target, pixels,
          px_per_square: int = 100, _faces=None):
    """Intersect the rays of `pixels` (N, 2) with the target's board faces.

    Returns (face_index (N,) int, -1 for no hit; hit point in the face frame (N, 2); texture grey
    value (N,) float, NaN for no hit; ray validity (N,))."""
    faces = _faces if _faces is not None else [_FaceTex(f, px_per_square) for f in target.faces if f.kind != "points"]
    rays, ok = camera.unproject(pixels)
    idx, xy, val, _ = _trace_rays(faces, rays, ok, R_cam_from_target, t_cam_from_target)
    return idx, xy, val, ok


def _trace_rays(faces, rays, ok, R_cam_from_target, t_cam_from_target):
    R = np.asarray(R_cam_from_target, float)
    t = np.asarray(t_cam_from_target, float)
    C = -R.T @ t
    d_t = rays @ R  # R^T d, rows: ray directions in the target frame
    n = len(rays)
    best = np.full(n, np.inf)
    idx = np.full(n, -1, int)
    xy = np.full((n, 2), np.nan)
    val = np.full(n, np.nan, np.float32)
    for k, f in enumerate(faces):
        o = f.R.T @ (C - f.t)
        df = d_t @ f.R
        with np.errstate(all="ignore"):
            lam = -o[2] / df[:, 2]
            x = o[0] + lam * df[:, 0]
            y = o[1] + lam * df[:, 1]
            c = np.floor((x - f.x0) * f.tpm)
            r = np.floor((y - f.y0) * f.tpm)
        hit = ok & (lam > 0) & (lam < best) & (c >= 0) & (c < f.w) & (r >= 0) & (r < f.h)
        if not hit.any():
            continue
        best[hit] = lam[hit]
        idx[hit] = k
        xy[hit, 0], xy[hit, 1] = x[hit], y[hit]
        val[hit] = f.flat[r[hit].astype(np.int64) * f.w + c[hit].astype(np.int64)]
    return idx, xy, val, d_t


def _background(rays_target: np.ndarray, kind: str, level: float) -> np.ndarray:
    if kind == "plain":
        return np.full(len(rays_target), level, np.float32)
    with np.errstate(all="ignore"):
        az = np.arctan2(rays_target[:, 1], rays_target[:, 0])
        el = np.arcsin(np.clip(rays_target[:, 2], -1, 1))
    pat = 0.6 * np.sin(3 * az) * np.cos(2 * el) + 0.4 * np.sin(5 * el + 1.0)
    return (level + 45.0 * pat).astype(np.float32)


def render(camera: SphereCamera, target: Target | str, R_cam_from_target, t_cam_from_target, *,
           supersample: int = 3, blur_sigma: float = 0.0, noise_sigma: float = 0.0, vignetting: float = 0.0,
           mirror_radius: float | None = None, blind_radius: float | None = None, center=None,
           background: str = "texture", background_level: float = 120.0, black: float = 25.0,
           white: float = 230.0, outside_level: float = 6.0, px_per_square: int = 100, seed: int = 0,
           max_samples_per_chunk: int = 1 << 20) -> np.ndarray:
    """Grayscale uint8 image (H, W) of `target` seen by `camera` at cam_from_target (R, t).

    mirror_radius / blind_radius (pixels, around `center`, default (cx, cy)) give the dark outside
    of a catadioptric mirror and its central blind spot; see the module docstring for the rest."""
    if isinstance(target, str):
        target = load_target(target)
    s = int(supersample)
    if s < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    if background not in ("plain", "texture"):
        raise ValueError(f"background must be 'plain' or 'texture', got {background!r}")
    W, H = int(camera.width), int(camera.height)
    cxm, cym = (camera.cx, camera.cy) if center is None else (float(center[0]), float(center[1]))
    faces = [_FaceTex(f, px_per_square) for f in target.faces if f.kind != "points"]
    R = np.asarray(R_cam_from_target, float)
    offs = (np.arange(s) + 0.5) / s - 0.5
    ou, ov = (a.ravel() for a in np.meshgrid(offs, offs))
    rows_per_chunk = max(1, max_samples_per_chunk // (W * s * s))
    out = np.empty((H, W), np.float32)
    for r0 in range(0, H, rows_per_chunk):
        r1 = min(H, r0 + rows_per_chunk)
        vv, uu = np.mgrid[r0:r1, 0:W]
        pu = (uu.reshape(-1, 1) + ou).ravel()
        pv = (vv.reshape(-1, 1) + ov).ravel()
        pix = np.stack([pu, pv], axis=1)
        rays, ok = camera.unproject(pix)
        idx, _, val, d_t = _trace_rays(faces, rays, ok, R, t_cam_from_target)
        g = black + (white - black) * (val / 255.0)
        miss = idx < 0
        if miss.any():
            g[miss] = _background(np.nan_to_num(d_t[miss]), background, background_level)
        g[~ok] = outside_level
        if mirror_radius is not None or blind_radius is not None:
            rr = np.hypot(pu - cxm, pv - cym)
            if mirror_radius is not None:
                g[rr > mirror_radius] = outside_level
            if blind_radius is not None:
                g[rr < blind_radius] = outside_level
        out[r0:r1] = g.reshape(r1 - r0, W, s * s).mean(axis=2)
    if blur_sigma and blur_sigma > 0:
        import cv2

        out = cv2.GaussianBlur(out, (0, 0), sigmaX=float(blur_sigma), borderType=cv2.BORDER_REPLICATE)
    if vignetting:
        vv, uu = np.mgrid[0:H, 0:W]
        r_ref = mirror_radius if mirror_radius else 0.5 * np.hypot(W, H)
        gain = np.clip(1.0 - vignetting * (np.hypot(uu - cxm, vv - cym) / r_ref) ** 2, 0.0, None)
        out = out * gain.astype(np.float32)
    if noise_sigma and noise_sigma > 0:
        rng = np.random.default_rng(seed)
        out = out + rng.normal(scale=noise_sigma, size=out.shape).astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def visible_corners(camera: SphereCamera, target: Target, R_cam_from_target, t_cam_from_target,
                    mirror_radius: float | None = None, blind_radius: float | None = None, center=None,
                    margin_px: float = 0.0):
    """Ids, labels, projected pixels of the target's corners that lie in the image (and inside the
    mirror, outside the blind disc) and face the camera unoccluded by another face: the ground
    truth for detection tests. Returns (ids, labels, pixels, points)."""
    R = np.asarray(R_cam_from_target, float)
    t = np.asarray(t_cam_from_target, float)
    ids, labels, P = target.ids, target.labels, target.points
    px, valid = camera.project_world(P, R, t)
    valid &= camera.in_image(px, margin=-margin_px)
    cxm, cym = (camera.cx, camera.cy) if center is None else center
    rr = np.hypot(px[:, 0] - cxm, px[:, 1] - cym)
    if mirror_radius is not None:
        valid &= rr < mirror_radius - margin_px
    if blind_radius is not None:
        valid &= rr > blind_radius + margin_px
    # Unoccluded: the ray through the projected pixel hits the corner's own face first.
    sel = np.flatnonzero(valid)
    if len(sel):
        board_faces = [f for f in target.faces if f.kind != "points"]
        idx, xy, _, ok = trace(camera, target, R, t, px[sel])
        for k, i in enumerate(sel):
            f = idx[k]
            if f < 0 or board_faces[f].label != labels[i]:
                valid[i] = False
    return ids[valid], labels[valid], px[valid], P[valid]


def visible_markers(camera: SphereCamera, target: Target, R_cam_from_target, t_cam_from_target,
                    mirror_radius: float | None = None, blind_radius: float | None = None, center=None,
                    margin_px: float = 4.0, partly: bool = False) -> set[int]:
    """Ids of the ChArUco markers that are fully visible: their whole outline (6 points per side)
    projects into the image, inside the mirror and outside the blind disc by `margin_px`, and is
    not occluded by another face. partly=True: the markers of which any point of a 7 x 7 grid
    over the marker (outline included) is visible so (margin 0): a detected id outside this set is
    a false id. The ground truth for marker detection tests."""
    R = np.asarray(R_cam_from_target, float)
    t = np.asarray(t_cam_from_target, float)
    cxm, cym = (camera.cx, camera.cy) if center is None else (float(center[0]), float(center[1]))
    margin = 0.0 if partly else float(margin_px)
    s = np.linspace(0, 1, 6 if not partly else 7)
    if partly:
        a, b = (x.ravel() for x in np.meshgrid(s, s))
    else:  # the outline: the four sides
        a = np.r_[s, np.ones_like(s), s[::-1], np.zeros_like(s)]
        b = np.r_[np.zeros_like(s), s, np.ones_like(s), s[::-1]]
    board_faces = [f for f in target.faces if f.kind != "points"]
    out: set[int] = set()
    for fi, f in enumerate(board_faces):
        if f.kind != "charuco":
            continue
        board = f.charuco_board()
        for mid, obj in zip(np.asarray(board.getIds()).ravel(), board.getObjPoints()):
            P = np.asarray(obj, float).reshape(4, 3)  # corners in order: (0, 0), (1, 0), (1, 1), (0, 1)
            X = P[0] + a[:, None] * (P[1] - P[0]) + b[:, None] * (P[3] - P[0])
            px, ok = camera.project_world(X @ f.R_target_from_face.T + f.t_target_from_face, R, t)
            ok &= camera.in_image(px, margin=-margin)
            r = np.hypot(px[:, 0] - cxm, px[:, 1] - cym)
            if mirror_radius is not None:
                ok &= r < mirror_radius - margin
            if blind_radius is not None:
                ok &= r > blind_radius + margin
            if not (ok.any() if partly else ok.all()):
                continue
            idx = np.full(len(px), -2)
            idx[ok] = trace(camera, target, R, t, px[ok])[0]
            hit = idx == fi
            if hit.any() if partly else hit.all():
                out.add(int(mid))
    return out

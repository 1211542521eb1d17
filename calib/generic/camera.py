"""The generic camera (Ramalingam and Sturm 2017, Sect. 1): a table of rays, one per sample point.

A ``GenericCamera`` holds, for n sample points (pixels), the pixel coordinates ``pixels`` (n, 2)
(pixels; (0, 0) is the centre of the top-left pixel, as in calib.camera), the ray ``origins``
(n, 3) (metres) and unit ``directions`` (n, 3) in the camera frame, the ``kind`` ("central" |
"axial" | "non-central") and a ``segments`` label (n,) int: samples of different segments are
never interpolated together (a rig of several cameras is one generic camera whose images are put
side by side, one segment each).

Rays at non-integer pixels (Sect. 1: "continuity assumptions ... by interpolation"): barycentric
interpolation over a Delaunay triangulation of each segment's sample pixels; origins are
interpolated linearly, directions linearly then re-normalised. Pixels outside the convex hull of
every segment's samples have no ray (NaN, valid False). At a sample pixel the ray is the sample's.

Projection of 3D points (Sect. 1: "can be solved analogously, by interpolation"): for each point
the sample whose half-ray passes closest to it, then a damped Gauss-Newton refinement of the pixel
minimising the distance from the point to the interpolated ray. Points at a final distance above
the tolerance (no ray sees them) get NaN and valid False.

File format (``save`` / ``load``), a NumPy ``.npz`` archive (no pickled objects) with the arrays:

    format      str   "omnisfm-generic-camera"
    version     int   1
    kind        str   "central" | "axial" | "non-central"
    pixels      float64 (n, 2)   sample pixel coordinates
    origins     float64 (n, 3)   ray origins, camera frame, metres
    directions  float64 (n, 3)   unit ray directions, camera frame
    segments    int64   (n,)     interpolation segment of each sample (0 for a single image)

``save`` writes to a temporary file in the target's folder, then renames it over the target
(os.replace), so a reader never sees a partial file. ``load`` raises InputError (one line) on a
missing or malformed file.
"""
from __future__ import annotations

import logging
import os
import tempfile
import zipfile
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import Delaunay, QhullError

from calib.optim.blas import single_threaded_blas
from calib.camera import SphereCamera
from calib.errors import InputError

__all__ = ["GenericCamera", "FORMAT_NAME", "FORMAT_VERSION", "classify_centres"]

log = logging.getLogger(__name__)

FORMAT_NAME = "omnisfm-generic-camera"
FORMAT_VERSION = 1
KINDS = ("central", "axial", "non-central")


def classify_centres(centres: np.ndarray, tol: float = 1e-9) -> str:
    """Kind of a rig from its camera centres (k, 3) (metres): "central" if all coincide within tol,
    "axial" if they lie on one line within tol (always so for two cameras), else "non-central"."""
    C = np.asarray(centres, float)
    if C.ndim != 2 or C.shape[1] != 3 or len(C) < 1:
        raise InputError(f"classify_centres: centres must be (k>=1, 3), got {C.shape}")
    X = C - C.mean(axis=0)
    s = np.linalg.svd(X, compute_uv=False) if len(C) > 1 else np.zeros(1)
    if s[0] <= tol:
        return "central"
    if len(s) < 2 or s[1] <= tol:
        return "axial"
    return "non-central"


def _triangulation(px: np.ndarray):
    """Delaunay triangulation of pixels (k, 2), or None when they are fewer than 3 or collinear."""
    if len(px) < 3:
        return None
    try:
        return Delaunay(px)
    except QhullError:
        return None


@dataclass(frozen=True)
class GenericCamera:
    """A generic camera: rays per sample pixel (see the module docstring for frames and units)."""

    pixels: np.ndarray
    origins: np.ndarray
    directions: np.ndarray
    kind: str
    segments: np.ndarray | None = None

    def __post_init__(self):
        px = np.array(self.pixels, dtype=float)
        o = np.array(self.origins, dtype=float)
        d = np.array(self.directions, dtype=float)
        n = len(px)
        if px.ndim != 2 or px.shape[1] != 2 or o.shape != (n, 3) or d.shape != (n, 3) or n < 1:
            raise InputError(f"GenericCamera: need pixels (n, 2), origins (n, 3), directions (n, 3), "
                             f"n >= 1; got {px.shape}, {o.shape}, {d.shape}")
        if not (np.all(np.isfinite(px)) and np.all(np.isfinite(o)) and np.all(np.isfinite(d))):
            raise InputError(f"GenericCamera: pixels / origins / directions ({n} samples) not all finite")
        nrm = np.linalg.norm(d, axis=1)
        if np.any(nrm < 1e-12):
            raise InputError(f"GenericCamera: {int(np.sum(nrm < 1e-12))} of {n} directions are zero")
        if self.kind not in KINDS:
            raise InputError(f"GenericCamera: kind must be one of {KINDS}, got {self.kind!r}")
        seg = np.zeros(n, dtype=np.int64) if self.segments is None else np.array(self.segments)
        if seg.shape != (n,) or not np.issubdtype(seg.dtype, np.integer):
            raise InputError(f"GenericCamera: segments must be integers of shape ({n},), got "
                             f"{seg.shape} {seg.dtype}")
        seg = seg.astype(np.int64)
        for s in np.unique(seg):
            p = px[seg == s]
            if len(np.unique(p, axis=0)) != len(p):
                raise InputError(f"GenericCamera: segment {s} has repeated sample pixels")
        renorm = np.abs(nrm - 1.0) > 4e-16
        d[renorm] /= nrm[renorm, None]
        for name, arr in (("pixels", px), ("origins", o), ("directions", d), ("segments", seg)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    # ------------------------------------------------------------------ basics
    @property
    def n(self) -> int:
        return int(len(self.pixels))

    @property
    def centre(self) -> np.ndarray | None:
        """The common origin of a central camera's rays (mean of the origins), else None."""
        return self.origins.mean(axis=0) if self.kind == "central" else None

    @cached_property
    def _triangulations(self):
        out = []
        for s in np.unique(self.segments):
            idx = np.flatnonzero(self.segments == s)
            out.append((int(s), idx, _triangulation(self.pixels[idx])))
        return out

    # ------------------------------------------------------------------ interpolation
    def _weights(self, px: np.ndarray, segment: int | None = None):
        """Sample indices (m, 3) and barycentric weights (m, 3) of query pixels (m, 2) (in the
        given segment only, if not None); rows of pixels outside every segment's hull have weights
        NaN (index 0)."""
        m = len(px)
        idx = np.zeros((m, 3), dtype=np.int64)
        w = np.full((m, 3), np.nan)
        todo = np.ones(m, dtype=bool)
        for seg, sample_idx, tri in self._triangulations:
            if segment is not None and seg != segment:
                continue
            if tri is None:
                # fewer than 3 samples (or collinear): only exact sample pixels have rays
                for k in sample_idx:
                    hit = todo & np.all(px == self.pixels[k], axis=1)
                    idx[hit] = k
                    w[hit] = (1.0, 0.0, 0.0)
                    todo &= ~hit
                continue
            if not np.any(todo):
                break
            q = px[todo]
            simplex = tri.find_simplex(q)
            inside = simplex >= 0
            T = tri.transform[simplex[inside]]
            b = np.einsum("mij,mj->mi", T[:, :2], q[inside] - T[:, 2])
            bw = np.concatenate([b, 1 - b.sum(axis=1, keepdims=True)], axis=1)
            rows = np.flatnonzero(todo)[inside]
            idx[rows] = sample_idx[tri.simplices[simplex[inside]]]
            w[rows] = bw
            todo[rows] = False
        return idx, w

    def rays(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rays at pixels (m, 2) (any real coordinates): origins (m, 3), unit directions (m, 3),
        valid (m,). Barycentric interpolation over the Delaunay triangulation of the sample pixels
        of one segment; invalid (NaN) outside every segment's convex hull."""
        px = np.asarray(pixels, dtype=float)
        if px.ndim != 2 or px.shape[1] != 2:
            raise InputError(f"GenericCamera.rays: pixels must be (m, 2), got {px.shape}")
        return self._rays(px)

    def _rays(self, px: np.ndarray, segment: int | None = None):
        idx, w = self._weights(px, segment)
        o = np.einsum("mk,mki->mi", w, self.origins[idx])
        d = np.einsum("mk,mki->mi", w, self.directions[idx])
        with np.errstate(all="ignore"):
            d = d / np.linalg.norm(d, axis=1, keepdims=True)
        valid = np.all(np.isfinite(d), axis=1) & np.all(np.isfinite(o), axis=1)
        o[~valid] = np.nan
        d[~valid] = np.nan
        return o, d, valid

    # ------------------------------------------------------------------ projection
    @staticmethod
    def _half_ray_residual(X, o, d):
        """Perpendicular offset (m, 3) of points X from half-rays (o, d): the offset to the nearest
        point of the half-line (the origin for points behind it)."""
        v = X - o
        along = np.einsum("mi,mi->m", v, d)
        return v - np.maximum(along, 0.0)[:, None] * d

    def _closest_samples(self, X: np.ndarray, sample_idx: np.ndarray, k: int,
                         chunk_elems: int = 2_000_000) -> np.ndarray:
        """Indices (m, k') (k' = min(k, len(sample_idx))) of the samples among sample_idx whose
        half-rays pass closest to each point (m, 3), closest first."""
        m = len(X)
        k = min(k, len(sample_idx))
        o, d = self.origins[sample_idx], self.directions[sample_idx]
        out = np.empty((m, k), dtype=np.int64)
        step = max(1, chunk_elems // max(len(sample_idx), 1))
        for a in range(0, m, step):
            V = X[a:a + step, None, :] - o[None]
            along = np.maximum(np.einsum("mni,ni->mn", V, d), 0.0)
            perp = V - along[..., None] * d[None]
            dist2 = np.einsum("mni,mni->mn", perp, perp)
            part = np.argpartition(dist2, k - 1, axis=1)[:, :k] if k < dist2.shape[1] else \
                np.tile(np.arange(dist2.shape[1]), (len(dist2), 1))
            order = np.argsort(np.take_along_axis(dist2, part, axis=1), axis=1)
            out[a:a + step] = sample_idx[np.take_along_axis(part, order, axis=1)]
        return out

    def _refine(self, X: np.ndarray, u0: np.ndarray, segment: int, max_iter: int):
        """Damped Gauss-Newton on the pixel u (m, 2) minimising the half-ray distance of points
        X (m, 3) to the interpolated rays of one segment; returns u and the final distances
        (inf where the pixel has no ray)."""
        scale = float(np.ptp(self.pixels, axis=0).max()) if self.n > 1 else 1.0
        h = 1e-6 * max(scale, 1.0)

        def resid(uu, XX):
            o, d, ok = self._rays(uu, segment)
            r = self._half_ray_residual(XX, o, d)
            cost = np.einsum("mi,mi->m", r, r)
            cost[~ok] = np.inf
            return r, cost

        u = u0.copy()
        act = np.arange(len(X))
        r, cost = resid(u, X)
        damp = np.full(len(act), 1e-6)
        for _ in range(max_iter):
            if len(act) == 0:
                break
            ua, Xa = u[act], X[act]
            J = np.empty((len(act), 3, 2))
            for k in range(2):
                du = np.zeros(2)
                du[k] = h
                rp, cp = resid(ua + du, Xa)
                rm, cm = resid(ua - du, Xa)
                fwd, bwd = np.isfinite(cp), np.isfinite(cm)
                Jk = np.where((fwd & bwd)[:, None], (rp - rm) / (2 * h),
                              np.where(fwd[:, None], (rp - r) / h, (r - rm) / h))
                Jk[~(fwd | bwd)] = 0.0
                J[:, :, k] = Jk
            JtJ = np.einsum("mik,mil->mkl", J, J)
            Jtr = np.einsum("mik,mi->mk", J, r)
            tr = np.maximum(np.trace(JtJ, axis1=1, axis2=2), 1e-30)
            new_u, new_cost, new_r = ua.copy(), cost.copy(), r.copy()
            improved = np.zeros(len(act), dtype=bool)
            for _try in range(10):
                A = JtJ + (damp * tr)[:, None, None] * np.eye(2)
                step = -np.linalg.solve(A, Jtr[..., None])[..., 0]
                cand = ua + step
                rc, cc = resid(cand, Xa)
                better = (cc < cost) & ~improved
                new_u[better], new_cost[better], new_r[better] = cand[better], cc[better], rc[better]
                damp = np.where(better, np.maximum(damp / 10, 1e-12), np.where(improved, damp, damp * 10))
                improved |= better
                if improved.all():
                    break
            moved = np.linalg.norm(new_u - ua, axis=1)
            u[act] = new_u
            keep = improved & (moved > 1e-13 * max(scale, 1.0)) & (new_cost > 0)
            act, cost, r, damp = act[keep], new_cost[keep], new_r[keep], damp[keep]
        o, d, ok = self._rays(u, segment)
        dist = np.linalg.norm(self._half_ray_residual(X, o, d), axis=1)
        dist[~ok] = np.inf
        return u, dist

    @single_threaded_blas
    def project(self, points: np.ndarray, *, rel_tol: float = 1e-7, abs_tol: float = 1e-9,
                max_iter: int = 50, n_starts: int = 3) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (m, 2) of camera-frame points (m, 3) and a validity flag (m,).

        Search and interpolation: in each segment, start at the ``n_starts`` samples whose
        half-rays pass closest to the point, minimise |r(u)|^2, r(u) = the point's offset from the
        interpolated half-ray at pixel u, by damped Gauss-Newton with a finite-difference Jacobian
        (vectorised over the points), and keep the best pixel. A point is seen (valid) when the
        final distance is at most abs_tol + rel_tol * (distance from the ray origin) (metres) and
        it lies ahead of the ray's origin by more than abs_tol (a ray origin itself, e.g. the
        centre of a central camera, is not seen); otherwise its pixel is NaN. A point seen at several pixels (e.g. by two cameras of a rig)
        gets the one of smallest distance.
        """
        X = np.asarray(points, dtype=float)
        if X.ndim != 2 or X.shape[1] != 3:
            raise InputError(f"GenericCamera.project: points must be (m, 3), got {X.shape}")
        m = len(X)
        finite = np.flatnonzero(np.all(np.isfinite(X), axis=1))
        Xf = X[finite]
        best_u = np.full((len(finite), 2), np.nan)
        best_d = np.full(len(finite), np.inf)
        best_s = np.zeros(len(finite), dtype=np.int64)
        for seg, sample_idx, _tri in self._triangulations:
            starts = self._closest_samples(Xf, sample_idx, n_starts)
            for j in range(starts.shape[1]):
                u, dist = self._refine(Xf, self.pixels[starts[:, j]], seg, max_iter)
                better = dist < best_d
                best_u[better], best_d[better], best_s[better] = u[better], dist[better], seg
        u_out = np.full((m, 2), np.nan)
        valid = np.zeros(m, dtype=bool)
        if len(finite):
            o = np.full((len(finite), 3), np.nan)
            d = np.full((len(finite), 3), np.nan)
            for seg in np.unique(best_s):
                sel = best_s == seg
                o[sel], d[sel], _ = self._rays(np.nan_to_num(best_u[sel]), int(seg))
            reach = np.linalg.norm(Xf - o, axis=1)
            ahead = np.einsum("mi,mi->m", Xf - o, d) > abs_tol
            ok = np.isfinite(best_d) & ahead & (best_d <= abs_tol + rel_tol * reach)
            valid[finite] = ok
            u_out[finite[ok]] = best_u[ok]
        return u_out, valid

    # ------------------------------------------------------------------ conversions
    @classmethod
    def from_sphere_camera(cls, cam: SphereCamera, pixels: np.ndarray) -> "GenericCamera":
        """Central generic camera from a calib.camera sphere model at sample pixels (n, 2): rays
        from SphereCamera.unproject, centre at the camera-frame origin. Pixels without a ray
        (outside the model's domain) are dropped (logged); InputError if none is left."""
        px = np.asarray(pixels, dtype=float)
        if px.ndim != 2 or px.shape[1] != 2:
            raise InputError(f"from_sphere_camera: pixels must be (n, 2), got {px.shape}")
        rays, ok = cam.unproject(px)
        if not np.any(ok):
            raise InputError(f"from_sphere_camera: none of the {len(px)} pixels has a ray")
        if not np.all(ok):
            log.info("from_sphere_camera: %d of %d pixels have no ray, dropped", int(np.sum(~ok)), len(px))
        return cls(px[ok], np.zeros((int(ok.sum()), 3)), rays[ok], "central")

    @classmethod
    def from_rig(cls, cams, cam_from_rig, pixels, *, tol: float = 1e-9) -> "GenericCamera":
        """One generic camera from a rig of k sphere cameras (Sect. 1: a stereo system is a single
        camera). cams: k SphereCamera; cam_from_rig: k pairs (R_cam_from_rig (3, 3),
        t_cam_from_rig (3,)); pixels: k arrays (n_k, 2). Frame: the rig frame. Camera k's rays
        have origin its centre -R^T t and direction R^T d; its pixels are shifted by
        x_offset_k = sum of the widths of cameras 0..k-1 (the images side by side) and form
        segment k. Kind from the centres (classify_centres): central if they coincide, axial if
        collinear (two cameras), else non-central."""
        cams = list(cams)
        poses = list(cam_from_rig)
        pxs = list(pixels)
        if not cams or len(poses) != len(cams) or len(pxs) != len(cams):
            raise InputError(f"from_rig: need as many poses and pixel arrays as cameras, got "
                             f"{len(cams)} cameras, {len(poses)} poses, {len(pxs)} pixel arrays")
        P, O, D, S, centres = [], [], [], [], []
        offset = 0.0
        for k, (cam, pose, px) in enumerate(zip(cams, poses, pxs)):
            try:
                R, t = (np.asarray(a, dtype=float) for a in pose)
            except (TypeError, ValueError):
                raise InputError(f"from_rig: pose {k} must be a pair (R, t)") from None
            px = np.asarray(px, dtype=float)
            if R.shape != (3, 3) or t.shape != (3,) or px.ndim != 2 or px.shape[1] != 2:
                raise InputError(f"from_rig: camera {k}: need R (3, 3), t (3,), pixels (n, 2); got "
                                 f"{R.shape}, {t.shape}, {px.shape}")
            if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
                raise InputError(f"from_rig: camera {k}: R_cam_from_rig is not a rotation")
            rays, ok = cam.unproject(px)
            c = -R.T @ t
            centres.append(c)
            q = px[ok].copy()
            q[:, 0] += offset
            P.append(q)
            O.append(np.tile(c, (len(q), 1)))
            D.append(rays[ok] @ R)  # R^T d for row vectors
            S.append(np.full(len(q), k, dtype=np.int64))
            offset += cam.width
        if sum(len(p) for p in P) == 0:
            raise InputError("from_rig: no pixel of any camera has a ray")
        kind = classify_centres(np.array(centres), tol)
        return cls(np.concatenate(P), np.concatenate(O), np.concatenate(D), kind, np.concatenate(S))

    # ------------------------------------------------------------------ files
    def save(self, path) -> None:
        """Write the camera to ``path`` (.npz, see the module docstring), atomically."""
        path = os.fspath(path)
        folder = os.path.dirname(os.path.abspath(path))
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=folder)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, format=np.array(FORMAT_NAME), version=np.array(FORMAT_VERSION),
                         kind=np.array(self.kind), pixels=self.pixels, origins=self.origins,
                         directions=self.directions, segments=self.segments)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @classmethod
    def load(cls, path) -> "GenericCamera":
        """Read a camera written by ``save``; InputError (one line) on a bad file."""
        path = os.fspath(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise InputError(f"generic camera file not found: {path}") from None
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
            raise InputError(f"not a generic camera .npz file: {path} ({type(e).__name__})") from None
        if not isinstance(data, dict):
            raise InputError(f"not a generic camera .npz file: {path}")
        missing = [k for k in ("format", "version", "kind", "pixels", "origins", "directions", "segments")
                   if k not in data]
        if missing:
            raise InputError(f"generic camera file {path} lacks {', '.join(missing)}")
        if data["format"].shape != () or str(data["format"]) != FORMAT_NAME:
            raise InputError(f"generic camera file {path}: format is not {FORMAT_NAME!r}")
        if data["version"].shape != () or int(data["version"]) != FORMAT_VERSION:
            raise InputError(f"generic camera file {path}: version {data['version']} is not {FORMAT_VERSION}")
        try:
            return cls(data["pixels"], data["origins"], data["directions"], str(data["kind"]),
                       data["segments"])
        except InputError as e:
            raise InputError(f"generic camera file {path}: {e}") from None
        except (TypeError, ValueError) as e:
            raise InputError(f"generic camera file {path}: bad arrays ({e})") from None

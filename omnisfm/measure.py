"""Measurement stage: planes, angles between them and point errors on a reconstructed scene.

`run(options, recon, target_points=None) -> Measurements`

Planes come from the points' face labels (the tracks' `plane` column, or the faces of a known
target) or, when no labels exist, from sequential RANSAC plane fitting (labels plane0, plane1...).
Each plane is fitted by total least squares (the normal is the smallest principal axis). With
per-point covariances C_i (from the refinement) the noise along the normal is s_i^2 = n^T C_i n
and the fit is weighted by 1 / s_i^2 (fit_plane); otherwise one s^2 is estimated from the
residuals. The normal's covariance is then
    Cov(n) = (sum_i (p_i - c)(p_i - c)^T / s_i^2)^+   (pseudo-inverse on the plane's tangent space)
With point covariances, the planarity variance factor sigma0^2 = sum chi2 / sum (N_k - 3) over the
planes (chi2 = sum_i r_i^2 / s_i^2) scales every Cov(n) unless `sigma_known` (the point
covariances are then taken as exact): a surface that is less flat, or points noisier than their
covariances say, widen the angles' sigmas. With the joint covariance of the points (from the
refinement, `run(..., joint=)`), the angles' variances are g^T Cov(X) g over all points; the
points' errors are then correlated through the poses and intrinsics, the plane fit absorbs part
of them and chi2 < dof is expected, so sigma0 only widens the sigmas (factor max(1, sigma0^2)).
and the angle between two planes, theta = acos(n_a . n_b), has to first order
    sigma_theta^2 = (n_b^T Cov(n_a) n_b + n_a^T Cov(n_b) n_a) / sin^2(theta)
(planes treated as independent). Angles are reported in [0, 180) using the normals as oriented by
the target or, without one, towards the cameras.

With the target's geometry (track id -> point in the target frame, metres) the reconstruction is
aligned to it by a similarity (Umeyama), so the point errors and plane residuals are in mm; without
it, lengths are in reconstruction units and `scale` says so.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from calib.errors import InputError
from omnisfm.io.reconstruction import Reconstruction

log = logging.getLogger(__name__)

MISMATCH_FRACTION = 0.02  # alignment RMS above this fraction of the target's size: not this target,
MISMATCH_SIGMAS = 5.0  # unless below this many times the RMS of the points' 1-sigma (noisy, e.g. two views)


@dataclass(frozen=True, kw_only=True)
class MeasureOptions:
    min_points: int = 3
    ransac_threshold: float | None = None  # plane inlier distance (recon units); None: 1 % of the scene size
    ransac_iterations: int = 500
    max_planes: int = 6
    seed: int = 0
    distances: tuple[tuple[int, int], ...] = ()  # track id pairs to measure
    sigma_known: bool = False  # True: the point covariances are exact (no scaling by sigma0)


@dataclass(frozen=True)
class Plane:
    label: str
    normal: np.ndarray  # (3,) unit, in the output frame
    offset: float  # n . x = offset
    n_points: int
    rms: float  # planarity residual (mm with a target, recon units otherwise)
    normal_cov: np.ndarray  # (3, 3)
    track_ids: np.ndarray
    chi2: float = float("nan")  # sum_i r_i^2 / (n^T C_i n) with point covariances C_i
    dof: int = 0  # n_points - 3


@dataclass(frozen=True)
class PlaneAngle:
    """The angle between the normals of two fitted planes, with its first-order 1-sigma."""
    planes: tuple[str, str]
    deg: float
    sigma_deg: float


@dataclass(frozen=True)
class Distance:
    """The distance between two reconstructed tracks, in mm with a target, else in units."""
    tracks: tuple[int, int]
    value: float
    unit: str  # "mm" or "units"


@dataclass(frozen=True)
class Measurements:
    planes: list[Plane]
    angles: list[PlaneAngle]
    scale: str  # "metric (aligned to the target)" or "arbitrary (reconstruction units)"
    point_errors_mm: np.ndarray | None = None  # per matched point after alignment
    distances: list[Distance] = field(default_factory=list)
    alignment: dict | None = None
    sigma0: float = float("nan")  # planarity variance factor sqrt(sum chi2 / sum dof) with point covariances

    def as_dict(self) -> dict:
        d = {"scale": self.scale, "sigma0": float(self.sigma0),
             "planes": [{"label": str(p.label), "normal": [float(v) for v in p.normal], "n_points": int(p.n_points),
                         ("rms_mm" if self.alignment else "rms"): float(p.rms)} for p in self.planes],
             "angles": [{"planes": list(a.planes), "deg": float(a.deg), "sigma_deg": float(a.sigma_deg)}
                        for a in self.angles]}
        # rms_mm is the documented key; without a target it holds recon units x 1000 and scale says so
        if not self.alignment:
            for p, q in zip(d["planes"], self.planes):
                p["rms_mm"] = float(q.rms * 1000.0)
        if self.point_errors_mm is not None:
            e = self.point_errors_mm
            d["point_errors_mm"] = {"n": int(len(e)), "mean": float(e.mean()), "rms": float(np.sqrt(np.mean(e**2))),
                                    "max": float(e.max())}
        if self.distances:
            d["distances"] = [{"tracks": list(x.tracks), x.unit: float(x.value)} for x in self.distances]
        if self.alignment:
            d["alignment"] = self.alignment
        return d


class PlaneFit(NamedTuple):
    normal: np.ndarray  # (3,) unit
    offset: float  # n . x = offset
    rms: float
    normal_cov: np.ndarray  # (3, 3)
    chi2: float
    centroid: np.ndarray  # (3,) the weighted centroid c
    weights: np.ndarray  # (N,) 1 / s_i^2


def fit_plane(points: np.ndarray, covs: np.ndarray | None = None, iterations: int = 4) -> PlaneFit:
    """Plane n . x = d of (N, 3) points (PlaneFit).

    Without covariances: total least squares (the normal is the smallest principal axis), one
    noise s^2 from the residuals, chi2 NaN. With per-point covariances C_i (N, 3, 3): weighted
    total least squares, w_i = 1 / s_i^2 with s_i^2 = n^T C_i n the point's variance along the
    normal (the maximum-likelihood plane for independent Gaussian point errors, iterated from the
    TLS normal), and chi2 = sum_i r_i^2 / s_i^2 over the residuals r_i = n . p_i - d."""
    w = np.ones(len(points))
    c = points.mean(axis=0)
    A = points - c
    _, _, Vt = np.linalg.svd(A, full_matrices=False)
    n = Vt[2]
    for _ in range(iterations if covs is not None else 0):
        w = 1.0 / np.maximum(np.einsum("i,nij,j->n", n, covs, n), 1e-300)
        c = (w[:, None] * points).sum(axis=0) / w.sum()
        A = points - c
        _, vec = np.linalg.eigh(np.einsum("ni,nj->ij", A * w[:, None], A))
        n = vec[:, 0] if vec[:, 0] @ n >= 0 else -vec[:, 0]
    r = A @ n
    rms = float(np.sqrt(np.mean(r**2)))
    chi2 = float("nan")
    if covs is not None:
        s2 = np.einsum("i,nij,j->n", n, covs, n)
        chi2 = float(np.sum(r**2 / s2))
    else:
        s2 = np.full(len(points), max(np.sum(r**2) / max(len(points) - 3, 1), 1e-300))
    M = np.einsum("ni,nj->ij", A / s2[:, None], A)
    T = np.linalg.svd(np.eye(3) - np.outer(n, n))[0][:, :2]  # tangent basis
    cov = T @ np.linalg.inv(T.T @ M @ T) @ T.T
    return PlaneFit(n, float(n @ c), rms, cov, chi2, c, 1.0 / s2)


def normal_gradient(fit: PlaneFit, points: np.ndarray, u: np.ndarray) -> np.ndarray:
    """d (u . n) / d p_i (N, 3) of the fitted normal: first order of the weighted fit,
    d n = -Cov_1 sum_i w_i (p_i - c) (n . d p_i) with Cov_1 = fit.normal_cov (the covariance for
    unit variance factor), so d (u . n) / d p_i = -w_i ((p_i - c) . Cov_1 u) n."""
    return -(fit.weights * ((points - fit.centroid) @ (fit.normal_cov @ u)))[:, None] * fit.normal[None, :]


def _ransac_planes(X: np.ndarray, options: MeasureOptions) -> list[np.ndarray]:
    """Sequential RANSAC planes: each round takes the plane through 3 sampled points with the most
    points within the threshold (options.ransac_iterations samples; one generator seeded by
    options.seed for all rounds), refits it and removes its inliers."""
    from omnisfm.geometry.ransac import RansacOptions, ransac

    n_iter = options.ransac_iterations
    ransac_options = RansacOptions(max_iterations=n_iter, min_iterations=n_iter,
                                   seed=np.random.default_rng(options.seed))
    thr = options.ransac_threshold or 0.01 * float(np.linalg.norm(X.max(0) - X.min(0)))
    remaining = np.arange(len(X))
    out = []
    while len(remaining) >= max(options.min_points, 3) and len(out) < options.max_planes:
        P = X[remaining]

        def plane_through(idx):
            s = P[idx]
            n = np.cross(s[1] - s[0], s[2] - s[0])
            return [(n / np.linalg.norm(n), s[0])] if np.linalg.norm(n) >= 1e-12 else []

        found = ransac(3, len(P), plane_through, lambda plane: np.abs((P - plane[1]) @ plane[0]) < thr,
                       ransac_options)
        best = found.inlier_mask
        if not found.success or best.sum() < max(options.min_points, 0.05 * len(X)):
            break
        # refit and take the inliers of the refined plane
        n, d = fit_plane(P[best])[:2]
        best = np.abs(P @ n - d) < thr
        out.append(remaining[best])
        remaining = remaining[~best]
    return _reassign(X, out)


def _reassign(X: np.ndarray, groups: list[np.ndarray], rounds: int = 3) -> list[np.ndarray]:
    """Refine a plane segmentation: each point goes to the plane it is nearest to when it lies
    within 3 robust sigmas of it and not within 3 sigmas of another (points near the intersection
    of two planes are left out)."""
    for _ in range(rounds):
        if not groups:
            return groups
        fits = [fit_plane(X[g])[:2] for g in groups]
        D = np.abs(np.stack([X @ n - d for n, d in fits], axis=1))  # (N, k)
        sig = np.array([1.4826 * np.median(D[g, k]) + 1e-12 for k, g in enumerate(groups)])
        Z = D / sig
        near = np.argmin(Z, axis=1)
        zs = np.sort(Z, axis=1)
        ok = (zs[:, 0] < 3) & ((zs[:, 1] > 3) if Z.shape[1] > 1 else True)
        new = [np.flatnonzero(ok & (near == k)) for k in range(len(groups))]
        if any(len(g) < 3 for g in new):
            return groups
        groups = new
    return groups


def run(options: MeasureOptions, recon: Reconstruction, target_points: dict[int, np.ndarray] | None = None,
        target_labels: dict[int, str] | None = None, joint=None) -> Measurements:
    """Measure (module docstring). joint: the joint covariance of the reconstruction's points
    (omnisfm.bundle.covariance.JointPointCovariance, from the refinement): the angles' variances
    are then g^T Cov(X) g over all points, the correlations through the poses and intrinsics
    included; without it the planes and points are taken as independent."""
    X = recon.points_in_world
    sR = (1.0, np.eye(3))  # the similarity applied to X (scale, rotation)
    covs = recon.point_covariances
    ids = recon.track_ids
    alignment = None
    errors = None
    if target_points:
        common = [i for i, t in enumerate(ids) if int(t) in target_points]
        if len(common) < 4:
            raise InputError(f"the target matches only {len(common)} reconstructed points (need 4): "
                             "do the track ids follow the target's corner ids?")
        from omnisfm.geometry.similarity import similarity_align

        T = np.array([target_points[int(ids[i])] for i in common])
        s, R, t = similarity_align(X[common], T)
        X = s * X @ R.T + t
        sR = (s, R)
        if covs is not None:
            covs = (s * s) * np.einsum("ij,njk,lk->nil", R, covs, R)
        errors = 1000.0 * np.linalg.norm(X[common] - T, axis=1)
        extent = float(np.linalg.norm(T.max(0) - T.min(0)))
        # the points' own uncertainty (after alignment, m) allows more than MISMATCH_FRACTION
        expected = float(np.sqrt(np.mean(np.trace(covs[common], axis1=1, axis2=2)))) if covs is not None else 0.0
        if np.sqrt(np.mean(errors**2)) / 1000.0 > max(MISMATCH_FRACTION * extent, MISMATCH_SIGMAS * expected):
            raise InputError(f"the reconstruction does not match the target: after a similarity alignment the RMS "
                             f"point error is {np.sqrt(np.mean(errors**2)):.1f} mm on a target of {extent * 1000:.0f} mm")
        alignment = {"scale": float(s), "n_points": len(common)}
        to_mm = 1000.0
    else:
        to_mm = 1.0
    labels = recon.plane.astype(str)
    if target_labels:
        labels = np.array([target_labels.get(int(t), lab) for t, lab in zip(ids, labels)], dtype=object)
    groups: dict[str, np.ndarray] = {}
    if any(labels):
        for lab in sorted({l for l in labels if l}):
            groups[lab] = np.flatnonzero(labels == lab)
    else:
        for k, idx in enumerate(_ransac_planes(X, options)):
            groups[f"plane{k}"] = idx
    planes, fits = [], {}
    centre = np.mean([im.center_in_world for im in recon.images.values()], axis=0) if not target_points else None
    if target_points:
        centre = None
    for lab, idx in groups.items():
        if len(idx) < options.min_points:
            raise InputError(f"plane {lab} has only {len(idx)} reconstructed points (need {options.min_points})")
        fit = fit_plane(X[idx], None if covs is None else covs[idx])
        n, d, rms, ncov, chi2 = fit[:5]
        fits[lab] = fit
        if centre is not None:
            if n @ centre - d < 0:  # orient towards the cameras
                n, d = -n, -d
                fits[lab] = fit._replace(normal=n, offset=d)
        elif target_points:
            # orient along the target's own plane normal (fit to the target points of this face)
            Tn, *_ = fit_plane(np.array([target_points[int(ids[i])] for i in idx if int(ids[i]) in target_points]))
            if n @ Tn < 0:
                n, d = -n, -d
                fits[lab] = fit._replace(normal=n, offset=d)
        planes.append(Plane(str(lab), n, d, len(idx), rms * to_mm, ncov, ids[idx], chi2, len(idx) - 3))
    sigma0 = float("nan")
    dof = sum(p.dof for p in planes)
    if covs is not None and dof > 0:
        sigma0 = float(np.sqrt(sum(p.chi2 for p in planes) / dof))
        if not options.sigma_known and np.isfinite(sigma0):
            planes = [replace(p, normal_cov=sigma0 ** 2 * p.normal_cov) for p in planes]
    factor = sigma0 ** 2 if (np.isfinite(sigma0) and not options.sigma_known) else 1.0
    if joint is not None:  # correlated points: chi2 < dof is expected (module docstring), only widen
        factor = max(factor, 1.0)
    angles = []
    for i in range(len(planes)):
        for j in range(i + 1, len(planes)):
            a, b = planes[i], planes[j]
            c = float(np.clip(a.normal @ b.normal, -1, 1))
            theta = np.arccos(c)
            if joint is not None:
                # d theta = -(n_b . d n_a + n_a . d n_b) / sin theta, over all points, back in the
                # reconstruction's frame (X' = s R X + t: d/dX = s R^T d/dX')
                G = np.zeros((len(X), 3))
                for p, other in ((a, b), (b, a)):
                    idx = groups[p.label]
                    G[idx] -= normal_gradient(fits[p.label], X[idx], other.normal) / max(np.sqrt(1 - c * c), 1e-150)
                var = factor * joint.variance(sR[0] * G @ sR[1])
            else:
                var = (b.normal @ a.normal_cov @ b.normal + a.normal @ b.normal_cov @ a.normal) / max(1 - c * c, 1e-300)
            angles.append(PlaneAngle((str(a.label), str(b.label)), float(np.degrees(theta)),
                                     float(np.degrees(np.sqrt(max(var, 0))))))
    dists = []
    index = recon.point_index()
    for ta, tb in options.distances:
        if ta not in index or tb not in index:
            raise InputError(f"distance between tracks {ta} and {tb}: not both reconstructed")
        dists.append(Distance((int(ta), int(tb)), float(np.linalg.norm(X[index[ta]] - X[index[tb]]) * to_mm),
                              "mm" if target_points else "units"))
    scale = "metric (aligned to the target, mm)" if target_points else "arbitrary (reconstruction units)"
    return Measurements(planes, angles, scale, errors, dists, alignment, sigma0)

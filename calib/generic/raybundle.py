"""Ray-point bundle adjustment (Ramalingam and Sturm 2017, Sect. 7: "a ray-point bundle adjustment
minimizing the 3D distance between 3D points and camera rays").

Unknowns: the motions of views 1..V-1 (view 0 is the reference frame and stays the identity) and
the rays. Cost: sum over samples i and views v of |d_iv|^2, d_iv the offset of the object point
points[i, v], mapped to the reference frame, from the line of ray i (metres):

    x_ref = R_ref_from_obj[v] x_obj + t_ref_from_obj[v],   d = (I - u u^T)(x_ref - o).

Ray models (``kind``):
- "non-central": every ray free (4 parameters: a 2D offset of its origin across the initial
  direction and a 2D tilt of its direction).
- "central": all rays through one centre C (3 parameters), each ray a direction (2).
- "axial": all rays meet one line, the camera axis, held as a Pluecker line (direction a, moment
  m = p x a; 4 parameters: a 2D shift of a point p across the initial direction and a 2D tilt of
  a); each ray starts at its foot point p + s_i a on the axis (1) with a direction (2).
Rotations are updated on the left, R = exp([w]x) R_init (d(R x)/dw = -[R x]x J_l(w)). Solved with
scipy.optimize.least_squares (trust-region reflective) with an analytic sparse Jacobian (each
residual depends on its ray, its view's motion and the shared centre or axis);
``RayBundleOptions.check_jacobian`` compares it with finite differences (tests).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix
from scipy.spatial.transform import Rotation

from calib.optim.blas import single_threaded_blas
from calib.errors import InputError
from calib.generic.result import GenericCalibration, point_ray_distances, points_to_ref

__all__ = ["RayBundleOptions", "RayBundleResult", "refine_rays", "closest_point_to_rays",
           "pluecker_from_point_dir"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class RayBundleOptions:
    """kind: ray model, None to keep the initial calibration's kind. max_nfev: function
    evaluations of least_squares. ftol, xtol, gtol: its tolerances. loss, f_scale: its robust loss
    ("linear" = plain least squares) and soft inlier threshold (metres). check_jacobian: also
    return the largest difference between the analytic Jacobian at the start and a central
    finite-difference one (RayBundleResult.jacobian_error; slow, for tests). dense_max_params: up
    to this many unknowns the trust-region steps are solved exactly on the dense Jacobian, above
    it iteratively (LSMR) on the sparse one."""

    kind: str | None = None
    max_nfev: int = 100
    ftol: float = 1e-10
    xtol: float = 1e-10
    gtol: float = 1e-10
    loss: str = "linear"
    f_scale: float = 1.0
    check_jacobian: bool = False
    dense_max_params: int = 1500


@dataclass(frozen=True)
class RayBundleResult:
    """calibration: the refined GenericCalibration (its rms_distance the final RMS point-ray
    distance, metres); initial_rms: the RMS distance of the initial calibration under the same
    ray model (after constraining its rays, e.g. through the centre); nfev, status, message:
    from least_squares."""

    calibration: GenericCalibration
    initial_rms: float
    nfev: int
    status: int
    message: str
    jacobian_error: float = float("nan")


def _basis(u: np.ndarray):
    """Two unit vectors (.., 3) orthogonal to the unit vectors u (.., 3) and to each other."""
    a = np.where(np.abs(u[..., :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    b1 = np.cross(u, a)
    b1 /= np.linalg.norm(b1, axis=-1, keepdims=True)
    b2 = np.cross(u, b1)
    return b1, b2


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def closest_point_to_rays(origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The point (3,) minimising the sum of squared distances to the lines (origins (n, 3), unit
    directions (n, 3)): sum_i (I - u_i u_i^T) (x - o_i) = 0."""
    P = np.eye(3)[None] - np.einsum("ni,nj->nij", directions, directions)
    A = P.sum(axis=0)
    b = np.einsum("nij,nj->i", P, origins)
    return np.linalg.lstsq(A, b, rcond=None)[0]


def pluecker_from_point_dir(point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Pluecker coordinates (6,) = (a, p x a) of the line through point with unit direction a."""
    a = _unit(np.asarray(direction, float))
    return np.concatenate([a, np.cross(np.asarray(point, float), a)])


def _foot_parameters(p, a, o, u):
    """Parameter s of the point p + s a of the axis closest to each line (o, u)."""
    w = p[None] - o                      # (n, 3)
    b = u @ a
    d = np.einsum("ni,ni->n", u, w)
    e = w @ a
    denom = 1 - b * b
    s_par = -e  # nearly parallel: foot of the ray origin
    with np.errstate(all="ignore"):
        s = (b * d - e) / denom
    return np.where(np.abs(denom) > 1e-9, s, s_par)


@single_threaded_blas
def refine_rays(points: np.ndarray, init: GenericCalibration,
                options: RayBundleOptions = RayBundleOptions()) -> RayBundleResult:
    """Refine the motions (views 1..V-1) and rays of ``init`` on the object points (n, V, 3)
    (metres, each view's object frame) by minimising the point-to-ray distances (Sect. 7).

    init: a successful GenericCalibration with R_obj_from_ref (V, 3, 3), t_obj_from_ref (V, 3),
    origins, directions (n, 3); for kind "central" its centre (else the point closest to its
    rays), for "axial" its axis_point and axis_dir. Returns RayBundleResult; the calibration's
    kind is the model used, view 0 stays the identity.
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 3 or P.shape[2] != 3 or P.shape[1] < 2:
        raise InputError(f"refine_rays: points must be (n, V>=2, 3), got {P.shape}")
    if not np.all(np.isfinite(P)):
        raise InputError(f"refine_rays: points {P.shape} contain non-finite values")
    n, V, _ = P.shape
    if not init.ok:
        raise InputError(f"refine_rays: the initial calibration failed ({init.reason})")
    if (init.R_obj_from_ref.shape != (V, 3, 3) or init.t_obj_from_ref.shape != (V, 3)
            or init.origins.shape != (n, 3) or init.directions.shape != (n, 3)):
        raise InputError(f"refine_rays: init has R {init.R_obj_from_ref.shape}, t "
                         f"{init.t_obj_from_ref.shape}, rays {init.origins.shape}, points {P.shape}")
    kind = options.kind or init.kind
    if kind not in ("central", "axial", "non-central"):
        raise InputError(f"refine_rays: kind must be central, axial or non-central, got {kind!r}")

    R0 = np.transpose(init.R_obj_from_ref, (0, 2, 1))          # R_ref_from_obj
    t0 = -np.einsum("vij,vj->vi", R0, init.t_obj_from_ref)     # t_ref_from_obj
    u0 = _unit(init.directions)
    o_init = init.origins
    b1, b2 = _basis(u0)
    nm = 6 * (V - 1)

    if kind == "central":
        C0 = init.centre if init.centre is not None else closest_point_to_rays(o_init, u0)
        C0 = np.asarray(C0, float)
        n_shared, n_ray = 3, 2
    elif kind == "axial":
        if init.axis_point is None or init.axis_dir is None:
            raise InputError("refine_rays: an axial model needs init.axis_point and init.axis_dir")
        p0 = np.asarray(init.axis_point, float)
        a0 = _unit(np.asarray(init.axis_dir, float))
        e1, e2 = _basis(a0)
        s0 = _foot_parameters(p0, a0, o_init, u0)
        n_shared, n_ray = 4, 3
    else:
        n_shared, n_ray = 0, 4

    def unpack(x):
        w = x[:nm].reshape(V - 1, 6)
        R = R0.copy()
        t = t0.copy()
        if V > 1:
            R[1:] = Rotation.from_rotvec(w[:, :3]).as_matrix() @ R0[1:]
            t[1:] = t0[1:] + w[:, 3:]
        sh = x[nm:nm + n_shared]
        r = x[nm + n_shared:].reshape(n, n_ray)
        k = 0 if kind != "non-central" else 2   # first direction parameter of a ray
        k = 1 if kind == "axial" else k
        ut = u0 + r[:, k:k + 1] * b1 + r[:, k + 1:k + 2] * b2
        u = _unit(ut)
        geo = {"ut_norm": np.linalg.norm(ut, axis=1), "w": w}
        if kind == "central":
            o = np.tile(C0 + sh, (n, 1))
            extra = {"centre": C0 + sh}
        elif kind == "axial":
            pp = p0 + sh[0] * e1 + sh[1] * e2
            at = a0 + sh[2] * e1 + sh[3] * e2
            ax = _unit(at)
            foot = s0 + r[:, 0]
            o = pp + foot[:, None] * ax
            extra = {"axis_point": pp, "axis_dir": ax}
            geo.update(at_norm=float(np.linalg.norm(at)), foot=foot)
        else:
            o = o_init + r[:, :1] * b1 + r[:, 1:2] * b2
            extra = {}
        return R, t, o, u, extra, geo

    def residuals(x):
        R, t, o, u, _, _ = unpack(x)
        X = np.einsum("vij,nvj->nvi", R, P) + t[None]
        D = X - o[:, None, :]
        along = np.einsum("nvi,ni->nv", D, u)
        return (D - along[..., None] * u[:, None, :]).ravel()

    n_par = nm + n_shared + n_ray * n
    rows = 3 * n * V
    eye = np.eye(3)
    # Sparse structure: block (i, v) has 3 rows; its columns are the motion of view v (v >= 1),
    # the shared parameters and ray i's parameters.
    blk_rows = (3 * (np.arange(n)[:, None] * V + np.arange(V)[None]))  # (n, V)

    def jacobian(x):
        R, t, o, u, _, geo = unpack(x)
        RP = np.einsum("vij,nvj->nvi", R, P)                       # R_v P_iv (n, V, 3)
        D = RP + t[None] - o[:, None, :]
        along = np.einsum("nvi,ni->nv", D, u)
        Pu = eye[None] - np.einsum("ni,nj->nij", u, u)            # (n, 3, 3)
        # dr/du = -(along I + u D^T)
        dr_du = -(along[..., None, None] * eye + np.einsum("ni,nvj->nvij", u, D))
        du_dut = Pu / geo["ut_norm"][:, None, None]
        dr_dut = np.einsum("nvij,njk->nvik", dr_du, du_dut)
        dr_db1 = np.einsum("nvij,nj->nvi", dr_dut, b1)
        dr_db2 = np.einsum("nvij,nj->nvi", dr_dut, b2)
        data, ri, ci = [], [], []

        def put(block, cols):
            """block (n, V, 3, k) or (n, V, 3) for one column, cols (n, V, k) column indices."""
            if block.ndim == 3:
                block = block[..., None]
                cols = cols[..., None]
            kk = block.shape[3]
            rr = blk_rows[..., None, None] + np.arange(3)[None, None, :, None]
            data.append(block.ravel())
            ri.append(np.broadcast_to(rr, block.shape).ravel())
            ci.append(np.broadcast_to(cols[:, :, None, :], block.shape).ravel())

        if V > 1:
            from calib.camera.so3 import left_jacobian, skew
            Jl = np.stack([left_jacobian(wv[:3]) for wv in geo["w"]])          # (V-1, 3, 3)
            # dX/dw = -[R P]_x J_l(w), dX/dtau = I; dr/dX = Pu
            dX_dw = -np.einsum("nvij,vjk->nvik", skew(RP[:, 1:]), Jl)
            blk_w = np.einsum("nij,nvjk->nvik", Pu, dX_dw)
            blk_t = np.broadcast_to(Pu[:, None], (n, V - 1, 3, 3))
            block = np.concatenate([blk_w, blk_t], axis=3)                      # (n, V-1, 3, 6)
            cols = 6 * np.arange(V - 1)[None, :, None] + np.arange(6)[None, None, :]
            rr = blk_rows[:, 1:, None, None] + np.arange(3)[None, None, :, None]
            data.append(block.ravel())
            ri.append(np.broadcast_to(rr, block.shape).ravel())
            ci.append(np.broadcast_to(np.broadcast_to(cols, (n, V - 1, 6))[:, :, None, :], block.shape).ravel())
        ray0 = nm + n_shared + n_ray * np.arange(n)                              # (n,)
        ray_cols = lambda j: np.broadcast_to(ray0[:, None] + j, (n, V))  # noqa: E731
        dr_do = -np.broadcast_to(Pu[:, None], (n, V, 3, 3))
        if kind == "central":
            put(dr_do, np.broadcast_to(nm + np.arange(3), (n, V, 3)))
            put(dr_db1, ray_cols(0))
            put(dr_db2, ray_cols(1))
        elif kind == "axial":
            axd = _unit(a0 + x[nm + 2] * e1 + x[nm + 3] * e2)
            foot = geo["foot"]
            Pa = (eye - np.outer(axd, axd)) / geo["at_norm"]
            do_d = np.stack([np.tile(e1, (n, 1)), np.tile(e2, (n, 1)),
                             foot[:, None] * (Pa @ e1)[None], foot[:, None] * (Pa @ e2)[None]], axis=2)  # (n, 3, 4)
            put(np.einsum("nvij,njk->nvik", dr_do, do_d), np.broadcast_to(nm + np.arange(4), (n, V, 4)))
            put(np.einsum("nvij,j->nvi", dr_do, axd), ray_cols(0))
            put(dr_db1, ray_cols(1))
            put(dr_db2, ray_cols(2))
        else:
            put(np.einsum("nvij,nj->nvi", dr_do, b1), ray_cols(0))
            put(np.einsum("nvij,nj->nvi", dr_do, b2), ray_cols(1))
            put(dr_db1, ray_cols(2))
            put(dr_db2, ray_cols(3))
        return coo_matrix((np.concatenate(data), (np.concatenate(ri), np.concatenate(ci))),
                          shape=(rows, n_par)).tocsr()

    x0 = np.zeros(n_par)
    jac_err = float("nan")
    if options.check_jacobian:
        x_chk = np.random.default_rng(0).normal(scale=1e-3, size=n_par)
        Ja = jacobian(x_chk).toarray()
        Jn = np.empty_like(Ja)
        h = 1e-6
        for j in range(n_par):
            e = np.zeros(n_par)
            e[j] = h
            Jn[:, j] = (residuals(x_chk + e) - residuals(x_chk - e)) / (2 * h)
        jac_err = float(np.abs(Ja - Jn).max())
    f0 = residuals(x0)
    initial_rms = float(np.sqrt(np.mean(np.sum(f0.reshape(-1, 3) ** 2, axis=1))))
    dense = n_par <= options.dense_max_params
    jac = (lambda x: jacobian(x).toarray()) if dense else jacobian
    sol = least_squares(residuals, x0, jac=jac, method="trf", x_scale="jac",
                        tr_solver="exact" if dense else "lsmr",
                        max_nfev=options.max_nfev, ftol=options.ftol, xtol=options.xtol,
                        gtol=options.gtol, loss=options.loss, f_scale=options.f_scale)
    R, t, o, u, extra, _ = unpack(sol.x)
    R_obj_from_ref = np.transpose(R, (0, 2, 1))
    t_obj_from_ref = -np.einsum("vij,vj->vi", R_obj_from_ref, t)
    R_obj_from_ref[0] = np.eye(3)
    t_obj_from_ref[0] = 0.0
    Pr = points_to_ref(P, R_obj_from_ref, t_obj_from_ref)
    rms = float(np.sqrt(np.mean(point_ray_distances(Pr, o, u) ** 2)))
    cal = replace(init, ok=True, reason="", kind=kind, R_obj_from_ref=R_obj_from_ref,
                  t_obj_from_ref=t_obj_from_ref, origins=o, directions=u,
                  centre=extra.get("centre"), axis_point=extra.get("axis_point"),
                  axis_dir=extra.get("axis_dir"), rms_distance=rms)
    log.info("ray bundle (%s): RMS %.3g -> %.3g m in %d evaluations (%s)", kind, initial_rms, rms,
             sol.nfev, sol.message)
    return RayBundleResult(calibration=cal, initial_rms=initial_rms, nfev=int(sol.nfev),
                           status=int(sol.status), message=str(sol.message), jacobian_error=jac_err)

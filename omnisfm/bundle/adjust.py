"""Bundle adjustment of sphere-model cameras, poses and points in a GTSAM factor graph: `run`.

Model and cost
--------------
Observation k sees world point X_j (metres) in image i taken by camera c = image_camera[i]:

    r_k = project_in_cam(theta_c, R_i X_j + t_i) - u_k                  (pixels, (2,))

with (R_i, t_i) cam_from_world and theta_c the 12 intrinsics (calib.camera.sphere.INTRINSIC_NAMES).
The cost minimised (GTSAM's graph error) is

    F = sum_k rho(|r_k| / sigma_px) + 1/2 sum_priors |e / sigma|^2,

rho(e) = e^2 / 2 without a robust loss (so F = 1/2 sum |r_k / sigma_px|^2), Huber or Cauchy of
calib.optim.robust (GTSAM's mEstimator, scale given in pixels) otherwise, applied per observation.

Variables (omnisfm.bundle.factor): Pose3 world_from_cam of every free image (key x<i>), Point3
world of every free point (l<j>), and per camera a Vector of its free intrinsics only (k<c>), in
INTRINSIC_NAMES order. The gauge (a fixed image and a distance prior, or fixed points) is
described in omnisfm.bundle.graph.

What `run` does
---------------
1. leaves out observations not projectable at the initial state, undetermined points and, with
   detect_undetermined, intrinsics the data cannot determine (omnisfm.bundle.determinability);
2. builds the round's graph (omnisfm.bundle.graph) and minimises it (omnisfm.bundle.optimise:
   Levenberg-Marquardt of calib.optim.lm with the Schur-complement or GTSAM linear solver, or
   gtsam.LevenbergMarquardtOptimizer);
3. with outlier_threshold_px, drops observations above it and refines again (outlier_rounds
   times at most);
4. computes the covariances at the optimum (omnisfm.bundle.covariance).
"""
from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from calib.camera.sphere import INTRINSIC_NAMES
from calib.optim.blas import single_threaded_blas
from omnisfm.bundle.covariance import covariances, variance_factor
from omnisfm.bundle.determinability import intrinsics_marginal_information, pivoted_selection
from omnisfm.bundle.factor import (
    FactorLayout, SphereObservationCache, cam_from_world_from_pose3, pose3_from_cam_from_world,
)
from omnisfm.bundle.graph import Round, Setup, build_round, make_setup
from omnisfm.bundle.optimise import optimise_gtsam, optimise_lm
from omnisfm.bundle.problem import (
    DEFAULT_FREE_INTRINSICS, BundleOptions, BundleProblem, BundleResult, LinearSolver, Loss, Optimizer,
    ScaleGauge, check_options,
)
from omnisfm.bundle.schur import normal_equations, other_hessian

logger = logging.getLogger(__name__)

__all__ = [
    "Loss",
    "ScaleGauge",
    "Optimizer",
    "LinearSolver",
    "BundleOptions",
    "BundleProblem",
    "BundleResult",
    "DEFAULT_FREE_INTRINSICS",
    "INTRINSIC_NAMES",
    "run",
    "run_local",
    "pose3_from_cam_from_world",
    "cam_from_world_from_pose3",
]


@dataclass
class _Refinement:
    """What the refinement rounds leave: the last round and its final RoundState x, the state
    (params, R, t, X) = x.arrays, the setup of the last round, one cost history per round."""

    setup: Setup
    rnd: Round | None
    x: object
    state: tuple
    histories: list
    n_removed: int
    iterations: int
    initial_rms: float


def _failure(problem, message, warnings, t0, cost=np.nan):
    logger.warning("bundle adjustment failed: %s", message)
    M = len(problem.obs_image)
    return BundleResult(False, message, list(problem.cameras), list(problem.poses),
                        problem.points_in_world.copy(), (), cost, cost, np.nan, np.nan,
                        np.full((M, 2), np.nan), np.zeros(M, bool), None, None, None,
                        tuple(warnings), 0, tuple(() for _ in problem.cameras), 0,
                        time.perf_counter() - t0)


def _all_residuals(problem: BundleProblem, state, known: SphereObservationCache | None = None) -> np.ndarray:
    """(M, 2) pixel residuals of every observation in problem order, NaN where not projectable.

    known: a cache over some of the observations (its obs_index), evaluated here at `state` if it
    is not already; only the other observations are evaluated anew."""
    params, R, t, X = state
    M = len(problem.obs_image)
    res = np.empty((M, 2))
    rows = np.arange(M)
    if known is not None:
        known.ensure(*state, with_jacobians=False)
        res[known.obs_index] = np.where(known.valid[:, None], known.res, np.nan)
        missing = np.ones(M, bool)
        missing[known.obs_index] = False
        rows = np.flatnonzero(missing)
        if not len(rows):
            return res
    n_cams = len(params)
    layout = FactorLayout(np.zeros(problem.n_images, bool), np.zeros(len(X), bool),
                          tuple(np.zeros(0, int) for _ in range(n_cams)))
    cache = SphereObservationCache(layout, problem.image_camera, params, R, t, X,
                                   problem.obs_image[rows], problem.obs_point[rows], problem.obs_pixels[rows])
    cache.evaluate(params, R, t, X, with_jacobians=False)
    res[rows[cache.obs_index]] = np.where(cache.valid[:, None], cache.res, np.nan)
    return res


def _hold_undetermined_intrinsics(setup: Setup, options: BundleOptions, state: tuple, params0: np.ndarray, warn):
    """Hold the intrinsics the data cannot determine (per camera, omnisfm.bundle.determinability).

    Returns (setup, held names per camera, the round of `setup` if it is unchanged else None)."""
    n_cams = len(setup.layout.free_index)
    fixed_names: list[list[str]] = [[] for _ in range(n_cams)]
    cache, cols = setup.cache, setup.cols
    cache.ensure(*state, with_jacobians=True)
    rnd0 = build_round(setup, options, params0)
    other = other_hessian(rnd0.other, rnd0.other_values(rnd0.state0), cols)
    # Every robust weight 1 at this state: the LM's first linearisation has the matrices of the
    # unweighted information, so it is built once, here, and handed to the round.
    unit = bool(np.all(cache.w == 1.0))
    ne = normal_equations(cache, cols, other, unit_weights=not unit)
    if unit:
        rnd0.initial_ne = (ne, rnd0.other.size())
    ana = intrinsics_marginal_information(ne)
    if ana is None:
        return setup, fixed_names, rnd0
    Minfo, direct, labels = ana
    hold = pivoted_selection(Minfo, direct, [INTRINSIC_NAMES[q] for _, q in labels], options.undetermined_tolerance)
    if not hold:
        return setup, fixed_names, rnd0
    new_idx = [list(ix) for ix in setup.layout.free_index]
    for h in hold:
        c, q = labels[h]
        new_idx[c].remove(q)
        fixed_names[c].append(INTRINSIC_NAMES[q])
    for c in range(n_cams):
        if fixed_names[c]:
            warn(f"camera {c}: the data cannot determine {fixed_names[c]}; held at their initial values")
    layout = FactorLayout(setup.layout.free_image, setup.layout.free_point, tuple(np.array(ix, int) for ix in new_idx))
    cache = setup.cache.subset(np.arange(setup.cache.M), layout)
    return Setup(layout, cache, setup.used, setup.gauge, extra_values=setup.extra_values), fixed_names, None


def _refine(problem: BundleProblem, options: BundleOptions, setup: Setup, state: tuple, params0: np.ndarray,
            rnd0: Round | None, new_setup, progress, warn, constraints=None) -> _Refinement:
    """The refinement rounds: minimise, then (with outlier_threshold_px) drop the observations
    above it and minimise again. new_setup(used, state) -> (Setup | None, error)."""
    histories, n_removed, iterations = [], 0, 0
    initial_rms = np.nan
    rnd = x = None
    for rnd_i in range(1 + max(int(options.outlier_rounds), 0)):
        rnd = rnd0 if rnd_i == 0 and rnd0 is not None else build_round(setup, options, params0)
        if constraints is not None:
            rnd.other.push_back(constraints(setup.layout.free_image))
        if rnd_i == 0:
            setup.cache.ensure(*state, with_jacobians=False)
            initial_rms = float(np.sqrt(np.mean(np.sum(setup.cache.res[setup.cache.valid] ** 2, axis=1))))
        optimise = optimise_gtsam if options.optimizer is Optimizer.GTSAM_LM else optimise_lm
        x, hist = optimise(rnd, options, progress, iterations)
        iterations += len(hist) - 1
        histories.append(tuple(hist))
        state = x.arrays
        if options.outlier_threshold_px is None or rnd_i == options.outlier_rounds:
            break
        err_px = np.linalg.norm(_all_residuals(problem, state, setup.cache), axis=1)
        outlier = setup.used & ~(err_px <= options.outlier_threshold_px)
        if not outlier.any():
            break
        n_removed += int(outlier.sum())
        logger.info("removing %d observations with reprojection error above %g px",
                    int(outlier.sum()), options.outlier_threshold_px)
        setup_new, err = new_setup(setup.used & ~outlier, state)
        if setup_new is None:
            warn(f"after removing outliers: {err}; keeping the previous refinement")
            break
        if setup.extra_values is not None:
            setup_new.extra_values = x.extra
        setup = setup_new
    return _Refinement(setup, rnd, x, state, histories, n_removed, iterations, initial_rms)


@single_threaded_blas
def run(options: BundleOptions, problem: BundleProblem,
        progress: Callable[[int, float], None] | None = None, *, constraints=None,
        constraints_fix_scale: bool = False) -> BundleResult:
    """Refine cameras (free intrinsics), poses and points (module docstring).

    progress(iteration, cost) is called with the initial cost and after every LM iteration
    (iterations counted across outlier rounds).

    constraints: optional callable free_image (n_images,) bool -> gtsam.NonlinearFactorGraph of
    extra factors on the pose keys (omnisfm.bundle.factor.pose_key, world_from_cam Pose3; held
    images are not variables), e.g. the rig constraints of omnisfm.bundle.rig. When it has an
    attribute `variables` (gtsam.Values of Pose3, e.g. omnisfm.bundle.rig.RigConstraints' cam_from_rig),
    those are further variables of the refinement, started there (camera-side columns of the
    Schur solver); their refined values are BundleResult.constraint_values, and `with_variables(values)`
    restarts the constraints from them (the sigma rounds below);
    constraints_fix_scale: they fix the scale (a metric rig), so no scale-gauge factor is added.

    With intrinsics priors, or an outlier threshold that follows the noise
    (BundleOptions.outlier_follows_sigma), and the noise not known (sigma_known False), the problem
    is refined again from the result with pixel_sigma (and the outlier threshold) multiplied by the
    estimated sigma0 until sigma0 is within sigma_tolerance of 1 (sigma_rounds at most), so that
    the prior is weighed against the observations at their estimated noise and the threshold stays
    at the same number of sigmas (observations removed before come back); the result's cost
    history, iteration count and warnings cover every round, its initial cost and RMS are those of
    the first."""
    res = _run(options, problem, progress, None, constraints, constraints_fix_scale)
    rounds = 0
    follow = options.outlier_threshold_px is not None and options.outlier_follows_sigma
    while ((options.intrinsics_priors or follow) and not options.sigma_known and res.success
           and np.isfinite(res.sigma0) and abs(res.sigma0 - 1.0) > options.sigma_tolerance
           and rounds < options.sigma_rounds):
        rounds += 1
        thr = options.outlier_threshold_px
        options = replace(options, pixel_sigma=res.pixel_sigma * res.sigma0,
                          outlier_threshold_px=thr * res.sigma0 if follow else thr)
        logger.info("sigma0 %.3f: refining again with pixel_sigma %.4g px", res.sigma0, options.pixel_sigma)
        cons = constraints
        if res.constraint_values is not None and hasattr(constraints, "with_variables"):
            cons = constraints.with_variables(res.constraint_values)
        again = _run(options, replace(problem, cameras=res.cameras, poses=res.poses,
                                      points_in_world=res.points_in_world), progress, None, cons,
                     constraints_fix_scale)
        if not again.success:
            break
        res = replace(again, cost_history=res.cost_history + again.cost_history, initial_cost=res.initial_cost,
                      initial_rms_px=res.initial_rms_px, warnings=tuple(dict.fromkeys(res.warnings + again.warnings)),
                      iterations=res.iterations + again.iterations, time_s=res.time_s + again.time_s)
    return res


@single_threaded_blas
def run_local(options: BundleOptions, problem: BundleProblem, free_image: np.ndarray,
              progress: Callable[[int, float], None] | None = None, *, constraints=None,
              constraints_fix_scale: bool = False) -> BundleResult:
    """Local bundle adjustment: only the images with free_image (n_images,) bool move (with the
    free intrinsics and the points); the others are held at their poses.

    When two or more held images observe the used points they fix the similarity gauge and no
    scale factor is added (the local window may then move relative to them, as it should after
    drift); otherwise `options.fixed_image` (which must be held) and the scale gauge of
    BundleOptions apply, as in `run`. Used by the incremental mapper after each registration
    (omnisfm.sfm.incremental). constraints, constraints_fix_scale: as in `run`."""
    free_image = np.asarray(free_image, dtype=bool)
    if free_image.shape != (problem.n_images,):
        raise ValueError(f"free_image must have shape ({problem.n_images},), got {free_image.shape}")
    return _run(options, problem, progress, free_image, constraints, constraints_fix_scale)


def _run(options: BundleOptions, problem: BundleProblem, progress, free_image, constraints=None,
         constraints_fix_scale: bool = False) -> BundleResult:
    t0 = time.perf_counter()
    if not isinstance(options, BundleOptions) or not isinstance(problem, BundleProblem):
        raise TypeError("run(options: BundleOptions, problem: BundleProblem, progress=None)")
    check_options(options, problem)
    warnings: list[str] = []

    def warn(msg):
        logger.warning(msg)
        warnings.append(msg)

    n_cams, n_img, P = len(problem.cameras), problem.n_images, len(problem.points_in_world)
    params0 = np.array([c.params for c in problem.cameras])
    state = (params0, np.array([p[0] for p in problem.poses]), np.array([p[1] for p in problem.poses]),
             problem.points_in_world.copy())
    local = free_image is not None
    if not local:
        free_image = np.ones(n_img, dtype=bool)
        if not options.fixed_points:
            free_image[options.fixed_image] = False
    free_idx = np.array([INTRINSIC_NAMES.index(n) for n in INTRINSIC_NAMES if n in options.free_intrinsics], int)
    extra0 = getattr(constraints, "variables", None)
    if extra0 is not None and not extra0.size():
        extra0 = None

    def new_setup(used, state):
        setup, err = make_setup(problem, options, used, state, free_image, free_idx, warn)
        if setup is not None:
            setup.extra_values = extra0
        if local and setup is not None and setup.gauge is not None:
            held_seen = np.unique(problem.obs_image[setup.used])
            if np.count_nonzero(~free_image[held_seen]) >= 2:
                setup.gauge = None  # the held images fix the gauge
        if constraints_fix_scale and setup is not None:
            setup.gauge = None  # a metric rig fixes the scale
        return setup, err

    # (observations that cannot be projected at the initial state are left out by make_setup)
    setup, err = new_setup(np.ones(len(problem.obs_image), bool), state)
    if setup is None:
        return _failure(problem, err, warnings, t0)
    fixed_names, rnd0 = [[] for _ in range(n_cams)], None
    if options.detect_undetermined and len(free_idx):
        setup, fixed_names, rnd0 = _hold_undetermined_intrinsics(setup, options, state, params0, warn)
    try:
        ref = _refine(problem, options, setup, state, params0, rnd0, new_setup, progress, warn, constraints)
    except RuntimeError as exc:  # gtsam's IndeterminantLinearSystemException and friends
        return _failure(problem, f"optimisation failed: {exc}", warnings, t0)

    params, R, t, X = ref.state
    res_all = _all_residuals(problem, ref.state, ref.setup.cache)
    used_final = ref.setup.used
    final_rms = float(np.sqrt(np.mean(np.sum(res_all[used_final] ** 2, axis=1)))) if used_final.any() else np.nan
    cov_int = cov_pose = cov_pt = None
    message = "converged"
    if ref.histories and len(ref.histories[-1]) - 1 >= options.max_iterations:
        message = f"stopped after max_iterations = {options.max_iterations}"
    tr_other = joint = None
    if options.compute_covariances:
        try:
            cov_int, cov_pose, cov_pt, tr_other, joint = covariances(ref.rnd, ref.x, options, n_cams, n_img, P)
        except (RuntimeError, np.linalg.LinAlgError) as exc:
            # the refinement itself converged; only its uncertainty is not available
            warn(f"covariances unavailable (the reduced system at the optimum is not positive definite: {exc})")
            message += "; covariances unavailable"
            cov_int = cov_pose = cov_pt = tr_other = joint = None
    sigma0, redundancy = variance_factor(ref.rnd, ref.x, tr_other)
    scale = 1.0 if options.sigma_known or not np.isfinite(sigma0) else sigma0 ** 2
    if scale != 1.0:
        cov_int = None if cov_int is None else [scale * c for c in cov_int]
        cov_pose = None if cov_pose is None else scale * cov_pose
        cov_pt = None if cov_pt is None else scale * cov_pt
        joint = None if joint is None else joint.scaled(scale)
    return BundleResult(True, message, [problem.cameras[c].with_params(params[c]) for c in range(n_cams)],
                        [(R[i].copy(), t[i].copy()) for i in range(n_img)], X, tuple(ref.histories),
                        ref.histories[0][0], ref.histories[-1][-1], ref.initial_rms, final_rms, res_all, used_final,
                        cov_int, cov_pose, cov_pt, tuple(warnings), ref.n_removed,
                        tuple(tuple(f) for f in fixed_names), ref.iterations, time.perf_counter() - t0,
                        sigma0, redundancy, float(options.pixel_sigma), scale, joint,
                        ref.x.extra if ref.setup.extra else None)

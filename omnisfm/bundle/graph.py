"""The factor graph of one refinement round and the choice of what it refines.

A round refines a `Setup`: the factor layout (which poses, points and intrinsics are variables),
the observation cache over the observations used (omnisfm.bundle.factor) and the scale gauge.
Its `Round` is one GTSAM NonlinearFactorGraph, one sphere factor per point covering all its
observations plus the scale-gauge factor and the intrinsics priors, over a gtsam.Values.

Gauge: with free points the problem is defined up to a similarity. The pose of `fixed_image` is
held constant (not a variable) and the scale by a distance prior of relative sigma `scale_sigma`
(omnisfm.bundle.factor.distance_factor): either between the camera centres of `fixed_image` and
`scale_image` or between two points, kept at its initial value unless `scale_distance` is given.
With `fixed_points` (a calibration target) the points are constants and every pose is free.

Intrinsics priors (BundleOptions.intrinsics_priors, camera index -> calib.io.calibration.
IntrinsicsCovariance N(mu, Sigma), typically the calibration): a Gaussian factor on the camera's
free intrinsics, e = U (theta_s - mu_s) with U^T U = Lambda_ss, Lambda = Sigma^-1 and s the prior's
parameters that are free in the round. Parameters of the prior that the round holds are held at
mu, so Lambda_ss (the conditional information) is the right weight; free parameters outside the
prior are not constrained by it. The factor's cost 1/2 |e|^2 is the Mahalanobis distance of the
intrinsics from the prior (no pixel_sigma: the prior carries its own units).
"""
from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np

from calib.camera.sphere import INTRINSIC_NAMES
from omnisfm.bundle.determinability import point_information, undetermined_points
from omnisfm.bundle.factor import (
    FactorLayout, RobustLoss, RoundState, SphereObservationCache, distance_factor, intrinsics_key, point_key, pose_key,
)
from omnisfm.bundle.problem import BundleOptions, BundleProblem, ScaleGauge
from omnisfm.bundle.schur import Columns

logger = logging.getLogger(__name__)

__all__ = ["Setup", "Round", "robust_loss", "make_setup", "scale_gauge", "intrinsics_prior_factor", "other_factors",
           "build_round"]


def robust_loss(options: BundleOptions) -> RobustLoss:
    """The per-observation loss in whitened units (threshold loss_scale_px / pixel_sigma)."""
    return RobustLoss(options.loss, float(options.loss_scale_px) / float(options.pixel_sigma))


@dataclass
class Setup:
    """Everything one round needs: layout, cache over the used observations, gauge description."""

    layout: FactorLayout
    cache: SphereObservationCache
    used: np.ndarray  # (M,) bool over the problem's observations
    gauge: tuple | None  # ("pose", fixed_image, scale_image, d, sigma) or ("point", a, b, d, sigma)
    _cols: "Columns | None" = None
    #: Pose3 variables only the extra factors use (the cam_from_rig of omnisfm.bundle.rig): their
    #: values (gtsam.Values, inserted by build_round; None: none), camera-side columns of the
    #: reduced system
    extra_values: object = None

    @property
    def extra(self) -> tuple:
        """(key, dim 6) of the extra variables."""
        return () if self.extra_values is None else tuple((int(k), 6) for k in self.extra_values.keys())

    @property
    def cols(self) -> "Columns":
        if self._cols is None:
            self._cols = Columns(self.layout, self.gauge, self.cache, self.extra)
        return self._cols


def intrinsics_prior_factor(c: int, free_index: np.ndarray, prior) -> gtsam.CustomFactor | None:
    """The Gaussian prior (module docstring) on camera c's intrinsics variable, whose entries are
    the parameters free_index (indices into INTRINSIC_NAMES); None when none of them is in the
    prior."""
    names = [INTRINSIC_NAMES[q] for q in free_index]
    s = [k for k, n in enumerate(prior.names) if n in names]
    if not s:
        return None
    pos = np.array([names.index(prior.names[k]) for k in s])
    Lam = np.linalg.inv(np.asarray(prior.matrix, float))[np.ix_(s, s)]
    U = np.linalg.cholesky(0.5 * (Lam + Lam.T)).T  # U^T U = Lambda_ss
    mu = np.asarray(prior.values, float)[s]
    A = np.zeros((len(s), len(names)))
    A[np.arange(len(s)), pos] = 1.0
    UA = U @ A

    def err(this, v, H):
        if H is not None:
            H[0] = UA
        return U @ (np.asarray(v.atVector(intrinsics_key(c)), float)[pos] - mu)

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(len(s)), [intrinsics_key(c)], err)


def other_factors(setup: Setup, options: BundleOptions, initial_params: np.ndarray):
    """The gauge and intrinsics-prior factors (the priors are centred on their own values)."""
    cache, layout = setup.cache, setup.layout
    out = gtsam.NonlinearFactorGraph()
    if setup.gauge is not None:
        kind, a, b, d, sigma = setup.gauge
        if kind == "pose":
            C_a = -cache.R[a].T @ cache.t[a]
            out.add(distance_factor(None, pose_key(b), "pose", d, sigma, constant_a=C_a))
        else:
            out.add(distance_factor(point_key(a), point_key(b), "point", d, sigma))
    for c, idx in enumerate(layout.free_index):
        prior = options.intrinsics_priors.get(c)
        if not len(idx) or prior is None:
            continue
        f = intrinsics_prior_factor(c, idx, prior)
        if f is not None:
            out.add(f)
    return out


@dataclass
class Round:
    """The factor graph of one round, its parts and the initial state.

    graph = the point factors of the cache (one CustomFactor per point) + `other` (gauge, priors
    and constraints). The point factors and the Values of the initial state are created on first
    use of `graph` and `values` (LinearSolver.GTSAM, Optimizer.GTSAM_LM, tests); the Schur solver
    evaluates the same factors through the cache, on RoundState, without callbacks, and GTSAM only
    the other factors, on the Values of their own keys (`other_values`)."""

    setup: Setup
    other: gtsam.NonlinearFactorGraph
    state0: RoundState
    _graph: gtsam.NonlinearFactorGraph | None = None
    _values: gtsam.Values | None = None
    _other_at: tuple = (None, -1, None)
    _other_keys: tuple = (-1, ())
    #: (schur.NormalEquations at state0, number of other factors then) for the LM's first
    #: linearisation, or None (omnisfm.bundle.adjust's determinability builds it)
    initial_ne: tuple | None = None

    @property
    def graph(self) -> gtsam.NonlinearFactorGraph:
        if self._graph is None:
            g = gtsam.NonlinearFactorGraph()
            for f in self.setup.cache.make_factors():
                g.add(f)
            g.push_back(self.other)
            self._graph = g
        return self._graph

    @property
    def values(self) -> gtsam.Values:
        """gtsam.Values of the initial state (every variable)."""
        if self._values is None:
            self._values = self.setup.cache.values_of(self.state0)
        return self._values

    def other_values(self, state: RoundState) -> gtsam.Values:
        """gtsam.Values of the other factors' variables at `state` (kept for the last state and
        number of other factors)."""
        n = self.other.size()
        if self._other_at[0] is not state or self._other_at[1] != n:
            if self._other_keys[0] != n:
                self._other_keys = (n, self.setup.cache.variables_of(list(self.other.keyVector()) if n else []))
            self._other_at = (state, n, self.setup.cache.values_of(state, self._other_keys[1]))
        return self._other_at[2]

    def other_error(self, state: RoundState) -> float:
        """The other factors' part of the graph error at `state`."""
        return float(self.other.error(self.other_values(state))) if self.other.size() else 0.0

    def error(self, state: RoundState, synced: bool = False) -> float:
        """graph.error() at `state`, the observation part from one vectorised pass (synced: the
        cache already corresponds to the state)."""
        cache = self.setup.cache
        if not synced:
            cache.ensure(*state.arrays, with_jacobians=False)
        return cache.cost() + self.other_error(state)


def build_round(setup: Setup, options: BundleOptions, initial_params: np.ndarray) -> Round:
    return Round(setup, other_factors(setup, options, initial_params), setup.cache.initial_state(setup.extra_values))


def scale_gauge(options: BundleOptions, layout: FactorLayout, R: np.ndarray, t: np.ndarray, X: np.ndarray):
    """The scale gauge of a setup as (gauge, None) or (None, why it is undefined).

    gauge: ("pose", fixed_image, scale_image, d, sigma) for the distance d between two camera
    centres, ("point", a, b, d, sigma) between two points, None with fixed points (metres)."""
    if options.fixed_points:
        return None, None
    free_point = layout.free_point
    fi = options.fixed_image
    if options.scale_gauge is ScaleGauge.CAMERA_DISTANCE:
        C = -np.einsum("nji,nj->ni", R, t)
        dist = np.linalg.norm(C - C[fi], axis=1)
        b = (options.scale_image if options.scale_image is not None
             else int(np.argmax(np.where(layout.free_image, dist, -1.0))))
        if not layout.free_image[b]:
            return None, f"scale image {b} has no usable observation"
        d_init = float(dist[b])
        scene = float(np.max(np.linalg.norm(X[free_point] - C[fi], axis=1))) if free_point.any() else 1.0
        if b == fi or not d_init > 1e-9 * max(scene, 1e-300):
            return None, ("degenerate problem: the camera centres coincide, the scale gauge "
                          "(distance between two camera centres) is undefined")
        d = float(options.scale_distance) if options.scale_distance is not None else d_init
        return ("pose", fi, b, d, options.scale_sigma * d), None
    a, b = (int(q) for q in options.scale_points)
    if not (free_point[a] and free_point[b]):
        return None, f"scale points {a}, {b} are not determined by the data"
    d_init = float(np.linalg.norm(X[a] - X[b]))
    d = float(options.scale_distance) if options.scale_distance is not None else d_init
    if not d > 0:
        return None, "degenerate problem: the two scale points coincide"
    return ("point", a, b, d, options.scale_sigma * d), None


def make_setup(problem: BundleProblem, options: BundleOptions, used: np.ndarray, state: tuple,
               free_image: np.ndarray, free_idx: np.ndarray, warn: Callable[[str], None],
               stage: str = "the initial state"):
    """The setup of a round over the observations `used` (M,) bool at `state` = (params
    (n_cameras, 12), R (n_images, 3, 3), t (n_images, 3), X (P, 3)): (Setup, None), or (None,
    why the problem is degenerate).

    Observations not projectable at `state` (named `stage` in the warning) are left out;
    cameras without a used observation get no intrinsics variable; undetermined points
    (omnisfm.bundle.determinability) are left out with their observations; images left without
    an observation are held."""
    params, R, t, X = state
    n_cams, n_img, P = len(problem.cameras), problem.n_images, len(problem.points_in_world)
    sigma = float(options.pixel_sigma)
    cams_seen = np.bincount(problem.image_camera[problem.obs_image[used]], minlength=n_cams) > 0
    layout_idx = []
    for c in range(n_cams):
        if not cams_seen[c] and len(free_idx):
            warn(f"camera {c} has no usable observation: its intrinsics are held")
            layout_idx.append(np.zeros(0, int))
        else:
            layout_idx.append(free_idx.copy())
    rows_used = np.flatnonzero(used)
    # One pass with Jacobians over the used observations; the round's cache takes its rows.
    probe = SphereObservationCache(FactorLayout(free_image, np.ones(P, bool), tuple(layout_idx)),
                                   problem.image_camera, params, R, t, X, problem.obs_image[rows_used],
                                   problem.obs_point[rows_used], problem.obs_pixels[rows_used],
                                   sigma=sigma, loss=robust_loss(options))
    probe.obs_index = rows_used[probe.obs_index]
    probe.evaluate(params, R, t, X, with_jacobians=True)
    # observations that cannot be projected at this state cannot be linearised: left out
    keep = probe.valid.copy()
    if not keep.all():
        used = used.copy()
        used[probe.obs_index[~keep]] = False
        warn(f"{int((~keep).sum())} of {len(keep)} observations are not projectable at {stage} "
             f"(ray outside the model's field of view) and are left out")
        seen_now = np.bincount(problem.image_camera[problem.obs_image[used]], minlength=n_cams) > 0
        for c in np.flatnonzero(cams_seen & ~seen_now):
            if len(free_idx):
                warn(f"camera {c} has no usable observation: its intrinsics are held")
                layout_idx[c] = np.zeros(0, int)
    free_point = np.zeros(P, dtype=bool)
    if not options.fixed_points:
        Hpt, count = point_information(probe, P, sigma)
        observed = count > 0
        und = undetermined_points(Hpt, count, options.point_condition_tolerance) & observed
        free_point = observed & ~und
        n_und, n_obs = int(und.sum()), int(observed.sum())
        if n_und:
            warn(f"{n_und} of {n_obs} observed points are undetermined (fewer than 2 "
                 f"observations or rays without parallax); their observations are left out")
        if n_und > options.max_undetermined_point_fraction * max(n_obs, 1):
            return None, (f"degenerate problem: {n_und} of {n_obs} points are "
                          f"undetermined (cameras without baseline?)")
        used = used & free_point[problem.obs_point]
        keep &= free_point[probe.obs_point]
    seen_img = np.bincount(problem.obs_image[used], minlength=n_img) > 0
    if (free_image & ~seen_img).any():
        warn(f"images {np.flatnonzero(free_image & ~seen_img).tolist()} have no usable observation: "
             f"their poses are held")
    layout = FactorLayout(free_image & seen_img, free_point, tuple(layout_idx))
    gauge, err = scale_gauge(options, layout, R, t, X)
    if err is not None:
        return None, err
    cache = probe.subset(np.flatnonzero(keep), layout)
    return Setup(layout, cache, used, gauge), None

"""Levenberg-Marquardt over one round's graph and state.

Optimizer.LM runs the project's LM loop (calib.optim.lm.minimise, Nielsen's damping, one problem)
with a stepper over the round: the cost of a candidate is the graph error, the step is the damped
Gauss-Newton step of the graph's linearisation (IRLS-whitened rows per observation), and
candidates are the state retracted by the step (GTSAM's retract). The damped system is
(J^T W J + lambda D) delta = -J^T W r with D the diagonal of the observation factors' information
clamped to [1e-6, 1e32] (as GTSAM's LM), or I without diagonal damping. The steppers:

- SchurStepper (LinearSolver.SCHUR): the state as arrays (omnisfm.bundle.factor.RoundState), the
  observation factors' linearisation from the vectorised pass of the observation cache (no
  factor callbacks), the points eliminated in closed form (omnisfm.bundle.schur), the cost from
  the same pass plus GTSAM's error() of the gauge and prior factors on the Values of their keys
  (equal to graph.error(), tested);
- GtsamStepper (LinearSolver.GTSAM): graph.linearize() through the factor callbacks, the damping
  as JacobianFactors sqrt(lambda D), GaussianFactorGraph.optimize() (multifrontal, points first)
  and graph.error(). The same steps, slower; kept as the reference.

Optimizer.GTSAM_LM runs gtsam.LevenbergMarquardtOptimizer on the same graph instead.
"""
from __future__ import annotations

import gtsam
import numpy as np

from calib.optim.lm import LMOptions, LMStatus, minimise
from omnisfm.bundle.factor import RoundState, unit_noise
from omnisfm.bundle.graph import Round
from omnisfm.bundle.problem import BundleOptions, LinearSolver
from omnisfm.bundle.schur import normal_equations, other_hessian

__all__ = ["SchurStepper", "GtsamStepper", "optimise_lm", "optimise_gtsam"]

_NOT_STATIONARY = np.zeros(1, bool)


class SchurStepper:
    """LM steps by the Schur complement (LinearSolver.SCHUR); a calib.optim.lm.Stepper with B = 1
    over RoundState (candidates by schur.Columns.retract, no gtsam.Values but the other factors')."""

    def __init__(self, rnd: Round, options: BundleOptions):
        self.rnd, self.cols, self.diagonal = rnd, rnd.setup.cols, options.diagonal_damping
        self._synced = (None, -1)  # (state, evaluation count) of the stepper's last sync

    def _sync(self, state: RoundState) -> None:
        """Bring the cache to `state` with Jacobians, unless the stepper's last sync was of this
        same state and the cache has not evaluated anything since."""
        cache = self.rnd.setup.cache
        if state is not self._synced[0] or cache.n_evaluations != self._synced[1] or not cache._have_jac:
            cache.ensure(*state.arrays, with_jacobians=True)
            self._synced = (state, cache.n_evaluations)

    def linearise(self, state: RoundState, which=None) -> np.ndarray:
        self._sync(state)
        rnd = self.rnd
        init, rnd.initial_ne = rnd.initial_ne, None
        if init is not None and state is rnd.state0 and init[1] == rnd.other.size():
            self.ne = init[0]  # built at this state by the determinability, with the same factors
        else:
            other = other_hessian(rnd.other, rnd.other_values(state), self.cols)
            self.ne = normal_equations(rnd.setup.cache, self.cols, other)
        return _NOT_STATIONARY

    def step(self, state: RoundState, lam, which=None):
        ne, lam = self.ne, float(lam[0])
        damping = () if self.diagonal else (np.ones(self.cols.D), np.ones((ne.Pe, 3)))
        try:
            dc, dx = ne.solve(lam, *damping)
        except (RuntimeError, np.linalg.LinAlgError):
            return state, np.array([np.nan])
        return self.cols.retract(state, dc, dx), np.array([ne.predicted_decrease(lam, dc, dx, *damping)])

    def cost(self, state: RoundState, which=None) -> np.ndarray:
        # with the Jacobians: most candidates are accepted, and linearise() then finds them
        self._sync(state)
        return np.array([self.rnd.error(state, synced=True)])


class GtsamStepper:
    """LM steps by GTSAM's linearize() and multifrontal elimination (LinearSolver.GTSAM): damping
    rows sqrt(lambda D) as JacobianFactors, points ordered first."""

    def __init__(self, rnd: Round, options: BundleOptions):
        self.rnd, self.cols, self.diagonal = rnd, rnd.setup.cols, options.diagonal_damping
        self.graph = rnd.graph
        self.ordering = gtsam.Ordering()
        for k in self.cols.elim_keys + self.cols.keys:
            self.ordering.push_back(k)

    def linearise(self, values, which=None) -> np.ndarray:
        self.lin = self.graph.linearize(values)
        cache, cols = self.rnd.setup.cache, self.cols
        # The damping diagonal diag(J^T W J) of the observation factors, from the same pass.
        ne = normal_equations(cache, cols, (np.zeros((cols.D, cols.D)), np.zeros(cols.D), 0.0))
        dims = [(k, o, d) for k, o, d in zip(cols.keys, cols.offsets.tolist(), cols.dims)]
        if self.diagonal:
            self.damp = [(k, ne.diag_c[o:o + d]) for k, o, d in dims] + list(zip(cols.elim_keys, ne.diag_x))
        else:
            self.damp = [(k, np.ones(d)) for k, o, d in dims] + [(k, np.ones(3)) for k in cols.elim_keys]
        zero = gtsam.VectorValues()
        for k, d in self.damp:
            zero.insert(k, np.zeros(len(d)))
        self.L0 = float(self.lin.error(zero))
        return _NOT_STATIONARY

    def step(self, values, lam, which=None):
        damped = gtsam.GaussianFactorGraph()
        damped.push_back(self.lin)
        lam = float(lam[0])
        for key, d in self.damp:
            damped.push_back(gtsam.JacobianFactor(key, np.diag(np.sqrt(lam * d)), np.zeros(len(d)), unit_noise(len(d))))
        try:
            delta = damped.optimize(self.ordering)
        except (RuntimeError, np.linalg.LinAlgError):  # gtsam's IndeterminantLinearSystemException
            return values, np.array([np.nan])
        return values.retract(delta), np.array([self.L0 - float(self.lin.error(delta))])

    def cost(self, values, which=None) -> np.ndarray:
        return np.array([float(self.graph.error(values))])


def optimise_lm(rnd: Round, options: BundleOptions, progress, it0: int):
    """Optimizer.LM on the round (module docstring): returns (RoundState, history).

    history: the graph error before the first step and after every iteration; an iteration that
    ends without an accepted step (lambda beyond 1e16) repeats the last cost and ends the round.
    progress(it0 + iteration, cost) is called for every entry. The cost never increases.
    """
    on_values = options.linear_solver is LinearSolver.GTSAM
    stepper = (GtsamStepper if on_values else SchurStepper)(rnd, options)
    lm_options = LMOptions(max_iterations=options.max_iterations, ftol=options.relative_tolerance, xtol=0.0,
                           lambda_initial=options.lambda_initial, lambda_max=1e16)

    def on_round(iterations, cost):
        if progress is not None:
            progress(it0 + int(iterations[0]), float(cost[0]))

    res = minimise(stepper, rnd.values if on_values else rnd.state0, lm_options, callback=on_round)
    history = [float(h[0]) for h in res.history]
    if res.status[0] == LMStatus.NO_DECREASE:
        history.append(history[-1])
        on_round(res.iterations + 1, res.cost)
    return (rnd.setup.cache.read_state(res.x, rnd.setup.cols.extra_keys) if on_values else res.x), history


def optimise_gtsam(rnd: Round, options: BundleOptions, progress, it0: int):
    """gtsam.LevenbergMarquardtOptimizer, .iterate() called here: returns (RoundState, history).

    Correct but slow for large problems: pybind11 copies the optimiser's internal Values for every
    Python callback."""
    params = gtsam.LevenbergMarquardtParams()
    params.setlambdaInitial(options.lambda_initial)
    params.setDiagonalDamping(options.diagonal_damping)
    params.setVerbosity("SILENT")
    opt = gtsam.LevenbergMarquardtOptimizer(rnd.graph, rnd.values, params)
    history = [float(opt.error())]
    if progress is not None:
        progress(it0, history[0])
    for n in range(options.max_iterations):
        opt.iterate()
        err = float(opt.error())
        history.append(err)
        if progress is not None:
            progress(it0 + n + 1, err)
        prev = history[-2]
        if prev - err <= options.relative_tolerance * max(prev, 1e-300) or err == 0.0:
            break
    return rnd.setup.cache.read_state(opt.values(), rnd.setup.cols.extra_keys), history

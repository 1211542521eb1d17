"""The Levenberg-Marquardt loop of the project, for B independent problems at once.

`minimise(stepper, x0, options, n_problems=B)` runs LM on B problems that share one vectorised
evaluation (the per-point refinement of triangulated points: B = number of points) or on one
problem (B = 1: the calibration's dense least squares, the bundle adjustment's Schur-complement
and GTSAM steppers). Every per-problem quantity (damping lambda, its growth factor nu, costs,
acceptance, iteration counts) is a (B,) array.

The stepper protocol (`Stepper`) separates the loop from the linear algebra:

- linearise(x, which): linearise problems `which` ((B,) bool) at x; returns (B,) bool, True where
  the gradient vanishes (the problem is then stationary and stops);
- step(x, lam, which): the damped Gauss-Newton step of each problem for its damping lam (B,):
  returns (x_new, model decrease (B,)) with model decrease L(0) - L(delta) of the linearised cost
  L (NaN or <= 0 where no step could be made);
- cost(x, which): (B,) costs at x.

States x are whatever the stepper uses (numpy arrays, gtsam.Values). With B > 1 they are arrays
whose leading axis is the problem index (accepted rows are taken row by row); with B = 1 the
state is taken whole.

Damping (Nielsen 1999): with the gain ratio

    rho = (F(x) - F(x + delta)) / (L(0) - L(delta)),

a step is accepted when F decreases (rho > 0); then lambda <- lambda max(1/3, 1 - (2 rho - 1)^3)
and nu <- 2; on rejection lambda <- lambda nu and nu <- 2 nu, and the same linearisation is
stepped again. A problem stops when the relative decrease (F(x) - F(x + delta)) / F(x) is at most
ftol, or the first step after a linearisation (the least damped one) has a model decrease of at
most ftol F(x) (the model itself promises no decrease that would count: at the optimum the cost
changes of further steps are rounding, and would only be rejected with growing lambda), F reaches
0, the step is small (|delta| <= xtol (|x| + xtol), array states only), its gradient vanishes,
lambda exceeds lambda_max (no further decrease possible) or after max_iterations accepted steps.

`levenberg_marquardt(fun, fun_jac, x0, ...)` is the dense adapter for small problems (residuals r
(m,) and Jacobian J (m, n) from one pass): it solves (J^T W J + lambda diag(J^T W J)) delta =
-J^T W r with robust losses by iteratively reweighted least squares on per-group weights W
(calib.optim.robust), and reports the cost of every accepted iteration.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from calib.optim import robust

__all__ = [
    "LMOptions",
    "LMStatus",
    "Stepper",
    "BatchResult",
    "minimise",
    "DenseStepper",
    "LMResult",
    "levenberg_marquardt",
]


@dataclass(frozen=True, kw_only=True)
class LMOptions:
    """Options of `minimise` (module docstring).

    max_iterations: accepted steps per problem at most; ftol: relative cost decrease below which a
    problem has converged; xtol: relative step size below which it has converged (0 disables; only
    for array states); lambda_initial: the initial damping; lambda_max: damping above which a
    problem stops (no further decrease possible).
    """

    max_iterations: int = 100
    ftol: float = 1e-12
    xtol: float = 1e-12
    lambda_initial: float = 1e-3
    lambda_max: float = 1e16


class LMStatus(enum.IntEnum):
    """Why a problem stopped."""

    RUNNING = 0
    CONVERGED = 1  # small relative decrease (actual or modelled), small step or zero cost
    STATIONARY = 2  # the gradient vanishes at x
    NO_DECREASE = 3  # lambda exceeded lambda_max without an accepted step
    MAX_ITERATIONS = 4
    INACTIVE = 5  # not run (the `active` mask of minimise)

    @property
    def message(self) -> str:
        return _MESSAGES[self]

    @property
    def success(self) -> bool:
        return self not in (LMStatus.MAX_ITERATIONS, LMStatus.RUNNING)


_MESSAGES = {
    LMStatus.RUNNING: "running",
    LMStatus.CONVERGED: "converged",
    LMStatus.STATIONARY: "gradient is zero",
    LMStatus.NO_DECREASE: "no further decrease possible",
    LMStatus.MAX_ITERATIONS: "maximum number of iterations reached",
    LMStatus.INACTIVE: "not run",
}


class Stepper(Protocol):
    """The linear algebra of one family of problems (module docstring)."""

    def linearise(self, x: Any, which: np.ndarray) -> np.ndarray: ...

    def step(self, x: Any, lam: np.ndarray, which: np.ndarray) -> tuple[Any, np.ndarray]: ...

    def cost(self, x: Any, which: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class BatchResult:
    """Outcome of `minimise` for B problems.

    x: the final state; cost (B,); iterations (B,) accepted steps; status (B,) LMStatus values;
    history: the costs (B,) before the first step and after every round of trial steps in which
    some problem accepted one; rounds: rounds of trial steps.
    """

    x: Any
    cost: np.ndarray
    iterations: np.ndarray
    status: np.ndarray
    history: list[np.ndarray]
    rounds: int


def _select(accept: np.ndarray, x_new, x):
    if len(accept) == 1:
        return x_new if accept[0] else x
    mask = accept.reshape((-1,) + (1,) * (np.ndim(x) - 1))
    return np.where(mask, x_new, x)


def _step_norms(x_new, x, n: int) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(x_new, dtype=float) - np.asarray(x, dtype=float)
    xa = np.asarray(x, dtype=float)
    if n == 1:
        return np.array([np.linalg.norm(d)]), np.array([np.linalg.norm(xa)])
    return np.linalg.norm(d.reshape(n, -1), axis=1), np.linalg.norm(xa.reshape(n, -1), axis=1)


def minimise(stepper: Stepper, x0, options: LMOptions = LMOptions(), *, n_problems: int = 1,
             active: np.ndarray | None = None,
             callback: Callable[[np.ndarray, np.ndarray], None] | None = None) -> BatchResult:
    """Levenberg-Marquardt with Nielsen's damping on `n_problems` independent problems.

    x0: the initial state (module docstring); active: (B,) bool, problems to run (default all);
    callback(iterations (B,) int, cost (B,)) is called with the initial costs and after every
    round in which some problem accepted a step.
    """
    B = int(n_problems)
    run = np.ones(B, bool) if active is None else np.asarray(active, bool).copy()
    if run.shape != (B,):
        raise ValueError(f"active must have shape ({B},), got {run.shape}")
    status = np.where(run, LMStatus.RUNNING, LMStatus.INACTIVE).astype(int)
    x = x0
    cost = np.asarray(stepper.cost(x, run), dtype=float).copy()
    history = [cost.copy()]
    iterations = np.zeros(B, int)
    if callback is not None:
        callback(iterations.copy(), cost.copy())
    lam = np.full(B, float(options.lambda_initial))
    nu = np.full(B, 2.0)
    relinearise = run.copy()
    rounds = 0
    while run.any():
        limit = run & (iterations >= options.max_iterations)
        status[limit] = LMStatus.MAX_ITERATIONS
        run &= ~limit
        relinearise &= run
        fresh = relinearise.copy()
        if relinearise.any():
            stationary = np.asarray(stepper.linearise(x, relinearise), bool) & relinearise
            status[stationary] = LMStatus.STATIONARY
            run &= ~stationary
        if not run.any():
            break
        rounds += 1
        x_new, decrease = stepper.step(x, lam, run)
        decrease = np.asarray(decrease, dtype=float)
        modelled = run & fresh & (np.abs(decrease) <= options.ftol * cost)  # (module docstring)
        if modelled.any():
            status[modelled] = LMStatus.CONVERGED
            run &= ~modelled
            if not run.any():
                break
        trial = run & np.isfinite(decrease) & (decrease > 0)
        cost_new = np.full(B, np.inf)
        if trial.any():
            cost_new = np.where(trial, np.asarray(stepper.cost(x_new, trial), dtype=float), np.inf)
        with np.errstate(invalid="ignore", divide="ignore"):
            gain = np.where(trial, (cost - cost_new) / np.where(trial, decrease, 1.0), -1.0)
            small = (cost - cost_new <= options.ftol * cost) | (cost_new == 0.0)
        accept = trial & np.isfinite(cost_new) & (cost_new < cost) & (gain > 0)
        reject = run & ~accept
        lam[reject] *= nu[reject]
        nu[reject] *= 2.0
        stuck = reject & (lam > options.lambda_max)
        status[stuck] = LMStatus.NO_DECREASE
        run &= ~stuck
        relinearise = np.zeros(B, bool)
        if not accept.any():
            continue
        lam[accept] *= np.maximum(1.0 / 3.0, 1.0 - (2.0 * gain[accept] - 1.0) ** 3)
        nu[accept] = 2.0
        iterations[accept] += 1
        if options.xtol > 0:
            step, size = _step_norms(x_new, x, B)
            small |= step <= options.xtol * (size + options.xtol)
        x = _select(accept, x_new, x)
        cost = np.where(accept, cost_new, cost)
        done = accept & small
        status[done] = LMStatus.CONVERGED
        run &= ~done
        relinearise = accept & run
        history.append(cost.copy())
        if callback is not None:
            callback(iterations.copy(), cost.copy())
    return BatchResult(x, cost, iterations, status, history, rounds)


# ------------------------------------------------------------------------------------------------
# the dense adapter
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LMResult:
    """Outcome of `levenberg_marquardt`."""

    x: np.ndarray
    cost: float  # 0.5 * sum(w r^2) at x
    jac: np.ndarray  # sqrt(w)-scaled Jacobian at x (J^T J is the Gauss-Newton Hessian)
    residuals: np.ndarray  # unweighted, at x
    iterations: int
    success: bool
    message: str
    history: list[float]  # cost after each accepted iteration, starting with the initial cost


class DenseStepper:
    """Stepper of one dense least-squares problem (B = 1), robust loss by IRLS.

    fun(x) -> r (m,); fun_jac(x) -> (r (m,), J (m, n)); r is grouped in consecutive blocks of
    `group` (2 for pixel residuals), each block's norm giving its robust weight. The damped system
    is (J^T W J + lambda D) delta = -J^T W r with D = diag(J^T W J), floored at 1e-12 times its
    largest entry.
    """

    def __init__(self, fun: Callable[[np.ndarray], np.ndarray],
                 fun_jac: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], *, group: int = 1,
                 loss: robust.Loss | str = robust.Loss.LINEAR, loss_scale: float = 1.0):
        self.fun, self.fun_jac, self.group = fun, fun_jac, int(group)
        self.loss, self.loss_scale = robust.as_loss(loss), float(loss_scale)
        self.x_lin = None

    def weights_and_cost(self, r: np.ndarray):
        """(w (m,) or 1.0, cost): IRLS weights per residual and 1/2 sum s^2 rho."""
        if self.loss is robust.Loss.LINEAR:
            return 1.0, 0.5 * float(r @ r)
        norms = np.linalg.norm(r.reshape(-1, self.group), axis=1)
        w = np.repeat(robust.weights(norms, self.loss, self.loss_scale), self.group)
        return w, robust.cost(norms, self.loss, self.loss_scale)

    def linearise(self, x, which=None) -> np.ndarray:
        r, J = self.fun_jac(x)
        w, cost = self.weights_and_cost(r)
        Jw = J * w[:, None] if self.loss is not robust.Loss.LINEAR else J
        H = J.T @ Jw
        g = Jw.T @ r
        self.x_lin, self.r, self.J, self.w, self.H, self.g = np.array(x, float), r, J, w, H, g
        dH = np.diag(H)
        self.diag = np.maximum(dH, 1e-12 * max(np.max(dH), 1e-300)) if dH.size else dH
        return np.array([np.max(np.abs(g), initial=0.0) < 1e-14 * max(1.0, cost)])

    def step(self, x, lam, which=None):
        try:
            dx = np.linalg.solve(self.H + lam[0] * np.diag(self.diag), -self.g)
        except np.linalg.LinAlgError:
            return x, np.array([np.nan])
        predicted = -(self.g @ dx) - 0.5 * dx @ self.H @ dx
        return x + dx, np.array([predicted])

    def cost(self, x, which=None) -> np.ndarray:
        return np.array([self.weights_and_cost(self.fun(x))[1]])

    def weighted_jacobian(self) -> np.ndarray:
        """sqrt(w) J at the last linearisation (J without a loss)."""
        return self.J * np.sqrt(self.w)[:, None] if self.loss is not robust.Loss.LINEAR else self.J


def levenberg_marquardt(fun: Callable[[np.ndarray], np.ndarray],
                        fun_jac: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
                        x0: np.ndarray, *, group: int = 1, loss: robust.Loss | str = "linear",
                        loss_scale: float = 1.0, max_iterations: int = 100, ftol: float = 1e-12,
                        xtol: float = 1e-12, callback: Callable[[int, float], None] | None = None) -> LMResult:
    """Minimise 0.5 sum s^2 rho(|r_i|^2 / s^2) over x (calib.optim.robust; s = loss_scale); r is
    grouped in consecutive blocks of `group` (2 for pixel residuals) for the robust weights.

    fun(x) -> r (m,); fun_jac(x) -> (r (m,), J (m, n)). callback(iteration, cost) after each
    accepted step.
    """
    x0 = np.asarray(x0, dtype=float).copy()
    stepper = DenseStepper(fun, fun_jac, group=group, loss=loss, loss_scale=loss_scale)
    options = LMOptions(max_iterations=max_iterations, ftol=ftol, xtol=xtol)

    def on_round(iterations, cost):
        if iterations[0] > 0:
            callback(int(iterations[0]), float(cost[0]))

    res = minimise(stepper, x0, options, callback=on_round if callback is not None else None)
    if stepper.x_lin is None or not np.array_equal(stepper.x_lin, res.x):
        stepper.linearise(res.x)
    status = LMStatus(int(res.status[0]))
    w, cost = stepper.weights_and_cost(stepper.r)
    return LMResult(res.x, cost, stepper.weighted_jacobian(), stepper.r, int(res.iterations[0]), status.success,
                    status.message, [float(h[0]) for h in res.history])

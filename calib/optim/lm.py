"""A small dense Levenberg-Marquardt solver for the calibration's least-squares problems.

Why not scipy.optimize.least_squares: the problems are small (hundreds of residuals, tens of
parameters), where scipy's per-call machinery costs as much as the model itself, it cannot share
one projection pass between residuals and Jacobian, and it reports no iterations. This solver
evaluates (r, J) together, reports the cost of every accepted iteration, and handles robust losses
by iteratively reweighted least squares on per-point weights. Results are checked against
least_squares in the tests.

Damping follows Nielsen (1999): solve (J^T W J + lam diag(J^T W J)) dx = -J^T W r, accept when the
cost drops, and scale lam by the gain ratio.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class LMResult:
    x: np.ndarray
    cost: float  # 0.5 * sum(w r^2) at x
    jac: np.ndarray  # sqrt(w)-scaled Jacobian at x (J^T J is the Gauss-Newton Hessian)
    residuals: np.ndarray  # unweighted, at x
    iterations: int
    success: bool
    message: str
    history: list[float]  # cost after each accepted iteration, starting with the initial cost


def robust_weights(r_norm: np.ndarray, loss: str, scale: float) -> np.ndarray:
    """IRLS weights for Huber and Cauchy losses on residual norms (any shape)."""
    if loss == "linear":
        return np.ones_like(r_norm)
    z = r_norm / scale
    if loss == "huber":
        return np.where(z <= 1, 1.0, 1.0 / np.maximum(z, 1e-300))
    if loss == "cauchy":
        return 1.0 / (1.0 + z * z)
    raise ValueError(f"unknown loss {loss!r}")


def robust_cost(r_norm: np.ndarray, loss: str, scale: float) -> float:
    """0.5 * sum rho(|r|^2) with rho as scipy's least_squares defines it (scaled by scale^2)."""
    z2 = (r_norm / scale) ** 2
    if loss == "linear":
        rho = z2
    elif loss == "huber":
        rho = np.where(z2 <= 1, z2, 2 * np.sqrt(z2) - 1)
    else:
        rho = np.log1p(z2)
    return 0.5 * scale * scale * float(np.sum(rho))


def levenberg_marquardt(fun: Callable[[np.ndarray], np.ndarray],
                        fun_jac: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
                        x0: np.ndarray, *, group: int = 1, loss: str = "linear", loss_scale: float = 1.0,
                        max_iterations: int = 100, ftol: float = 1e-12, xtol: float = 1e-12,
                        callback: Callable[[int, float], None] | None = None) -> LMResult:
    """Minimise 0.5 sum rho(|r_i|^2) over x; r is grouped in consecutive blocks of `group`
    (2 for pixel residuals) for the robust weights.

    fun(x) -> r (m,); fun_jac(x) -> (r (m,), J (m, n)). callback(iteration, cost) after each
    accepted step.
    """
    x = np.asarray(x0, dtype=float).copy()
    r, J = fun_jac(x)

    def weights_and_cost(res):
        if loss == "linear":
            return 1.0, 0.5 * float(res @ res)
        norms = np.linalg.norm(res.reshape(-1, group), axis=1)
        return np.repeat(robust_weights(norms, loss, loss_scale), group), robust_cost(norms, loss, loss_scale)

    w, cost = weights_and_cost(r)
    history = [cost]
    lam, nu = 1e-3, 2.0
    message, success = "maximum number of iterations reached", False
    it = 0
    while it < max_iterations:
        Jw = J * w[:, None] if loss != "linear" else J
        H = J.T @ Jw
        g = Jw.T @ r
        if np.max(np.abs(g)) < 1e-14 * max(1.0, cost):
            message, success = "gradient is zero", True
            break
        diag = np.maximum(np.diag(H), 1e-12 * max(np.max(np.diag(H)), 1e-300))
        while True:
            try:
                dx = np.linalg.solve(H + lam * np.diag(diag), -g)
            except np.linalg.LinAlgError:
                lam *= nu
                nu *= 2
                continue
            x_new = x + dx
            r_new = fun(x_new)
            _, cost_new = weights_and_cost(r_new)
            predicted = -(g @ dx) - 0.5 * dx @ H @ dx
            rho = (cost - cost_new) / predicted if predicted > 0 else -1.0
            if np.isfinite(cost_new) and rho > 0:
                break
            lam *= nu
            nu *= 2
            if lam > 1e16:
                return LMResult(x, cost, J * np.sqrt(w)[:, None] if loss != "linear" else J, r, it, True,
                                "no further decrease possible", history)
        it += 1
        lam *= max(1.0 / 3.0, 1 - (2 * rho - 1) ** 3)
        nu = 2.0
        small_step = np.linalg.norm(dx) <= xtol * (np.linalg.norm(x) + xtol)
        small_decrease = cost - cost_new <= ftol * cost
        x = x_new
        r, J = fun_jac(x)
        w, cost = weights_and_cost(r)
        history.append(cost)
        if callback is not None:
            callback(it, cost)
        if small_step or small_decrease:
            message, success = "converged", True
            break
    return LMResult(x, cost, J * np.sqrt(w)[:, None] if loss != "linear" else J, r, it, success, message, history)

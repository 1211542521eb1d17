"""Robust losses of residual norms, and the sentinel residual of an unprojectable observation.

One convention everywhere (scipy.optimize.least_squares' rho, scaled by scale^2): for a residual
norm r >= 0 and a scale s > 0 (same unit as r), with z = (r / s)^2,

    cost(r)   = 1/2 s^2 rho(z)
    rho(z)    = z                                  Loss.LINEAR
              = z if z <= 1 else 2 sqrt(z) - 1     Loss.HUBER
              = log(1 + z)                         Loss.CAUCHY
    weight(r) = rho'(z)                            the IRLS weight

so cost(r) = r^2 / 2 without a loss, and the weighted Gauss-Newton system of iteratively
reweighted least squares has rows sqrt(weight(r)) r. These are GTSAM's noiseModel.mEstimator
Huber and Cauchy with threshold k = s (for the Huber loss cost = r^2 / 2 below k and
k r - k^2 / 2 above; weight = k / r above).
"""
from __future__ import annotations

import enum

import numpy as np

__all__ = ["Loss", "INVALID_RESIDUAL_PX", "as_loss", "rho", "cost_terms", "weights", "cost"]

#: Residual (pixels, per coordinate) given to an observation whose ray cannot be projected at the
#: current estimate (outside the model's domain); its Jacobian rows are zero. The cost of a step
#: that makes an observation unprojectable is then far above any attainable cost, so
#: Levenberg-Marquardt rejects that step.
INVALID_RESIDUAL_PX = 1e5


class Loss(enum.Enum):
    """Robust loss of a residual norm (module docstring)."""

    LINEAR = "linear"
    HUBER = "huber"
    CAUCHY = "cauchy"


def as_loss(loss: Loss | str) -> Loss:
    """A Loss from itself or its value ("linear", "huber", "cauchy"; "none" is LINEAR)."""
    if isinstance(loss, Loss):
        return loss
    if loss == "none":
        return Loss.LINEAR
    try:
        return Loss(loss)
    except ValueError:
        raise ValueError(f"unknown robust loss {loss!r}; choose from {[m.value for m in Loss]}") from None


def rho(z: np.ndarray, loss: Loss | str) -> np.ndarray:
    """rho(z) of the squared normalised residual z = (r / s)^2 (module docstring), any shape."""
    loss = as_loss(loss)
    z = np.asarray(z, dtype=float)
    if loss is Loss.HUBER:
        return np.where(z <= 1, z, 2 * np.sqrt(z) - 1)
    if loss is Loss.CAUCHY:
        return np.log1p(z)
    return z


def cost_terms(r_norm: np.ndarray, loss: Loss | str, scale: float) -> np.ndarray:
    """Per-residual cost 1/2 s^2 rho((r / s)^2) of residual norms r (any shape)."""
    loss = as_loss(loss)
    r = np.asarray(r_norm, dtype=float)
    if loss is Loss.LINEAR:
        return 0.5 * r * r
    return 0.5 * scale * scale * rho((r / scale) ** 2, loss)


def weights(r_norm: np.ndarray, loss: Loss | str, scale: float) -> np.ndarray:
    """IRLS weights rho'((r / s)^2) of residual norms r (any shape); 1 without a loss."""
    loss = as_loss(loss)
    r = np.asarray(r_norm, dtype=float)
    if loss is Loss.LINEAR:
        return np.ones_like(r)
    z = r / scale
    if loss is Loss.HUBER:
        return np.where(z <= 1, 1.0, 1.0 / np.maximum(z, 1e-300))
    return 1.0 / (1.0 + z * z)


def cost(r_norm: np.ndarray, loss: Loss | str, scale: float) -> float:
    """sum of cost_terms: 1/2 sum s^2 rho((r / s)^2)."""
    return float(np.sum(cost_terms(r_norm, loss, scale)))

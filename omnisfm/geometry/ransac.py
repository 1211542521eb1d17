"""Adaptive RANSAC (Fischler and Bolles 1981) and the refit-until-stable loop of the robust
estimators.

API
---
``ransac(sample_size, n, fit_minimal, score, options) -> RansacResult``

* ``fit_minimal(idx)`` gets ``idx`` (sample_size,) distinct indices into the N data and returns
  the models of that minimal sample: a sequence of any length (empty for a degenerate sample;
  a minimal solver may return several, e.g. up to 10 essential matrices for five points).
* ``score(model)`` returns the (N,) bool inlier mask of a model; the model with the most inliers
  wins (ties keep the earlier one).
* ``upper_bound(model)`` (optional) is a cheap upper bound on the inlier count: a model whose
  bound does not exceed the best count so far is not scored.

Each sample is drawn by ``rng.choice(N, sample_size, replace=False)``, ``rng`` being
``options.seed`` when it is a ``numpy.random.Generator`` (so several calls can share one stream)
or ``numpy.random.default_rng(options.seed)``: the result is a function of the data and the seed.

Adaptive iteration count
------------------------
With inlier ratio w of the best model so far and sample size s, the probability that k samples
all contain an outlier is (1 - w^s)^k; it falls below 1 - p (p = ``options.confidence``) for

    k >= log(1 - p) / log(1 - w^s)                                  (Fischler and Bolles 1981)

and the loop runs ``min(max_iterations, max(min_iterations, ceil(k)))`` iterations, k being
updated at each new best model.

``refine_until_stable(model, mask, refit, inliers, min_inliers=...)`` alternates a refit on the
inliers and the recomputation of the inlier set until the set no longer changes (at most
``max_rounds`` refits) or it would drop below ``min_inliers``.

``RobustEstimate`` holds the fields shared by the results of the pose estimators built on these.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import ClassVar, Generic, TypeVar

import numpy as np

__all__ = [
    "RansacOptions",
    "RansacResult",
    "RobustEstimate",
    "adaptive_iterations",
    "nan_array",
    "ransac",
    "refine_until_stable",
    "rng_of",
]

Model = TypeVar("Model")


@dataclass(frozen=True, kw_only=True)
class RansacOptions:
    """Options of :func:`ransac`.

    max_iterations / min_iterations : bounds on the number of minimal samples drawn.
    confidence : probability p in (0, 1) of having drawn one all-inlier sample when the loop stops.
    seed : a ``numpy.random.Generator`` (used as it is, so successive calls share its stream), an
        int seed, or None (fresh entropy).
    """

    max_iterations: int = 2000
    min_iterations: int = 20
    confidence: float = 0.999
    seed: np.random.Generator | int | None = None


@dataclass(frozen=True)
class RansacResult(Generic[Model]):
    """Result of :func:`ransac`.

    model : the model with the most inliers (None when ``success`` is False).
    inlier_mask : (N,) bool inliers of that model; n_inliers their count.
    iterations : minimal samples drawn.
    success / message : False when N < sample_size or no sample gave a model; message says why.
    """

    success: bool
    message: str
    model: Model | None
    inlier_mask: np.ndarray = field(repr=False)
    n_inliers: int
    iterations: int


@dataclass(frozen=True)
class RobustEstimate:
    """Fields shared by the results of the robust pose estimators (N data).

    success / message : whether the estimate is usable, and why not.
    inlier_mask : (N,) bool final inliers; n_inliers their count.
    residuals_deg : (N,) angular residual of every datum under the estimate (degrees).
    iterations : RANSAC iterations run.

    A subclass adds its estimate's fields with NaN defaults (the value of a failed estimate) and
    names the estimate in ``estimate_name`` for the log.
    """

    estimate_name: ClassVar[str] = "estimate"

    success: bool
    message: str
    inlier_mask: np.ndarray = field(repr=False)
    n_inliers: int
    residuals_deg: np.ndarray = field(repr=False)
    iterations: int

    @classmethod
    def failure(cls, n: int, message: str, iterations: int = 0, residuals: np.ndarray | None = None,
                mask: np.ndarray | None = None, **fields):
        """A failed result for N data (logged at INFO level by the subclass's module): ``success``
        False, the given residuals and mask or NaN residuals and no inliers; ``fields`` override
        the subclass's NaN defaults."""
        logging.getLogger(cls.__module__).info("%s failed: %s", cls.estimate_name, message)
        return cls(
            success=False,
            message=message,
            inlier_mask=np.zeros(n, dtype=bool) if mask is None else mask,
            n_inliers=0 if mask is None else int(np.count_nonzero(mask)),
            residuals_deg=np.full(n, np.nan) if residuals is None else residuals,
            iterations=iterations,
            **fields,
        )


def nan_array(*shape: int) -> Callable[[], np.ndarray]:
    """A dataclass default factory of a NaN array of the given shape."""
    return lambda: np.full(shape, np.nan)


def rng_of(seed: np.random.Generator | int | None) -> np.random.Generator:
    """The generator itself, or ``numpy.random.default_rng(seed)``."""
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def adaptive_iterations(inlier_ratio: float, sample_size: int, confidence: float) -> float:
    """ceil(log(1 - p) / log(1 - w^s)) samples for confidence p; inf when w = 0."""
    denom = np.log(max(1e-300, 1.0 - inlier_ratio**sample_size))
    if not denom < 0:
        return math.inf
    return float(np.ceil(np.log(1.0 - confidence) / denom))


def ransac(
    sample_size: int,
    n: int,
    fit_minimal: Callable[[np.ndarray], Sequence[Model]],
    score: Callable[[Model], np.ndarray],
    options: RansacOptions | None = None,
    *,
    upper_bound: Callable[[Model], int] | None = None,
) -> RansacResult[Model]:
    """Adaptive RANSAC over N data (module docstring); never raises on degenerate data."""
    opt = options or RansacOptions()
    if n < sample_size:
        return RansacResult(False, f"too few data: {n} < {sample_size} (the minimal sample)", None,
                            np.zeros(max(n, 0), dtype=bool), 0, 0)
    rng = rng_of(opt.seed)
    best_mask, best_model, best_count = None, None, -1
    max_iter = opt.max_iterations
    it = 0
    while it < max_iter:
        it += 1
        idx = rng.choice(n, size=sample_size, replace=False)
        for model in fit_minimal(idx):
            if upper_bound is not None and upper_bound(model) <= best_count:
                continue
            mask = score(model)
            c = int(np.count_nonzero(mask))
            if c > best_count:
                best_count, best_mask, best_model = c, mask, model
                need = adaptive_iterations(c / n, sample_size, opt.confidence)
                if need < math.inf:
                    max_iter = min(opt.max_iterations, max(opt.min_iterations, int(need)))
    if best_mask is None:
        return RansacResult(False, f"no minimal sample gave a model in {it} iterations", None,
                            np.zeros(n, dtype=bool), 0, it)
    return RansacResult(True, f"best model: {best_count}/{n} inliers after {it} iterations", best_model,
                        best_mask, best_count, it)


def refine_until_stable(
    model: Model,
    inlier_mask: np.ndarray,
    refit: Callable[[Model, np.ndarray], Model],
    inliers: Callable[[Model], np.ndarray],
    *,
    min_inliers: int,
    max_rounds: int = 5,
) -> tuple[Model, np.ndarray]:
    """Refit on the inliers and recompute them until the inlier set is stable.

    ``refit(model, mask)`` returns the model refined on the data of ``mask``; ``inliers(model)``
    its (N,) bool inlier mask. Stops after ``max_rounds`` refits, when the set repeats, or when
    it has (or would have) fewer than ``min_inliers``. Returns the last refitted model and the
    last accepted mask.
    """
    mask = inlier_mask
    for _ in range(max_rounds):
        if np.count_nonzero(mask) < min_inliers:
            break
        model = refit(model, mask)
        new_mask = inliers(model)
        if np.count_nonzero(new_mask) < min_inliers or np.array_equal(new_mask, mask):
            break
        mask = new_mask
    return model, mask

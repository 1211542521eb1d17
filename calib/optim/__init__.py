"""Optimisation: the one Levenberg-Marquardt loop (batched over independent problems, Nielsen's
damping, a dense adapter for small least squares), the robust losses with their IRLS weights and
the sentinel residual of unprojectable observations, and single-threaded BLAS for small problems."""
from calib.lazy import lazy_exports

__all__, __getattr__, __dir__ = lazy_exports(__name__, {
    "lm": "calib.optim.lm",
    "robust": "calib.optim.robust",
    "blas": "calib.optim.blas",
    "LMOptions": "calib.optim.lm",
    "LMStatus": "calib.optim.lm",
    "LMResult": "calib.optim.lm",
    "BatchResult": "calib.optim.lm",
    "minimise": "calib.optim.lm",
    "levenberg_marquardt": "calib.optim.lm",
    "Loss": "calib.optim.robust",
    "INVALID_RESIDUAL_PX": "calib.optim.robust",
    "single_threaded_blas": "calib.optim.blas",
})

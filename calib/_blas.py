"""Run small dense linear algebra single-threaded.

The calibration's matrices are small (hundreds of rows, tens of columns); OpenBLAS's thread pool
costs far more than it gains there, tens of times more on a loaded two-core machine.
"""
from __future__ import annotations

import functools

_controller = None


def single_threaded_blas(func):
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        global _controller
        if _controller is None:
            from threadpoolctl import ThreadpoolController

            _controller = ThreadpoolController()
        with _controller.limit(limits=1, user_api="blas"):
            return func(*args, **kwargs)

    return wrapper

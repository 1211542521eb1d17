"""Run small dense linear algebra single-threaded.

The calibration's matrices are small (hundreds of rows, tens of columns); for them OpenBLAS's
thread pool costs more than it gains. `single_threaded_blas` wraps a function so that it runs with
one BLAS thread and restores the previous thread counts afterwards; the BLAS libraries are looked
up once (threadpoolctl).
"""
from __future__ import annotations

import functools

__all__ = ["single_threaded_blas"]

_blas = None


def single_threaded_blas(func):
    """Decorator: run func with one BLAS thread (module docstring)."""
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        global _blas
        if _blas is None:
            from threadpoolctl import ThreadpoolController

            _blas = ThreadpoolController().select(user_api="blas").lib_controllers
        before = [lib.get_num_threads() for lib in _blas]
        for lib in _blas:
            lib.set_num_threads(1)
        try:
            return func(*args, **kwargs)
        finally:
            for lib, n in zip(_blas, before):
                lib.set_num_threads(n)

    return wrapper

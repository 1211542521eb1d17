"""Run small dense linear algebra single-threaded.

The calibration's matrices are small (hundreds of rows, tens of columns); for them OpenBLAS's
thread pool costs more than it gains. `single_threaded_blas` wraps a function so that it runs with
one BLAS thread and restores the previous thread counts afterwards; the BLAS libraries are looked
up once (threadpoolctl).
"""
from __future__ import annotations

import contextlib
import functools

__all__ = ["single_threaded_blas", "blas_threads"]

_blas = None


@contextlib.contextmanager
def blas_threads(n: int):
    """Context: run the enclosed code with n BLAS threads, the previous counts restored after
    (e.g. a large factorisation inside a function wrapped by single_threaded_blas)."""
    global _blas
    if _blas is None:
        from threadpoolctl import ThreadpoolController

        _blas = ThreadpoolController().select(user_api="blas").lib_controllers
    before = [lib.get_num_threads() for lib in _blas]
    for lib in _blas:
        lib.set_num_threads(n)
    try:
        yield
    finally:
        for lib, k in zip(_blas, before):
            lib.set_num_threads(k)


def single_threaded_blas(func):
    """Decorator: run func with one BLAS thread (module docstring)."""
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with blas_threads(1):
            return func(*args, **kwargs)

    return wrapper

"""Run small dense linear algebra single-threaded.

The calibration's matrices are small (hundreds of rows, tens of columns); OpenBLAS's thread pool
costs far more than it gains there, tens of times more on a loaded two-core machine. The BLAS
libraries are looked up once (threadpoolctl); entering and leaving then costs two C calls each.
"""
from __future__ import annotations

import functools

_blas = None


def single_threaded_blas(func):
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

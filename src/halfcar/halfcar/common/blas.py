"""BLAS on one thread while small products run (the solvers' 8x8 systems and short blocks)."""

from __future__ import annotations

import contextlib
import functools
import threading

try:  # optional: a ROS install without it just runs BLAS with its default threads
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover
    ThreadpoolController = None

_BLAS: list = []  # BLAS libraries' thread controllers, found once
_BLAS_STATE = {"depth": 0, "saved": []}
_BLAS_LOCK = threading.Lock()


@contextlib.contextmanager
def _single_threaded_blas():
    """Run BLAS on one thread: the solver's products are small (8x8 systems, blocks of a
    few dozen columns), for which extra threads only add synchronisation -- on a busy
    machine, stalls of tens of ms even for the tiny exponentials and inverses.

    The setting is process-wide while a solve runs (nested and concurrent solves share
    it); the previous thread counts are restored when the last one ends.
    """
    if ThreadpoolController is None:  # pragma: no cover
        yield
        return
    with _BLAS_LOCK:
        if not _BLAS:  # inspecting the loaded libraries is slow: do it once
            _BLAS.extend(ThreadpoolController().select(user_api="blas").lib_controllers)
        if _BLAS_STATE["depth"] == 0:
            _BLAS_STATE["saved"] = [lib.get_num_threads() for lib in _BLAS]
            for lib in _BLAS:
                lib.set_num_threads(1)
        _BLAS_STATE["depth"] += 1
    try:
        yield
    finally:
        with _BLAS_LOCK:
            _BLAS_STATE["depth"] -= 1
            if _BLAS_STATE["depth"] == 0:
                for lib, n in zip(_BLAS, _BLAS_STATE["saved"], strict=True):
                    lib.set_num_threads(n)


def single_threaded(fn):
    """Decorator: run ``fn`` with BLAS on one thread (:func:`_single_threaded_blas`).

    For the fit and the diagnosis: their least squares factorises Jacobians of a few
    thousand rows by a dozen columns, and thousands of small solves run in between. On a
    loaded 2-core machine a second OpenBLAS thread made one 903 x 14 SVD take 66 ms of CPU
    instead of 0.34 ms (spinning while it waits for a core), a quarter of a 10 Hz drive's
    diagnosis; one outer setting also saves the thread-count query at every inner solve.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with _single_threaded_blas():
            return fn(*args, **kwargs)

    return wrapper

"""BLAS threads inside the smoother's calls, capped without any user action.

The smoother's dense blocks are small: OpenBLAS's own threads only add synchronization (on a
2-core machine a window update ran about 20x slower with them). Every core call of
:class:`fejgraph.FixedLagSmoother` runs inside :func:`blas_limit` (``blas_threads=1`` by default;
``None`` leaves the process's setting alone). The BLAS libraries are found once per process by
threadpoolctl; entering and leaving a limit then costs two library calls per library (reading
and setting the thread count), instead of threadpoolctl's per-call rescan.
"""
from __future__ import annotations

import contextlib

__all__ = ["blas_limit"]

_BLAS = None


def _blas_libraries() -> list:
    """(getter, setter) per BLAS library: threadpoolctl's, with OpenBLAS's own C getter where it has one."""
    global _BLAS
    if _BLAS is None:
        from threadpoolctl import ThreadpoolController
        _BLAS = []
        for lc in ThreadpoolController().lib_controllers:
            if lc.user_api != "blas":
                continue
            get = lc.get_num_threads
            if getattr(lc, "threading_layer", None) != "openmp" and hasattr(lc, "_get_symbol"):
                get = lc._get_symbol("openblas_get_num_threads") or get
            _BLAS.append((get, lc.set_num_threads))
    return _BLAS


@contextlib.contextmanager
def _limited(n: int):
    changed = []
    for get, set_ in _blas_libraries():
        old = get()
        if old is not None and old != n:
            set_(n)
            changed.append((set_, old))
    try:
        yield
    finally:
        for set_, old in changed:
            set_(old)


def blas_limit(n: int | None):
    """Context manager: BLAS libraries limited to ``n`` threads inside (``None``: no change)."""
    if n is None:
        return contextlib.nullcontext()
    return _limited(int(n))

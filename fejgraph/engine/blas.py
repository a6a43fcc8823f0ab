"""BLAS threads inside the smoother's calls, capped without any user action (threadpoolctl).

The smoother's dense blocks are small: OpenBLAS's own threads only add synchronization (on a
2-core machine a window update ran about 20x slower with them). Every core call of
:class:`fejgraph.FixedLagSmoother` runs inside :func:`blas_limit` (``blas_threads=1`` by default;
``None`` leaves the process's setting alone). The controller is built once per process
(building it scans the loaded libraries); entering a limit costs about 10 us.
"""
from __future__ import annotations

import contextlib

__all__ = ["blas_limit"]

_CONTROLLER = None


def _controller():
    global _CONTROLLER
    if _CONTROLLER is None:
        from threadpoolctl import ThreadpoolController
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER


def blas_limit(n: int | None):
    """Context manager: BLAS libraries limited to ``n`` threads inside (``None``: no change)."""
    if n is None:
        return contextlib.nullcontext()
    return _controller().limit(limits=int(n), user_api="blas")

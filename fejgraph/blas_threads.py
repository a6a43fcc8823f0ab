"""One BLAS thread per process: the smoother's many small dense solves want it.

On a shared 2-core machine OpenBLAS's own threads made a 300x300 Cholesky 1000x slower
(0.8 s against 0.65 ms with one thread), and with two Monte-Carlo processes running a
480x480 one took 24.7 ms of CPU against 1.9 ms with one thread.
"""
from __future__ import annotations

import ctypes
from pathlib import Path

__all__ = ["limit_blas_threads", "loaded_openblas"]


def loaded_openblas() -> list[str]:
    """Paths of the OpenBLAS libraries mapped into this process (``[]`` where ``/proc/self/maps``
    is unreadable, e.g. not Linux)."""
    try:
        maps = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return []
    return sorted({line.split()[-1] for line in maps if "openblas" in line.lower() and line.endswith(".so")})


def limit_blas_threads(n: int = 1) -> int:
    """Cap the threads of every OpenBLAS loaded in this process (numpy's and scipy's) at ``n``.

    Equivalent to ``OPENBLAS_NUM_THREADS=n`` set before numpy is imported. Returns how many
    OpenBLAS libraries were capped (0 where ``/proc/self/maps`` is unreadable, e.g. not Linux).
    """
    capped = 0
    for lib in loaded_openblas():
        try:
            h = ctypes.CDLL(lib)
        except OSError:
            continue
        for sym in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads"):
            fn = getattr(h, sym, None)
            if fn is not None:
                fn(int(n))
                capped += 1
                break
    return capped

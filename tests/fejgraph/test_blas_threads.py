"""fejgraph.blas_threads: the cap reaches numpy's and scipy's OpenBLAS."""
import ctypes
import sys

import numpy as np
import pytest
import scipy.linalg  # noqa: F401 - loads scipy's OpenBLAS too

from fejgraph.blas_threads import limit_blas_threads, loaded_openblas


def _openblas_thread_counts() -> list[int]:
    out = []
    for lib in loaded_openblas():
        h = ctypes.CDLL(lib)
        for sym in ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads", "openblas_get_num_threads"):
            fn = getattr(h, sym, None)
            if fn is not None:
                out.append(int(fn()))
                break
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/maps")
def test_every_loaded_openblas_is_capped_and_restored():
    np.linalg.cholesky(np.eye(3))
    before = _openblas_thread_counts()
    assert before, "numpy's OpenBLAS not found in /proc/self/maps"
    try:
        assert limit_blas_threads(1) == len(before)
        assert _openblas_thread_counts() == [1] * len(before)
    finally:
        limit_blas_threads(max(before))

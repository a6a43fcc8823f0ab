"""Seeds of every run of a sweep, and the fingerprint of the code that made the results.

Run ``k`` of a sweep with base seed ``s`` gets
``map_seed, noise_seed = np.random.SeedSequence(s, spawn_key=(k,)).generate_state(2)``
(two uint32 words): independent streams for every run and role, no collision between runs, and a
run's seeds do not depend on the number of runs (a sweep can be extended). ``fixed_map=True`` gives
every run the map seed of run 0.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from sims.montecarlo.outcomes import SweepError

__all__ = ["run_seeds", "source_fingerprint"]


def run_seeds(seed: int, k: int, fixed_map: bool = False) -> tuple[int, int]:
    """``(map_seed, noise_seed)`` of run ``k``: ``SeedSequence(seed, spawn_key=(k,))``'s first two words."""
    if seed < 0 or k < 0:
        raise SweepError(f"seed and run index must be >= 0, got {seed} and {k}")
    map_seed, noise_seed = (int(x) for x in np.random.SeedSequence(seed, spawn_key=(k,)).generate_state(2))
    if fixed_map:
        map_seed = int(np.random.SeedSequence(seed, spawn_key=(0,)).generate_state(2)[0])
    return map_seed, noise_seed


def source_fingerprint() -> dict:
    """``{"source_sha256", "files"}``: a SHA-256 over the ``.py`` files of the packages that make
    the results (``fejgraph``, ``custom_factors``, ``sims``; relative path and content, in path
    order). Stored in ``sweep.json``; a resumed sweep warns when it differs (see :func:`run_sweep`)."""
    import hashlib
    import importlib.util

    h, n = hashlib.sha256(), 0
    for pkg in ("fejgraph", "custom_factors", "sims"):
        spec = importlib.util.find_spec(pkg)
        if spec is None or not spec.submodule_search_locations:
            continue
        root = Path(next(iter(spec.submodule_search_locations)))
        for f in sorted(root.rglob("*.py")):
            h.update(f"{pkg}/{f.relative_to(root).as_posix()}\0".encode())
            h.update(f.read_bytes())
            n += 1
    return {"source_sha256": h.hexdigest(), "files": n}

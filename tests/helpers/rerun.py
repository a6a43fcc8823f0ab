"""Reading ``.rrd`` recordings back with rerun's own API (rerun-sdk 0.41: ``RrdReader(path).stream()``
yields chunks with ``entity_path``, ``num_rows``, ``is_static`` and ``to_record_batch()``)."""
from __future__ import annotations

from collections import defaultdict

import pyarrow as pa
from rerun.chunk import RrdReader


def read_rrd(path) -> dict[str, dict]:
    """``{entity_path: {"steps": [...], "t_ns": [...], "static_rows": n, "batches": [...]}}`` of an .rrd file."""
    out: dict[str, dict] = defaultdict(lambda: {"steps": [], "t_ns": [], "static_rows": 0, "batches": []})
    for chunk in RrdReader(path).stream():
        e = out[chunk.entity_path]
        if chunk.is_static:
            e["static_rows"] += chunk.num_rows
            continue
        b = chunk.to_record_batch()
        assert b.num_rows == chunk.num_rows
        e["steps"] += b.column("step").to_pylist()
        e["t_ns"] += pa.compute.cast(b.column("t"), pa.int64()).to_pylist()
        e["batches"].append(b)
    return dict(out)


def column(entry: dict, name: str) -> list:
    """One component column of an entity, rows ordered by step."""
    rows = []
    for b in entry["batches"]:
        rows += list(zip(b.column("step").to_pylist(), b.column(name).to_pylist()))
    return [v for _, v in sorted(rows, key=lambda r: r[0])]

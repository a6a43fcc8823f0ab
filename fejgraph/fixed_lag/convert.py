"""The drop-in's arguments in GTSAM's forms converted to fejgraph's, with a clear error for a bad one."""
from __future__ import annotations

import math
import numbers

import gtsam

from fejgraph.errors import ConfigError, TimestampError, key_name
from fejgraph.variants import Variant

__all__ = ["as_factors", "as_graph", "as_stamps", "check_blas_threads", "check_lag", "parse_variant"]


def parse_variant(variant) -> Variant:
    """A :class:`~fejgraph.variants.Variant` or its name (``_`` for ``-``; ``lock``: ``lock-batch``)."""
    if isinstance(variant, Variant):
        return variant
    name = str(variant).strip().lower().replace("_", "-")
    if name == "lock":
        return Variant.LOCK_BATCH
    for v in Variant:
        if v.value == name:
            return v
    raise ValueError(f"unknown variant {variant!r}; one of {', '.join(v.value for v in Variant)} or 'lock'")


def as_factors(newFactors) -> list:
    """``newFactors`` (a graph, one factor, a sequence or None) as a list, the graph's holes dropped."""
    if newFactors is None:
        return []
    if isinstance(newFactors, gtsam.NonlinearFactorGraph):
        return [f for f in (newFactors.at(i) for i in range(newFactors.size())) if f is not None]
    if isinstance(newFactors, gtsam.NonlinearFactor):
        return [newFactors]
    return list(newFactors)


def as_graph(factors) -> gtsam.NonlinearFactorGraph:
    graph = gtsam.NonlinearFactorGraph()
    for f in factors:
        graph.push_back(f)
    return graph


def as_stamps(timestamps) -> dict:
    """``{key: stamp}`` from a mapping, GTSAM's ``KeyTimestampMap`` or ``(key, stamp)`` pairs; stamps finite."""
    if timestamps is None:
        return {}
    items = timestamps.items() if hasattr(timestamps, "items") else timestamps
    out = {}
    for k, t in items:
        t = float(t)
        if not math.isfinite(t):
            raise TimestampError(f"timestamp of key {key_name(int(k))} is {t}, not finite")
        out[int(k)] = t
    return out


def check_lag(lag) -> float:
    if isinstance(lag, bool) or not isinstance(lag, numbers.Real):
        raise ConfigError(f"smootherLag must be a number, got {lag!r} ({type(lag).__name__})")
    lag = float(lag)
    if math.isnan(lag) or lag < 0:
        raise ConfigError(f"smootherLag must be >= 0 (inf: never marginalize), got {lag}")
    return lag


def check_blas_threads(n):
    if n is None:
        return None
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise ConfigError(f"blas_threads must be an int >= 1 or None, got {n!r}")
    return int(n)

"""What may enter a window: new keys, factors on known keys, finite values. One check and one message
per cause, for the core (:class:`~fejgraph.engine.window.Window`) and the drop-in
(:class:`fejgraph.FixedLagSmoother`, which also guards GTSAM's own smoothers with them).

``active``: the keys in the window; ``left``: the keys that left it (marginalized or discarded),
which cannot come back. ``hint``: text the caller appends to say what to do instead.
"""
from __future__ import annotations

import gtsam
import numpy as np

from fejgraph.errors import DuplicateKeyError, InvalidMeasurementError, MarginalizedKeyError, UnknownKeyError, key_name

__all__ = ["check_known", "check_new_keys", "check_factor_keys", "check_values_finite"]


def check_known(key: int, active, left) -> None:
    """``key`` is in the window, else :class:`~fejgraph.errors.MarginalizedKeyError` (it left) or
    :class:`~fejgraph.errors.UnknownKeyError`."""
    if key not in active:
        if key in left:
            raise MarginalizedKeyError(f"key {key_name(key)} was marginalized out of the window")
        raise UnknownKeyError(f"key {key_name(key)} has no value in the smoother")


def check_new_keys(keys, active, left, hint: str = "") -> None:
    """None of ``keys`` is in the window (:class:`~fejgraph.errors.DuplicateKeyError`) or left it
    (:class:`~fejgraph.errors.MarginalizedKeyError`)."""
    for k in keys:
        if k in active:
            raise DuplicateKeyError(f"key {key_name(k)} already has a value in the smoother; a key is inserted "
                                    f"once{hint}")
        if k in left:
            raise MarginalizedKeyError(f"key {key_name(k)} was marginalized out of the window and cannot be "
                                       "inserted again; use a new key")


def check_factor_keys(factors, active, left, new=(), hint: str = "", keys_of=None) -> None:
    """Every key of every factor is in ``active`` or ``new``; the error names the factor (its index
    among ``factors`` and type) and the key. ``keys_of``: the factors' keys, if the caller has read them."""
    for i, f in enumerate(factors):
        for k in (f.keys() if keys_of is None else keys_of[i]):
            if k in active or k in new:
                continue
            k = int(k)
            if k in left:
                raise MarginalizedKeyError(f"factor {i} ({type(f).__name__}) is on key {key_name(k)}, which was "
                                           "already marginalized")
            raise UnknownKeyError(f"factor {i} ({type(f).__name__}) is on key {key_name(k)}, which has no "
                                  f"value{hint}")


def check_values_finite(values: gtsam.Values, keys) -> None:
    """Every value is finite (``x (-) x`` in its own chart is finite only for a finite value), else
    :class:`~fejgraph.errors.InvalidMeasurementError` naming the first key that is not."""
    d = values.localCoordinates(values)
    if np.isfinite(d.vector()).all():
        return
    bad = next(k for k in keys if not np.all(np.isfinite(d.at(k))))
    raise InvalidMeasurementError(f"value of new key {key_name(bad)} is not finite (NaN or inf)")

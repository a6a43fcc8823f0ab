"""Checks on an update's new factors: valid noise models, finite errors (keys and values:
:mod:`fejgraph.engine.admission`).

Each failure raises an error naming the key or the factor (its index in the update, type and keys).
"""
from __future__ import annotations

import math

import gtsam
import numpy as np

from fejgraph.errors import ConfigError, InvalidMeasurementError, key_name

__all__ = ["check_not_constrained", "name_invalid", "noise_sigmas_valid"]


def _keys_of(f) -> str:
    return ", ".join(key_name(int(k)) for k in f.keys())


_VALID_MODELS: dict = {}      # id(model) -> (model, valid): models are shared by many factors


def noise_sigmas_valid(f) -> bool:
    """``f``'s noise sigmas (inside a robust model too) are not NaN and not negative; inf, a zero
    precision, is valid as in GTSAM. Factors without a noise model are valid."""
    try:
        model = f.noiseModel()
    except AttributeError:
        return True
    hit = _VALID_MODELS.get(id(model))
    if hit is not None and hit[0] is model:
        return hit[1]
    if len(_VALID_MODELS) > 4096:
        _VALID_MODELS.clear()
    ok = _sigmas_valid(model)
    _VALID_MODELS[id(model)] = (model, ok)
    return ok


def _sigmas_valid(model) -> bool:
    while isinstance(model, gtsam.noiseModel.Robust):
        model = model.noise()
    try:
        s = np.asarray(model.sigmas(), float)
    except (AttributeError, RuntimeError):
        return True
    return bool(not np.any(np.isnan(s)) and np.all(s >= 0))


def _constrained(f) -> bool:
    """``f`` has a ``noiseModel.Constrained`` (possibly inside a robust model)."""
    try:
        model = f.noiseModel()
    except AttributeError:
        return False
    while isinstance(model, gtsam.noiseModel.Robust):
        model = model.noise()
    return isinstance(model, gtsam.noiseModel.Constrained)


def check_not_constrained(factors) -> None:
    """No factor has a constrained (hard) noise model: the FEJ core's solve and marginalization are
    weighted least squares."""
    for i, f in enumerate(factors):
        if _constrained(f):
            raise ConfigError(
                f"new factor {i} ({type(f).__name__}) on {_keys_of(f)}: a constrained (hard) noise model is not "
                "supported by the FEJ core (its solve and marginalization are weighted least squares); use a "
                "small sigma, e.g. gtsam.noiseModel.Isotropic.Sigma(d, 1e-6)")


def name_invalid(factors, vals: gtsam.Values, theta: gtsam.Values | None = None) -> None:
    """Raise :class:`~fejgraph.errors.InvalidMeasurementError` naming the first new factor whose error at
    ``vals`` (with ``theta``) is not finite or whose noise sigmas are invalid."""
    if theta is not None and theta.size() and not all(vals.exists(k) for k in theta.keys()):
        vals = gtsam.Values(vals)
        vals.insert(theta)
    for i, f in enumerate(factors):
        try:
            e = float(f.error(vals))
        except RuntimeError as exc:
            raise InvalidMeasurementError(f"new factor {i} ({type(f).__name__}) on {_keys_of(f)}: {exc}") from exc
        if not math.isfinite(e) or not noise_sigmas_valid(f):
            what = "error is" if not math.isfinite(e) else "noise sigmas are"
            raise InvalidMeasurementError(
                f"new factor {i} ({type(f).__name__}) on {_keys_of(f)}: its {what} not valid (a NaN/inf "
                "measurement or value, or a NaN/negative noise sigma)")
    if theta is None:      # called because the window's error is not finite, yet no new factor's is
        raise InvalidMeasurementError("the window's error at the estimate is not finite, although every new "
                                      "factor's is (a factor in the window evaluates to NaN/inf)")

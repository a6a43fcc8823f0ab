"""FEJ for any native GTSAM factor (IMU preintegration, stereo, between, ...).

:func:`fej_wrap` returns a ``gtsam.CustomFactor`` with a ``Unit`` noise model of the native
factor's dimension whose callback

- returns ``native.whitenedError(current)``: the residual at the **current** values;
- when Jacobians are requested, fills them with the column blocks of
  ``native.linearize(mixed)``, the native factor linearized at the **mixed point**
  (first estimate of each key that has one, current value of the others).

``linearize`` whitens its ``A`` with the native noise model, consistent with the wrapper's
``Unit`` model, so ``wrapper.linearize(values)`` gives ``A = W H(mixed)``, ``b = -W e(current)``
and ``wrapper.error(values) == native.error(values)``. A robust native noise model is kept:
the wrapper wraps the native factor's Gaussian part (``cloneWithNewNoiseModel``) and uses
``Robust(mEstimator, Unit)``, so the robust weight is computed from the current residual.

Cost: about 20-30 us per linearization (measured on an idle core for a ``CombinedImuFactor``:
15 us with no first estimate, 21 us with the first estimates of one clone, against 5 us for
the native ``linearize``): one Python callback, one native ``whitenedError``, one native
``linearize`` at a mixed ``gtsam.Values`` (the current keys copied in C++ by
``Values.extract``, the first estimates inserted from cached one-entry ``Values``). This
serves the few IMU factors (``CombinedImuFactor``, ``ImuFactor``) of a window; it is too slow
for thousands of vision factors, which go through the batched kernels instead (DESIGN.md,
"Performance principle"). Error-only calls (``error``, ``unwhitenedError``) skip the mixed point.
"""
from __future__ import annotations

import gtsam
import numpy as np

from custom_factors.values import MixedPoint, key_dims

__all__ = ["fej_wrap"]


def fej_wrap(native_factor: gtsam.NoiseModelFactor, first_estimates) -> gtsam.CustomFactor:
    """Give ``native_factor`` FEJ semantics: residual at current values, Jacobian at the mixed point.

    ``first_estimates`` is any object with ``.get(key) -> value or None``; it is read at every
    linearization. First estimates are GTSAM values of the key's type (a (4, 4) array is
    accepted for a Pose3 key, an array for a vector key).
    """
    if not isinstance(native_factor, gtsam.NoiseModelFactor):
        raise TypeError(f"fej_wrap needs a gtsam.NoiseModelFactor, got {type(native_factor).__name__}")
    if first_estimates is None or not hasattr(first_estimates, "get"):
        raise TypeError("first_estimates must be an object with .get(key) (e.g. fejgraph.FirstEstimates)")
    keys = [int(k) for k in native_factor.keys()]
    dim = int(native_factor.dim())
    model = native_factor.noiseModel()
    if model.isConstrained():
        raise ValueError("fej_wrap does not handle constrained noise models (zero sigmas)")
    if isinstance(model, gtsam.noiseModel.Robust):
        inner = native_factor.cloneWithNewNoiseModel(model.noise())
        noise = gtsam.noiseModel.Robust.Create(model.robust(), gtsam.noiseModel.Unit.Create(dim))
    else:
        inner, noise = native_factor, gtsam.noiseModel.Unit.Create(dim)

    point = MixedPoint(keys, first_estimates)
    blocks: list[list[tuple[int, int]]] = []   # [(start, stop) columns of each key], learned once

    def error_function(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
        if H is None:
            return inner.whitenedError(values)
        fes = point.first_estimates()
        if all(fe is None for fe in fes):
            A, b = inner.linearize(values).jacobian()   # inner is Gaussian: b = -whitenedError
            e = -b
        else:
            e = inner.whitenedError(values)
            A, _ = inner.linearize(point.build(values, fes)).jacobian()
        if not blocks:
            blocks.append(_column_blocks(values, keys, A.shape[1]))
        for i, (c0, c1) in enumerate(blocks[0]):
            H[i] = A[:, c0:c1]
        return e

    return gtsam.CustomFactor(noise, keys, error_function)



def _column_blocks(values: gtsam.Values, keys: list[int], n_cols: int) -> list[tuple[int, int]]:
    """Column ranges of the keys' blocks in the native Jacobian, in ``native.keys()`` order."""
    dims = key_dims(values, keys)
    if sum(dims) != n_cols:
        raise RuntimeError(f"key dimensions {dims} do not add up to the {n_cols} Jacobian columns")
    stops = np.cumsum(dims).tolist()
    return list(zip([0] + stops[:-1], stops))

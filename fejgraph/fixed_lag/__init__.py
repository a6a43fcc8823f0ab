"""``FixedLagSmoother``: GTSAM's fixed-lag smoother API on fejgraph's FEJ core (:class:`fejgraph.engine.Smoother`).

A drop-in for ``gtsam.BatchFixedLagSmoother`` and ``gtsam.IncrementalFixedLagSmoother``::

    smoother = fejgraph.FixedLagSmoother(lag)              # was gtsam.BatchFixedLagSmoother(lag)
    smoother.update(new_factors, new_values, new_timestamps)
    pose = smoother.calculateEstimatePose2(key)

``update`` inserts the new values, adds the new factors (any ``gtsam.NonlinearFactor``: noise-model
factors with any noise model, ``CustomFactor``, smart factors, ``LinearContainerFactor``), removes
``factorsToRemove``, optimizes with GTSAM's batch smoother's Levenberg-Marquardt loop and then
marginalizes every key with ``stamp < latest - lag`` (GTSAM's rule). Values of any GTSAM type.
Everything numerical is GTSAM's C++ (see :mod:`fejgraph.engine`).

Variants (``variant=``): ``FEJ`` (default), ``STANDARD``, ``FIXED``, ``BATCH`` (never marginalizes)
run on the core; ``LOCK_BATCH`` / ``LOCK_INCREMENTAL`` run GTSAM's own classes, so the same
user code compares them.

Where fejgraph follows GTSAM:

- a key without a timestamp is kept and never marginalized;
- ``getFactors()`` is GTSAM's slot layout (holes are ``None``, reused first-in first-out), the
  marginal factors are ``LinearContainerFactor``; indices are what ``factorsToRemove`` takes;
- ``params``: ``gtsam.LevenbergMarquardtParams`` (the loop's settings), or ``gtsam.ISAM2Params``
  (accepted for the incremental smoother's signature; the core then uses GTSAM's LM defaults);
- ``error`` in the result is GTSAM's ``0.5 sum ||e||^2`` (robust: the loss).

Where fejgraph is stricter on purpose (each error names the key or factor; the smoother is unchanged):

- a new value that is not finite, a factor whose error at the values is not finite (NaN/inf
  measurement or value) or whose noise
  sigmas are NaN or negative -> :class:`~fejgraph.errors.InvalidMeasurementError` (an infinite
  sigma, a zero precision, is accepted as in GTSAM);
- a marginalized key inserted again, or a factor on one -> :class:`~fejgraph.errors.MarginalizedKeyError`;
- a key inserted twice -> :class:`~fejgraph.errors.DuplicateKeyError`; a factor or timestamp on a
  key with no value -> :class:`~fejgraph.errors.UnknownKeyError`;
- a lag that is not a number, NaN or negative, LM settings that are not finite or out of range,
  ``blas_threads`` not an int >= 1 or None, a factor with a constrained (hard) noise model (FEJ and
  STANDARD; GTSAM's elimination handles it by QR) -> :class:`~fejgraph.errors.ConfigError` (a ``ValueError``).

Every ``update`` is all-or-nothing: if it raises, the smoother is as before the call.
"""
from fejgraph.fixed_lag.drop_in import FixedLagSmoother
from fejgraph.fixed_lag.result import FixedLagSmootherResult

__all__ = ["FixedLagSmoother", "FixedLagSmootherResult"]

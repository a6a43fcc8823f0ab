"""FEJ for keys whose tangent basis depends on the point: steps and priors in the first estimate's chart.

GTSAM's ``Unit3`` chart (and those of ``OrientedPlane3`` and ``EssentialMatrix``, built on it) uses a
tangent basis chosen from the point itself, by its smallest component: it jumps by 90 degrees where two
components cross. Under FEJ every Jacobian of such a key is taken at its first estimate ``x_bar``, so
in ``x_bar``'s basis; a step retracted at the estimate ``x`` (``x (+) dx``) would be read in ``x``'s
basis, another one after a jump. For these types the engine keeps the step in the Jacobians' chart,
as GTSAM's own fixed-lag smoothers keep a linearized key's delta in its linearization point's:

- retraction: ``x' = x_bar (+) ((x_bar (-) x) + dx)``;
- a marginal prior ``f(dx)`` (``dx`` the step at the estimate ``x_a`` of its time, in ``x_bar``'s
  chart) is anchored at ``x_bar``: as a function of ``y = x_bar (-) x`` it is ``f(y - d)`` with
  ``d = x_bar (-) x_a``, obtained from GTSAM's own ``LinearContainerFactor`` shift (anchored at
  ``x_bar`` and linearized at ``x_bar (+) (-d)``).

On a vector space both are the usual ``x + dx`` and ``f(x - x_a)``. Other types (``Pose3``, ``Rot3``,
...) keep GTSAM's retraction at the estimate: their charts are smooth in the point.
"""
from __future__ import annotations

import gtsam

__all__ = ["POINT_BASIS_TYPES", "retract_in_first_chart", "anchor_at_first"]

#: value types whose chart's tangent basis is chosen from the point (discontinuously)
POINT_BASIS_TYPES = frozenset({"Unit3", "OrientedPlane3", "EssentialMatrix"})


def retract_in_first_chart(values: gtsam.Values, delta: gtsam.VectorValues, first: gtsam.Values,
                           keys: list[int]) -> gtsam.Values:
    """``values (+) delta``, with ``keys`` (each with a first estimate) retracted in their first
    estimate's chart: ``x_bar (+) ((x_bar (-) x) + dx)``."""
    out = values.retract(delta)
    fb = first.extract(keys)
    step = gtsam.VectorValues()
    for k in keys:
        step.insert(k, delta.at(k))
    out.update(fb.retract(fb.localCoordinates(values.extract(keys)).add(step)))
    return out


def anchor_at_first(prior: gtsam.LinearContainerFactor, values: gtsam.Values, first: gtsam.Values,
                    keys) -> gtsam.LinearContainerFactor:
    """``prior`` (anchored at ``values``, the estimate ``x_a`` it was built at) anchored instead at the
    first estimate of each of its keys in ``keys``, as ``f(y - d)``, ``d = x_bar (-) x_a`` (module
    docstring); its other keys keep their anchor."""
    pk = [int(k) for k in prior.keys()]
    ks = [k for k in pk if k in keys]
    if not ks:
        return prior
    anchor = values.extract(pk)
    fb = first.extract(ks)
    d = fb.localCoordinates(anchor.extract(ks))
    at = gtsam.Values(anchor)
    at.update(fb.retract(d.scale(-1.0)))            # x_bar (+) (-d): where the shift f(. - d) is read
    anchor.update(fb)
    factor = prior.toJacobian() if prior.isJacobian() else prior.toHessian()
    shifted = gtsam.LinearContainerFactor(factor, anchor).linearize(at)
    return gtsam.LinearContainerFactor(shifted, anchor)

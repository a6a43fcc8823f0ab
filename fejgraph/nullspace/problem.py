"""An estimation instance with two estimates of every state, and its BATCH / STANDARD / FEJ Jacobians.

The information matrix of an estimator is ``A = J^T J`` with ``J`` the whitened Jacobians of all
its measurements stacked over all states (Dong-Si & Mourikis eq. 22-27; Chen et al. eq. 44-47):

- **BATCH** ``J(k')``: every Jacobian at the newest estimate ``x(k')`` (eq. 19 / 44);
- **STANDARD** ``J(k, k')``: the marginalized measurements ``S_m`` (all that involve ``x_M``) at
  the estimate ``x(k)`` of the marginalization time, the rest at ``x(k')`` (eq. 20 / 46): the
  states of ``x_R`` then appear with two estimates;
- **FEJ**: as STANDARD, but every Jacobian of a ``x_R`` state that lies in the nullspace (poses,
  velocities, landmarks; not biases) at its first estimate ``x_R(k)`` (Chen et al. eq. 52, Alg. 1):
  one estimate per state.

The spurious information of STANDARD grows with the difference between ``x(k)`` and ``x(k')``:
with the instances' default (1 deg, 3 cm, 5 cm) its singular values sit near 1e-4 (VO) and 1e-6
(VINS, whose weakest genuine direction is 3e-7) of the largest, far above the round-off of the
true null directions (1e-17). They shrink linearly with that difference: scaled down 1e4 times,
VINS's fall under ``DEFAULT_RTOL`` and STANDARD reads as 4, so read a count with its gap.

The linearization points are read from the real estimator: :meth:`NullspaceProblem.smoother` puts
the instance into a :class:`fejgraph.engine.Smoother` of the variant at ``x(k)`` and lets it
marginalize ``x_M`` (BATCH never does), which records the first estimates by its own rule; ``S_m``
is then taken at the smoother's linearization point of that marginalization, every other factor at
``x(k')`` with those first estimates written over it (:func:`fejgraph.engine.linearize.mixed_point`).
:meth:`NullspaceProblem.information` is that smoother's information matrix over the states left.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import gtsam
import numpy as np

from custom_factors.factors import kernel_factor
from fejgraph.engine import Smoother
from fejgraph.engine.linearize import mixed_point
from fejgraph.nullspace.analytic import BIAS, POSE, analytic_nullspace
from fejgraph.nullspace.charts import CHARTS, pose_jacobian_to_world
from fejgraph.nullspace.rank import DEFAULT_RTOL, NullspaceReport, nullspace_report, stack_jacobian
from fejgraph.variants import Variant

__all__ = ["VARIANTS", "NullspaceProblem", "KernelGroup", "NativeFactor"]

#: The estimators whose Jacobians :meth:`NullspaceProblem.jacobian` builds.
VARIANTS = (Variant.BATCH, Variant.STANDARD, Variant.FEJ)


def _variant(variant: Variant | str) -> Variant:
    v = variant if isinstance(variant, Variant) else Variant.parse(variant)
    if v not in VARIANTS:
        raise ValueError(f"variant must be one of {', '.join(x.value for x in VARIANTS)}, got {v.value!r}")
    return v


@dataclass
class KernelGroup:
    """N factors of one kernel type: keys (N, n_keys), meas dict, whitening ``sqrt_info`` (m, m)."""

    kernel: object
    keys: np.ndarray
    meas: dict
    sqrt_info: np.ndarray
    in_marg: np.ndarray   # (N,) bool: factor belongs to S_m (involves x_M)


@dataclass
class NativeFactor:
    """One GTSAM factor of the instance, and whether it belongs to ``S_m``."""

    factor: object        # a gtsam.NoiseModelFactor (linearize() gives whitened A)
    in_marg: bool


@dataclass
class NullspaceProblem:
    """A small estimation instance with two estimates ``old = x(k)`` and ``new = x(k')`` and no prior.

    ``marginalized`` is ``x_M``, ``blanket`` is ``x_R``; :meth:`jacobian` builds BATCH, STANDARD
    or FEJ (module docstring) in either chart, :meth:`report` compares it with the analytic nullspace.
    """

    name: str
    ordering: list
    key_dims: dict
    kinds: dict
    truth: dict
    new: dict
    old: dict
    marginalized: frozenset
    blanket: frozenset
    groups: list
    natives: list
    directions: tuple
    info: dict = field(default_factory=dict)
    _points: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def factors(self) -> list:
        """Every measurement as a GTSAM factor (kernel groups as :func:`custom_factors.factors.kernel_factor`)."""
        out = []
        for g in self.groups:
            noise = gtsam.noiseModel.Gaussian.SqrtInformation(g.sqrt_info)
            for i, keys in enumerate(g.keys):
                out.append(kernel_factor(g.kernel, {name: z[i] for name, z in g.meas.items()}, keys, noise))
        return out + [nf.factor for nf in self.natives]

    def smoother(self, variant: Variant | str) -> tuple[Smoother, gtsam.Values]:
        """A :class:`fejgraph.engine.Smoother` of ``variant`` holding every state at ``x(k)`` and every
        measurement, after it marginalized ``x_M`` (BATCH: kept); and its linearization point of that
        marginalization (BATCH: ``x(k')``, nothing was linearized early)."""
        v = _variant(variant)
        s = Smoother(v)
        if v is Variant.BATCH:
            s.insert(_to_values(self.new, self.kinds))
            s.add_factors(self.factors())
            return s, s.linearization_point()
        s.insert(_to_values(self.old, self.kinds))
        s.add_factors(self.factors())
        at_marginalization = s.linearization_point()
        s.marginalize(sorted(self.marginalized))
        return s, at_marginalization

    def points(self, variant: Variant | str) -> tuple[dict, dict]:
        """``(at_marginalization, window)``: the estimate of each state the variant linearizes ``S_m`` at,
        and the one it linearizes every other measurement at (``x(k')`` with the smoother's first
        estimates written over it), both read from :meth:`smoother`."""
        v = _variant(variant)
        if v not in self._points:
            s, at_marg = self.smoother(v)
            window = _to_values({k: self.new[k] for k in self.ordering if s.exists(k)}, self.kinds)
            self._points[v] = (_from_values(at_marg, self.kinds), _from_values(mixed_point(window, s.first), self.kinds))
        return self._points[v]

    def state_point(self, variant: Variant | str) -> dict:
        """The estimate of each state that the variant's Jacobians use (x_M at the marginalization's point)."""
        at_marg, window = self.points(variant)
        return {k: at_marg[k] if k in self.marginalized else window[k] for k in self.ordering}

    def information(self, variant: Variant | str) -> tuple[list, np.ndarray]:
        """``(keys, Lambda)``: the information matrix of :meth:`smoother` over the states it keeps, at
        ``x(k')`` (GTSAM's chart, ``keys`` in instance order)."""
        s, _ = self.smoother(variant)
        keys = [k for k in self.ordering if s.exists(k)]
        ordering = gtsam.Ordering()
        for k in keys:
            ordering.push_back(k)
        Lam, _ = s.linearize(_to_values({k: self.new[k] for k in keys}, self.kinds)).hessian(ordering)
        return keys, Lam

    def blocks(self, variant: Variant | str, chart: str = "gtsam") -> list:
        """Whitened Jacobian blocks of every measurement, each at the variant's point (:meth:`points`)."""
        if chart not in CHARTS:
            raise ValueError(f"chart must be one of {CHARTS}, got {chart!r}")
        at_marg, window = self.points(variant)
        out = []
        for g in self.groups:
            n_keys = g.keys.shape[1]
            cur, lin = [], []
            for j in range(n_keys):
                ks = g.keys[:, j]
                cur.append(np.stack([self.new[int(k)] for k in ks]))
                lin.append(np.stack([(at_marg if m else window)[int(k)] for k, m in zip(ks, g.in_marg)]))
            _, Hs = g.kernel.evaluate(g.meas, tuple(cur), tuple(lin))
            Hs = [g.sqrt_info @ H for H in Hs]
            if chart == "world":
                Hs = [pose_jacobian_to_world(H, lin[j][:, :3, :3]) if self.kinds[int(g.keys[0, j])] == POSE else H
                      for j, H in enumerate(Hs)]
            out.append((g.keys, Hs))
        for nf in self.natives:
            keys = [int(k) for k in nf.factor.keys()]
            pt = {k: (at_marg if nf.in_marg else window)[k] for k in keys}
            A, _ = nf.factor.linearize(_to_values(pt, self.kinds)).jacobian()
            blk, c = {}, 0
            for k in keys:
                d = self.key_dims[k]
                H = A[:, c:c + d]
                if chart == "world" and self.kinds[k] == POSE:
                    H = pose_jacobian_to_world(H, pt[k][:3, :3])
                blk[k] = H
                c += d
            out.append(blk)
        return out

    def jacobian(self, variant: Variant | str, chart: str = "gtsam") -> np.ndarray:
        """Stacked whitened Jacobian of every measurement for ``variant`` in ``chart``."""
        return stack_jacobian(self.blocks(variant, chart), self.key_dims, self.ordering)

    def nullspace(self, variant: Variant | str, chart: str = "gtsam") -> dict:
        """Analytic nullspace columns at :meth:`state_point` in ``chart``."""
        return analytic_nullspace(self.state_point(variant), self.kinds, self.key_dims, self.ordering,
                                  chart, self.directions)

    def report(self, variant: Variant | str, chart: str = "gtsam", rtol: float = DEFAULT_RTOL) -> NullspaceReport:
        """Rank of :meth:`jacobian` and the residual of each analytic direction (:func:`nullspace_report`)."""
        return nullspace_report(self.jacobian(variant, chart), self.nullspace(variant, chart), rtol)


def _to_values(pt: Mapping[int, object], kinds: Mapping[int, str]) -> gtsam.Values:
    v = gtsam.Values()
    for k, x in pt.items():
        kind = kinds[k]
        if kind == POSE:
            v.insert(k, gtsam.Pose3(x))
        elif kind == BIAS:
            v.insert(k, gtsam.imuBias.ConstantBias(np.asarray(x[:3]), np.asarray(x[3:])))
        else:
            v.insert(k, np.asarray(x, dtype=float))
    return v


def _from_values(values: gtsam.Values, kinds: Mapping[int, str]) -> dict:
    out = {}
    for k in values.keys():
        kind = kinds[k]
        if kind == POSE:
            out[k] = np.ascontiguousarray(values.atPose3(k).matrix())
        elif kind == BIAS:
            out[k] = np.ascontiguousarray(values.atConstantBias(k).vector(), dtype=float)
        else:
            out[k] = np.asarray(values.atVector(k), dtype=float)
    return out

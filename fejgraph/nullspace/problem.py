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
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import gtsam
import numpy as np

from fejgraph.nullspace.analytic import BIAS, POSE, analytic_nullspace
from fejgraph.nullspace.charts import CHARTS, pose_jacobian_to_world
from fejgraph.nullspace.rank import DEFAULT_RTOL, NullspaceReport, nullspace_report, stack_jacobian

__all__ = ["VARIANTS", "NullspaceProblem", "KernelGroup", "NativeFactor"]

#: The estimators whose Jacobians :meth:`NullspaceProblem.jacobian` builds.
VARIANTS = ("batch", "standard", "fej")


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

    # which estimate each (factor, key) uses
    def _use_old(self, variant: str, in_marg: bool, key: int) -> bool:
        if variant == "batch":
            return False
        if in_marg:
            return True
        if variant == "fej":
            return key in self.blanket and self.kinds[key] != BIAS
        if variant == "standard":
            return False
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")

    def state_point(self, variant: str) -> dict:
        """The estimate of each state that the variant's Jacobians use (x_M at ``old``; FEJ: x_R too)."""
        pt = {}
        for k in self.ordering:
            old = variant != "batch" and (k in self.marginalized or
                                          (variant == "fej" and k in self.blanket and self.kinds[k] != BIAS))
            pt[k] = self.old[k] if old else self.new[k]
        return pt

    def blocks(self, variant: str, chart: str = "gtsam") -> list:
        if chart not in CHARTS:
            raise ValueError(f"chart must be one of {CHARTS}, got {chart!r}")
        out = []
        for g in self.groups:
            n_keys = g.keys.shape[1]
            cur, lin = [], []
            for j in range(n_keys):
                ks = g.keys[:, j]
                cur.append(np.stack([self.new[int(k)] for k in ks]))
                lin.append(np.stack([(self.old if self._use_old(variant, bool(m), int(k)) else self.new)[int(k)]
                                     for k, m in zip(ks, g.in_marg)]))
            _, Hs = g.kernel.evaluate(g.meas, tuple(cur), tuple(lin))
            Hs = [g.sqrt_info @ H for H in Hs]
            if chart == "world":
                Hs = [pose_jacobian_to_world(H, lin[j][:, :3, :3]) if self.kinds[int(g.keys[0, j])] == POSE else H
                      for j, H in enumerate(Hs)]
            out.append((g.keys, Hs))
        for nf in self.natives:
            keys = [int(k) for k in nf.factor.keys()]
            pt = {k: (self.old if self._use_old(variant, nf.in_marg, k) else self.new)[k] for k in keys}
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

    def jacobian(self, variant: str, chart: str = "gtsam") -> np.ndarray:
        """Stacked whitened Jacobian of every measurement for ``variant`` in ``chart``."""
        return stack_jacobian(self.blocks(variant, chart), self.key_dims, self.ordering)

    def nullspace(self, variant: str, chart: str = "gtsam") -> dict:
        """Analytic nullspace columns at :meth:`state_point` in ``chart``."""
        return analytic_nullspace(self.state_point(variant), self.kinds, self.key_dims, self.ordering,
                                  chart, self.directions)

    def report(self, variant: str, chart: str = "gtsam", rtol: float = DEFAULT_RTOL) -> NullspaceReport:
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

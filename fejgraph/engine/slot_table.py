"""What the Schur path needs to know of every factor slot, kept in arrays and updated only where a slot changed.

Per slot: whether its factor may touch an eliminated key (Jacobian form, no constrained model,
no marginal prior, no key wider than six dimensions; a ``LinearContainerFactor`` holding an
unconstrained ``JacobianFactor`` counts as Jacobian form: its linearization is that factor with
``b`` shifted, e.g. the linear rows of a retired pose, :func:`fejgraph.engine.marginalize.retire_and_marginalize`) and, for GTSAM camera factors evaluated in
bulk (:mod:`fejgraph.engine.camera_batch`), their signature, keys and measurement. A window of
thousands of factors changes by a few dozen slots per step; :meth:`SlotTable.sync` finds them by
identity and recomputes only those rows, so building a Schur layout costs no Python pass per factor.
The camera factors' signatures (a probe against GTSAM at the window's estimate) are found only when
a layout is built (``sync(core, batch=True)``), not where the window turns out to have too few
eliminable keys for the Schur path.
"""
from __future__ import annotations

import operator

import gtsam
import numpy as np

from fejgraph.engine.camera_batch import CAMERA_TYPES, describe, measured, signature_key, verify_bulk

__all__ = ["SlotTable", "slot_table", "MAX_R_DIM"]

#: keys of a factor on an eliminated key may have at most this many dimensions (the coupling blocks' width)
MAX_R_DIM = 6


def _jacobian_form(f) -> bool:
    if isinstance(f, gtsam.LinearContainerFactor):
        return bool(f.isJacobian()) and not f.toJacobian().isConstrained()
    if not isinstance(f, gtsam.NoiseModelFactor):
        return False
    m = f.noiseModel()
    return m is not None and not m.isConstrained()


class SlotTable:
    """Per-slot arrays (``active``, ``n_keys``, ``ok_e``, ``sig``, ``pose``, ``point``, ``z``) of one core; see
    the module docstring."""

    def __init__(self):
        self.obj: list = []
        self.active = np.zeros(0, bool)           # a factor (not a hole)
        self.n_keys = np.zeros(0, np.int64)
        self.n_points = np.zeros(0, np.int64)     # keys of three dimensions
        self.ok_e = np.zeros(0, bool)
        self.sig = np.zeros(0, np.int64)          # index into ``signatures``, -1: not batched
        self.pose = np.zeros(0, np.uint64)
        self.point = np.zeros(0, np.uint64)
        self.z = np.zeros((0, 3))
        self.signatures: list = []
        self._sig_index: dict = {}
        self._bodies: dict = {}                   # body_P_sensor candidates seen per description
        self._pending: list = []                  # (slot, factor) of camera factors not yet given a signature
        self._described = None                    # the last (type, calibration, model) described, and the result

    def _grow(self, n: int) -> None:
        old = len(self.obj)
        if n <= old:
            return
        extra = n - old
        self.obj.extend([None] * extra)
        self.active = np.concatenate([self.active, np.zeros(extra, bool)])
        self.n_keys = np.concatenate([self.n_keys, np.zeros(extra, np.int64)])
        self.n_points = np.concatenate([self.n_points, np.zeros(extra, np.int64)])
        self.ok_e = np.concatenate([self.ok_e, np.zeros(extra, bool)])
        self.sig = np.concatenate([self.sig, np.full(extra, -1, np.int64)])
        self.pose = np.concatenate([self.pose, np.zeros(extra, np.uint64)])
        self.point = np.concatenate([self.point, np.zeros(extra, np.uint64)])
        self.z = np.concatenate([self.z, np.zeros((extra, 3))])

    def sync(self, core, batch: bool = True) -> None:
        """Recompute the rows of the slots whose factor changed since the last call; ``batch``: also give
        the camera factors seen since the last such call their signatures."""
        factors = core.factors
        self._grow(len(factors))
        obj = self.obj
        # identity test in C (map) and the changed indices by numpy: no Python pass over the slots
        changed = np.flatnonzero(np.fromiter(map(operator.is_not, factors, obj), bool, len(factors))).tolist()
        dims = core.dims
        for i in changed:
            f = factors[i]
            obj[i] = f
            self.sig[i] = -1
            self.active[i] = f is not None
            if f is None:
                self.ok_e[i] = False
                self.n_keys[i] = self.n_points[i] = 0
                continue
            keys = core.slot_keys[i]
            self.n_keys[i] = len(keys)
            self.n_points[i] = sum(dims[k] == 3 for k in keys)
            self.ok_e[i] = i not in core.prior_slots and _jacobian_form(f) and all(dims[k] <= MAX_R_DIM for k in keys)
            if isinstance(f, CAMERA_TYPES) and len(keys) == 2:
                self._pending.append((i, f))
        if batch and self._pending:
            self._signatures(core)

    def _describe(self, f):
        """``(describe(f), signature_key)``; the last factor's calibration and noise model objects are
        remembered (a window's camera factors usually share them)."""
        cal, model = f.calibration(), f.noiseModel()
        mono = isinstance(f, gtsam.GenericProjectionFactorCal3_S2)
        c = self._described
        if c is not None and c[0] is type(f) and c[1] is cal and c[2] is model and not (mono and f.throwCheirality()):
            return c[3]
        d = describe(f)
        out = (d, None if d is None else signature_key(d))
        if not (mono and f.throwCheirality()):
            self._described = (type(f), cal, model, out)
        return out

    def _signatures(self, core) -> None:
        """The bulk signature of each pending camera factor still in its slot (:func:`verify_bulk`)."""
        factors = core.factors
        fresh: dict = {}
        for i, f in self._pending:
            if factors[i] is not f:
                continue                           # removed or replaced since
            keys = core.slot_keys[i]
            if _type(core, keys[0]) != "Pose3" or not _is_point(core, keys[1]):
                continue
            d, key = self._describe(f)
            if d is not None:
                fresh.setdefault(key, []).append(i)
        self._pending = []
        for key, slots in fresh.items():
            m = 3 if key[0] == "stereo" else 2
            z = np.array([measured(factors[i], key[0]) for i in slots], float).reshape(-1, m)
            sigs = verify_bulk(core, key, slots, self._bodies.setdefault(key, []), z)
            for n, (i, sig) in enumerate(zip(slots, sigs)):
                if sig is None:
                    continue
                sid = self._sig_index.get(sig)
                if sid is None:
                    sid = self._sig_index[sig] = len(self.signatures)
                    self.signatures.append(sig)
                self.sig[i] = sid
                self.pose[i], self.point[i] = core.slot_keys[i]
                self.z[i, :m] = z[n]

    def batched(self, n: int) -> np.ndarray:
        """The batched slots among the first ``n`` (sorted)."""
        return np.nonzero(self.sig[:n] >= 0)[0]


def _type(core, key: int) -> str:
    return core.types.get(key) or core.type_of(key)


def _is_point(core, key: int) -> bool:
    """A Point3 value (GTSAM's Point3 is a 3-vector: its type reads as a vector)."""
    return core.dims[key] == 3 and _type(core, key) in ("Point3", "Vector")


def slot_table(core, batch: bool = True) -> SlotTable:
    """The core's :class:`SlotTable`, synced to its factors (``batch``: with the camera factors' signatures)."""
    t = core.__dict__.get("_slot_table")
    if t is None:
        t = core.__dict__["_slot_table"] = SlotTable()
    t.sync(core, batch)
    return t

"""Mixed-point linearization with one kernel call per factor type, and assembly of the normal equations.

For every factor group (all factors of one kernel) the kernel is evaluated once
per iteration on all its factors: residual at the current estimate, Jacobian at
the mixed point (first estimate where a key has one, FEJ; the current estimate
otherwise). Whitened by the square-root information ``W``:
``e_w = W e``, ``H_w = W H``. The Gauss-Newton system over the free keys is
``(sum H_w^T H_w) dx = -(sum H_w^T e_w)`` (Dong-Si & Mourikis eq. 5-7, 17-18).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from custom_factors.kernels import StereoProjection
from fejgraph._schur_kernels import whiten_errors, whiten_rows
from fejgraph.errors import CheiralityError, InvalidMeasurementError, key_name
from fejgraph.prior import LinearPrior
from fejgraph.robust import reweight, robust_cost
from fejgraph.state import KIND_DIM, State, local


@dataclass
class FactorGroup:
    """All factors of one kernel: keys (N, k), measurements (dict of (N, ...)), sqrt information (N, m, m)."""

    kernel: object
    keys: np.ndarray
    meas: dict
    sqrt_info: np.ndarray
    _slots: np.ndarray | None = field(default=None, repr=False)
    robust: object = None  #: None (Gaussian) or a fejgraph.robust kernel (Huber, Cauchy): IRLS weights, see evaluate

    def __len__(self) -> int:
        return len(self.keys)

    def append(self, keys: np.ndarray, meas: dict, sqrt_info: np.ndarray) -> None:
        self.keys = np.concatenate([self.keys, keys])
        self.meas = {k: np.concatenate([self.meas[k], meas[k]]) for k in self.meas}
        self.sqrt_info = np.concatenate([self.sqrt_info, sqrt_info])
        self._slots = None

    def select(self, mask: np.ndarray) -> "FactorGroup":
        return FactorGroup(self.kernel, self.keys[mask], {k: v[mask] for k, v in self.meas.items()}, self.sqrt_info[mask],
                           robust=self.robust)

    def keep(self, mask: np.ndarray) -> None:
        self.keys = self.keys[mask]
        self.meas = {k: v[mask] for k, v in self.meas.items()}
        self.sqrt_info = self.sqrt_info[mask]
        self._slots = None

    def slots(self, state: State) -> np.ndarray:
        if self._slots is None:
            self._slots = np.stack([state.slots(col) for col in self.keys.T], axis=1) if len(self.keys) else np.zeros((0, self.keys.shape[1]), np.int64)
        return self._slots

    def values(self, state: State, mixed: bool = False) -> tuple:
        sl = self.slots(state)
        return tuple(state.gather(kind, sl[:, j], mixed) for j, kind in enumerate(self.kernel.key_types))

    def has_first_estimates(self, state: State) -> np.ndarray:
        """Rows with at least one key that has a first estimate."""
        sl = self.slots(state)
        rows = np.zeros(len(self), bool)
        for j, kind in enumerate(self.kernel.key_types):
            rows |= state.has_first_estimate(kind, sl[:, j])
        return rows

    def _kernel_at_mixed_point(self, state: State, cur: tuple, fej: bool, jacobians: bool):
        """One kernel pass: residual at ``cur``; Jacobians at the mixed point (first estimate where a key
        has one, ``cur`` elsewhere)."""
        if not fej:
            return self.kernel.evaluate(self.meas, cur, None, jacobians)
        # the mixed point equals ``cur`` in rows without a first estimate, so one pass with Jacobians
        # at the mixed point gives those rows their Jacobians at ``cur`` (kernels are row-wise)
        if self.has_first_estimates(state).any():
            return self.kernel.evaluate(self.meas, cur, self.values(state, mixed=True), jacobians)
        return self.kernel.evaluate(self.meas, cur, None, jacobians)

    def evaluate(self, state: State, fej: bool, jacobians: bool = True, cur: tuple | None = None,
                 apply_robust: bool = True):
        """Whitened ``(e_w (N, m), [H_w (N, m, d_k)])``; ``cur`` overrides the current values.

        With a robust kernel (and ``apply_robust``) both are scaled by ``sqrt(w)``, ``w`` the IRLS
        weight of the whitened residual at the current values (:mod:`fejgraph.robust`): the
        Jacobian at the mixed point, the weight from the residual at the current estimate.
        """
        cur = self.values(state) if cur is None else cur
        e, H = self._kernel_at_mixed_point(state, cur, fej and jacobians, jacobians)
        W = self.sqrt_info
        if H is not None and len(H) == 2 and (self.robust is None or not apply_robust) and len(e):
            e_w, G0, G1 = whiten_rows(W, np.ascontiguousarray(e, dtype=float), np.ascontiguousarray(H[0], dtype=float),
                                      np.ascontiguousarray(H[1], dtype=float))
            return e_w, [G0, G1]
        e_w = (W @ e[:, :, None])[:, :, 0]
        if self.robust is not None and apply_robust:
            sw = reweight(self.robust, e_w)
            e_w = sw[:, None] * e_w
            W = sw[:, None, None] * W
        return e_w, (None if H is None else [W @ h for h in H])

    def cost(self, state: State, cur: tuple | None = None) -> float:
        """``sum ||e_w||^2``, or ``sum 2 rho(||e_w||)`` with a robust kernel, at the current values (or ``cur``)."""
        e_w, _ = self.evaluate(state, False, jacobians=False, cur=cur, apply_robust=False)
        return robust_cost(self.robust, e_w)

    def checked_cost(self, state: State, cur: tuple | None = None) -> float:
        """:meth:`cost`, or ``inf`` if a point is not in front of its camera (:meth:`check_geometry`);
        camera kernels transform the points once for both."""
        k = self.kernel
        if not (hasattr(k, "camera_points") and hasattr(k, "residual_from_camera")) or not len(self):
            return robust_cost(self.robust, self.evaluate(state, False, jacobians=False, cur=cur, apply_robust=False)[0]) \
                if self.check_geometry(state, cur).all() else np.inf
        p_c = k.camera_points(self.values(state) if cur is None else cur)
        if not (p_c[:, 2] > 1e-6).all():
            return np.inf
        e = k.residual_from_camera(self.meas, p_c)
        return robust_cost(self.robust, whiten_errors(np.ascontiguousarray(self.sqrt_info, dtype=float),
                                                      np.ascontiguousarray(e, dtype=float)))

    def check_geometry(self, state: State, cur: tuple | None = None) -> np.ndarray:
        """Mask of factors whose point lies in front of the camera (depth > 1e-6); all True for non-camera kernels."""
        if not hasattr(self.kernel, "camera_points") or not len(self):
            return np.ones(len(self), bool)
        p_c = self.kernel.camera_points(self.values(state) if cur is None else cur)
        return p_c[:, 2] > 1e-6


def validate_new_factors(kernel, keys: np.ndarray, meas: dict, state: State) -> None:
    """Reject non-finite measurements and camera factors whose point is behind the camera (names the keys)."""
    for name, arr in meas.items():
        bad = ~np.all(np.isfinite(np.asarray(arr).reshape(len(keys), -1)), axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise InvalidMeasurementError(f"measurement {name!r} of factor {type(kernel).__name__} on keys "
                                          f"{[key_name(int(k)) for k in keys[i]]} is not finite: {np.asarray(arr)[i]}")
    if isinstance(kernel, StereoProjection) and "z" in meas:
        z = np.asarray(meas["z"]).reshape(len(keys), -1)
        bad = ~(z[:, 0] - z[:, 1] > 0.0)
        if bad.any():
            i = int(np.argmax(bad))
            raise InvalidMeasurementError(f"StereoProjection on keys {[key_name(int(k)) for k in keys[i]]}: measurement "
                                          f"{z[i]} has disparity uL - uR = {z[i, 0] - z[i, 1]:.3g} px <= 0 "
                                          "(a point at or beyond infinity, or left and right swapped)")
    if hasattr(kernel, "camera_points"):
        grp = FactorGroup(kernel, keys, meas, np.zeros((len(keys), 1, 1)))
        p_c = kernel.camera_points(grp.values(state))
        bad = ~(p_c[:, 2] > 1e-6)
        if bad.any():
            i = int(np.argmax(bad))
            raise CheiralityError(f"{type(kernel).__name__} on keys {[key_name(int(k)) for k in keys[i]]}: "
                                  f"point at depth {p_c[i, 2]:.3g} m is behind the camera (or at zero depth)")


def prior_error(prior: LinearPrior, state: State, overrides: dict | None = None) -> np.ndarray:
    """Whitened prior error ``b + A (x (-) x_hat)`` at the current (or overridden) values.

    ``x (-) x_hat`` is evaluated per kind in one batched call (``Log(x_hat^-1 x)`` for poses).
    """
    kinds = [state.kind(k) for k in prior.keys]
    vals = [overrides[k] if overrides and k in overrides else state.value(k) for k in prior.keys]
    dx = [None] * len(prior.keys)
    for kind in set(kinds):
        idx = [i for i, kd in enumerate(kinds) if kd == kind]
        x0 = np.stack([prior.lin_point[prior.keys[i]] for i in idx])
        x = np.stack([vals[i] for i in idx])
        d = local(kind, x0, x)
        for n, i in enumerate(idx):
            dx[i] = d[n]
    return prior.b + prior.A @ np.concatenate(dx) if dx else prior.b.copy()


def key_dim(state: State, key: int) -> int:
    return KIND_DIM[state.kind(key)]

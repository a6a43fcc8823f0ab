"""``gtsam.CustomFactor`` builders on the batched kernels of :mod:`custom_factors.kernels`.

Each builder wraps one kernel evaluation (batch of one) in a ``gtsam.CustomFactor``: this is
the GTSAM interop path and the reference semantics against which the smoother's batched
linearization is tested. The callback

1. reads the current values of the factor's keys (Pose3 -> ``.matrix()``, Point3 -> (3,) array);
2. builds the mixed point: ``first_estimates.get(key)`` where it is not ``None``, else the current value;
3. calls ``kernel.evaluate(meas, cur, lin)`` once and returns the *unwhitened* error
   ``h(cur) - z``, filling the Jacobian list with the Jacobians at the mixed point.

The factor's noise model whitens both, so ``factor.linearize(values)`` gives
``A = W H(mixed)``, ``b = -W e(cur)`` (FEJ semantics, DESIGN.md): residual at the current
estimate, Jacobian at the first estimate of each key that has one.

Cost (MonoProjection, idle core): a linearization costs about 35 us, about 60 us once a key
has a first estimate (the kernel then transforms the point twice); the numpy kernel at a batch
of one is all but ~8 us of it (the callback, value reads, GTSAM's CustomFactor machinery),
against about 0.6 us for a native projection factor. That is the price of GTSAM interop; the
smoother linearizes all factors of one type with one batched kernel call instead.

``first_estimates`` is any object with ``.get(key) -> value or None`` (``fejgraph.FirstEstimates``
or a dict); it is read at every linearization, so first estimates recorded after the factor
was built are honoured. Poses may be stored as ``gtsam.Pose3`` or (4, 4) arrays, points as
arrays of 3.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import gtsam
import numpy as np

from custom_factors.kernels import (POINT, POSE, MonoProjection, PoseDistance, PosePrior, RelativePose,
                                    StereoProjection)
from custom_factors.values import point_array, pose_matrix

__all__ = ["kernel_factor", "make_noise_model", "mono_projection_factor", "pose_distance_factor",
           "pose_prior_factor", "relative_pose_factor", "stereo_projection_factor"]


def _read_pose(values: gtsam.Values, key: int) -> np.ndarray:
    return values.atPose3(key).matrix()[None]


def _read_point(values: gtsam.Values, key: int) -> np.ndarray:
    return np.asarray(values.atPoint3(key), dtype=float).reshape(1, 3)


def _fe_pose(value) -> np.ndarray:
    return pose_matrix(value)[None]


def _fe_point(value) -> np.ndarray:
    return point_array(value)[None]


_READERS = {POSE: (_read_pose, _fe_pose), POINT: (_read_point, _fe_point)}


def make_noise_model(sigma, dim: int) -> gtsam.noiseModel.Base:
    """A noise model of dimension ``dim``: a scalar gives Isotropic, ``dim`` sigmas give Diagonal,
    a ``gtsam.noiseModel.Base`` (robust models included) is returned as is after a dimension check."""
    if isinstance(sigma, gtsam.noiseModel.Base):
        if sigma.dim() != dim:
            raise ValueError(f"noise model has dimension {sigma.dim()}, the factor's residual has {dim}")
        return sigma
    s = np.asarray(sigma, dtype=float).reshape(-1)
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError(f"sigmas must be finite and positive, got {s}")
    if s.size == 1:
        return gtsam.noiseModel.Isotropic.Sigma(dim, float(s[0]))
    if s.size != dim:
        raise ValueError(f"expected 1 or {dim} sigmas, got {s.size}")
    return gtsam.noiseModel.Diagonal.Sigmas(s)


def _batch_meas(meas: dict) -> dict:
    """Measurements with a leading batch axis of one; Pose3 values become (1, 4, 4) matrices."""
    out = {}
    for name, v in meas.items():
        a = v.matrix() if hasattr(v, "matrix") else np.asarray(v, dtype=float)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"measurement {name!r} is not finite: {a}")
        out[name] = np.array(a, dtype=float)[None]
    return out


def kernel_factor(kernel, meas: dict, keys: Sequence[int], noise_model: gtsam.noiseModel.Base,
                  first_estimates=None) -> gtsam.CustomFactor:
    """A ``gtsam.CustomFactor`` evaluating ``kernel`` for one factor with FEJ semantics.

    ``meas`` maps the kernel's measurement names to single (unbatched) values, e.g.
    ``{"z": (2,)}``, ``{"T": Pose3}``, ``{"d": float}``; ``keys`` follow ``kernel.key_types``.
    The callback returns the unwhitened error at the current values and, when asked, the
    Jacobians at the mixed point (first estimate where ``first_estimates.get(key)`` is not None).
    """
    keys = tuple(int(k) for k in keys)
    if len(keys) != len(kernel.key_types):
        raise ValueError(f"{type(kernel).__name__} takes {len(kernel.key_types)} keys "
                         f"{kernel.key_types}, got {len(keys)}")
    if len(set(keys)) != len(keys):
        raise ValueError(f"a factor's keys must be distinct, got {keys}")
    try:
        readers, fe_converters = zip(*(_READERS[t] for t in kernel.key_types))
    except KeyError as exc:
        raise TypeError(f"kernel key type {exc.args[0]!r} is not handled (Pose3 and Point3 are)") from None
    if noise_model.dim() != kernel.residual_dim:
        raise ValueError(f"noise model has dimension {noise_model.dim()}, "
                         f"{type(kernel).__name__} has a residual of {kernel.residual_dim}")
    meas_b = _batch_meas(meas)
    evaluate = kernel.evaluate
    fe_get = None if first_estimates is None else first_estimates.get
    slots = tuple(zip(keys, readers, fe_converters))

    def error_function(this: gtsam.CustomFactor, values: gtsam.Values, H) -> np.ndarray:
        cur = tuple(read(values, k) for k, read, _ in slots)
        if H is None:
            return evaluate(meas_b, cur, None, jacobians=False)[0][0]
        lin = None
        if fe_get is not None:
            fes = [fe_get(k) for k in keys]
            if any(fe is not None for fe in fes):
                lin = tuple(c if fe is None else conv(fe) for c, fe, (_, _, conv) in zip(cur, fes, slots))
        e, J = evaluate(meas_b, cur, lin)
        for i, Ji in enumerate(J):
            H[i] = Ji[0]
        return e[0]

    return gtsam.CustomFactor(noise_model, list(keys), error_function)


def _check_vec(z, n: int, what: str) -> np.ndarray:
    z = np.asarray(z, dtype=float).reshape(-1)
    if z.shape != (n,):
        raise ValueError(f"{what} must have {n} entries, got {z.size}")
    return z


def mono_projection_factor(key_pose: int, key_point: int, z, sigma, T_body_cam=None,
                           first_estimates=None) -> gtsam.CustomFactor:
    """Monocular bearing in normalized coordinates, ``e = (x/z, y/z) - z_meas`` (kernel MonoProjection).

    ``sigma``: scalar (normalized units), 2 sigmas, or a noise model. ``T_body_cam``:
    body-to-camera extrinsic (Pose3 or 4x4), identity when None.
    """
    T_bc = np.eye(4) if T_body_cam is None else pose_matrix(T_body_cam)
    kernel = MonoProjection(T_body_cam=T_bc)
    return kernel_factor(kernel, {"z": _check_vec(z, 2, "mono measurement z")}, (key_pose, key_point),
                         make_noise_model(sigma, 2), first_estimates)


def _stereo_kernel(calib, T_body_cam) -> StereoProjection:
    if isinstance(calib, StereoProjection):
        kernel = calib
    elif isinstance(calib, gtsam.Cal3_S2Stereo):
        if calib.skew() != 0.0:
            raise ValueError(f"StereoProjection has no skew; Cal3_S2Stereo has skew {calib.skew()}")
        kernel = StereoProjection(calib.fx(), calib.fy(), calib.px(), calib.py(), calib.baseline())
    else:
        c = np.asarray(calib, dtype=float).reshape(-1)
        if c.shape != (5,):
            raise ValueError("calib must be a StereoProjection, a Cal3_S2Stereo or (fx, fy, cx, cy, baseline)")
        kernel = StereoProjection(*map(float, c))
    if not (kernel.fx > 0 and kernel.fy > 0 and kernel.baseline > 0):
        raise ValueError(f"stereo calibration needs fx, fy, baseline > 0, got {kernel}")
    if T_body_cam is not None:
        kernel = dataclasses.replace(kernel, T_body_cam=pose_matrix(T_body_cam))
    return kernel


def stereo_projection_factor(key_pose: int, key_point: int, z, sigma, calib, T_body_cam=None,
                             first_estimates=None) -> gtsam.CustomFactor:
    """Rectified stereo in pixels, ``z = (uL, uR, v)`` (kernel StereoProjection, GTSAM's StereoCamera model).

    ``calib``: a StereoProjection kernel, a ``gtsam.Cal3_S2Stereo`` (zero skew) or
    ``(fx, fy, cx, cy, baseline)``. ``z`` may be a ``gtsam.StereoPoint2``. ``T_body_cam``,
    when given, replaces the kernel's extrinsic. Disparity is not gated here: gate before.
    """
    if isinstance(z, gtsam.StereoPoint2):
        z = (z.uL(), z.uR(), z.v())
    kernel = _stereo_kernel(calib, T_body_cam)
    return kernel_factor(kernel, {"z": _check_vec(z, 3, "stereo measurement z")}, (key_pose, key_point),
                         make_noise_model(sigma, 3), first_estimates)


def pose_prior_factor(key: int, T_prior: gtsam.Pose3, sigmas, first_estimates=None) -> gtsam.CustomFactor:
    """Prior ``e = Log(T_prior^-1 T)`` with the exact Jacobian ``J_r^-1(e)`` (kernel PosePrior).

    ``sigmas``: 6 values ``[rot, trans]``, a scalar, or a noise model.
    """
    return kernel_factor(PosePrior(), {"T": pose_matrix(T_prior)}, (key,), make_noise_model(sigmas, 6),
                         first_estimates)


def relative_pose_factor(key_i: int, key_j: int, T_ij: gtsam.Pose3, sigmas,
                         first_estimates=None) -> gtsam.CustomFactor:
    """Relative pose ``e = Log(T_ij^-1 T_i^-1 T_j)``, GTSAM's BetweenFactorPose3 (kernel RelativePose)."""
    return kernel_factor(RelativePose(), {"T": pose_matrix(T_ij)}, (key_i, key_j), make_noise_model(sigmas, 6),
                         first_estimates)


def pose_distance_factor(key_i: int, key_j: int, d: float, sigma, first_estimates=None) -> gtsam.CustomFactor:
    """Distance between two pose positions ``e = ||t_i - t_j|| - d`` (monocular scale; kernel PoseDistance)."""
    d = float(d)
    if not np.isfinite(d) or d < 0:
        raise ValueError(f"distance d must be finite and non-negative, got {d}")
    return kernel_factor(PoseDistance(), {"d": d}, (key_i, key_j), make_noise_model(sigma, 1), first_estimates)

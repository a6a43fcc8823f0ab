"""GTSAM's equivariant VIO filter (``gtsam_unstable.eqvio.EqVIOFilter``) replayed as GTSAM's C++ example does.

The peer a GTSAM user would otherwise pick, on the same EuRoC data as our smoothers. The replay
follows ``gtsam_unstable/examples/EqVIOFilterExample.cpp`` with ``EqVIOReplayHelper.h``:

- parameters from the file's ``eqf.*`` meta rows (:func:`eqvio_params`), each falling back to the
  example's default when missing or not finite. ``outlierThresholdAbs`` reads
  ``eqf.outlier_threshold_abs`` and then ``eqf.outlier_threshold_abs_norm`` (the later one wins,
  as in the example's loop); the input noise is ``diag(var_gyr I3, var_acc I3, var_gyr_walk I3,
  var_acc_walk I3)`` (fallback 1);
- the reference state: identity ``Se23`` and bias, the camera offset ``T_ci`` (pose of the camera
  in the IMU frame) from the meta rows, no landmarks; the initial covariance is block diagonal
  (:func:`eqvio_initial_covariance`, order ``[bias_gyr, bias_acc, attitude, position, velocity,
  cam_attitude, cam_position]``);
- events in file order: at the first IMU sample the filter is initialized from it
  (``initializeFromIMU``, gravity direction) and the filter time set to its stamp; every IMU
  sample is buffered; at each vision frame the buffer is replayed as zero-order holds clipped to
  ``[t_filter, t_frame]`` (:func:`buffered_imu_propagation`), the buffer trimmed to the last sample
  before the frame, then ``update`` runs with the frame's normalized coordinates, a unit-intrinsics
  camera at the identity and ``R = var_norm I`` (``eqf.measurement_noise_variance_norm``).
  A frame before the first IMU sample is skipped (the file's first frame shares the first IMU
  stamp and precedes it, so it is skipped, as in the example).

The Python binding exposes ``position()`` and ``velocity()`` only (no orientation, no covariance),
so the result is a position trajectory of the IMU body in the filter's gravity-aligned world frame,
one sample after each update (at the frame stamps). No file I/O and no plotting here: the caller
loads the CSV with :func:`fejgraph.io.eqvio_csv.read_eqvio_csv`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from fejgraph.progress import frames as progress_frames

__all__ = ["EqvioRun", "eqvio_params", "eqvio_initial_covariance", "eqvio_measurement_variance",
           "buffered_imu_propagation", "run_eqvio"]

#: ``eqf.*`` key -> ``EqVIOFilterParams`` attribute, in the example's order (later keys win).
_PARAM_KEYS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("initialPointDepth", ("eqf.initial_point_depth",)),
    ("initialPointVariance", ("eqf.initial_point_variance",)),
    ("outlierThresholdAbs", ("eqf.outlier_threshold_abs", "eqf.outlier_threshold_abs_norm")),
    ("featureRetention", ("eqf.feature_retention",)),
    ("biasOmegaProcessVariance", ("eqf.process_var_bias_omega",)),
    ("biasAccelProcessVariance", ("eqf.process_var_bias_accel",)),
    ("attitudeProcessVariance", ("eqf.process_var_attitude",)),
    ("positionProcessVariance", ("eqf.process_var_position",)),
    ("velocityProcessVariance", ("eqf.process_var_velocity",)),
    ("cameraAttitudeProcessVariance", ("eqf.process_var_cam_attitude",)),
    ("cameraPositionProcessVariance", ("eqf.process_var_cam_position",)),
    ("pointProcessVariance", ("eqf.process_var_point",)),
)
#: (block start, key) of the input noise, fallback variance 1 (the example's identity blocks).
_INPUT_KEYS = ((0, "eqf.input_var_gyr"), (3, "eqf.input_var_acc"),
               (6, "eqf.input_var_gyr_bias_walk"), (9, "eqf.input_var_acc_bias_walk"))
#: (block start, key, fallback) of the initial covariance.
_SIGMA0_KEYS = ((0, "eqf.initial_var_bias_omega", 0.1), (3, "eqf.initial_var_bias_accel", 0.1),
                (6, "eqf.initial_var_attitude", 1e-4), (9, "eqf.initial_var_position", 1e-4),
                (12, "eqf.initial_var_velocity", 1e-2), (15, "eqf.initial_var_cam_attitude", 1e-5),
                (18, "eqf.initial_var_cam_position", 1e-4))


def _finite(meta: dict, key: str, fallback: float) -> float:
    """The example's ``metadataFiniteDouble``: the value if present, numeric and finite, else ``fallback``."""
    v = meta.get(key)
    try:
        v = float(v)
    except (TypeError, ValueError):
        return float(fallback)
    return v if np.isfinite(v) else float(fallback)


def eqvio_params(eqf: dict):
    """``EqVIOFilterParams`` from the ``eqf.*`` meta values (see the module docstring)."""
    from gtsam_unstable import eqvio

    p = eqvio.EqVIOFilterParams()
    for attr, keys in _PARAM_KEYS:
        val = getattr(p, attr)
        for k in keys:
            val = _finite(eqf, k, val)
        setattr(p, attr, val)
    Q = np.zeros((12, 12))
    for i, k in _INPUT_KEYS:
        Q[i:i + 3, i:i + 3] = np.eye(3) * _finite(eqf, k, 1.0)
    p.inputNoise = Q
    return p


def eqvio_initial_covariance(eqf: dict, dim: int = 21) -> np.ndarray:
    """Initial covariance ``Sigma0`` of the reference state without landmarks (``dim`` 21)."""
    S = np.eye(dim)
    for i, k, fb in _SIGMA0_KEYS:
        S[i:i + 3, i:i + 3] *= _finite(eqf, k, fb)
    return S


def eqvio_measurement_variance(eqf: dict) -> float:
    """Variance of a normalized image coordinate, ``eqf.measurement_noise_variance_norm`` (fallback 1e-4)."""
    return _finite(eqf, "eqf.measurement_noise_variance_norm", 1e-4)


def buffered_imu_propagation(stamps: np.ndarray, t_now: float, t_target: float) -> tuple[np.ndarray, np.ndarray, int]:
    """The example's ``makeBufferedImuPropagation`` on a buffer of IMU ``stamps`` (increasing).

    Sample ``i`` is held over ``[max(s_i, t_now), min(s_{i+1}, t_target)]`` (the last one up to
    ``t_target``); zero-length holds are dropped. Returns ``(indices, dts, trim)``: the held samples,
    their durations and how many leading samples the caller may drop (all before the last sample
    older than ``t_target``).
    """
    s = np.asarray(stamps, float)
    if s.size == 0 or t_target <= t_now:
        return np.zeros(0, np.int64), np.zeros(0), 0
    t0 = np.maximum(s, t_now)
    t1 = np.minimum(np.r_[s[1:], t_target], t_target)
    dt = np.maximum(t1 - t0, 0.0)
    idx = np.flatnonzero(dt > 0.0)
    first_ge = int(np.searchsorted(s, t_target, side="left"))
    trim = max(first_ge - 1, 0)
    return idx, dt[idx], trim


@dataclass
class EqvioRun:
    """Output of :func:`run_eqvio`.

    ``t (n,)`` frame stamps [s] of the updates, ``positions (n,3)`` and ``velocities (n,3)`` of the
    IMU body in the filter's world frame, ``landmarks (n,)`` landmark count after each update;
    ``wall_s`` the filter's own wall time (predictions and updates, no CSV parsing) and ``cpu_s`` the
    process CPU time over the same span (the wall time inflates when other processes share the
    cores; the CPU time much less); ``duration_s`` the data time replayed; counts of IMU samples,
    frames, updated frames and features.
    """

    t: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    landmarks: np.ndarray
    wall_s: float
    cpu_s: float
    duration_s: float
    n_imu: int
    n_frames: int
    n_updates: int
    n_features: int
    params: dict = field(default_factory=dict)

    @property
    def realtime_factor(self) -> float:
        """Data time over wall time (> 1: faster than real time)."""
        return self.duration_s / self.wall_s if self.wall_s > 0 else float("inf")


def _params_dict(p, Sigma0, var) -> dict:
    out = {attr: float(getattr(p, attr)) for attr, _ in _PARAM_KEYS}
    out["inputNoise_diag"] = [float(x) for x in np.diag(p.inputNoise)]
    out["Sigma0_diag"] = [float(x) for x in np.diag(Sigma0)]
    out["measurement_noise_variance_norm"] = float(var)
    return out


def run_eqvio(dataset, params=None) -> EqvioRun:
    """Replay an :class:`~fejgraph.io.eqvio_csv.EqvioDataset` through ``EqVIOFilter`` (module docstring).

    ``params``: an ``EqVIOFilterParams`` to use instead of the file's ``eqf.*`` values.
    """
    import gtsam
    from gtsam_unstable import eqvio

    eqf = dataset.eqf_params
    p = eqvio_params(eqf) if params is None else params
    var = eqvio_measurement_variance(eqf)
    xi0 = eqvio.State()
    xi0.cameraOffset = gtsam.Pose3(np.asarray(dataset.T_imu_cam, float))
    Sigma0 = eqvio_initial_covariance(eqf, xi0.dim())
    camera = gtsam.PinholeCameraCal3_S2(gtsam.Pose3(), gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0))

    imu = dataset.imu
    inputs = []
    for i in range(len(imu)):
        u = eqvio.IMUInput()
        u.stamp = float(imu.t[i])
        u.gyr, u.acc = imu.gyro[i], imu.acc[i]
        u.gyrBiasVel, u.accBiasVel = imu.gyro_bias_vel[i], imu.acc_bias_vel[i]
        inputs.append(u)
    frames = dataset.frames
    # File order: a frame precedes the IMU sample with the same stamp (EqVIOReplayHelper streams rows
    # as written; the wheel's file puts each frame before its IMU row), so IMU samples strictly
    # before a frame are consumed first.
    n_before = np.searchsorted(imu.t, [f.t for f in frames], side="left")

    out_t, out_p, out_v, out_n = [], [], [], []
    n_features = 0
    filt = None
    t_now = -1.0
    buf_lo = 0  # the buffer is inputs[buf_lo:buf_hi]
    buf_hi = 0
    t_start, c_start = time.perf_counter(), time.process_time()
    for frame, nb in progress_frames(list(zip(frames, n_before))):
        n_features += len(frame.ids)
        while buf_hi < nb:  # IMU events before this frame
            if filt is None:
                filt = eqvio.EqVIOFilter(xi0, Sigma0, [], p)
                filt.initializeFromIMU(inputs[buf_hi])
                t_now = inputs[buf_hi].stamp
            buf_hi += 1
        if filt is None:
            continue  # no IMU yet: the example skips the frame
        idx, dts, trim = buffered_imu_propagation(imu.t[buf_lo:buf_hi], t_now, frame.t)
        for i, dt in zip(idx, dts):
            filt.predict(inputs[buf_lo + int(i)], float(dt))
        if idx.size:
            t_now += float(dts.sum())
        buf_lo += trim
        meas = {int(k): uv for k, uv in zip(frame.ids, np.asarray(frame.uv, float))}
        filt.update(meas, camera, np.eye(2 * len(meas)) * var)
        out_t.append(frame.t)
        out_p.append(np.asarray(filt.position(), float).ravel())
        out_v.append(np.asarray(filt.velocity(), float).ravel())
        out_n.append(filt.landmarkCount())
    wall, cpu = time.perf_counter() - t_start, time.process_time() - c_start
    n = len(out_t)
    duration = float(frames[-1].t - imu.t[0]) if frames and len(imu) else 0.0
    return EqvioRun(np.asarray(out_t, float), np.asarray(out_p, float).reshape(n, 3),
                    np.asarray(out_v, float).reshape(n, 3), np.asarray(out_n, np.int64), wall, cpu, duration,
                    len(imu), len(frames), n, n_features, _params_dict(p, Sigma0, var))

"""``IMUKittiExampleGPS`` as fixed-lag steps (KITTI IMU and GPS files shipped in the wheel).

From the example (its own ``loadKittiData`` and ``getImuParams``): per GPS measurement ``i``
one ``ImuFactor`` from the IMU samples since the previous GPS time, a
``BetweenFactorConstantBias`` whose sigmas grow with the square root of the IMU samples
counted so far, a GPS ``PriorFactorPose3`` (precision 0 on rotation) every ``gps_skip = 10``,
the initial priors on ``X(1), V(1), B(1)`` with the example's noise models, the first update
at ``i = first_gps_pose + 2 gps_skip + 1`` (holding everything before it), then one update
per GPS measurement; initial values are the estimator's latest pose, velocity and bias,
recorded live with :class:`~sims.gtsam_ports.common.LiveEstimate`. Its ``ISAM2Params``:
``CHOLESKY``, ``relinearizeSkip = 10`` (with those, GTSAM 4.3's iSAM2 stops on the first
update with an indeterminate system near ``x21``).

What the port decides: ``X(i), V(i), B(i)`` are stamped with the GPS time; the lag counts
GPS periods (the median spacing of the GPS times, about 1 s).
"""
from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from sims.gtsam_ports.common import LiveEstimate, Port, Step, lag_time

__all__ = ["build_kitti_gps", "load_kitti"]

FIRST_GPS_POSE, GPS_SKIP = 1, 10
_DATA = {}


def load_kitti():
    """``(kitti_calibration, imu_measurements, gps_measurements)`` via the example's loader (cached;
    :func:`fejgraph.io.kitti_gnss.kitti_example_records`, which ``fejgraph gnss`` reads too)."""
    if not _DATA:
        from fejgraph.io.kitti_gnss import kitti_example_records, load_kitti_gnss

        _DATA["data"] = kitti_example_records()
        _DATA["params"] = load_kitti_gnss().imu_params
    return _DATA["data"]


def _isam2_params() -> gtsam.ISAM2Params:
    p = gtsam.ISAM2Params()              # as the example
    p.setFactorization("CHOLESKY")
    p.relinearizeSkip = 10
    return p


def build_kitti_gps(n_steps: int | None = None, lag_steps: int = 10, seed: int = 0) -> Port:
    """``IMUKittiExampleGPS`` (module docstring); at most ``n_steps`` updates; ``seed`` unused (real data)."""
    kitti_calibration, imu_measurements, gps_measurements = load_kitti()
    imu_params = _DATA["params"]
    first_gps_pose, gps_skip = FIRST_GPS_POSE, GPS_SKIP
    noise_model_gps = gtsam.noiseModel.Diagonal.Precisions(np.asarray([0, 0, 0] + [1.0 / 0.07] * 3))
    sigma_init_x = gtsam.noiseModel.Diagonal.Precisions(np.asarray([0, 0, 0, 1, 1, 1]))
    sigma_init_v = gtsam.noiseModel.Diagonal.Sigmas(np.ones(3) * 1000.0)
    sigma_init_b = gtsam.noiseModel.Diagonal.Sigmas(np.asarray([0.1] * 3 + [5.00e-05] * 3))

    period = float(np.median(np.diff([g.time for g in gps_measurements])))
    lag = lag_time(lag_steps, period)
    live = LiveEstimate(lag)
    current_pose_global = gtsam.Pose3(gtsam.Rot3(), gps_measurements[first_gps_pose].position)
    current_velocity_global = np.zeros(3)
    current_bias = gtsam.imuBias.ConstantBias()
    new_factors, new_values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
    steps = []
    j = 0
    included_imu_measurement_count = 0
    for i in range(first_gps_pose, len(gps_measurements)):
        if n_steps is not None and len(steps) >= n_steps:
            break
        current_pose_key, current_vel_key, current_bias_key = X(i), V(i), B(i)
        t = gps_measurements[i].time
        if i == first_gps_pose:
            new_values.insert(current_pose_key, current_pose_global)
            new_values.insert(current_vel_key, current_velocity_global)
            new_values.insert(current_bias_key, current_bias)
            new_factors.addPriorPose3(current_pose_key, current_pose_global, sigma_init_x)
            new_factors.addPriorVector(current_vel_key, current_velocity_global, sigma_init_v)
            new_factors.addPriorConstantBias(current_bias_key, current_bias, sigma_init_b)
        else:
            t_previous = gps_measurements[i - 1].time
            pim = gtsam.PreintegratedImuMeasurements(imu_params, current_bias)
            while j < len(imu_measurements) and imu_measurements[j].time <= t:
                if imu_measurements[j].time >= t_previous:
                    pim.integrateMeasurement(imu_measurements[j].accelerometer, imu_measurements[j].gyroscope,
                                             imu_measurements[j].dt)
                    included_imu_measurement_count += 1
                j += 1
            new_factors.push_back(gtsam.ImuFactor(X(i - 1), V(i - 1), current_pose_key, current_vel_key,
                                                  B(i - 1), pim))
            sigma_between_b = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(
                [np.sqrt(included_imu_measurement_count) * kitti_calibration.accelerometer_bias_sigma] * 3
                + [np.sqrt(included_imu_measurement_count) * kitti_calibration.gyroscope_bias_sigma] * 3))
            new_factors.push_back(gtsam.BetweenFactorConstantBias(B(i - 1), current_bias_key,
                                                                  gtsam.imuBias.ConstantBias(), sigma_between_b))
            gps_pose = gtsam.Pose3(current_pose_global.rotation(), gps_measurements[i].position)
            if (i % gps_skip) == 0:
                new_factors.addPriorPose3(current_pose_key, gps_pose, noise_model_gps)
                new_values.insert(current_pose_key, gps_pose)
            else:
                new_values.insert(current_pose_key, current_pose_global)
            new_values.insert(current_vel_key, current_velocity_global)
            new_values.insert(current_bias_key, current_bias)
        stamps.update({current_pose_key: t, current_vel_key: t, current_bias_key: t})
        if i > (first_gps_pose + 2 * gps_skip):
            step = Step(new_factors, new_values, stamps)
            steps.append(step)
            result = live.update(step)
            new_factors, new_values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
            current_pose_global = result.atPose3(current_pose_key)
            current_velocity_global = result.atVector(current_vel_key)
            current_bias = result.atConstantBias(current_bias_key)
    n_gps = len(gps_measurements) - first_gps_pose - 2 * gps_skip - 1
    return Port("IMUKittiExampleGPS", steps, lag, lag_steps, _isam2_params, n_gps,
                f"states stamped with GPS time; lag in GPS periods ({period:.3f} s)")

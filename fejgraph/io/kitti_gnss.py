"""KITTI's IMU and GPS records of the gtsam wheel (``IMUKittiExampleGPS``: ``KittiEquivBiasedImu.txt``,
its ``_metadata.txt`` and ``KittiGps_converted.txt``), read by GTSAM's own example loader."""
from __future__ import annotations

import contextlib
import importlib
import io
import sys
from dataclasses import dataclass, field
from pathlib import Path

import gtsam
import numpy as np

from fejgraph.errors import ConfigError

__all__ = ["KittiGnssData", "load_kitti_gnss", "kitti_example_records"]

_DATA: dict = {}


@dataclass(frozen=True)
class KittiGnssData:
    """The KITTI IMU and GPS records as arrays, with the example's IMU noise settings."""

    imu_t: np.ndarray           #: (m,) sample stamps [s]
    imu_dt: np.ndarray          #: (m,) sample periods [s]
    acc: np.ndarray             #: (m, 3) specific force [m/s^2], body frame
    gyro: np.ndarray            #: (m, 3) angular rate [rad/s], body frame
    gps_t: np.ndarray           #: (n,) fix stamps [s]
    gps_p: np.ndarray           #: (n, 3) fix positions [m], local world frame
    acc_bias_sigma: float       #: metadata AccelerometerBiasSigma (per sample)
    gyro_bias_sigma: float      #: metadata GyroscopeBiasSigma (per sample)
    imu_params: gtsam.PreintegrationParams = field(repr=False)  #: the example's ``getImuParams``


def load_kitti_gnss() -> KittiGnssData:
    """The wheel's KITTI IMU/GPS files through GTSAM's example loader (cached; its prints silenced)."""
    if "data" not in _DATA:
        examples = Path(gtsam.__file__).parent / "examples"
        if str(examples) not in sys.path:
            sys.path.append(str(examples))
        with contextlib.redirect_stdout(io.StringIO()):
            ex = importlib.import_module("gtsam.examples.IMUKittiExampleGPS")
            cal, imu, gps = ex.loadKittiData()
        if not cal.bodyTimu.equals(gtsam.Pose3(), 1e-8):
            raise ConfigError("KITTI metadata: the IMU frame is not the body frame (the example supports only that)")
        _DATA["data"] = KittiGnssData(
            np.array([m.time for m in imu]), np.array([m.dt for m in imu]),
            np.array([m.accelerometer for m in imu], float), np.array([m.gyroscope for m in imu], float),
            np.array([g.time for g in gps]), np.array([g.position for g in gps], float),
            float(cal.accelerometer_bias_sigma), float(cal.gyroscope_bias_sigma), ex.getImuParams(cal))
        _DATA["raw"] = (cal, imu, gps)
    return _DATA["data"]


def kitti_example_records():
    """``(kitti_calibration, imu_measurements, gps_measurements)``: the example loader's own objects."""
    load_kitti_gnss()
    return _DATA["raw"]

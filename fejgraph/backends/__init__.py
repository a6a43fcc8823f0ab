"""Estimators the studies and the real-data runs drive beside ours, behind their own interfaces.

- :mod:`fejgraph.backends.eqvio`: GTSAM's equivariant VIO filter (``gtsam_unstable.eqvio``) replayed on
  the EuRoC file as GTSAM's C++ example does (the peer a GTSAM user would otherwise pick).
"""
from fejgraph.backends.eqvio import (
    EqvioRun,
    buffered_imu_propagation,
    eqvio_initial_covariance,
    eqvio_measurement_variance,
    eqvio_params,
    run_eqvio,
)

__all__ = ["EqvioRun", "eqvio_params", "eqvio_initial_covariance", "eqvio_measurement_variance",
           "buffered_imu_propagation", "run_eqvio"]

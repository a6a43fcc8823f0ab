"""Estimator back ends: what the simulation studies (``sims``) and the real-data runs (``realdata``) drive.

A back end takes the measurement records of :mod:`.measurements` one frame at a time (the interface of
:mod:`.protocol`) and turns them into factors (:mod:`.factors`):

- :mod:`.vo`: our smoother (:class:`fejgraph.engine.Smoother`) as a VO back end, FEJ / STANDARD / FIXED /
  BATCH under KEEP; :mod:`.vo_fixed` and :mod:`.vo_landmark_exit`: other definitions of FIXED and other
  rules for when a landmark leaves the window;
- :mod:`.vins`: our smoother as a VINS back end, FEJ / STANDARD / FIXED under any marginalization policy;
- :mod:`.gtsam_vo`, :mod:`.gtsam_vins`: GTSAM's own smoothers as VO and VINS back ends (LOCK and the
  BATCH references);
- :mod:`.factory`: estimator variant -> back end;
- :mod:`.lm`: the Levenberg-Marquardt settings of our smoother's back ends;
- :mod:`.eqvio`: GTSAM's equivariant VIO filter (``gtsam_unstable.eqvio``) replayed on the EuRoC file as
  GTSAM's C++ example does (the peer a GTSAM user would otherwise pick).

The public names below are re-exported here (imported from their modules on first use)::

    from fejgraph.backends import CameraModel, StereoObs, make_vo_backend
"""
from fejgraph._exports import lazy_exports

_EXPORTS = {
    # measurement records and the interface
    "StereoObs": "fejgraph.backends.measurements",
    "MonoObs": "fejgraph.backends.measurements",
    "PosePrior": "fejgraph.backends.measurements",
    "DistanceObs": "fejgraph.backends.measurements",
    "Measurement": "fejgraph.backends.measurements",
    "CameraModel": "fejgraph.backends.measurements",
    "ImuObs": "fejgraph.backends.measurements",
    "StatePrior": "fejgraph.backends.measurements",
    "VelocityPrior": "fejgraph.backends.measurements",
    "VoBackend": "fejgraph.backends.protocol",
    "VinsBackend": "fejgraph.backends.protocol",
    "GtsamFactorBuilder": "fejgraph.backends.factors",
    "VinsFactorBuilder": "fejgraph.backends.factors",
    # our smoother
    "SmootherVoBackend": "fejgraph.backends.vo",
    "SmootherVinsBackend": "fejgraph.backends.vins",
    "VinsCamera": "fejgraph.backends.vins",
    "WindowSchedule": "fejgraph.backends.vins",
    "study_lm_settings": "fejgraph.backends.lm",
    # GTSAM's smoothers
    "LockBatchBackend": "fejgraph.backends.gtsam_vo",
    "LockIncrementalBackend": "fejgraph.backends.gtsam_vo",
    "LmBatchBackend": "fejgraph.backends.gtsam_vo",
    "Isam2BatchBackend": "fejgraph.backends.gtsam_vo",
    "LockBatchVinsBackend": "fejgraph.backends.gtsam_vins",
    "LockIncrementalVinsBackend": "fejgraph.backends.gtsam_vins",
    "Isam2BatchVinsBackend": "fejgraph.backends.gtsam_vins",
    # variant -> back end
    "BackendError": "fejgraph.backends.factory",
    "make_vo_backend": "fejgraph.backends.factory",
    "make_vins_backend": "fejgraph.backends.factory",
    # the EqVIO peer
    "EqvioRun": "fejgraph.backends.eqvio",
    "eqvio_params": "fejgraph.backends.eqvio",
    "eqvio_initial_covariance": "fejgraph.backends.eqvio",
    "eqvio_measurement_variance": "fejgraph.backends.eqvio",
    "buffered_imu_propagation": "fejgraph.backends.eqvio",
    "run_eqvio": "fejgraph.backends.eqvio",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

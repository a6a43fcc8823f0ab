"""The estimator back ends of the real-data runs: those of :mod:`fejgraph.backends`, which the simulation
studies drive too.

:func:`vo_backend_kit` is the KITTI VO kit (:class:`realdata.kitti_run.BackendKit`: the VO back ends),
:func:`vio_backend_kit` the EuRoC VIO kit (:class:`realdata.euroc_vio.VioBackendKit`: the VINS back ends),
on :class:`fejgraph.engine.Smoother` and GTSAM's smoothers.
"""
from __future__ import annotations

__all__ = ["vo_backend_kit", "vio_backend_kit", "register_vio_variants"]


def vo_backend_kit(batch_backend: str = "smoother"):
    """The :class:`~realdata.kitti_run.BackendKit` of the VO back ends: our smoother for
    fej / standard / fixed / batch (KEEP), GTSAM's fixed-lag smoothers for lock-*."""
    from fejgraph.variants import Variant
    from realdata.kitti_run import BackendKit
    from fejgraph.backends.factory import make_vo_backend
    from fejgraph.backends.measurements import CameraModel, PosePrior, StereoObs

    def make(variant: str, cal, sigma_px: float, window: int):
        cam = CameraModel(cal.fx, cal.fy, cal.cx, cal.cy, cal.baseline, sigma_px)
        # KEEP by retired poses (fejgraph.engine.marginalize.keep_retire; realdata.kitti_run)
        return make_vo_backend(Variant.parse(variant), cam, False, window, batch_backend=batch_backend)

    return BackendKit(make, lambda pk, lk, z: StereoObs(pk, lk, z), lambda k, pose, s: PosePrior(k, pose, s))


def vio_backend_kit():
    """The :class:`~realdata.euroc_vio.VioBackendKit` of the VINS back ends: our smoother
    (fej / standard / fixed, any policy), GTSAM's fixed-lag smoothers
    (lock-batch / lock-incremental) and iSAM2 over the whole history (batch)."""
    import numpy as np

    from custom_factors.imu import ImuKeys
    from realdata.euroc_vio import VioBackendKit
    from fejgraph.backends.measurements import MonoObs
    from fejgraph.backends.factory import make_vins_backend
    from fejgraph.backends.measurements import ImuObs, StatePrior, VelocityPrior
    from fejgraph.backends.vins import VinsCamera, WindowSchedule

    def make(variant, policy, T_body_cam, sigma_norm, window, clones):
        return make_vins_backend(variant, policy, VinsCamera(T_body_cam, sigma_norm),
                                 WindowSchedule(int(window), int(clones)))

    return VioBackendKit(make, MonoObs, ImuObs, StatePrior, ImuKeys.at,
                         lambda key, sigma: VelocityPrior(key, np.zeros(3), sigma))


def register_vio_variants() -> None:
    """Register the EuRoC VIO variants (:func:`realdata.euroc_vio.register_euroc_vio_variants`) on
    :func:`vio_backend_kit`."""
    from realdata.euroc_vio import register_euroc_vio_variants

    register_euroc_vio_variants(vio_backend_kit())

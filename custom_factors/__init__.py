"""FEJ-aware GTSAM factors: batched numpy kernels, CustomFactor builders and a wrapper for native factors."""
from custom_factors.factors import (kernel_factor, make_noise_model, mono_projection_factor, pose_distance_factor,
                                    pose_prior_factor, relative_pose_factor, stereo_projection_factor)
from custom_factors.imu import (ImuKeys, combined_imu_factor, combined_imu_factor_fej, initial_prior_factors,
                                integrate, predict)
from custom_factors.kernels import MonoProjection, PoseDistance, PosePrior, RelativePose, StereoProjection
from custom_factors.wrap import fej_wrap

__all__ = [
    # kernels (batched residuals and Jacobians)
    "MonoProjection", "StereoProjection", "PosePrior", "RelativePose", "PoseDistance",
    # gtsam.CustomFactor builders on them
    "kernel_factor", "make_noise_model", "mono_projection_factor", "stereo_projection_factor", "pose_prior_factor",
    "relative_pose_factor", "pose_distance_factor",
    # FEJ for native GTSAM factors
    "fej_wrap",
    # inertial states and factors
    "ImuKeys", "integrate", "combined_imu_factor", "combined_imu_factor_fej", "predict", "initial_prior_factors",
]

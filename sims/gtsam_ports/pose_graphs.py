"""``Pose2ISAM2Example`` and ``Pose3ISAM2Example`` as fixed-lag steps.

From each example: its noise models, prior, perturbed first initial value, true odometry
(Pose2: ``(2, 0, 0)`` then ``(2, 0, pi/2)`` around a 2 m square; Pose3: the five relative
transforms of ``create_poses()``), measurement sampling
(``multivariate_normal(true, ODOMETRY_NOISE.covariance())``), initial value of each new pose
(the estimate of the previous pose composed with the noisy odometry) and loop-closure test
(``determine_loop_closure``'s tolerances, 0.8 m / 25 deg and 18 m / 30 deg) with its
``iSAM2Params`` (relinearize threshold 0.1, skip 1).

What the port decides (the examples stop after five steps, at their first loop closure):

- the motion goes on around the same loop (Pose2: ``(2, 0, pi/2)``; Pose3: the five
  transforms again), one new pose per step, stamped with the step number;
- the loop-closure test runs over the poses still in the window (a fixed-lag smoother has
  no others), in key order as the example's ``range(1, key + 1)``;
- a detected loop adds the example's ``BetweenFactor(i + 1, loop)`` *and* the new pose (the
  example adds no new pose at its last step, so it cannot continue); the closure's
  measurement is an independent draw of the same true odometry, not the odometry factor's
  draw again;
- every factor is added once (the Pose2/Pose3 examples pass their ever-growing ``graph`` to
  ``isam.update`` at every step, so iSAM2 receives each factor again per step).
"""
from __future__ import annotations

import math

import gtsam
import numpy as np

from sims.gtsam_ports.common import LiveEstimate, Port, Step, example_module, lag_time

__all__ = ["build_pose2", "build_pose3", "loop_closure_pose2", "loop_closure_pose3"]

EXAMPLE_STEPS = 5


def _isam2_params() -> gtsam.ISAM2Params:
    p = gtsam.ISAM2Params()              # as both examples
    p.setRelinearizeThreshold(0.1)
    p.relinearizeSkip = 1
    return p


def loop_closure_pose2(odom: np.ndarray, estimate: gtsam.Values, key: int, candidates,
                       xy_tol: float = 0.8, theta_tol: float = 25) -> int | None:
    """``Pose2ISAM2Example.determine_loop_closure`` over ``candidates`` (keys in the window) only."""
    prev_est = estimate.atPose2(key + 1)
    rotated_odom = prev_est.rotation().matrix() @ odom[:2]
    curr_xy = np.array([prev_est.x() + rotated_odom[0], prev_est.y() + rotated_odom[1]])
    curr_theta = prev_est.theta() + odom[2]
    for k in sorted(candidates):
        p = estimate.atPose2(k)
        if (abs(np.array([p.x(), p.y()]) - curr_xy) <= xy_tol).all() and \
                abs(p.theta() - curr_theta) <= theta_tol * np.pi / 180:
            return k
    return None


def loop_closure_pose3(odom_tf: gtsam.Pose3, estimate: gtsam.Values, key: int, candidates,
                       xyz_tol: float = 18, rot_tol: float = 30) -> int | None:
    """``Pose3ISAM2Example.determine_loop_closure`` over ``candidates`` (keys in the window) only."""
    curr = estimate.atPose3(key + 1).compose(odom_tf).matrix()
    for k in sorted(candidates):
        m = estimate.atPose3(k).matrix()
        if (abs(m[:3, :3] - curr[:3, :3]) <= rot_tol * np.pi / 180).all() and \
                (abs(m[:3, 3] - curr[:3, 3]) <= xyz_tol).all():
            return k
    return None


def _build(name, n_steps, lag_steps, seed, prior, first_value, true_odometry, odom_noise, noisy_tf,
           between, loop_closure, at) -> Port:
    rng = np.random.default_rng(seed)
    lag = lag_time(lag_steps, 1.0)
    live = LiveEstimate(lag)
    steps = []
    estimate = gtsam.Values()
    for i in range(n_steps):
        f, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        stamps = {}
        if i == 0:
            f.push_back(prior)
            v.insert(1, first_value)
            stamps[1] = 0.0
            estimate.insert(1, first_value)
        true = true_odometry(i)
        z = rng.multivariate_normal(true, odom_noise.covariance())
        candidates = [k for k in estimate.keys() if k <= i]        # the example's range(1, key + 1)
        loop = loop_closure(z if noisy_tf is None else noisy_tf(z), estimate, i, candidates)
        if loop:
            z_loop = rng.multivariate_normal(true, odom_noise.covariance())
            f.push_back(between(i + 1, loop, z_loop if noisy_tf is None else noisy_tf(z_loop), odom_noise))
        f.push_back(between(i + 1, i + 2, z if noisy_tf is None else noisy_tf(z), odom_noise))
        v.insert(i + 2, at(estimate, i + 1).compose(
            gtsam.Pose2(*z) if noisy_tf is None else noisy_tf(z)))
        stamps[i + 2] = float(i + 1)
        step = Step(f, v, stamps)
        steps.append(step)
        estimate = live.update(step)
    return Port(name, steps, lag, lag_steps, _isam2_params, EXAMPLE_STEPS,
                "motion continues around the example's loop; loop closures within the window; one new pose per step")


def build_pose2(n_steps: int | None = None, lag_steps: int = 10, seed: int = 0) -> Port:
    """``Pose2ISAM2Example``: prior on x1, odometry ``BetweenFactorPose2``, loop closures (module docstring)."""
    prior_xy_sigma, prior_theta_sigma = 0.3, 5
    odometry_xy_sigma, odometry_theta_sigma = 0.2, 5
    PRIOR_NOISE = gtsam.noiseModel.Diagonal.Sigmas(np.array([prior_xy_sigma, prior_xy_sigma,
                                                             prior_theta_sigma * np.pi / 180]))
    ODOMETRY_NOISE = gtsam.noiseModel.Diagonal.Sigmas(np.array([odometry_xy_sigma, odometry_xy_sigma,
                                                                odometry_theta_sigma * np.pi / 180]))
    example = [(2, 0, 0), (2, 0, math.pi / 2), (2, 0, math.pi / 2), (2, 0, math.pi / 2), (2, 0, math.pi / 2)]

    def true_odometry(i):
        return np.array(example[i] if i < len(example) else example[-1], float)

    return _build("Pose2ISAM2Example", n_steps or EXAMPLE_STEPS, lag_steps, seed,
                  gtsam.PriorFactorPose2(1, gtsam.Pose2(0, 0, 0), PRIOR_NOISE), gtsam.Pose2(0.5, 0.0, 0.2),
                  true_odometry, ODOMETRY_NOISE, None,
                  lambda a, b, z, n: gtsam.BetweenFactorPose2(a, b, gtsam.Pose2(*z), n),
                  loop_closure_pose2, lambda e, k: e.atPose2(k))


def build_pose3(n_steps: int | None = None, lag_steps: int = 10, seed: int = 0) -> Port:
    """``Pose3ISAM2Example``: prior on x1, odometry ``BetweenFactorPose3``, loop closures (module docstring)."""
    ex = example_module("Pose3ISAM2Example")
    prior_xyz_sigma, prior_rpy_sigma = 0.3, 5
    odometry_xyz_sigma, odometry_rpy_sigma = 0.2, 5
    PRIOR_NOISE = gtsam.noiseModel.Diagonal.Sigmas(np.array([prior_rpy_sigma * np.pi / 180] * 3
                                                            + [prior_xyz_sigma] * 3))
    ODOMETRY_NOISE = gtsam.noiseModel.Diagonal.Sigmas(np.array([odometry_rpy_sigma * np.pi / 180] * 3
                                                               + [odometry_xyz_sigma] * 3))
    true_poses = ex.create_poses()
    odometry_tf = [true_poses[i - 1].transformPoseTo(true_poses[i]) for i in range(1, len(true_poses))]
    means = [np.hstack((tf.rotation().rpy(), [tf.x(), tf.y(), tf.z()])) for tf in odometry_tf]

    def noisy_tf(z):
        return gtsam.Pose3(gtsam.Rot3.RzRyRx(z[:3]), z[3:6].reshape(-1, 1))

    first = true_poses[0].compose(gtsam.Pose3(gtsam.Rot3.Rodrigues(-0.1, 0.2, 0.25), gtsam.Point3(0.05, -0.10, 0.20)))
    return _build("Pose3ISAM2Example", n_steps or EXAMPLE_STEPS, lag_steps, seed,
                  gtsam.PriorFactorPose3(1, true_poses[0], PRIOR_NOISE), first,
                  lambda i: means[i % len(means)], ODOMETRY_NOISE, noisy_tf,
                  lambda a, b, z, n: gtsam.BetweenFactorPose3(a, b, z, n),
                  loop_closure_pose3, lambda e, k: e.atPose3(k))

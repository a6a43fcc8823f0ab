"""``ImuFactorISAM2Example`` and ``CombinedImuFactorExample`` as fixed-lag steps.

``ImuFactorISAM2Example`` (its own ``get_camera``, ``get_scenario``,
``preintegration_parameters``): a ``ConstantTwistScenario`` circle of radius 30 at 10 deg per
step (``delta_t = 1/18`` s), priors on ``X(0)``, ``V(0)`` and ``B(0)``, one noise-free
``ImuFactor`` per step from one integrated measurement, a new bias key every 5 steps with a
``BetweenFactorConstantBias``, initial poses ``scenario.pose(t).compose(DELTA)`` and
velocities ``n_velocity``; 80 steps, ``ISAM2()`` with default parameters. Step 0 inserts
``X(0)`` and ``X(1)`` (no factor touches ``X(1)`` until step 1), as the example does.
Stamps: ``X(i)``, ``V(i)`` at ``i delta_t``; a bias key at the latest step whose factors use
it (so the bias in use stays in the window); past step 80 the circle goes on.

``CombinedImuFactorExample`` (its own class: ``sick_twist`` scenario, biases, combined
preintegration parameters, ``dt = 0.01``): one ``CombinedImuFactor`` per second from 100
integrated measurements, priors on ``X(0), V(0), B(0)`` and, at the end, on
``X(T - 1), V(T - 1), B(T - 1)``; the initial values are the true states perturbed by the
example's random draws (``seed``). The example solves one batch with LM; the port updates once
per second (step ``k`` adds the factor from state ``k`` to ``k + 1`` and state ``k + 1``;
step 0 also the first priors and state 0; the last step the final priors) with states
stamped in seconds. ``T`` is ``n_steps`` (the example's default 12).
"""
from __future__ import annotations

import math
import warnings

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from sims.gtsam_ports.common import Port, Step, example_module, lag_time

__all__ = ["build_imu_isam2", "build_combined_imu"]


def build_imu_isam2(n_steps: int | None = None, lag_steps: int = 10, seed: int = 0,
                    x1_with_its_factor: bool = False) -> Port:
    """``ImuFactorISAM2Example`` (module docstring); ``seed`` is unused (no noise).

    ``x1_with_its_factor``: insert ``X(1)`` at step 1, with the first ``ImuFactor``, instead of at
    step 0 without any factor (which ``gtsam.BatchFixedLagSmoother`` rejects); nothing else changes.
    """
    ex = example_module("ImuFactorISAM2Example")
    n_steps = n_steps or 80
    radius = 30
    camera = ex.get_camera(radius)
    pose_0 = camera.pose()
    delta_t = 1.0 / 18
    angular_velocity = math.radians(180)
    scenario = ex.get_scenario(radius, pose_0, angular_velocity, delta_t)
    PARAMS, BIAS_COVARIANCE, DELTA = ex.preintegration_parameters()

    graph, initialEstimate, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1, 0.1, 0.1, 0.3, 0.3, 0.3]))
    graph.push_back(gtsam.PriorFactorPose3(X(0), pose_0, noise))
    biasKey = B(0)
    biasnoise = gtsam.noiseModel.Isotropic.Sigma(6, 0.1)
    graph.push_back(gtsam.PriorFactorConstantBias(biasKey, gtsam.imuBias.ConstantBias(), biasnoise))
    initialEstimate.insert(biasKey, gtsam.imuBias.ConstantBias())
    velnoise = gtsam.noiseModel.Isotropic.Sigma(3, 0.1)
    n_velocity = ex.vector3(0, angular_velocity * radius, 0)
    graph.push_back(gtsam.PriorFactorVector(V(0), n_velocity, velnoise))
    initialEstimate.insert(V(0), n_velocity)
    stamps.update({biasKey: 0.0, V(0): 0.0})
    accum = gtsam.PreintegratedImuMeasurements(PARAMS)
    steps = []
    for i in range(n_steps):
        t = i * delta_t
        if i == 0:
            initialEstimate.insert(X(0), pose_0.compose(DELTA))
            stamps[X(0)] = 0.0
            if not x1_with_its_factor:
                initialEstimate.insert(X(1), scenario.pose(delta_t).compose(DELTA))
                stamps[X(1)] = delta_t
        elif i >= 2 or x1_with_its_factor:
            initialEstimate.insert(X(i), scenario.pose(t).compose(DELTA))
            stamps[X(i)] = t
        if i > 0:
            if i % 5 == 0:
                biasKey += 1
                graph.add(gtsam.BetweenFactorConstantBias(biasKey - 1, biasKey, gtsam.imuBias.ConstantBias(),
                                                          BIAS_COVARIANCE))
                initialEstimate.insert(biasKey, gtsam.imuBias.ConstantBias())
            bRn = np.transpose(scenario.rotation(t).matrix())
            measuredAcc = scenario.acceleration_b(t) - np.dot(bRn, ex.n_gravity)
            measuredOmega = scenario.omega_b(t)
            accum.integrateMeasurement(measuredAcc, measuredOmega, delta_t)
            graph.add(gtsam.ImuFactor(X(i - 1), V(i - 1), X(i), V(i), biasKey, accum))
            initialEstimate.insert(V(i), n_velocity)
            stamps.update({V(i): t, biasKey: t})
            accum.resetIntegration()
        steps.append(Step(graph, initialEstimate, stamps))
        graph, initialEstimate, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
    name, note = (("ImuFactorISAM2Example_X1deferred", "X(1) inserted at step 1 with its factor (the example: step 0)")
                  if x1_with_its_factor else
                  ("ImuFactorISAM2Example", "X(1) inserted at step 0 without a factor, as the example"))
    return Port(name, steps, lag_time(lag_steps, delta_t), lag_steps, gtsam.ISAM2Params, 80,
                "bias keys re-stamped while in use; " + note)


def build_combined_imu(n_steps: int | None = None, lag_steps: int = 10, seed: int = 0) -> Port:
    """``CombinedImuFactorExample`` (module docstring): ``T = n_steps`` seconds; ``seed`` drives its noise."""
    import matplotlib.pyplot as plt

    mod = example_module("CombinedImuFactorExample")
    with warnings.catch_warnings():       # its constructor opens its IMU figure (set_tight_layout is deprecated)
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        ex = mod.CombinedImuFactorExample("sick_twist")
    plt.close("all")
    T = n_steps or 12
    rng = np.random.default_rng(seed)
    pim = gtsam.PreintegratedCombinedMeasurements(ex.params, ex.actualBias)

    def add_prior(i, graph):
        state = ex.scenario.navState(i)
        graph.push_back(gtsam.PriorFactorPose3(X(i), state.pose(), ex.priorNoise))
        graph.push_back(gtsam.PriorFactorVector(V(i), state.velocity(), ex.velNoise))
        graph.push_back(gtsam.PriorFactorConstantBias(B(i), ex.actualBias, ex.biasNoise))

    graph, initial, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
    i = 0
    initial_state_i = ex.scenario.navState(0)
    initial.insert(X(i), initial_state_i.pose())
    initial.insert(V(i), initial_state_i.velocity())
    initial.insert(B(i), ex.actualBias)
    stamps.update({X(0): 0.0, V(0): 0.0, B(0): 0.0})
    add_prior(0, graph)
    steps = []
    for k, t in enumerate(np.arange(0, T, ex.dt)):
        pim.integrateMeasurement(ex.runner.measuredSpecificForce(t), ex.runner.measuredAngularVelocity(t), ex.dt)
        if (k + 1) % int(1 / ex.dt) == 0:
            graph.push_back(gtsam.CombinedImuFactor(X(i), V(i), X(i + 1), V(i + 1), B(i), B(i + 1), pim))
            pim.resetIntegration()
            rotationNoise = gtsam.Rot3.Expmap(rng.standard_normal(3) * 0.1)
            translationNoise = gtsam.Point3(*rng.standard_normal(3) * 1)
            poseNoise = gtsam.Pose3(rotationNoise, translationNoise)
            actual_state_i = ex.scenario.navState(t + ex.dt)
            noisy_state_i = gtsam.NavState(actual_state_i.pose().compose(poseNoise),
                                           actual_state_i.velocity() + rng.standard_normal(3) * 0.1)
            noisy_bias_i = ex.actualBias + gtsam.imuBias.ConstantBias(rng.standard_normal(3) * 0.1,
                                                                      rng.standard_normal(3) * 0.1)
            initial.insert(X(i + 1), noisy_state_i.pose())
            initial.insert(V(i + 1), noisy_state_i.velocity())
            initial.insert(B(i + 1), noisy_bias_i)
            stamps.update({X(i + 1): float(i + 1), V(i + 1): float(i + 1), B(i + 1): float(i + 1)})
            i += 1
            if i == T:
                add_prior(T - 1, graph)
            steps.append(Step(graph, initial, stamps))
            graph, initial, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
    return Port("CombinedImuFactorExample", steps, lag_time(lag_steps, 1.0), lag_steps, gtsam.ISAM2Params, 12,
                "one update per second; the final priors on state T-1 in the last update")

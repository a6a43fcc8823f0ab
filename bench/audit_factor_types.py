"""Generality audit of the drop-in: every GTSAM factor and value type a user streams into a fixed-lag smoother.

For each case (a factor or value type of the gtsam wheel, or a noise model) a small streamed problem
is built from a seeded rng: a chain of ``N_STATES`` states stamped 0, 1, 2, ..., a gauge prior, the
factor type under test with noisy measurements, lag ``LAG`` (the first marginalization is at step 4).
The same ``update`` calls go to ``gtsam.BatchFixedLagSmoother`` (BFLS) and to
``fejgraph.FixedLagSmoother`` (``variant="fej"``, the default, and ``"standard"``), all with the
same tight ``LevenbergMarquardtParams``. Compared per step:

- status: an exception in one and not the other (the step and the message);
- ``pre``: max inf-norm of the local coordinates between the estimates (all keys), up to and including
  the first update that marginalizes (target 1e-6: the two solve the same problem);
- ``post``: the same after it (FEJ and BFLS legitimately differ at second order), and ``post/sigma``:
  the newest key's difference in units of its marginal standard deviation (BFLS's);
- ``cov``: relative Frobenius difference of ``marginalCovariance(newest)``: before the first
  marginalization (``cov_pre``) against GTSAM's ``Marginals`` of the same factors at fejgraph's
  estimate, after it (``cov_post``) against BFLS's (:func:`fejgraph.gtsam_smoothers.batch_fixed_lag_covariance`:
  the wheel's BFLS has no ``marginalCovariance``);
- ``cov_all``: the same for every key (landmarks, biases, calibrations), the step before;
- ``getters``: every typed ``calculateEstimate<Type>`` BFLS offers exists on fejgraph and returns
  the same value (1e-6, the step before the first marginalization); fejgraph's, and its
  ``calculateEstimate(key)``, equal its own ``calculateEstimate()`` entry (also at the last step);
- ``timestamps()`` equal at every step; ``getFactors()``: same size and holes before the first
  marginalization, with the same error at the same values.

    python bench/audit_factor_types.py                   # every case, the table
    python bench/audit_factor_types.py --cases Pose2 Imu  # names containing any of these
    python bench/audit_factor_types.py --markdown         # the table as markdown (docs/guide/drop-in.md)

``tests/fejgraph/fixed_lag/test_factor_types.py`` runs the same cases with assertions.
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from typing import Callable  # noqa: E402

import gtsam  # noqa: E402
import numpy as np  # noqa: E402
from gtsam.symbol_shorthand import B, C, E, K, L, P, V, X  # noqa: E402

import fejgraph  # noqa: E402
from custom_factors.values import value_type  # noqa: E402
from fejgraph.gtsam_smoothers import batch_fixed_lag_covariance, smoother_graph  # noqa: E402

N_STATES = 10
LAG = 3.5          # stamps 0, 1, ...: key 0 is marginalized in the update of stamp 4
FIRST_MARG_STEP = 4
SEED = 0


@dataclass
class Step:
    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    stamps: dict
    newest: int


@dataclass
class Case:
    name: str
    group: str
    build: Callable[[np.random.Generator], list]


CASES: list[Case] = []


def case(name: str, group: str):
    def deco(fn):
        CASES.append(Case(name, group, fn))
        return fn
    return deco


def tight_lm() -> gtsam.LevenbergMarquardtParams:
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(100)
    lm.setRelativeErrorTol(1e-12)
    lm.setAbsoluteErrorTol(1e-12)
    return lm


# ---------------------------------------------------------------------------- noise and truth
def iso(d: int, s: float):
    return gtsam.noiseModel.Isotropic.Sigma(d, s)


def diag(*s):
    return gtsam.noiseModel.Diagonal.Sigmas(np.array(s, float))


def pose2_truth(k: int) -> gtsam.Pose2:
    return gtsam.Pose2(0.6 * k, 0.3 * np.sin(0.4 * k), 0.15 * k)


def rot3_truth(k: int) -> gtsam.Rot3:
    return gtsam.Rot3.RzRyRx(0.03 * k, -0.02 * k, 0.12 * k)


def pose3_truth(k: int) -> gtsam.Pose3:
    return gtsam.Pose3(rot3_truth(k), np.array([0.6 * k, 0.3 * np.sin(0.4 * k), 0.05 * k]))


def retract(x, v):
    if isinstance(x, (float, int)):
        return float(x) + float(v[0])
    if isinstance(x, np.ndarray):
        return x + v
    return x.retract(v)


def between(a, b):
    if isinstance(a, (float, int)):
        return float(b) - float(a)
    if isinstance(a, np.ndarray):
        return b - a
    if isinstance(a, gtsam.imuBias.ConstantBias):
        return gtsam.imuBias.ConstantBias(b.accelerometer() - a.accelerometer(), b.gyroscope() - a.gyroscope())
    return a.between(b)


def measure(make, values: gtsam.Values, rng, sigma: float, dim: int):
    """A factor ``make(z)`` whose vector measurement ``z`` is its prediction at ``values`` plus noise.

    The prediction is read from the factor itself: with ``z = 0`` its unwhitened error is ``+-h(x)``."""
    e0 = np.asarray(make(np.zeros(dim)).unwhitenedError(values), float)
    for z in (e0, -e0):
        if np.abs(np.asarray(make(z).unwhitenedError(values))).max() < 1e-9:
            return make(z + rng.normal(0.0, sigma, dim))
    raise ValueError("measurement is not additive in the factor's error")


def noisy_unit3(u: gtsam.Unit3, rng, s: float) -> gtsam.Unit3:
    return u.retract(rng.normal(0.0, s, 2))


def noisy_rot2(r: gtsam.Rot2, rng, s: float) -> gtsam.Rot2:
    return gtsam.Rot2.fromAngle(r.theta() + rng.normal(0.0, s))


def truth_values(items) -> gtsam.Values:
    v = gtsam.Values()
    for k, x in items:
        v.insert(k, x)
    return v


# ---------------------------------------------------------------------------- a generic chain
def chain(rng, truth, dim: int, prior, betw, init_s: float = 0.05, meas_s: float = 0.02, extra=None, skip=True,
          n: int = N_STATES, key=X) -> list[Step]:
    """States ``key(k)`` with ``truth(k)``: ``prior`` on the first, ``betw`` between consecutive ones (and
    every second one when ``skip``), the initial values perturbed by ``init_s``; ``extra(k, rng, graph,
    values, stamps, truth_at)`` adds the factor type under test."""
    steps = []
    for k in range(n):
        g, v, ts = gtsam.NonlinearFactorGraph(), gtsam.Values(), {key(k): float(k)}
        v.insert(key(k), retract(truth(k), rng.normal(0.0, init_s, dim)))
        if k == 0:
            g.add(prior(key(0), truth(0)))
        else:
            for d in ((1, 2) if skip and k >= 2 else (1,)):
                z = retract(between(truth(k - d), truth(k)), rng.normal(0.0, meas_s, dim))
                g.add(betw(key(k - d), key(k), z))
        if extra is not None:
            extra(k, rng, g, v, ts)
        steps.append(Step(g, v, ts, key(k)))
    return steps


def lie_case(name: str, group: str, truth, dim: int, prior_cls: str, between_cls: str | None, sigma: float = 0.05):
    def build(rng):
        pr = getattr(gtsam, prior_cls)
        bt = getattr(gtsam, between_cls) if between_cls else None
        n = iso(dim, sigma)
        if bt is None:   # noisy priors only, the states linked by nothing
            return _priors_only(rng, truth, dim, pr, n)
        return chain(rng, truth, dim, lambda k, x: pr(k, x, iso(dim, 0.01)), lambda a, b, z: bt(a, b, z, n))
    CASES.append(Case(name, group, build))


def _priors_only(rng, truth, dim, pr, n) -> list[Step]:
    steps = []
    for k in range(N_STATES):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        v.insert(X(k), retract(truth(k), rng.normal(0.0, 0.05, dim)))
        g.add(pr(X(k), retract(truth(k), rng.normal(0, 0.02, dim)), n))
        steps.append(Step(g, v, {X(k): float(k)}, X(k)))
    return steps


# ---------------------------------------------------------------------------- value types: priors and betweens
lie_case("Pose2 Prior/Between", "values", pose2_truth, 3, "PriorFactorPose2", "BetweenFactorPose2")
lie_case("Pose3 Prior/Between", "values", pose3_truth, 6, "PriorFactorPose3", "BetweenFactorPose3")
lie_case("Rot2 Prior/Between", "values", lambda k: gtsam.Rot2.fromAngle(0.15 * k), 1, "PriorFactorRot2",
         "BetweenFactorRot2")
lie_case("Rot3 Prior/Between", "values", rot3_truth, 3, "PriorFactorRot3", "BetweenFactorRot3")
lie_case("Point2 Prior/Between", "values", lambda k: np.array([0.6 * k, np.sin(k)]), 2, "PriorFactorPoint2",
         "BetweenFactorPoint2")
lie_case("Point3 Prior/Between", "values", lambda k: np.array([0.6 * k, np.sin(k), 0.1 * k]), 3,
         "PriorFactorPoint3", "BetweenFactorPoint3")
lie_case("Double Prior/Between", "values", lambda k: 0.3 * k + np.sin(k), 1, "PriorFactorDouble",
         "BetweenFactorDouble")
for _d in range(1, 10):
    lie_case(f"Vector{_d} Prior/Between", "values", (lambda d: lambda k: np.sin(0.3 * k + np.arange(d)))(_d), _d,
             "PriorFactorVector", "BetweenFactorVector")
lie_case("NavState Prior/Between", "values", lambda k: gtsam.NavState(pose3_truth(k), np.array([0.6, 0.1, 0.05])),
         9, "PriorFactorNavState", "BetweenFactorNavState")
lie_case("ConstantBias Prior/Between", "values",
         lambda k: gtsam.imuBias.ConstantBias(np.array([0.1, -0.1, 0.05]) * np.cos(0.2 * k), np.array([0.01, 0.02, 0.0])),
         6, "PriorFactorConstantBias", "BetweenFactorConstantBias")
lie_case("Unit3 Prior", "values", lambda k: gtsam.Unit3(np.array([np.cos(0.2 * k), np.sin(0.2 * k), 0.3])), 2,
         "PriorFactorUnit3", None)
lie_case("SO3 Prior/Between", "values", lambda k: gtsam.SO3(rot3_truth(k).matrix()), 3, "PriorFactorSO3",
         "BetweenFactorSO3")
lie_case("Similarity2 Prior/Between", "values",
         lambda k: gtsam.Similarity2(gtsam.Rot2.fromAngle(0.1 * k), np.array([0.5 * k, 0.1]), 1.0 + 0.05 * k), 4,
         "PriorFactorSimilarity2", "BetweenFactorSimilarity2")
lie_case("Similarity3 Prior/Between", "values",
         lambda k: gtsam.Similarity3(rot3_truth(k), np.array([0.5 * k, 0.1, 0.0]), 1.0 + 0.05 * k), 7,
         "PriorFactorSimilarity3", "BetweenFactorSimilarity3")
lie_case("Gal3 Prior/Between", "values",
         lambda k: gtsam.Gal3(rot3_truth(k), np.array([0.5 * k, 0.1, 0.0]), np.array([0.5, 0.0, 0.1]), 0.1 * k), 10,
         "PriorFactorGal3", "BetweenFactorGal3")
lie_case("Cal3_S2 Prior", "values", lambda k: gtsam.Cal3_S2(500.0 + k, 480.0, 0.0, 320.0, 240.0), 5,
         "PriorFactorCal3_S2", None, sigma=1.0)
lie_case("EssentialMatrix Prior", "values",
         lambda k: gtsam.EssentialMatrix(rot3_truth(k), gtsam.Unit3(np.array([1.0, 0.1 * k, 0.0]))), 5,
         "PriorFactorEssentialMatrix", None)


# ---------------------------------------------------------------------------- Pose2 SLAM
def pose2_chain(rng, extra=None):
    return chain(rng, pose2_truth, 3, lambda k, x: gtsam.PriorFactorPose2(k, x, iso(3, 0.01)),
                 lambda a, b, z: gtsam.BetweenFactorPose2(a, b, z, diag(0.05, 0.05, 0.02)), extra=extra)


def landmarks2(j: int) -> np.ndarray:
    return np.array([0.6 * j + 0.3, 1.5 * (-1) ** j])


def landmark_extra(n_lm, first, views, insert_at, point, truth, observe, stamp=True, key=X):
    """``extra`` for :func:`chain`: landmark ``L(j)`` at ``point(j)`` is seen by frames ``first(j)`` to
    ``first(j) + views - 1``; it is inserted (with the observations so far) at its ``insert_at``-th view,
    as a front end does once it can triangulate; re-stamped whenever seen."""
    def extra(k, rng, g, v, ts):
        for j in range(n_lm):
            s0 = first(j)
            frames = [f for f in range(s0, s0 + views) if f < N_STATES]
            if len(frames) < insert_at or k not in frames or k < frames[insert_at - 1]:
                continue
            if k == frames[insert_at - 1]:
                v.insert(L(j), point(j) + rng.normal(0, 0.05, len(point(j))))
                obs = frames[:insert_at]
            else:
                obs = [k]
            for f in obs:
                g.add(observe(key(f), L(j), truth(f), point(j), rng))
            if stamp:
                ts[L(j)] = float(k)
    return extra


def pose2_landmarks(rng, observe, stamp=True, insert_at=2):
    """Pose2 chain; landmark ``L(j)`` (Point2) seen from poses ``j .. j+2``."""
    return pose2_chain(rng, landmark_extra(N_STATES, lambda j: j, 3, insert_at, landmarks2, pose2_truth, observe,
                                           stamp))


@case("BearingRangeFactor2D", "pose2")
def _(rng):
    return pose2_landmarks(rng, lambda x, l, p, q, rng: gtsam.BearingRangeFactor2D(
        x, l, noisy_rot2(p.bearing(q), rng, 0.01), p.range(q) + rng.normal(0, 0.02), diag(0.01, 0.02)))


@case("BearingFactor2D", "pose2")
def _(rng):
    return pose2_landmarks(rng, lambda x, l, p, q, rng: gtsam.BearingFactor2D(
        x, l, noisy_rot2(p.bearing(q), rng, 0.01), iso(1, 0.01)))


@case("RangeFactor2D", "pose2")
def _(rng):
    return pose2_landmarks(rng, lambda x, l, p, q, rng: gtsam.RangeFactor2D(x, l, p.range(q) + rng.normal(0, 0.02),
                                                                            iso(1, 0.02)), insert_at=3)


@case("BearingRangeFactor2D, landmarks without timestamps", "pose2")
def _(rng):
    return pose2_landmarks(rng, lambda x, l, p, q, rng: gtsam.BearingRangeFactor2D(
        x, l, noisy_rot2(p.bearing(q), rng, 0.01), p.range(q) + rng.normal(0, 0.02), diag(0.01, 0.02)), stamp=False)


def pose2_pairs(rng, make):
    def extra(k, rng, g, v, ts):
        if k:
            g.add(make(X(k - 1), X(k), pose2_truth(k - 1), pose2_truth(k), rng))
    return pose2_chain(rng, extra)


@case("RangeFactorPose2", "pose2")
def _(rng):
    return pose2_pairs(rng, lambda a, b, p, q, rng: gtsam.RangeFactorPose2(a, b, p.range(q.translation()) + rng.normal(0, 0.01),
                                                                           iso(1, 0.01)))


@case("BearingFactorPose2", "pose2")
def _(rng):
    return pose2_pairs(rng, lambda a, b, p, q, rng: gtsam.BearingFactorPose2(
        a, b, noisy_rot2(p.bearing(q.translation()), rng, 0.01), iso(1, 0.01)))


@case("BearingRangeFactorPose2", "pose2")
def _(rng):
    return pose2_pairs(rng, lambda a, b, p, q, rng: gtsam.BearingRangeFactorPose2(
        a, b, noisy_rot2(p.bearing(q.translation()), rng, 0.01), p.range(q.translation()) + rng.normal(0, 0.01), diag(0.01, 0.01)))


@case("RangeFactorWithTransform2D", "pose2")
def _(rng):
    bTs = gtsam.Pose2(0.1, 0.05, 0.2)
    return pose2_landmarks(rng, lambda x, l, p, q, rng: gtsam.RangeFactorWithTransform2D(
        x, l, p.compose(bTs).range(q) + rng.normal(0, 0.01), iso(1, 0.01), bTs), insert_at=3)


def pose2_unary(rng, make, dim, sigma):
    def extra(k, rng, g, v, ts):
        vals = truth_values([(X(k), pose2_truth(k))])
        g.add(measure(lambda z: make(X(k), z), vals, rng, sigma, dim))
    return pose2_chain(rng, extra)


@case("PoseTranslationPrior2D", "pose2")
def _(rng):
    return pose2_unary(rng, lambda k, z: gtsam.PoseTranslationPrior2D(k, z, iso(2, 0.05)), 2, 0.05)


@case("PoseRotationPrior2D", "pose2")
def _(rng):
    def extra(k, rng, g, v, ts):
        g.add(gtsam.PoseRotationPrior2D(X(k), gtsam.Pose2(0, 0, pose2_truth(k).theta() + rng.normal(0, 0.02)),
                                        iso(1, 0.02)))
    return pose2_chain(rng, extra)


@case("MagPoseFactorPose2", "pose2")
def _(rng):
    return pose2_unary(rng, lambda k, z: gtsam.MagPoseFactorPose2(k, z, 1.5, np.array([1.0, 0.2]),
                                                                  np.array([0.05, -0.02]), iso(2, 0.02)), 2, 0.02)


# ---------------------------------------------------------------------------- Pose3
def pose3_chain(rng, extra=None, n=N_STATES):
    return chain(rng, pose3_truth, 6, lambda k, x: gtsam.PriorFactorPose3(k, x, iso(6, 0.01)),
                 lambda a, b, z: gtsam.BetweenFactorPose3(a, b, z, diag(0.01, 0.01, 0.01, 0.05, 0.05, 0.05)),
                 extra=extra, n=n)


def landmarks3(j: int) -> np.ndarray:
    return np.array([0.6 * (j // 2) + 0.2 * (j % 2), 1.2 * (-1) ** j, 5.0 + 0.3 * (j % 3)])


def landmark3(per_frame: int):
    def pt(j):
        f = j // per_frame
        return np.array([0.6 * f + 0.25 * (j % per_frame) - 0.2, 0.8 * np.sin(1.7 * j), 5.0 + 0.7 * np.cos(2.3 * j)])
    return pt


def pose3_landmarks(rng, observe, per_frame=2, views=3, insert_at=2, extra_values=None):
    """Pose3 chain; ``per_frame`` landmarks (Point3, 4-6 m ahead along +z) enter per frame, each seen by
    ``views`` frames, inserted at their ``insert_at``-th view."""
    lm = landmark_extra(per_frame * N_STATES, lambda j: j // per_frame, views, insert_at, landmark3(per_frame),
                        pose3_truth, observe)

    def extra(k, rng, g, v, ts):
        if extra_values is not None:
            extra_values(k, rng, g, v, ts)
        lm(k, rng, g, v, ts)
    return pose3_chain(rng, extra)


@case("BearingRangeFactor3D", "pose3")
def _(rng):
    return pose3_landmarks(rng, lambda x, l, p, q, rng: gtsam.BearingRangeFactor3D(
        x, l, noisy_unit3(p.bearing(q), rng, 0.005), p.range(q) + rng.normal(0, 0.02), diag(0.005, 0.005, 0.02)))


@case("BearingFactor3D", "pose3")
def _(rng):
    return pose3_landmarks(rng, lambda x, l, p, q, rng: gtsam.BearingFactor3D(
        x, l, noisy_unit3(p.bearing(q), rng, 0.005), iso(2, 0.005)))


@case("RangeFactor3D", "pose3")
def _(rng):
    return pose3_landmarks(rng, lambda x, l, p, q, rng: gtsam.RangeFactor3D(x, l, p.range(q) + rng.normal(0, 0.01),
                                                                            iso(1, 0.01)), per_frame=3, views=4, insert_at=4)


def pose3_pairs(rng, make):
    def extra(k, rng, g, v, ts):
        if k:
            g.add(make(X(k - 1), X(k), pose3_truth(k - 1), pose3_truth(k), rng))
    return pose3_chain(rng, extra)


@case("RangeFactorPose3", "pose3")
def _(rng):
    return pose3_pairs(rng, lambda a, b, p, q, rng: gtsam.RangeFactorPose3(a, b, p.range(q) + rng.normal(0, 0.01),
                                                                           iso(1, 0.01)))


@case("BearingRangeFactorPose3", "pose3")
def _(rng):
    return pose3_pairs(rng, lambda a, b, p, q, rng: gtsam.BearingRangeFactorPose3(
        a, b, noisy_unit3(p.bearing(q.translation()), rng, 0.005), p.range(q) + rng.normal(0, 0.01),
        diag(0.005, 0.005, 0.01)))


def pose3_unary(rng, make, dim, sigma, extra_values=None):
    def extra(k, rng, g, v, ts):
        if extra_values is not None:
            extra_values(k, rng, g, v, ts)
        vals = truth_values([(X(k), pose3_truth(k))])
        g.add(measure(lambda z: make(X(k), z), vals, rng, sigma, dim))
    return pose3_chain(rng, extra)


LEVER = np.array([0.3, -0.1, 0.2])


@case("GPSFactor", "pose3")
def _(rng):
    return pose3_unary(rng, lambda k, z: gtsam.GPSFactor(k, z, iso(3, 0.1)), 3, 0.1)


@case("GPSFactorArm", "pose3")
def _(rng):
    return pose3_unary(rng, lambda k, z: gtsam.GPSFactorArm(k, z, LEVER, iso(3, 0.1)), 3, 0.1)


@case("PoseTranslationPrior3D", "pose3")
def _(rng):
    return pose3_unary(rng, lambda k, z: gtsam.PoseTranslationPrior3D(k, z, iso(3, 0.1)), 3, 0.1)


@case("PoseRotationPrior3D", "pose3")
def _(rng):
    def extra(k, rng, g, v, ts):
        g.add(gtsam.PoseRotationPrior3D(X(k), rot3_truth(k).retract(rng.normal(0, 0.01, 3)), iso(3, 0.01)))
    return pose3_chain(rng, extra)


@case("AttitudeFactorPose3", "pose3")
def _(rng):
    nref = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
    def extra(k, rng, g, v, ts):
        b = gtsam.Unit3(rot3_truth(k).unrotate(nref.point3()))
        g.add(gtsam.AttitudeFactorPose3(X(k), nref, iso(2, 0.01), noisy_unit3(b, rng, 0.01)))
    return pose3_chain(rng, extra)


@case("MagPoseFactorPose3", "pose3")
def _(rng):
    return pose3_unary(rng, lambda k, z: gtsam.MagPoseFactorPose3(k, z, 0.5, np.array([0.6, 0.0, -0.8]),
                                                                  np.array([0.01, 0.0, 0.02]), iso(3, 0.01)), 3, 0.01)


@case("KnownLandmarkFactorPose3", "pose3")
def _(rng):
    wl = np.array([2.0, 1.0, 3.0])
    return pose3_unary(rng, lambda k, z: gtsam.KnownLandmarkFactorPose3(k, wl, z, iso(3, 0.02)), 3, 0.02)


@case("BarometricFactor (+ Double bias, re-stamped)", "pose3")
def _(rng):
    def extra(k, rng, g, v, ts):
        if k == 0:
            v.insert(B(0), 0.0)
            g.add(gtsam.PriorFactorDouble(B(0), 0.0, iso(1, 1.0)))
        g.add(gtsam.BarometricFactor(X(k), B(0), 101.3 - 0.001 * pose3_truth(k).z() + rng.normal(0, 1e-3),
                                     iso(1, 0.5)))
        ts[B(0)] = float(k)
    return pose3_chain(rng, extra)


@case("OrientedPlane3Factor (+ OrientedPlane3 values)", "pose3")
def _(rng):
    planes = [gtsam.OrientedPlane3(gtsam.Unit3(np.array([0.0, 0.0, -1.0])), -6.0),
              gtsam.OrientedPlane3(gtsam.Unit3(np.array([0.0, 1.0, 0.2])), 3.0),
              gtsam.OrientedPlane3(gtsam.Unit3(np.array([1.0, 0.0, 0.1])), 12.0)]
    def extra(k, rng, g, v, ts):
        for j, pl in enumerate(planes):
            if k == 0:
                v.insert(P(j), pl.retract(rng.normal(0, 0.02, 3)))
            z = pl.transform(pose3_truth(k)).retract(rng.normal(0, 0.005, 3)).planeCoefficients()
            g.add(gtsam.OrientedPlane3Factor(z, gtsam.noiseModel.Gaussian.Covariance(np.eye(3) * 0.005 ** 2), X(k),
                                             P(j)))
            ts[P(j)] = float(k)
    return pose3_chain(rng, extra)


# ---------------------------------------------------------------------------- Rot3 / Rot2
def rot3_chain(rng, extra=None):
    return chain(rng, rot3_truth, 3, lambda k, x: gtsam.PriorFactorRot3(k, x, iso(3, 0.01)),
                 lambda a, b, z: gtsam.BetweenFactorRot3(a, b, z, iso(3, 0.02)), extra=extra)


@case("AttitudeFactorRot3", "rot")
def _(rng):
    nref = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
    def extra(k, rng, g, v, ts):
        b = gtsam.Unit3(rot3_truth(k).unrotate(nref.point3()))
        g.add(gtsam.AttitudeFactorRot3(X(k), nref, iso(2, 0.01), noisy_unit3(b, rng, 0.01)))
    return rot3_chain(rng, extra)


@case("RotateFactor", "rot")
def _(rng):
    def extra(k, rng, g, v, ts):
        Z = gtsam.Rot3.RzRyRx(0.3, 0.1, -0.2)
        R = rot3_truth(k)
        g.add(gtsam.RotateFactor(X(k), (R.compose(Z).compose(R.inverse())).retract(rng.normal(0, 0.01, 3)), Z,
                                 iso(3, 0.01)))
    return rot3_chain(rng, extra)


@case("RotateDirectionsFactor", "rot")
def _(rng):
    def extra(k, rng, g, v, ts):
        cz = gtsam.Unit3(np.array([0.2, 1.0, 0.3]))
        ip = gtsam.Unit3(rot3_truth(k).rotate(cz.point3()))
        g.add(gtsam.RotateDirectionsFactor(X(k), noisy_unit3(ip, rng, 0.01), cz, iso(2, 0.01)))
    return rot3_chain(rng, extra)


@case("MagFactor1 (Rot3)", "rot")
def _(rng):
    d = gtsam.Unit3(np.array([0.6, 0.0, -0.8]))
    def extra(k, rng, g, v, ts):
        vals = truth_values([(X(k), rot3_truth(k))])
        g.add(measure(lambda z: gtsam.MagFactor1(X(k), z, 0.5, d, np.array([0.01, 0.0, 0.0]), iso(3, 0.01)), vals,
                      rng, 0.01, 3))
    return rot3_chain(rng, extra)


@case("MagFactor (Rot2)", "rot")
def _(rng):
    d = gtsam.Unit3(np.array([0.6, 0.0, -0.8]))
    truth = lambda k: gtsam.Rot2.fromAngle(0.15 * k)  # noqa: E731

    def extra(k, rng, g, v, ts):
        vals = truth_values([(X(k), truth(k))])
        g.add(measure(lambda z: gtsam.MagFactor(X(k), z, 0.5, d, np.array([0.01, 0.0, 0.0]), iso(3, 0.01)), vals,
                      rng, 0.01, 3))
    return chain(rng, truth, 1, lambda k, x: gtsam.PriorFactorRot2(k, x, iso(1, 0.01)),
                 lambda a, b, z: gtsam.BetweenFactorRot2(a, b, z, iso(1, 0.02)), extra=extra)


# ---------------------------------------------------------------------------- NavState
def nav_truth(k):
    return gtsam.NavState(pose3_truth(k), np.array([0.6, 0.1, 0.05]))


def nav_chain(rng, extra=None):
    return chain(rng, nav_truth, 9, lambda k, x: gtsam.PriorFactorNavState(k, x, iso(9, 0.01)),
                 lambda a, b, z: gtsam.BetweenFactorNavState(a, b, z, iso(9, 0.05)), extra=extra)


@case("GPSFactor2 (NavState)", "navstate")
def _(rng):
    def extra(k, rng, g, v, ts):
        vals = truth_values([(X(k), nav_truth(k))])
        g.add(measure(lambda z: gtsam.GPSFactor2(X(k), z, iso(3, 0.1)), vals, rng, 0.1, 3))
    return nav_chain(rng, extra)


@case("GPSFactor2Arm (NavState)", "navstate")
def _(rng):
    def extra(k, rng, g, v, ts):
        vals = truth_values([(X(k), nav_truth(k))])
        g.add(measure(lambda z: gtsam.GPSFactor2Arm(X(k), z, LEVER, iso(3, 0.1)), vals, rng, 0.1, 3))
    return nav_chain(rng, extra)


@case("AttitudeFactorNavState", "navstate")
def _(rng):
    nref = gtsam.Unit3(np.array([0.0, 0.0, 1.0]))
    def extra(k, rng, g, v, ts):
        b = gtsam.Unit3(rot3_truth(k).unrotate(nref.point3()))
        g.add(gtsam.AttitudeFactorNavState(X(k), nref, iso(2, 0.01), noisy_unit3(b, rng, 0.01)))
    return nav_chain(rng, extra)


@case("ConstantVelocityFactor (NavState)", "navstate")
def _(rng):
    def extra(k, rng, g, v, ts):
        if k:
            g.add(gtsam.ConstantVelocityFactor(X(k - 1), X(k), 1.0, iso(9, 0.1)))
    return nav_chain(rng, extra)


# ---------------------------------------------------------------------------- IMU
GRAVITY = 9.81
IMU_DT, IMU_N = 0.01, 20          # 20 samples of 10 ms between states


def imu_params():
    p = gtsam.PreintegrationParams.MakeSharedU(GRAVITY)
    p.setAccelerometerCovariance(np.eye(3) * 0.02 ** 2)
    p.setGyroscopeCovariance(np.eye(3) * 0.002 ** 2)
    p.setIntegrationCovariance(np.eye(3) * 1e-8)
    return p


def combined_params():
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(GRAVITY)
    p.setAccelerometerCovariance(np.eye(3) * 0.02 ** 2)
    p.setGyroscopeCovariance(np.eye(3) * 0.002 ** 2)
    p.setIntegrationCovariance(np.eye(3) * 1e-8)
    p.setBiasAccCovariance(np.eye(3) * 0.001 ** 2)
    p.setBiasOmegaCovariance(np.eye(3) * 0.0001 ** 2)
    return p


BIAS_TRUE = gtsam.imuBias.ConstantBias(np.array([0.05, -0.03, 0.02]), np.array([0.002, -0.001, 0.003]))
ACC_B, GYRO_B = np.array([0.3, 0.2, GRAVITY + 0.1]), np.array([0.05, -0.03, 0.2])


def imu_stream(rng, make_pim):
    """Noisy constant body-frame acceleration and rate (plus the bias), integrated into ``make_pim()`` per
    interval; the truth is the noiseless preintegration's prediction."""
    truth = [gtsam.NavState(gtsam.Pose3(), np.array([1.0, 0.0, 0.0]))]
    pims = [None]
    for k in range(1, N_STATES):
        exact, noisy = make_pim(), make_pim()
        for _ in range(IMU_N):
            exact.integrateMeasurement(ACC_B + BIAS_TRUE.accelerometer(), GYRO_B + BIAS_TRUE.gyroscope(), IMU_DT)
            noisy.integrateMeasurement(ACC_B + BIAS_TRUE.accelerometer() + rng.normal(0, 0.02, 3),
                                       GYRO_B + BIAS_TRUE.gyroscope() + rng.normal(0, 0.002, 3), IMU_DT)
        truth.append(exact.predict(truth[-1], BIAS_TRUE))
        pims.append(noisy)
    return truth, pims


def imu_pim(bias_hat=gtsam.imuBias.ConstantBias()):
    return gtsam.PreintegratedImuMeasurements(imu_params(), bias_hat)


def imu_case(rng, factor: str, gps: bool = False):
    make = (lambda: gtsam.PreintegratedCombinedMeasurements(combined_params(), gtsam.imuBias.ConstantBias())) \
        if factor == "combined" else imu_pim
    truth, pims = imu_stream(rng, make)
    nav = factor == "imu2"
    steps = []
    bias_noise = iso(6, 0.001)
    for k in range(N_STATES):
        g, v, ts = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        x = truth[k]
        xi = x.retract(rng.normal(0, 0.02, 9))
        if nav:
            v.insert(X(k), xi)
            ts[X(k)] = float(k)
        else:
            v.insert(X(k), xi.pose())
            v.insert(V(k), xi.velocity())
            ts[X(k)] = ts[V(k)] = float(k)
        v.insert(B(k), BIAS_TRUE.retract(rng.normal(0, 0.005, 6)))
        ts[B(k)] = float(k)
        if k == 0:
            if nav:
                g.add(gtsam.PriorFactorNavState(X(0), x, iso(9, 0.01)))
            else:
                g.add(gtsam.PriorFactorPose3(X(0), x.pose(), iso(6, 0.01)))
                g.add(gtsam.PriorFactorVector(V(0), x.velocity(), iso(3, 0.01)))
            g.add(gtsam.PriorFactorConstantBias(B(0), BIAS_TRUE, iso(6, 0.05)))
        else:
            if factor == "imu":
                g.add(gtsam.ImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), pims[k]))
            elif factor == "imu2":
                g.add(gtsam.ImuFactor2(X(k - 1), X(k), B(k - 1), pims[k]))
            else:
                g.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), pims[k]))
            if factor != "combined":
                g.add(gtsam.BetweenFactorConstantBias(B(k - 1), B(k), gtsam.imuBias.ConstantBias(), bias_noise))
        if gps:
            g.add(gtsam.GPSFactor(X(k), x.position() + rng.normal(0, 0.1, 3), iso(3, 0.1)))
        steps.append(Step(g, v, ts, X(k)))
    return steps


@case("ImuFactor (Pose3, velocity Vector3, ConstantBias)", "imu")
def _(rng):
    return imu_case(rng, "imu")


@case("ImuFactor + GPSFactor", "imu")
def _(rng):
    return imu_case(rng, "imu", gps=True)


@case("ImuFactor2 (NavState)", "imu")
def _(rng):
    return imu_case(rng, "imu2")


@case("CombinedImuFactor", "imu")
def _(rng):
    return imu_case(rng, "combined")


@case("AHRSFactor (Rot3, Rot3, bias Vector3)", "imu")
def _(rng):
    params = gtsam.PreintegratedRotationParams()
    params.setGyroscopeCovariance(np.eye(3) * 0.002 ** 2)
    gyro_bias = np.array([0.002, -0.001, 0.003])
    truth = [gtsam.Rot3()]
    pims = [None]
    for k in range(1, N_STATES):
        pim = gtsam.PreintegratedAhrsMeasurements(params, np.zeros(3))
        for _ in range(IMU_N):
            pim.integrateMeasurement(GYRO_B + gyro_bias + rng.normal(0, 0.002, 3), IMU_DT)
        truth.append(truth[-1].compose(gtsam.Rot3.Expmap(GYRO_B * IMU_DT * IMU_N)))
        pims.append(pim)
    steps = []
    for k in range(N_STATES):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        v.insert(X(k), truth[k].retract(rng.normal(0, 0.02, 3)))
        v.insert(B(k), gyro_bias + rng.normal(0, 0.002, 3))
        if k == 0:
            g.add(gtsam.PriorFactorRot3(X(0), truth[0], iso(3, 0.01)))
            g.add(gtsam.PriorFactorVector(B(0), gyro_bias, iso(3, 0.01)))
        else:
            g.add(gtsam.AHRSFactor(X(k - 1), X(k), B(k - 1), pims[k]))
            g.add(gtsam.BetweenFactorVector(B(k - 1), B(k), np.zeros(3), iso(3, 1e-4)))
        steps.append(Step(g, v, {X(k): float(k), B(k): float(k)}, X(k)))
    return steps


# ---------------------------------------------------------------------------- vision
K_S2 = gtsam.Cal3_S2(500.0, 480.0, 0.0, 320.0, 240.0)
K_DS2 = gtsam.Cal3DS2(500.0, 480.0, 0.0, 320.0, 240.0, -0.2, 0.05, 0.001, -0.002)
K_UNI = gtsam.Cal3Unified(500.0, 480.0, 0.0, 320.0, 240.0, -0.2, 0.05, 0.001, -0.002, 0.3)
K_FISH = gtsam.Cal3Fisheye(500.0, 480.0, 0.0, 320.0, 240.0, -0.01, 0.002, 0.001, -0.001)
K_BUNDLER = gtsam.Cal3Bundler(500.0, -0.1, 0.01, 320.0, 240.0)
K_STEREO = gtsam.Cal3_S2Stereo(500.0, 480.0, 0.0, 320.0, 240.0, 0.2)
PIX = 1.0


def projection_case(rng, cls, cal, camera_cls, per_frame=3, noise=None):
    noise = noise or iso(2, PIX)
    return pose3_landmarks(rng, lambda x, l, p, q, rng: cls(camera_cls(p, cal).project(q) + rng.normal(0, PIX, 2),
                                                            noise, x, l, cal), per_frame=per_frame)


@case("GenericProjectionFactorCal3_S2", "vision")
def _(rng):
    return projection_case(rng, gtsam.GenericProjectionFactorCal3_S2, K_S2, gtsam.PinholeCameraCal3_S2)


@case("GenericProjectionFactorCal3DS2", "vision")
def _(rng):
    return projection_case(rng, gtsam.GenericProjectionFactorCal3DS2, K_DS2, gtsam.PinholeCameraCal3DS2)


@case("GenericProjectionFactorCal3Unified", "vision")
def _(rng):
    return projection_case(rng, gtsam.GenericProjectionFactorCal3Unified, K_UNI, gtsam.PinholeCameraCal3Unified)


@case("GenericProjectionFactorCal3Fisheye", "vision")
def _(rng):
    return projection_case(rng, gtsam.GenericProjectionFactorCal3Fisheye, K_FISH, gtsam.PinholeCameraCal3Fisheye)


def stereo_observe(noise):
    def observe(x, l, p, q, rng):
        z = gtsam.StereoCamera(p, K_STEREO).project(q).vector() + rng.normal(0, PIX, 3)
        return gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(*z), noise, x, l, K_STEREO)
    return observe


@case("GenericStereoFactor3D", "vision")
def _(rng):
    return pose3_landmarks(rng, stereo_observe(iso(3, PIX)), per_frame=3)


@case("GenericStereoFactor3D, Schur path (30 landmarks/frame)", "vision")
def _(rng):
    return pose3_landmarks(rng, stereo_observe(iso(3, PIX)), per_frame=30)


@case("GenericStereoFactor3D Huber, Schur path", "vision")
def _(rng):
    return pose3_landmarks(rng, stereo_observe(gtsam.noiseModel.Robust.Create(
        gtsam.noiseModel.mEstimator.Huber.Create(1.345), iso(3, PIX))), per_frame=30)


@case("GenericProjectionFactorCal3_S2 Cauchy, Schur path", "vision")
def _(rng):
    return projection_case(rng, gtsam.GenericProjectionFactorCal3_S2, K_S2, gtsam.PinholeCameraCal3_S2, per_frame=30,
                           noise=gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(2.0),
                                                                iso(2, PIX)))


@case("GeneralSFMFactor2Cal3_S2 (Cal3_S2 variable, no timestamp)", "vision")
def _(rng):
    def calib(k, rng, g, v, ts):
        if k == 0:
            v.insert(K(0), gtsam.Cal3_S2(510.0, 470.0, 0.0, 325.0, 236.0))
            g.add(gtsam.PriorFactorCal3_S2(K(0), K_S2, diag(20.0, 20.0, 1e-3, 10.0, 10.0)))
    return pose3_landmarks(rng, lambda x, l, p, q, rng: gtsam.GeneralSFMFactor2Cal3_S2(
        gtsam.PinholeCameraCal3_S2(p, K_S2).project(q) + rng.normal(0, PIX, 2), iso(2, PIX), x, l, K(0)),
        per_frame=4, extra_values=calib)


@case("GeneralSFMFactor2Cal3DS2 (Cal3DS2 variable, re-stamped)", "vision")
def _(rng):
    def calib(k, rng, g, v, ts):
        if k == 0:
            v.insert(K(0), gtsam.Cal3DS2(505.0, 475.0, 0.0, 322.0, 238.0, -0.19, 0.05, 0.001, -0.002))
            g.add(gtsam.PriorFactorCal3DS2(K(0), K_DS2, diag(10.0, 10.0, 1e-3, 5.0, 5.0, 0.01, 0.01, 1e-4, 1e-4)))
        ts[K(0)] = float(k)
    return pose3_landmarks(rng, lambda x, l, p, q, rng: gtsam.GeneralSFMFactor2Cal3DS2(
        gtsam.PinholeCameraCal3DS2(p, K_DS2).project(q) + rng.normal(0, PIX, 2), iso(2, PIX), x, l, K(0)),
        per_frame=4, extra_values=calib)


@case("GeneralSFMFactorCal3_S2 (PinholeCameraCal3_S2 values)", "vision")
def _(rng):
    cams = lambda k: gtsam.PinholeCameraCal3_S2(pose3_truth(k), K_S2)  # noqa: E731
    prior_noise = diag(*([0.05] * 6 + [1.0, 1.0, 1e-3, 1.0, 1.0]))
    lm = landmark_extra(4 * N_STATES, lambda j: j // 4, 3, 2, landmark3(4), cams, lambda c, l, cam, q, rng:
                        gtsam.GeneralSFMFactorCal3_S2(cam.project(q) + rng.normal(0, PIX, 2), iso(2, PIX), c, l),
                        key=C)
    steps = []
    for k in range(N_STATES):
        g, v, ts = gtsam.NonlinearFactorGraph(), gtsam.Values(), {C(k): float(k)}
        v.insert(C(k), cams(k).retract(np.concatenate([rng.normal(0, 0.02, 6), rng.normal(0, 0.5, 5)])))
        g.add(gtsam.PriorFactorPinholeCameraCal3_S2(C(k), cams(k), iso(11, 1e-3) if k == 0 else prior_noise))
        lm(k, rng, g, v, ts)
        steps.append(Step(g, v, ts, C(k)))
    return steps


@case("SmartProjectionPoseFactorCal3_S2", "vision")
def _(rng):
    per_frame, views = 6, 3

    def pt(j):
        f = j // per_frame
        return np.array([0.6 * f + 0.25 * (j % per_frame) - 0.6, 0.8 * np.sin(1.7 * j), 5.0 + 0.7 * np.cos(2.3 * j)])

    def extra(k, rng, g, v, ts):
        for j in range(per_frame * N_STATES):      # a landmark's factor, complete, once its last frame is in
            frames = [f for f in range(j // per_frame - views + 1, j // per_frame + 1) if f >= 0]
            if frames[-1] != k or len(frames) < 2:
                continue
            sf = gtsam.SmartProjectionPoseFactorCal3_S2(iso(2, PIX), K_S2)
            for f in frames:
                sf.add(gtsam.PinholeCameraCal3_S2(pose3_truth(f), K_S2).project(pt(j)) + rng.normal(0, PIX, 2), X(f))
            g.add(sf)
    return pose3_chain(rng, extra)


@case("TriangulationFactorCal3_S2 (Point3 only)", "vision")
def _(rng):
    steps = []
    for k in range(N_STATES):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        q = np.array([0.5 * k, 0.3, 5.0])
        v.insert(L(k), q + rng.normal(0, 0.05, 3))
        for f in range(3):
            cam = gtsam.PinholeCameraCal3_S2(pose3_truth(k + f), K_S2)
            g.add(gtsam.TriangulationFactorCal3_S2(cam, cam.project(q) + rng.normal(0, PIX, 2), iso(2, PIX), L(k)))
        steps.append(Step(g, v, {L(k): float(k)}, L(k)))
    return steps


@case("EssentialMatrixFactor (EssentialMatrix values)", "vision")
def _(rng):
    steps = []
    for k in range(N_STATES):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        a, b = pose3_truth(k), pose3_truth(k + 1)
        rel = a.between(b)
        Et = gtsam.EssentialMatrix(rel.rotation(), gtsam.Unit3(rel.translation()))
        v.insert(E(k), Et.retract(rng.normal(0, 0.02, 5)))
        for j in range(8):
            q = np.array([0.6 * k + 0.3 * j - 1.0, np.sin(j), 5.0 + 0.5 * np.cos(j)])
            pa, pb = a.transformTo(q), b.transformTo(q)
            g.add(gtsam.EssentialMatrixFactor(E(k), pa[:2] / pa[2] + rng.normal(0, 1e-3, 2),
                                              pb[:2] / pb[2] + rng.normal(0, 1e-3, 2), iso(1, 1e-3)))
        steps.append(Step(g, v, {E(k): float(k)}, E(k)))
    return steps


# ---------------------------------------------------------------------------- more factor types
@case("PseudorangeFactor (GNSS: Point3 receiver, Double clock bias)", "gnss")
def _(rng):
    sats = [2.0e7 * np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])
            for a, e in ((0.1, 0.9), (1.3, 0.6), (2.5, 0.8), (3.7, 0.5), (4.9, 1.1), (5.8, 0.4))]
    pos = lambda k: np.array([10.0 * k, 2.0 * np.sin(k), 0.1 * k])  # noqa: E731
    clock = lambda k: 1e-6 + 1e-8 * k  # noqa: E731

    def extra(k, rng, g, v, ts):
        v.insert(B(k), clock(k) + rng.normal(0, 1e-9))
        ts[B(k)] = float(k)
        g.add(gtsam.BetweenFactorDouble(B(k - 1), B(k), 1e-8, iso(1, 1e-9)) if k else
              gtsam.PriorFactorDouble(B(0), clock(0), iso(1, 1e-8)))
        vals = truth_values([(X(k), pos(k)), (B(k), clock(k))])
        for sat in sats:
            g.add(measure(lambda z, sat=sat: gtsam.PseudorangeFactor(X(k), B(k), float(z[0]), sat, 0.0, iso(1, 1.0)),
                          vals, rng, 1.0, 1))
    return chain(rng, pos, 3, lambda k, x: gtsam.PriorFactorPoint3(k, x, iso(3, 10.0)),
                 lambda a, b, z: gtsam.BetweenFactorPoint3(a, b, z, iso(3, 0.5)), init_s=1.0, meas_s=0.5, extra=extra,
                 skip=False)


@case("FrobeniusBetweenFactorPose3", "pose3")
def _(rng):
    return chain(rng, pose3_truth, 6, lambda k, x: gtsam.PriorFactorPose3(k, x, iso(6, 0.01)),
                 lambda a, b, z: gtsam.FrobeniusBetweenFactorPose3(a, b, z, iso(16, 0.02)))


@case("Robust Cauchy loop closures (BetweenFactorPose3, Diagonal inside)", "pose3")
def _(rng):
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(1.0),
                                           diag(0.01, 0.01, 0.01, 0.05, 0.05, 0.05))

    def extra(k, rng, g, v, ts):
        if k >= 3:
            z = between(pose3_truth(k - 3), pose3_truth(k)).retract(rng.normal(0, 0.02, 6))
            if k == 6:
                z = z.retract(np.array([0.3, 0.0, 0.0, 1.0, 0.0, 0.0]))     # a false loop closure
            g.add(gtsam.BetweenFactorPose3(X(k - 3), X(k), z, noise))
    return pose3_chain(rng, extra)


@case("OrientedPlane3DirectionPrior (+ OrientedPlane3Factor)", "pose3")
def _(rng):
    plane = gtsam.OrientedPlane3(gtsam.Unit3(np.array([0.3, 0.2, -1.0])), -6.0)

    def extra(k, rng, g, v, ts):
        if k == 0:
            v.insert(P(0), plane.retract(rng.normal(0, 0.02, 3)))
            g.add(gtsam.OrientedPlane3DirectionPrior(P(0), plane.planeCoefficients(),
                                                     gtsam.noiseModel.Gaussian.Covariance(np.eye(2) * 0.01 ** 2)))
        z = plane.transform(pose3_truth(k)).retract(rng.normal(0, 0.005, 3)).planeCoefficients()
        g.add(gtsam.OrientedPlane3Factor(z, gtsam.noiseModel.Gaussian.Covariance(np.eye(3) * 0.005 ** 2), X(k), P(0)))
        ts[P(0)] = float(k)
    return pose3_chain(rng, extra)


@case("GeneralSFMFactor2Cal3Bundler (Cal3Bundler variable, re-stamped)", "vision")
def _(rng):
    def calib(k, rng, g, v, ts):
        if k == 0:
            v.insert(K(0), gtsam.Cal3Bundler(505.0, -0.09, 0.01, 320.0, 240.0))
            g.add(gtsam.PriorFactorCal3Bundler(K(0), K_BUNDLER, diag(10.0, 0.01, 0.001)))
        ts[K(0)] = float(k)
    return pose3_landmarks(rng, lambda x, l, p, q, rng: gtsam.GeneralSFMFactor2Cal3Bundler(
        gtsam.PinholeCameraCal3Bundler(p, K_BUNDLER).project(q) + rng.normal(0, PIX, 2), iso(2, PIX), x, l, K(0)),
        per_frame=4, extra_values=calib)


@case("KarcherMeanFactorPose3 gauge (a NonlinearFactor, not a NoiseModelFactor)", "user")
def _(rng):
    steps = pose3_chain(rng)
    g0 = gtsam.NonlinearFactorGraph()
    g0.add(gtsam.KarcherMeanFactorPose3([X(0)], 6, 1e4))
    steps[0].graph = g0
    return steps


# ---------------------------------------------------------------------------- noise models
OUTLIER_STEPS = (3, 6)


def robust_pose2(rng, est):
    noise = gtsam.noiseModel.Robust.Create(est, iso(3, 0.05))

    def extra(k, rng, g, v, ts):
        if k >= 1:
            z = between(pose2_truth(k - 1), pose2_truth(k)).retract(rng.normal(0, 0.05, 3))
            if k in OUTLIER_STEPS:
                z = z.retract(np.array([0.5, -0.4, 0.3]))
            g.add(gtsam.BetweenFactorPose2(X(k - 1), X(k), z, noise))
    return pose2_chain(rng, extra)


_ME = gtsam.noiseModel.mEstimator
for _name, _make in (("Huber", lambda: _ME.Huber.Create(1.345)), ("Cauchy", lambda: _ME.Cauchy.Create(0.5)),
                     ("Tukey", lambda: _ME.Tukey.Create(4.685)), ("GemanMcClure", lambda: _ME.GemanMcClure.Create(1.0)),
                     ("DCS", lambda: _ME.DCS.Create(1.0)), ("Fair", lambda: _ME.Fair.Create(1.3998)),
                     ("Welsch", lambda: _ME.Welsch.Create(2.9846)),
                     ("L2WithDeadZone", lambda: _ME.L2WithDeadZone.Create(0.5)),
                     ("TruncatedLeastSquares", lambda: _ME.TruncatedLeastSquares.Create(3.0)),
                     ("AsymmetricCauchy", lambda: _ME.AsymmetricCauchy.Create(0.5)),
                     ("AsymmetricTukey", lambda: _ME.AsymmetricTukey.Create(4.685))):
    CASES.append(Case(f"Robust {_name} (BetweenFactorPose2, 2 outliers)", "noise",
                      (lambda make: lambda rng: robust_pose2(rng, make()))(_make)))


@case("Gaussian full covariance (BetweenFactorPose3)", "noise")
def _(rng):
    A = rng.normal(0, 1, (6, 6))
    cov = 1e-4 * (A @ A.T + 6 * np.eye(6))
    def extra(k, rng, g, v, ts):
        if k:
            z = between(pose3_truth(k - 1), pose3_truth(k)).retract(rng.multivariate_normal(np.zeros(6), cov))
            g.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), z, gtsam.noiseModel.Gaussian.Covariance(cov)))
    return pose3_chain(rng, extra)


@case("Unit noise (PriorFactorPoint3)", "noise")
def _(rng):
    return chain(rng, lambda k: np.array([0.6 * k, np.sin(k), 0.1 * k]), 3,
                 lambda k, x: gtsam.PriorFactorPoint3(k, x, gtsam.noiseModel.Unit.Create(3)),
                 lambda a, b, z: gtsam.BetweenFactorPoint3(a, b, z, iso(3, 0.05)))


@case("Constrained.All gauge prior (Pose2)", "noise")
def _(rng):
    return chain(rng, pose2_truth, 3, lambda k, x: gtsam.PriorFactorPose2(k, x, gtsam.noiseModel.Constrained.All(3)),
                 lambda a, b, z: gtsam.BetweenFactorPose2(a, b, z, diag(0.05, 0.05, 0.02)))


@case("Constrained.MixedSigmas prior (Pose2, theta hard)", "noise")
def _(rng):
    return chain(rng, pose2_truth, 3, lambda k, x: gtsam.PriorFactorPose2(
        k, x, gtsam.noiseModel.Constrained.MixedSigmas(np.full(3, 1e3), np.array([0.01, 0.01, 0.0]))),
        lambda a, b, z: gtsam.BetweenFactorPose2(a, b, z, diag(0.05, 0.05, 0.02)))


# ---------------------------------------------------------------------------- user-built factors
@case("CustomFactor (Point2 between)", "user")
def _(rng):
    def betw2(a, b, z):
        return gtsam.CustomFactor(iso(2, 0.05), [a, b],
                                  lambda this, v, H, z=z: _cb_between(v, H, a, b, z))
    return chain(rng, lambda k: np.array([0.6 * k, np.sin(k)]), 2,
                 lambda k, x: gtsam.PriorFactorPoint2(k, x, iso(2, 0.01)), betw2)


def _cb_between(v, H, a, b, z):
    xa, xb = v.atVector(a), v.atVector(b)
    if H is not None:
        H[0], H[1] = -np.eye(len(xa)), np.eye(len(xa))
    return xb - xa - z


@case("CustomFactor (Pose2-Point2 range, nonlinear)", "user")
def _(rng):
    def observe(x, l, p, q, rng):
        r = p.range(q) + rng.normal(0, 0.02)

        def err(this, v, H, x=x, l=l, r=r):
            pp, qq = v.atPose2(x), v.atPoint2(l)
            Hp, Hq = np.zeros((1, 3), order="F"), np.zeros((1, 2), order="F")
            e = np.array([pp.range(qq, Hp, Hq) - r])
            if H is not None:
                H[0], H[1] = Hp, Hq
            return e
        return gtsam.CustomFactor(iso(1, 0.02), [x, l], err)
    return pose2_landmarks(rng, observe)


@case("LinearContainerFactor gauge prior (user-built, Pose3)", "user")
def _(rng):
    steps = pose3_chain(rng)
    g0 = steps[0].graph
    lin_point = truth_values([(X(0), pose3_truth(0))])
    jf = gtsam.JacobianFactor(X(0), np.eye(6) / 0.01, np.zeros(6), gtsam.noiseModel.Unit.Create(6))
    new = gtsam.NonlinearFactorGraph()
    new.add(gtsam.LinearContainerFactor(jf, lin_point))
    for i in range(1, g0.size()):
        new.add(g0.at(i))
    steps[0].graph = new
    return steps


@case("LinearContainerFactor Hessian between (user-built, Point3)", "user")
def _(rng):
    truth = lambda k: np.array([0.6 * k, np.sin(k), 0.1 * k])  # noqa: E731

    def betw(a, b, z):
        lp = truth_values([(a, np.zeros(3)), (b, z)])
        jf = gtsam.JacobianFactor(a, -np.eye(3) / 0.05, b, np.eye(3) / 0.05, np.zeros(3), gtsam.noiseModel.Unit.Create(3))
        return gtsam.LinearContainerFactor(gtsam.HessianFactor(jf), lp)
    return chain(rng, truth, 3, lambda k, x: gtsam.PriorFactorPoint3(k, x, iso(3, 0.01)), betw)




# ---------------------------------------------------------------------------- the run
@dataclass
class Record:
    name: str
    group: str
    variant: str
    status: str = "ok"                 #: ok | "fejgraph error at step k: ..." | "GTSAM error ..." | "both raise ..."
    gtsam_error: str = ""
    ours_error: str = ""
    error_step: int = -1
    pre: float = 0.0                   #: max estimate difference up to the first marginalization (inclusive)
    post: float = 0.0                  #: after it
    post_sigma: float = 0.0            #: newest key's difference / its marginal sigma (BFLS), after
    cov_pre: float = 0.0
    cov_all: float = 0.0               #: every key's covariance, the step before the first marginalization
    cov_post: float = 0.0
    getters: list = field(default_factory=list)      #: problems with typed getters
    timestamps_ok: bool = True
    keys_ok: bool = True               #: the same keys in the window as BFLS at every step
    factors_ok: bool = True            #: getFactors(): BFLS's layout and error up to the first marginalization
    layout_post: bool = True           #: getFactors(): BFLS's slot layout after it (FEJ folds priors: may differ)
    finite: bool = True
    steps: int = 0
    marginalized: bool = False
    ms_ours: float = 0.0
    ms_bfls: float = 0.0


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"[:160]


def _diff(a: gtsam.Values, b: gtsam.Values, keys) -> float:
    if not keys:
        return 0.0
    d = a.extract(keys).localCoordinates(b.extract(keys)).vector()
    return float(np.abs(d).max()) if d.size else 0.0


def _key_diff(a: gtsam.Values, b: gtsam.Values, key) -> np.ndarray:
    return np.asarray(a.extract([key]).localCoordinates(b.extract([key])).at(key), float)


def _same(x, y, tol: float) -> bool:
    if hasattr(x, "equals"):
        return bool(x.equals(y, tol))
    return bool(np.allclose(np.asarray(x, float), np.asarray(y, float), atol=tol, rtol=0))


def _check_getters(ours, ref, rec: Record, cross: bool) -> None:
    """Every typed getter of BFLS exists on fejgraph and returns fejgraph's own ``calculateEstimate()``
    entry; ``cross``: and BFLS's value (1e-6, before any marginalization)."""
    est_ours, est_ref = ours.calculateEstimate(), ref.calculateEstimate()
    for k in est_ref.keys():
        if not est_ours.exists(k):
            continue
        t = value_type(est_ref, k)
        getter = f"calculateEstimate{t}"
        own = getattr(est_ours, f"at{t}")(k)
        if not _same(ours.calculateEstimate(k), own, 1e-12):      # calculateEstimate(key): the typed value
            rec.getters.append(f"calculateEstimate({t} key)")
        if not hasattr(ref, getter):
            t_ours = getattr(ours, getter)(k)          # fejgraph has one for every Values accessor
            if not _same(t_ours, getattr(est_ours, f"at{t}")(k), 1e-12):
                rec.getters.append(f"{getter}(own)")
            continue
        try:
            a = getattr(ours, getter)(k)
        except Exception as exc:   # noqa: BLE001 - recorded
            rec.getters.append(f"{getter}: {_first_line(exc)}")
            continue
        if (cross and not _same(a, getattr(ref, getter)(k), 1e-6 * max(1.0, _scale(a)))) or \
                not _same(a, getattr(est_ours, f"at{t}")(k), 1e-12):
            rec.getters.append(f"{getter} differs")


def _scale(x) -> float:
    try:
        return float(np.abs(np.asarray(x if not hasattr(x, "vector") else x.vector(), float)).max())
    except (TypeError, ValueError):
        return 1.0


def _factors_equal(ours, ref, est, error: bool) -> bool:
    """The same slot layout (size, holes); ``error``: the same total error at ``est`` too."""
    fo, fr = ours.getFactors(), ref.getFactors()
    if fo.size() != fr.size():
        return False
    for i in range(fr.size()):
        if (fo.at(i) is None) != (fr.at(i) is None):
            return False
    return not error or math.isclose(fo.error(est), fr.error(est), rel_tol=1e-9, abs_tol=1e-12)


def _marginal(ref, values: gtsam.Values, key: int) -> np.ndarray:
    """GTSAM's ``Marginals`` of BFLS's factors at ``values`` (before any marginalization they are the
    user's factors: the covariance fejgraph must give at its own estimate, free of the two LM loops'
    stopping points)."""
    C = np.asarray(gtsam.Marginals(smoother_graph(ref), values).marginalCovariance(key))
    return 0.5 * (C + C.T)


def _all_covariances(ours, ref, values: gtsam.Values) -> float:
    """Max relative difference of ``marginalCovariance`` over every key against GTSAM's ``Marginals``."""
    M = gtsam.Marginals(smoother_graph(ref), values)
    worst = 0.0
    for k in values.keys():
        C_ref = np.asarray(M.marginalCovariance(k))
        C = ours.marginalCovariance(k)
        worst = max(worst, float(np.linalg.norm(C - 0.5 * (C_ref + C_ref.T)) / max(np.linalg.norm(C_ref), 1e-300)))
    return worst


def run_case(c: Case, variant: str = "fej", seed: int = SEED, covariances: bool = True) -> Record:
    """Run ``c`` through BFLS and ``fejgraph.FixedLagSmoother(variant=variant)`` with the same calls."""
    rec = Record(c.name, c.group, variant)
    steps = c.build(np.random.default_rng(seed))
    ref = gtsam.BatchFixedLagSmoother(LAG, tight_lm())
    ours = fejgraph.FixedLagSmoother(LAG, tight_lm(), variant=variant)
    t_ours = t_ref = 0.0
    for s, st in enumerate(steps):
        err_ref = err_ours = None
        t0 = time.perf_counter()
        try:
            ref.update(st.graph, st.values, st.stamps)
        except Exception as exc:   # noqa: BLE001 - recorded
            err_ref = exc
        t1 = time.perf_counter()
        try:
            ours.update(st.graph, st.values, st.stamps)
        except Exception as exc:   # noqa: BLE001 - recorded
            err_ours = exc
        t2 = time.perf_counter()
        t_ref, t_ours = t_ref + (t1 - t0), t_ours + (t2 - t1)
        if err_ref is not None or err_ours is not None:
            rec.error_step = s
            rec.gtsam_error = _first_line(err_ref) if err_ref is not None else ""
            rec.ours_error = _first_line(err_ours) if err_ours is not None else ""
            rec.status = ("both raise" if err_ref is not None and err_ours is not None
                          else "GTSAM error" if err_ref is not None else "fejgraph error")
            break
        rec.steps = s + 1
        est_ref, est_ours = ref.calculateEstimate(), ours.calculateEstimate()
        keys = [k for k in est_ref.keys() if est_ours.exists(k)]
        if len(keys) != est_ref.size() or est_ours.size() != est_ref.size():
            rec.keys_ok = False
        d = _diff(est_ours, est_ref, keys)
        rec.finite &= bool(np.isfinite(d))
        pre = s <= FIRST_MARG_STEP
        rec.marginalized |= not pre
        if not _factors_equal(ours, ref, est_ref, s < FIRST_MARG_STEP):
            if s < FIRST_MARG_STEP:
                rec.factors_ok = False
            else:
                rec.layout_post = False
        if s == FIRST_MARG_STEP - 1:
            _check_getters(ours, ref, rec, True)
            if covariances:
                rec.cov_all = _all_covariances(ours, ref, est_ours)
        if pre:
            rec.pre = max(rec.pre, d)
        else:
            rec.post = max(rec.post, d)
        if dict(ours.timestamps()) != dict(ref.timestamps()):
            rec.timestamps_ok = False
        if covariances and est_ref.exists(st.newest):
            try:
                C_ref = _marginal(ref, est_ours, st.newest) if pre else batch_fixed_lag_covariance(ref, st.newest)
            except Exception:   # noqa: BLE001 - GTSAM cannot: nothing to compare
                C_ref = None
            if C_ref is not None:
                C = ours.marginalCovariance(st.newest)
                rel = float(np.linalg.norm(C - C_ref) / max(np.linalg.norm(C_ref), 1e-300))
                rec.finite &= bool(np.all(np.isfinite(C)))
                if pre:
                    rec.cov_pre = max(rec.cov_pre, rel)
                else:
                    rec.cov_post = max(rec.cov_post, rel)
                    sig = np.sqrt(np.clip(np.diag(C_ref), 1e-300, None))
                    dk = _key_diff(est_ours, est_ref, st.newest)
                    rec.post_sigma = max(rec.post_sigma, float(np.abs(dk / sig).max()))
    if rec.steps:
        _check_getters(ours, ref, rec, rec.steps <= FIRST_MARG_STEP)
    rec.ms_ours, rec.ms_bfls = 1e3 * t_ours / max(rec.steps, 1), 1e3 * t_ref / max(rec.steps, 1)
    return rec


def verdict(r: Record) -> str:
    if r.status == "both raise":
        return f"both raise (step {r.error_step})"
    if r.status != "ok":
        return f"{r.status} at step {r.error_step}"
    bad = []
    if r.pre > 1e-6:
        bad.append(f"pre {r.pre:.1e}")
    if r.cov_pre > 1e-6 or r.cov_all > 1e-6:
        bad.append(f"cov {max(r.cov_pre, r.cov_all):.1e}")
    if r.getters:
        bad.append("getters")
    if not r.timestamps_ok:
        bad.append("timestamps")
    if not r.keys_ok:
        bad.append("keys")
    if not r.factors_ok:
        bad.append("getFactors")
    if not r.layout_post:
        bad.append("slots after marg.")
    if not r.finite:
        bad.append("not finite")
    return "ok" if not bad else "differs: " + ", ".join(bad)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", nargs="*", help="run the cases whose name contains any of these")
    ap.add_argument("--variants", nargs="*", default=["fej", "standard"])
    ap.add_argument("--markdown", action="store_true", help="print the table as markdown")
    ap.add_argument("--seed", type=int, default=SEED)
    args = ap.parse_args(argv)
    cases = [c for c in CASES if not args.cases or any(s.lower() in c.name.lower() for s in args.cases)]
    recs = []
    for c in cases:
        for v in args.variants:
            try:
                r = run_case(c, v, args.seed)
            except Exception as exc:   # noqa: BLE001 - a builder bug: shown, not hidden
                r = Record(c.name, c.group, v, status=f"bench error: {_first_line(exc)}")
            recs.append(r)
            if not args.markdown:
                print(f"{c.name[:58]:58s} {v:8s} {verdict(r):34s} pre {r.pre:8.1e} post {r.post:8.1e} "
                      f"post/sig {r.post_sigma:7.1e} cov {r.cov_pre:7.1e}/{r.cov_post:7.1e} "
                      f"ms {r.ms_ours:6.1f}/{r.ms_bfls:6.1f} {r.ours_error or r.gtsam_error}", flush=True)
    if args.markdown:
        print("| case | variant | result | pre-marg. max diff | post-marg. max diff (newest / sigma) | cov rel. diff pre / post |")
        print("|---|---|---|---|---|---|")
        for r in recs:
            note = verdict(r)
            if r.status != "ok":
                note += f": {r.ours_error or r.gtsam_error}"
            print(f"| {r.name} | {r.variant} | {note} | {r.pre:.1e} | {r.post:.1e} ({r.post_sigma:.1e}) | "
                  f"{r.cov_pre:.1e} / {r.cov_post:.1e} |")
    bad = sum(verdict(r) != "ok" and r.status != "both raise" for r in recs)
    print(f"{len(recs)} runs, {bad} not ok", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

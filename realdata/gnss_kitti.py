"""GNSS/INS fixed-lag smoothing on KITTI's IMU and GPS (the gtsam wheel's ``IMUKittiExampleGPS`` data).

Data: ``KittiEquivBiasedImu.txt`` (100 Hz accelerometer and gyroscope), its ``_metadata.txt``
(noise densities, bias random walks; IMU frame = body frame) and ``KittiGps_converted.txt``
(1 Hz positions in a local frame, 470 fixes over 468 s), read by GTSAM's own example loader
(``gtsam.examples.IMUKittiExampleGPS.loadKittiData``, as ``sims.gtsam_ports.kitti_gps``).

Factors, all native GTSAM, fed to :class:`fejgraph.FixedLagSmoother` one GPS epoch per update:

- per GPS epoch ``i`` the states ``X(i)`` (Pose3), ``V(i)`` (velocity), ``B(i)`` (bias), stamped
  with the fix's time (seconds from the first used fix);
- ``ImuFactor(X(i-1), V(i-1), X(i), V(i), B(i-1))`` preintegrating the IMU samples between the
  two fix times with the example's ``PreintegrationParams`` (``MakeSharedU(9.8)``, its covariances);
- ``BetweenFactorConstantBias(B(i-1), B(i))`` with sigmas ``sqrt(n_total) sigma_b`` (GTSAM's
  example: ``n_total`` the IMU samples preintegrated so far, ``sigma_b`` the metadata's bias
  sigmas, so the walk loosens as the drive goes on); ``bias_walk="interval"``: ``sqrt(n_i) sigma_b``,
  ``n_i`` the samples of that epoch (a per-sample random walk at the metadata's rate);
- ``GPSFactor(X(i), z_i)`` with isotropic ``gps_sigma_m`` (default the example's: variance 0.07 m^2),
  for every ``gps_every``-th fix not withheld by an outage (:mod:`.gnss_holdout`);
- the example's priors on ``X, V, B`` of the first epoch (no information on the rotation).

Initial values: during the first ``init_epochs`` epochs (held until the first update, as the
example does, so that the heading becomes observable) the GPS position, a finite-difference
velocity and the gyro-integrated rotation; afterwards the IMU prediction
``pim.predict(NavState(x, v), b)`` from the latest estimate. Each update's process time is
measured around ``FixedLagSmoother.update`` only; then the latest pose's marginal covariance is
queried (at every withheld fix, and every ``covariance_every``-th update for the figures; NaN
between). A variant whose update raises is recorded (``status``) and stopped; the others go on.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Callable, Sequence

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from fejgraph.errors import ConfigError
from fejgraph.io.kitti_gnss import KittiGnssData, kitti_example_records, load_kitti_gnss
from fejgraph.validation import check_numbers, parse_names
from fejgraph.variants import Variant
from realdata.gnss_holdout import Outage, nis_position, plan_outages, position_covariance_world

__all__ = ["KittiGnssData", "GnssConfig", "GnssRun", "load_kitti_gnss", "gnss_outages", "run_gnss_variant",
           "VARIANTS", "DEFAULT_VARIANTS", "EXAMPLE_GPS_VARIANCE", "check_variants", "kitti_example_records", "smoother_params"]

#: GPS position variance of GTSAM's example (``Precisions(1 / 0.07)``) [m^2].
EXAMPLE_GPS_VARIANCE = 0.07
VARIANTS: tuple[str, ...] = ("fej", "standard", "fixed", "batch", "lock-batch", "lock-incremental")
DEFAULT_VARIANTS: tuple[str, ...] = ("fej", "standard", "lock-batch", "lock-incremental", "batch")


@dataclass(frozen=True)
class GnssConfig:
    """Settings of a GNSS/INS run (defaults: the example's noise, 10 epochs in the window, 3 outages of 30 s)."""

    lag_s: float = 9.5                 #: smoother lag [s]: 10 epochs at 1 Hz, (10 - 0.5) s (GTSAM: stamp < latest - lag)
    gps_sigma_m: float = math.sqrt(EXAMPLE_GPS_VARIANCE)   #: GPSFactor sigma per axis [m]
    gps_every: int = 1                 #: use every k-th fix (the example: 10)
    init_epochs: int = 20              #: epochs held before the first update (the example: 2 * gps_skip)
    bias_walk: str = "example"         #: ``example`` sqrt(n_total) sigma_b per epoch (GTSAM's example), ``interval`` sqrt(n_i)
    n_outages: int = 3                 #: GPS outages
    outage_s: float = 30.0             #: length of each outage [s]
    first_epoch: int = 1               #: first GPS fix used (the example's ``first_gps_pose``)
    max_epochs: int | None = None      #: use at most this many fixes from ``first_epoch`` (None: all)
    solver: str = "cholesky"           #: ``cholesky`` (GTSAM's default) or ``qr`` (multifrontal QR, every variant)
    covariance_every: int = 5          #: query the latest pose's covariance every k-th update (and at every withheld fix)

    def __post_init__(self):
        check_numbers(self, positive=("lag_s", "gps_sigma_m", "gps_every", "max_epochs", "covariance_every"),
                      non_negative=("init_epochs", "n_outages", "outage_s", "first_epoch"))
        if self.bias_walk not in ("interval", "example"):
            raise ConfigError(f"GnssConfig.bias_walk must be 'interval' or 'example', got {self.bias_walk!r}")
        if self.solver not in ("cholesky", "qr"):
            raise ConfigError(f"GnssConfig.solver must be 'cholesky' or 'qr', got {self.solver!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def _epochs(data: KittiGnssData, cfg: GnssConfig) -> np.ndarray:
    last = len(data.gps_t) if cfg.max_epochs is None else min(len(data.gps_t), cfg.first_epoch + cfg.max_epochs)
    idx = np.arange(cfg.first_epoch, last)
    if idx.size < cfg.init_epochs + 2:
        raise ConfigError(f"{idx.size} GPS fixes from epoch {cfg.first_epoch}: fewer than init_epochs + 2 = "
                          f"{cfg.init_epochs + 2}")
    return idx


def gnss_outages(data: KittiGnssData, cfg: GnssConfig) -> tuple[float, list[Outage]]:
    """``(t0, outages)``: the time origin (first used fix) and the outages on the run's time line,
    spread over the epochs after the first update."""
    idx = _epochs(data, cfg)
    t = data.gps_t[idx] - data.gps_t[idx[0]]
    return float(data.gps_t[idx[0]]), plan_outages(float(t[cfg.init_epochs]), float(t[-1]), cfg.n_outages,
                                                   cfg.outage_s)


@dataclass
class GnssRun:
    """One variant over the drive: per update (one GPS epoch each) the latest state and its covariance."""

    variant: str
    status: str                        #: ``completed`` or ``failed at update k (epoch i, x<i>): ...``
    epoch: np.ndarray                  #: (n,) GPS index of the latest epoch of each update
    t: np.ndarray                      #: (n,) its stamp [s from t0]
    p: np.ndarray                      #: (n, 3) latest position estimate (world)
    R: np.ndarray                      #: (n, 3, 3) latest orientation (world from body)
    P_pos: np.ndarray                  #: (n, 3, 3) world-frame position covariance ``R P_vv R^T`` (NaN: not queried / failed)
    z: np.ndarray                      #: (n, 3) the GPS fix of that epoch (used or withheld)
    withheld: np.ndarray               #: (n,) the fix was withheld (outage)
    used: np.ndarray                   #: (n,) a GPSFactor for this fix reached the smoother
    update_cpu_ms: np.ndarray          #: (n,) process time of ``update`` [ms]
    update_wall_ms: np.ndarray         #: (n,) wall time of ``update`` [ms]
    nis: np.ndarray                    #: (n,) NIS of the fix against the latest estimate (see gnss_holdout; NaN: no covariance)
    gps_sigma_m: float = 0.0
    covariance_errors: int = 0         #: updates whose covariance query raised (P_pos NaN there)

    @property
    def completed(self) -> bool:
        return self.status == "completed"

    @property
    def err_m(self) -> np.ndarray:
        return np.linalg.norm(self.z - self.p, axis=1)

    def arrays(self) -> dict:
        return {k: getattr(self, k) for k in ("epoch", "t", "p", "R", "P_pos", "z", "withheld", "used",
                                              "update_cpu_ms", "update_wall_ms", "nis")}


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:300]}" if text else type(exc).__name__


def smoother_params(variant: str, solver: str = "cholesky"):
    """GTSAM's default settings of the variant's smoother, with ``solver``'s factorization: LM parameters
    (``MULTIFRONTAL_QR`` for ``qr``), for ``lock-incremental`` ``ISAM2Params`` (factorization ``QR``)."""
    if variant == "lock-incremental":
        p = gtsam.ISAM2Params()
        if solver == "qr":
            p.setFactorization("QR")
        return p
    p = gtsam.LevenbergMarquardtParams()
    if solver == "qr":
        p.setLinearSolverType("MULTIFRONTAL_QR")
    return p


def _make_smoother(variant: str, lag: float, solver: str = "cholesky"):
    from fejgraph.fixed_lag import FixedLagSmoother

    return FixedLagSmoother(lag, smoother_params(variant, solver), variant=Variant.parse(variant))


def run_gnss_variant(data: KittiGnssData, variant: str, cfg: GnssConfig = GnssConfig(),
                     make_smoother: Callable[[str, float], object] | None = None,
                     progress: Callable[[int, int], None] | None = None) -> GnssRun:
    """Run ``variant`` (:data:`VARIANTS`) over the drive (module docstring).

    ``make_smoother(variant, lag)`` (default :class:`fejgraph.FixedLagSmoother` with
    :func:`smoother_params`) returns the smoother; anything with its ``update``,
    ``calculateEstimate`` and ``marginalCovariance`` works.
    """
    if make_smoother is None:
        make_smoother = lambda v, lag: _make_smoother(v, lag, cfg.solver)  # noqa: E731
    idx = _epochs(data, cfg)
    t0, outages = gnss_outages(data, cfg)
    t_all = data.gps_t[idx] - t0
    held = np.zeros(len(t_all), bool)
    for o in outages:
        held |= o.contains(t_all)
    use = ~held & ((idx - cfg.first_epoch) % cfg.gps_every == 0)
    gps_cov = cfg.gps_sigma_m ** 2 * np.eye(3)
    gps_noise = gtsam.noiseModel.Isotropic.Sigma(3, cfg.gps_sigma_m)
    smoother = make_smoother(variant, cfg.lag_s)
    rec = {k: [] for k in ("epoch", "t", "p", "R", "P_pos", "z", "withheld", "used", "update_cpu_ms",
                           "update_wall_ms", "nis")}
    status, cov_errors = "completed", 0

    i0 = int(idx[0])
    pose = gtsam.Pose3(gtsam.Rot3(), data.gps_p[i0])
    vel, bias = np.zeros(3), gtsam.imuBias.ConstantBias()
    factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    factors.addPriorPose3(X(i0), pose, gtsam.noiseModel.Diagonal.Precisions(np.array([0, 0, 0, 1, 1, 1.0])))
    factors.addPriorVector(V(i0), vel, gtsam.noiseModel.Diagonal.Sigmas(np.full(3, 1000.0)))
    factors.addPriorConstantBias(B(i0), bias, gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1] * 3 + [5e-5] * 3)))
    if use[0]:
        factors.push_back(gtsam.GPSFactor(X(i0), data.gps_p[i0], gps_noise))
    values.insert(X(i0), pose)
    values.insert(V(i0), vel)
    values.insert(B(i0), bias)
    stamps = {X(i0): 0.0, V(i0): 0.0, B(i0): 0.0}
    nav = gtsam.NavState(pose, vel)
    j = int(np.searchsorted(data.imu_t, data.gps_t[i0], side="left"))
    n_total = 0
    n_updates = 0
    for n, i in enumerate(idx[1:], start=1):
        i = int(i)
        t_prev, t_i = data.gps_t[i - 1], data.gps_t[i]
        pim = gtsam.PreintegratedImuMeasurements(data.imu_params, bias)
        n_i = 0
        while j < len(data.imu_t) and data.imu_t[j] <= t_i:
            if data.imu_t[j] >= t_prev:
                pim.integrateMeasurement(data.acc[j], data.gyro[j], data.imu_dt[j])
                n_i += 1
            j += 1
        n_total += n_i
        walk = math.sqrt(n_i if cfg.bias_walk == "interval" else n_total)
        factors.push_back(gtsam.ImuFactor(X(i - 1), V(i - 1), X(i), V(i), B(i - 1), pim))
        factors.push_back(gtsam.BetweenFactorConstantBias(
            B(i - 1), B(i), gtsam.imuBias.ConstantBias(),
            gtsam.noiseModel.Diagonal.Sigmas(walk * np.array([data.acc_bias_sigma] * 3 + [data.gyro_bias_sigma] * 3))))
        if use[n]:
            factors.push_back(gtsam.GPSFactor(X(i), data.gps_p[i], gps_noise))
        pred = pim.predict(nav, bias)
        if n <= cfg.init_epochs:      # before the first update: GPS position and velocity, gyro rotation
            v_gps = (data.gps_p[i] - data.gps_p[i - 1]) / max(t_i - t_prev, 1e-3)
            pred = gtsam.NavState(gtsam.Pose3(pred.pose().rotation(), data.gps_p[i]), v_gps)
        values.insert(X(i), pred.pose())
        values.insert(V(i), pred.velocity())
        values.insert(B(i), bias)
        stamps.update({X(i): t_i - t0, V(i): t_i - t0, B(i): t_i - t0})
        nav = pred
        if n < cfg.init_epochs:
            continue
        try:
            c0, w0 = time.process_time(), time.perf_counter()
            smoother.update(factors, values, stamps)
            cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        except Exception as exc:  # noqa: BLE001 - recorded; the other variants go on
            status = f"failed at update {n_updates} (epoch {i}, x{i}): {_one_line(exc)}"
            break
        n_updates += 1
        factors, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        try:
            pose = smoother.calculateEstimatePose3(X(i))
            vel = np.asarray(smoother.calculateEstimateVector(V(i)), float)
            bias = smoother.calculateEstimateConstantBias(B(i))
        except Exception as exc:  # noqa: BLE001
            status = f"failed after update {n_updates - 1} (epoch {i}, x{i}) reading the estimate: {_one_line(exc)}"
            break
        nav = gtsam.NavState(pose, vel)
        R, p = pose.rotation().matrix(), np.asarray(pose.translation(), float)
        P_pos, nis = np.full((3, 3), np.nan), float("nan")
        if held[n] or n_updates % cfg.covariance_every == 1 % cfg.covariance_every:
            try:
                P = np.asarray(smoother.marginalCovariance(X(i)), float)
                P_pos = position_covariance_world(R, P)
                nis = nis_position(data.gps_p[i], p, R, P, gps_cov)
            except Exception:  # noqa: BLE001 - a covariance GTSAM cannot compute: counted, NaN
                cov_errors += 1
        for k, v in (("epoch", i), ("t", t_i - t0), ("p", p), ("R", R), ("P_pos", P_pos), ("z", data.gps_p[i]),
                     ("withheld", held[n]), ("used", use[n]), ("update_cpu_ms", cpu * 1e3),
                     ("update_wall_ms", wall * 1e3), ("nis", nis)):
            rec[k].append(v)
        if progress is not None:
            progress(n, len(idx) - 1)
    shapes = {"p": (0, 3), "R": (0, 3, 3), "P_pos": (0, 3, 3), "z": (0, 3)}
    arr = {k: (np.asarray(v) if v else np.zeros(shapes.get(k, (0,)))) for k, v in rec.items()}
    arr["withheld"], arr["used"] = arr["withheld"].astype(bool), arr["used"].astype(bool)
    arr["epoch"] = arr["epoch"].astype(int)
    return GnssRun(variant, status, gps_sigma_m=cfg.gps_sigma_m, covariance_errors=cov_errors, **arr)


def check_variants(names: Sequence[str]) -> list[str]:
    """The distinct known variant names in order; :class:`ConfigError` naming an unknown one."""
    return parse_names(names, VARIANTS, "variant", ConfigError)

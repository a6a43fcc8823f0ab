"""Physical plausibility of a trajectory file: the checks the trajectory readers run after parsing.

A file can parse and still be wrong: stamps in nanoseconds or milliseconds, a pose missing for
minutes, a position spike of a kilometre. Each check raises
:class:`~fejgraph.errors.DataFormatError` naming the file and the line of the first offending
pose. With ``t`` the stamps [s] and ``p`` the positions [m] of consecutive poses:

- time unit: ``|t| <= max_stamp_s`` (a Unix time in seconds is ~1.7e9; in ms, us or ns it is
  1e12 or more) and the median step ``median(dt) <= max_median_step_s``;
- gaps: every step ``dt_i = t_{i+1} - t_i <= max_gap_s``;
- speed: ``|p_{i+1} - p_i| / dt_i <= max_speed_mps``;
- acceleration: ``|v_{i+1} - v_i| / max((t_{i+2} - t_i) / 2, accel_min_dt_s) <= max_accel_mps2``
  with ``v_i = (p_{i+1} - p_i) / dt_i`` (the floor keeps the jitter of high-rate motion capture,
  amplified by differencing, from looking like a jolt).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fejgraph.errors import DataFormatError

__all__ = ["Plausibility", "PLAUSIBLE", "check_plausible"]


@dataclass(frozen=True)
class Plausibility:
    """Limits of :func:`check_plausible` (module docstring); the defaults admit hand-held, drone and
    car trajectories (the Gore and EuRoC V1_01 ground truths: at most 1.9 m/s and 5.7 m/s^2)."""

    max_speed_mps: float = 100.0          #: fastest plausible motion between two poses
    max_accel_mps2: float = 100.0         #: about 10 g
    accel_min_dt_s: float = 0.05          #: floor of the step an acceleration is taken over
    max_gap_s: float = 5.0                #: longest time without a pose
    max_median_step_s: float = 1.0        #: larger: the stamps are not seconds
    max_stamp_s: float = 1e11             #: larger: milli-, micro- or nanoseconds since the epoch


PLAUSIBLE = Plausibility()


def check_plausible(path, stamps: np.ndarray, positions: np.ndarray, linenos: np.ndarray,
                    limits: Plausibility = PLAUSIBLE, fields: tuple[str, str] = ("timestamp", "tx ty tz")) -> None:
    """Raise :class:`DataFormatError` naming ``path``, the line (``linenos[i]`` of pose ``i``) and
    the field (``fields``: the stamp's, the position's) of the first pose that breaks a limit
    (module docstring). Stamps must already be increasing."""
    f_t, f_p = fields
    t, p = np.asarray(stamps, float), np.asarray(positions, float)
    big = np.flatnonzero(np.abs(t) > limits.max_stamp_s)
    if big.size:
        i = int(big[0])
        raise DataFormatError(path, int(linenos[i]), f_t, f"stamp {t[i]:.6g} is not in seconds "
                              f"(above {limits.max_stamp_s:g} s; nanoseconds or milliseconds?)")
    if len(t) < 2:
        return
    dt = np.diff(t)
    med = float(np.median(dt))
    if med > limits.max_median_step_s:
        raise DataFormatError(path, None, f_t, f"median time step {med:.6g} s between poses: the stamps are "
                              f"not seconds (milliseconds?), or the poses are too sparse (> {limits.max_median_step_s:g} s)")
    gap = np.flatnonzero(dt > limits.max_gap_s)
    if gap.size:
        i = int(gap[0])
        raise DataFormatError(path, int(linenos[i + 1]), f_t,
                              f"{dt[i]:.6g} s without a pose since line {int(linenos[i])} (more than {limits.max_gap_s:g} s)")
    v = np.diff(p, axis=0) / dt[:, None]
    speed = np.linalg.norm(v, axis=1)
    fast = np.flatnonzero(~(speed <= limits.max_speed_mps))
    if fast.size:
        i = int(fast[0])
        raise DataFormatError(path, int(linenos[i + 1]), f_p,
                              f"moves {np.linalg.norm(p[i + 1] - p[i]):.6g} m in {dt[i]:.3g} s since line "
                              f"{int(linenos[i])}: {speed[i]:.4g} m/s, faster than {limits.max_speed_mps:g} m/s")
    if len(t) > 2:
        acc = np.linalg.norm(np.diff(v, axis=0), axis=1) / np.maximum(0.5 * (t[2:] - t[:-2]), limits.accel_min_dt_s)
        jolt = np.flatnonzero(~(acc <= limits.max_accel_mps2))
        if jolt.size:
            i = int(jolt[0])
            raise DataFormatError(path, int(linenos[i + 2]), f_p,
                                  f"accelerates at {acc[i]:.4g} m/s^2 from line {int(linenos[i])} to here (more "
                                  f"than {limits.max_accel_mps2:g} m/s^2): a position jump?")

"""What one simulated frame observes: the simulators' output (:mod:`sims.vo_room`, :mod:`sims.vins`), which
the drivers turn into the back ends' measurement records (:mod:`fejgraph.backends.measurements`)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FrameObservations"]


@dataclass(frozen=True)
class FrameObservations:
    """What one simulated frame observes; row ``i`` is feature ``feature_ids[i]``.

    ``z``: the noisy measurement (mono: normalized ``(X/Z, Y/Z)``, ``(m, 2)``; stereo: ``(uL, uR, v)``
    px, ``(m, 3)``); ``z_true``: its noiseless value. ``track_ids``: the landmark (track) of each row
    where a feature can be tracked more than once (the VO room; rows sorted by it), None where the
    feature is the track (VINS); ``outlier``: rows replaced by a random image point, or None.
    """

    feature_ids: np.ndarray  # (m,) int64, index into the simulation's points
    z: np.ndarray
    z_true: np.ndarray
    track_ids: np.ndarray | None = None  # (m,) int64
    outlier: np.ndarray | None = None  # (m,) bool

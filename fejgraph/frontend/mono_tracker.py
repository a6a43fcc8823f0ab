"""Monocular feature bookkeeping of a VIO front end: which feature is which landmark.

One tracker serves the simulated VINS study (:func:`sims.vins_run.run_vins`) and the EuRoC
front door (:func:`realdata.euroc_vio.run_vio`), so both gate and triangulate alike.

Per frame, for each observed feature (id, normalized ``z = (x/z, y/z)``):

- a feature with a landmark is *tested* at the predicted camera pose ``T_wc``: rejected if the
  landmark's depth ``p_c[2]`` is outside ``[min_depth_m, max_depth_m]`` (``rejected_depth``) or
  its whitened residual ``r = (p_c[:2]/p_c[2] - z) / gate_sigma`` has ``r^T r > gate_chi2``
  (``rejected_chi2``); otherwise the observation is kept;
- a feature without one is kept *pending* with its views of clones still in the window; once it
  has ``min_obs`` views whose rays span ``min_parallax_deg`` it is triangulated (linear DLT,
  :func:`fejgraph.frontend.triangulation.triangulate_dlt`) and every view must pass the same test; then it
  becomes a new landmark with all its views, else the track restarts from the newest view
  (``rejected_triangulation``).

When the back end removes a landmark (marginalized with MARG, discarded as degenerate) its feature
is *restarted*: its next observation starts a new landmark under a new key (``restarted``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np
from gtsam.symbol_shorthand import L

from fejgraph.frontend.triangulation import ray_angle_deg, triangulate_dlt

__all__ = ["TrackerCounts", "camera_point", "MonoFeatureTracker"]


@dataclass
class TrackerCounts:
    """What the tracker did (each a count over the run)."""

    tested: int = 0
    rejected_depth: int = 0
    rejected_chi2: int = 0
    rejected_triangulation: int = 0
    landmarks: int = 0
    restarted: int = 0


def camera_point(T_world_cam: np.ndarray, p_world: np.ndarray) -> np.ndarray:
    """``p_c = R_wc^T (p_w - t_wc)``: a world point in the camera frame."""
    return T_world_cam[:3, :3].T @ (p_world - T_world_cam[:3, 3])


class MonoFeatureTracker:
    """Feature ids to landmark keys with the gate and triangulation of the module docstring.

    ``counts`` is a :class:`TrackerCounts` by default; pass any object with the same integer
    attributes (a front end's own statistics) to have them counted there.
    """

    def __init__(self, *, min_obs: int, min_parallax_deg: float, min_depth_m: float, max_depth_m: float,
                 gate_sigma: np.ndarray, gate_chi2: float, counts=None):
        if min_obs < 2:
            raise ValueError(f"MonoFeatureTracker needs min_obs >= 2 to triangulate, got {min_obs}")
        self.min_obs, self.min_parallax_deg = int(min_obs), float(min_parallax_deg)
        self.min_depth_m, self.max_depth_m = float(min_depth_m), float(max_depth_m)
        self.gate_sigma = np.asarray(gate_sigma, float)
        self.gate_chi2 = float(gate_chi2)
        self.counts = TrackerCounts() if counts is None else counts
        self._lm_of: dict[int, int] = {}    # feature id -> landmark key
        self._fid_of: dict[int, int] = {}   # landmark key -> feature id
        self._pending: dict[int, list[tuple[int, np.ndarray]]] = {}
        self._next = 0

    def test(self, T_wc: np.ndarray, p: np.ndarray, z: np.ndarray) -> str | None:
        """None if ``z`` agrees with landmark ``p`` seen from ``T_wc``, else ``"depth"`` or ``"chi2"``."""
        p_c = camera_point(T_wc, p)
        if not (self.min_depth_m <= p_c[2] <= self.max_depth_m):
            return "depth"
        r = (p_c[:2] / p_c[2] - z) / self.gate_sigma
        return "chi2" if float(r @ r) > self.gate_chi2 else None

    def observe(self, k: int, cam_est: dict[int, np.ndarray], ids: Iterable[int], zs: np.ndarray,
                landmark: Callable[[int], np.ndarray]):
        """Frame ``k``'s features ``ids`` with normalized coordinates ``zs``.

        ``cam_est`` maps the frame index of every clone in the window, ``k`` included (the
        predicted pose), to its ``T_world_cam``; ``landmark(key)`` returns a landmark's estimate.
        Returns ``(obs, new_landmarks)``: ``obs`` the kept observations ``(frame, landmark_key, z)``
        in feature order (a new landmark's views together, oldest first), ``new_landmarks`` the
        new keys with their triangulated positions.
        """
        c = self.counts
        T_k = cam_est[k]
        obs: list[tuple[int, int, np.ndarray]] = []
        new: dict[int, np.ndarray] = {}
        for fid, z in zip(ids, zs):
            lk = self._lm_of.get(fid)
            if lk is not None:
                c.tested += 1
                why = self.test(T_k, landmark(lk), z)
                if why is None:
                    obs.append((k, lk, z))
                elif why == "depth":
                    c.rejected_depth += 1
                else:
                    c.rejected_chi2 += 1
                continue
            views = [o for o in self._pending.get(fid, ()) if o[0] in cam_est]
            views.append((k, z))
            self._pending[fid] = views
            if len(views) < self.min_obs:
                continue
            Ts, zz = [cam_est[i] for i, _ in views], [v[1] for v in views]
            if ray_angle_deg(Ts, zz) < self.min_parallax_deg:
                continue
            p = triangulate_dlt(Ts, zz)
            if not np.all(np.isfinite(p)) or any(self.test(T, p, z_i) is not None for T, z_i in zip(Ts, zz)):
                c.rejected_triangulation += 1
                self._pending[fid] = [(k, z)]
                continue
            lk = int(L(self._next))
            self._next += 1
            self._lm_of[fid], self._fid_of[lk] = lk, fid
            new[lk] = p
            del self._pending[fid]
            obs.extend((i, lk, z_i) for i, z_i in views)
        c.landmarks += len(new)
        return obs, new

    def forget(self, removed_keys: Iterable[int]) -> None:
        """The back end removed these landmarks: their features restart under new keys."""
        for lk in removed_keys:
            fid = self._fid_of.pop(lk, None)
            if fid is not None and self._lm_of.get(fid) == lk:
                del self._lm_of[fid]
                self.counts.restarted += 1

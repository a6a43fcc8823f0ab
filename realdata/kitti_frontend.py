"""The KITTI 00 front end (:func:`kitti_front_end`) of :mod:`realdata.kitti_run`, run once and shared by
every variant, so that all variants see exactly the same measurements:

- **disparity gate**: rows with ``uL - uR < min_disparity_px`` (1 px: beyond ~390 m) are rejected;
- **chi-square gate** on every later observation of a known landmark: the front end tracks the
  camera (pose-only Gauss-Newton with a Huber kernel, started by constant velocity from its own
  previous poses) against its map (each landmark's world point from its first accepted row,
  ``T_world_cam p_cam``, fused with its accepted later rows by information weighting). An
  observation is rejected when ``e^T S^-1 e > chi2_3(level)`` (level 0.99: 11.34) with ``e`` its
  reprojection residual at the tracked pose and ``S = sigma^2 I + H_p Sigma_p H_p^T`` (measurement
  noise plus the map point's covariance, propagated from the stereo triangulation noise);
- a landmark starts at its first accepted row.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import stats

from custom_factors.kernels import StereoProjection
from custom_factors.lie import se3_exp, se3_inv, se3_log
from fejgraph.errors import ConfigError, FejgraphError
from fejgraph.frontend.gating import gate_observations
from fejgraph.robust import Huber
from fejgraph.validation import check_numbers

__all__ = ["KITTI_RATE_HZ", "KittiFrontEndParams", "KittiFrame", "KittiFrontEnd", "kitti_front_end", "cv_prediction",
           "gap_ratio"]

KITTI_RATE_HZ = 10.0


@dataclass(frozen=True)
class KittiFrontEndParams:
    min_disparity_px: float = 1.0    #: disparity gate [px]
    chi2_level: float = 0.99         #: chi-square gate level (3 dof)
    sigma_px: float = 1.0            #: stereo pixel noise (each of uL, uR, v)
    huber_k: float = 3.0             #: Huber threshold on the whitened residual norm, pose tracking
    iterations: int = 8              #: Gauss-Newton iterations of the pose tracking
    min_tracked: int = 10            #: fewer known landmarks: no tracking, no chi-square gate

    def __post_init__(self):
        check_numbers(self, positive=("chi2_level", "sigma_px", "huber_k", "iterations"),
                      non_negative=("min_disparity_px", "min_tracked"))
        if not self.chi2_level < 1:
            raise ConfigError(f"KittiFrontEndParams.chi2_level must be in (0, 1), got {self.chi2_level}")

    @property
    def chi2_threshold(self) -> float:
        return float(stats.chi2.ppf(self.chi2_level, 3))


@dataclass
class KittiFrame:
    """One frame's accepted measurements: ``rows`` into the factor table, ``new`` marks the rows
    that start a landmark; counts of the rows seen and rejected by each gate."""

    k: int
    pose_id: int
    t: float
    rows: np.ndarray
    new: np.ndarray
    n_rows: int
    n_disparity: int
    n_chi2: int


@dataclass
class KittiFrontEnd:
    frames: list[KittiFrame]
    T_track: np.ndarray            #: (n, 4, 4) the front end's tracked poses
    landmarks: dict                #: landmark id -> fused world point (3,)
    params: KittiFrontEndParams
    wall_s: float

    @property
    def stats(self) -> dict:
        n = sum(f.n_rows for f in self.frames)
        d = sum(f.n_disparity for f in self.frames)
        c = sum(f.n_chi2 for f in self.frames)
        return {"frames": len(self.frames), "rows": n, "rejected_disparity": d, "rejected_chi2": c,
                "accepted": n - d - c, "landmarks": len(self.landmarks),
                "gated_fraction": (d + c) / n if n else 0.0, "chi2_threshold": self.params.chi2_threshold,
                "wall_s": self.wall_s}

    @property
    def t(self) -> np.ndarray:
        return np.array([f.t for f in self.frames])


def _stereo_backprojection_jacobian(z: np.ndarray, cal) -> np.ndarray:
    """d p_cam / d (uL, uR, v) of ``Z = fx b / d``, ``X = (uL - cx) Z / fx``, ``Y = (v - cy) Z / fy``."""
    uL, uR, v = z[:, 0], z[:, 1], z[:, 2]
    d = uL - uR
    Z = cal.fx * cal.baseline / d
    dZ = np.stack([-Z / d, Z / d, np.zeros_like(d)], 1)          # dZ / d(uL, uR, v)
    J = np.zeros((len(z), 3, 3))
    J[:, 2] = dZ
    J[:, 0] = (uL - cal.cx)[:, None] / cal.fx * dZ
    J[:, 0, 0] += Z / cal.fx
    J[:, 1] = (v - cal.cy)[:, None] / cal.fy * dZ
    J[:, 1, 2] += Z / cal.fy
    return J


def cv_prediction(T1: np.ndarray, T2: np.ndarray, ratio: float) -> np.ndarray:
    """``T1 Exp(ratio Log(T2^-1 T1))`` (constant velocity, the step scaled by the id gap)."""
    return T1 @ se3_exp(ratio * se3_log(se3_inv(T2) @ T1))


def gap_ratio(ids: Sequence[int], k: int) -> float:
    return (ids[k] - ids[k - 1]) / max(ids[k - 1] - ids[k - 2], 1)


def kitti_front_end(data, params: KittiFrontEndParams = KittiFrontEndParams()) -> KittiFrontEnd:
    """Gate the measurements once for all variants (module docstring); ``data`` a :class:`KittiVoData`."""
    t0 = time.perf_counter()
    cal, fac = data.calibration, data.factors
    if cal.skew != 0.0:
        raise FejgraphError(f"KITTI calibration has skew {cal.skew}; the stereo model here has none")
    kern = StereoProjection(cal.fx, cal.fy, cal.cx, cal.cy, cal.baseline)
    ids = sorted(int(i) for i in np.unique(fac.pose_id))
    order = np.argsort(fac.pose_id, kind="stable")
    bounds = np.searchsorted(fac.pose_id[order], ids + [ids[-1] + 1])
    z_all = np.stack([fac.uL, fac.uR, fac.v], 1)
    s2 = params.sigma_px**2
    # map: landmark id -> slot; fused information form (Lambda, Lambda p)
    slot: dict[int, int] = {}
    lam = np.zeros((len(np.unique(fac.landmark_id)), 3, 3))
    eta = np.zeros((len(lam), 3))
    frames: list[KittiFrame] = []
    T_track = np.zeros((len(ids), 4, 4))
    for k, pid in enumerate(ids):
        rows = order[bounds[k]:bounds[k + 1]]
        z = z_all[rows]
        ok_disp = (z[:, 0] - z[:, 1]) >= params.min_disparity_px
        n_disp = int(np.count_nonzero(~ok_disp))
        rows, z = rows[ok_disp], z[ok_disp]
        lms = fac.landmark_id[rows]
        known = np.array([int(l) in slot for l in lms], bool)
        if k == 0:
            T = np.asarray(data.poses[pid], float) if pid in data.poses else np.eye(4)
        elif k == 1:
            T = T_track[0].copy()
        else:
            T = cv_prediction(T_track[k - 1], T_track[k - 2], gap_ratio(ids, k))
        accept = np.ones(len(rows), bool)
        n_chi2 = 0
        if np.count_nonzero(known) >= params.min_tracked:
            ki = np.flatnonzero(known)
            sl = np.array([slot[int(l)] for l in lms[ki]])
            Sig = np.linalg.inv(lam[sl])
            p_w = np.einsum("nij,nj->ni", Sig, eta[sl])
            res = gate_observations(kern, z[ki], T, p_w, params.sigma_px, point_covs=Sig, prob=params.chi2_level,
                                    robust=Huber(params.huber_k), iterations=params.iterations, tol=1e-8)
            T = res.T_refined
            bad = ~res.accept
            accept[ki[bad]] = False
            n_chi2 = int(np.count_nonzero(bad))
        T_track[k] = T
        # map update from the accepted rows (first rows start a landmark)
        new = ~known & accept
        acc = np.flatnonzero(accept)
        if acc.size:
            R = T[:3, :3]
            p_w_new = fac.p_cam[rows[acc]] @ R.T + T[:3, 3]
            J = R @ _stereo_backprojection_jacobian(z[acc], cal)
            Lam_new = np.linalg.inv(s2 * J @ np.swapaxes(J, 1, 2))
            for j, a in enumerate(acc):
                lid = int(lms[a])
                if lid not in slot:
                    slot[lid] = len(slot)
                s = slot[lid]
                lam[s] += Lam_new[j]
                eta[s] += Lam_new[j] @ p_w_new[j]
        frames.append(KittiFrame(k, pid, pid / KITTI_RATE_HZ, rows[accept], new[accept], int(bounds[k + 1] - bounds[k]),
                                 n_disp, n_chi2))
    pts = {lid: np.linalg.solve(lam[s], eta[s]) for lid, s in slot.items()}
    return KittiFrontEnd(frames, T_track, pts, params, time.perf_counter() - t0)

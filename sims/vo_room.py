"""The VO room simulation of Dong-Si & Mourikis (2012), section 5.1.

A camera (mono or stereo) flies a horizontal circle of radius 4 m at height 2.5 m
inside a 24 x 24 x 5 m room (centred on the origin in x, y; floor z = 0), at
2 m/s and 0.5 rad/s, observing 600 point features near the four walls with a
45 deg field of view, f = 500 px and 1 px noise (stereo baseline 0.12 m).

Frames: world z up; camera z along the optical axis, x right, y down.
The paper does not say where its camera looks. We default to *radially outward*
(at the walls): looking along the velocity sees far, low-parallax points and made
even BATCH inconsistent at 1 px (DESIGN.md). ``camera_direction="forward"`` and
``"inward"`` (across the room; longest tracks, but mono BATCH failed in 2 of 4 20 s runs)
are kept for comparison.

Feature tracks are what a sliding-window front end without loop closure sees:
a *track* is a maximal run of consecutive frames in which a feature is visible,
cut into pieces of at most ``max_track_len`` frames; every piece gets a new
integer id (its landmark key). Ids are assigned in order of first frame, then
feature index. There is no occlusion model (every feature lies inside the room).

Randomness: the map comes from ``default_rng([0, map_seed])``, the measurement
noise from ``default_rng([1, noise_seed])``, so equal seeds give independent
streams and visibility/tracks depend on the map seed only. Outliers
(``outlier_fraction``) come from ``default_rng([3, noise_seed])``: the inlier noise
is the same with and without outliers, so the two runs compare measurement for
measurement.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fejgraph.backends.measurements import CameraModel
from fejgraph.errors import CheiralityError, ConfigError, InvalidMeasurementError
from fejgraph.validation import check_numbers
from sims.frames import FrameObservations

#: Longest simulated run [s] (the paper's runs are 60 s; an hour is 18000 stereo frames).
MAX_DURATION_S = 3600.0


@dataclass(frozen=True)
class VoRoomConfig:
    """Parameters of the VO room; defaults are the paper's (section 5.1).

    - ``room_m``: (x, y, z) extent; x, y centred on 0, floor z = 0.
    - ``n_features``: uniform over the perimeter of the four walls and over the
      height, moved inward (perpendicular to the wall) by U(0, ``wall_offset_m``).
      "Near the walls" is the paper's only word. Default (None): 0.5 m for stereo, 3 m for
      mono, each chosen so that BATCH, the reference, is consistent. With 0.5 m every feature
      seen from the circle lies at nearly one depth and a monocular camera cannot tell a
      sideways translation from a rotation: measured on 20 s mono runs (outward, second-pose
      scale prior), BATCH ANEES 10.3 / 4.5 / 9.5 over three runs at 0.5 m and
      8.9 / 5.6 / 4.8 / 6.9 / 3.8 (mean 6.0) over five at 3 m; the inward camera at 0.5 m
      failed (singular, landmarks run to infinity) in 2 of 4 runs. Stereo BATCH is consistent
      at 0.5 m (ANEES 6.04 over 10 runs of 60 s); at 3 m its closer features make STANDARD's
      spurious information small (20 s, window 8: STANDARD 8.6 vs FEJ 5.8, against 5x and
      more at 0.5 m).
    - ``radius_m``, ``speed_mps``, ``yaw_rate_rps``: must satisfy
      speed = yaw_rate * radius (checked), counter-clockwise seen from above.
    - ``rate_hz``: None -> 10 Hz mono, 5 Hz stereo (the paper's rates).
    - frames at ``t_k = k / rate``, ``k = 0 .. round(duration * rate)`` (both ends).
    - visibility: depth Z > ``min_depth_m``, |X/Z|, |Y/Z| <= tan(fov/2); stereo
      also uR >= 0 and true disparity fx b / Z >= ``min_disparity_px`` (below
      about 1 px LM diverges, DESIGN.md). Noisy measurements are not gated.
    - ``window``: sliding-window size for the estimators (stored with results).
    - ``outlier_fraction``: each observation is, with this probability, replaced by a
      uniform random point of the image (mono: normalized (x, y) uniform over the field
      of view; stereo: (uL, v) uniform over the left image, uR uniform in [0, uL], so
      the right pixel is in the image and the disparity non-negative). Marked in
      ``FrameObservations.outlier``; ``z_true`` keeps the true value.
    """

    camera: str = "stereo"  # "mono" | "stereo"
    radius_m: float = 4.0
    room_m: tuple[float, float, float] = (24.0, 24.0, 5.0)
    n_features: int = 600
    wall_offset_m: float | None = None  # None: 0.5 m stereo, 3.0 m mono, resolved at construction
    # (so dataclasses.replace(cfg, camera=...) keeps the resolved value: pass wall_offset_m=None)
    speed_mps: float = 2.0
    yaw_rate_rps: float = 0.5
    rate_hz: float | None = None
    fov_deg: float = 45.0
    focal_px: float = 500.0
    baseline_m: float = 0.12
    sigma_px: float = 1.0
    max_track_len: int = 30
    window: int = 40
    duration_s: float = 60.0
    height_m: float = 2.5
    camera_direction: str = "outward"  # "outward" | "forward" | "inward"
    min_depth_m: float = 0.5
    min_disparity_px: float = 1.0
    outlier_fraction: float = 0.0

    def __post_init__(self):
        check_numbers(self, positive=("radius_m", "room_m", "n_features", "wall_offset_m", "speed_mps", "yaw_rate_rps",
                                      "rate_hz", "focal_px", "baseline_m", "sigma_px", "max_track_len", "window",
                                      "duration_s", "height_m"),
                      non_negative=("min_depth_m", "min_disparity_px", "outlier_fraction"))
        if self.duration_s > MAX_DURATION_S:
            raise ConfigError(f"VoRoomConfig.duration_s must be <= {MAX_DURATION_S:g} s, got {self.duration_s}")
        if self.camera not in ("mono", "stereo"):
            raise ValueError(f"VoRoomConfig.camera must be 'mono' or 'stereo', got {self.camera!r}")
        if self.camera_direction not in ("outward", "forward", "inward"):
            raise ValueError("VoRoomConfig.camera_direction must be 'outward', 'forward' or 'inward', "
                             f"got {self.camera_direction!r}")
        if not np.isclose(self.speed_mps, self.yaw_rate_rps * self.radius_m, rtol=1e-9, atol=1e-12):
            raise ValueError(f"VoRoomConfig: speed_mps ({self.speed_mps}) must equal yaw_rate_rps * radius_m "
                             f"({self.yaw_rate_rps} * {self.radius_m}) on a circle")
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"VoRoomConfig.fov_deg must be in (0, 180), got {self.fov_deg}")
        if self.wall_offset_m is None:
            object.__setattr__(self, "wall_offset_m", 3.0 if self.camera == "mono" else 0.5)
        if self.radius_m >= 0.5 * min(self.room_m[:2]) - self.wall_offset_m:
            raise ValueError(f"VoRoomConfig.radius_m ({self.radius_m}) does not fit inside the room {self.room_m}")
        if not 0.0 <= self.outlier_fraction <= 1.0:
            raise ValueError(f"VoRoomConfig.outlier_fraction must be in [0, 1], got {self.outlier_fraction}")
        if self.max_track_len < 1 or self.n_features < 1 or self.duration_s < 0:
            raise ValueError("VoRoomConfig: max_track_len and n_features must be >= 1, duration_s >= 0")

    @property
    def frame_rate_hz(self) -> float:
        """Configured rate, else 10 Hz (mono) / 5 Hz (stereo)."""
        if self.rate_hz is not None:
            return float(self.rate_hz)
        return 10.0 if self.camera == "mono" else 5.0

    @property
    def camera_model(self) -> CameraModel:
        """fx = fy = focal, cx = cy = focal tan(fov/2): a square image of width 2 cx spanning the FOV."""
        c = self.focal_px * np.tan(np.radians(self.fov_deg) / 2.0)
        return CameraModel(fx=self.focal_px, fy=self.focal_px, cx=c, cy=c,
                           baseline=self.baseline_m, sigma_px=self.sigma_px)


@dataclass
class VoDataset:
    """A simulated VO run: true poses, map, and per-frame feature observations."""

    config: VoRoomConfig
    map_seed: int
    noise_seed: int
    times: np.ndarray  # (n,)
    T_world_cam: np.ndarray  # (n, 4, 4)
    points_world: np.ndarray  # (n_features, 3)
    frames: list[FrameObservations]
    track_feature_ids: np.ndarray = field(default=None)  # (n_tracks,) feature of each track
    track_first_frame: np.ndarray = field(default=None)  # (n_tracks,) frame index where it starts
    track_lengths: np.ndarray = field(default=None)  # (n_tracks,) number of frames

    @property
    def camera_model(self) -> CameraModel:
        return self.config.camera_model

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def pose3(self, k: int):
        """True pose of frame k as a ``gtsam.Pose3``."""
        import gtsam

        return gtsam.Pose3(self.T_world_cam[k])


def _to_cam(T_world_cam: np.ndarray, p_world: np.ndarray) -> np.ndarray:
    """p_cam = R^T (p_world - t) for T (4,4) and p (...,3)."""
    T = np.asarray(T_world_cam, dtype=float)
    return (np.asarray(p_world, dtype=float) - T[:3, 3]) @ T[:3, :3]


def _check_depth(p_cam: np.ndarray) -> None:
    bad = ~(p_cam[..., 2] > 0.0)
    if np.any(bad):
        raise CheiralityError(f"{int(bad.sum())} point(s) at or behind the camera (depth Z <= 0), "
                              f"first at depth {p_cam[..., 2][bad].flat[0]:.3g}")


def project_mono(T_world_cam: np.ndarray, p_world: np.ndarray) -> np.ndarray:
    """Normalized coordinates (X/Z, Y/Z) of p_world (...,3) in the camera T_world_cam (4,4); raises CheiralityError."""
    p = _to_cam(T_world_cam, p_world)
    _check_depth(p)
    return p[..., :2] / p[..., 2:3]


def project_stereo(T_world_cam: np.ndarray, p_world: np.ndarray, camera_model: CameraModel) -> np.ndarray:
    """(uL, uR, v) = (fx X/Z + cx, fx (X - b)/Z + cx, fy Y/Z + cy) px, shape (...,3); raises CheiralityError."""
    p = _to_cam(T_world_cam, p_world)
    _check_depth(p)
    return _stereo_from_cam(p, camera_model)


def _stereo_from_cam(p: np.ndarray, cm: CameraModel) -> np.ndarray:
    X, Y, Z = p[..., 0], p[..., 1], p[..., 2]
    uL = cm.fx * X / Z + cm.cx
    return np.stack([uL, uL - cm.fx * cm.baseline / Z, cm.fy * Y / Z + cm.cy], axis=-1)


def backproject_stereo(z: np.ndarray, camera_model: CameraModel) -> np.ndarray:
    """Inverse stereo model, z (...,3) -> p_cam (...,3): Z = fx b/(uL-uR), X = (uL-cx) Z/fx, Y = (v-cy) Z/fy."""
    z = np.asarray(z, dtype=float)
    cm = camera_model
    d = z[..., 0] - z[..., 1]
    bad = ~(np.isfinite(z).all(axis=-1) & (d > 0.0))
    if np.any(bad):
        raise InvalidMeasurementError(f"stereo measurement {z[bad][0]} has non-positive or non-finite "
                                      f"disparity uL - uR = {np.atleast_1d(d)[np.atleast_1d(bad)][0]:.3g} px")
    Z = cm.fx * cm.baseline / d
    return np.stack([(z[..., 0] - cm.cx) * Z / cm.fx, (z[..., 2] - cm.cy) * Z / cm.fy, Z], axis=-1)


def camera_poses(config: VoRoomConfig, times: np.ndarray) -> np.ndarray:
    """T_world_cam (n,4,4): position (r cos wt, r sin wt, h); z_cam outward (cos, sin, 0), inward
    (-cos, -sin, 0) or along the velocity (-sin, cos, 0); y_cam = -z_world; x_cam = y_cam x z_cam."""
    th = config.yaw_rate_rps * np.asarray(times, dtype=float)
    c, s = np.cos(th), np.sin(th)
    zc = {"outward": np.stack([c, s, 0 * c], -1), "inward": np.stack([-c, -s, 0 * c], -1),
          "forward": np.stack([-s, c, 0 * c], -1)}[config.camera_direction]
    yc = np.broadcast_to([0.0, 0.0, -1.0], zc.shape)
    xc = np.cross(yc, zc)
    T = np.zeros((len(th), 4, 4))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = xc, yc, zc
    T[:, :3, 3] = np.stack([config.radius_m * c, config.radius_m * s, np.full_like(c, config.height_m)], -1)
    T[:, 3, 3] = 1.0
    return T


def sample_map(config: VoRoomConfig, rng: np.random.Generator) -> np.ndarray:
    """Features uniform over the walls' perimeter and height, moved inward by U(0, wall_offset_m)."""
    Lx, Ly, H = config.room_m
    s = rng.uniform(0.0, 2.0 * (Lx + Ly), config.n_features)
    z = rng.uniform(0.0, H, config.n_features)
    off = rng.uniform(0.0, config.wall_offset_m, config.n_features)
    hx, hy = Lx / 2, Ly / 2
    p = np.empty((config.n_features, 3))
    walls = [  # (length, point on wall as function of arc u, inward normal)
        (Lx, lambda u: (u - hx, -hy), (0.0, 1.0)),
        (Ly, lambda u: (hx, u - hy), (-1.0, 0.0)),
        (Lx, lambda u: (hx - u, hy), (0.0, -1.0)),
        (Ly, lambda u: (-hx, hy - u), (1.0, 0.0)),
    ]
    start = 0.0
    for length, at, normal in walls:
        m = (s >= start) & (s < start + length)
        x, y = at(s[m] - start)
        p[m, 0], p[m, 1] = x + off[m] * normal[0], y + off[m] * normal[1]
        start += length
    p[:, 2] = z
    return p


def _segment_tracks(vis: np.ndarray, max_len: int) -> np.ndarray:
    """Track id (n,F) for visible entries, -1 elsewhere; new id at each run start and every max_len frames."""
    c = np.cumsum(vis, axis=0)
    pos = c - np.maximum.accumulate(np.where(vis, 0, c), axis=0) - 1  # index inside the run
    new = vis & (pos % max_len == 0)
    ids = np.where(new, np.cumsum(new.ravel()).reshape(new.shape) - 1, -1)  # frame-major order
    return np.where(vis, np.maximum.accumulate(ids, axis=0), -1)


def build_vo_room(config: VoRoomConfig = VoRoomConfig(), map_seed: int = 0, noise_seed: int = 0) -> VoDataset:
    """Simulate the VO room: true poses, map (from map_seed), tracks and noisy observations (from noise_seed)."""
    cm = config.camera_model
    rate = config.frame_rate_hz
    times = np.arange(int(round(config.duration_s * rate)) + 1) / rate
    T = camera_poses(config, times)
    pts = sample_map(config, np.random.default_rng([0, map_seed]))

    p_cam = np.einsum("nji,nfj->nfi", T[:, :3, :3], pts[None] - T[:, None, :3, 3])  # (n,F,3)
    Z = p_cam[..., 2]
    tan_half = np.tan(np.radians(config.fov_deg) / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        xn, yn = p_cam[..., 0] / Z, p_cam[..., 1] / Z
        vis = (Z > config.min_depth_m) & (np.abs(xn) <= tan_half) & (np.abs(yn) <= tan_half)
        if config.camera == "stereo":
            disp = cm.fx * cm.baseline / Z
            vis &= (cm.fx * xn + cm.cx - disp >= 0.0) & (disp >= config.min_disparity_px)
    tid = _segment_tracks(vis, config.max_track_len)

    k_idx, f_idx = np.nonzero(vis)  # frame-major, feature ascending
    obs_tid = tid[k_idx, f_idx]
    if config.camera == "stereo":
        z_true = _stereo_from_cam(p_cam[k_idx, f_idx], cm)
        sigma = config.sigma_px
    else:
        z_true = np.stack([xn[k_idx, f_idx], yn[k_idx, f_idx]], -1)
        sigma = config.sigma_px / config.focal_px
    z = z_true + np.random.default_rng([1, noise_seed]).normal(0.0, sigma, z_true.shape)
    outlier = np.zeros(len(z), bool)
    if config.outlier_fraction > 0.0:
        rng_out = np.random.default_rng([3, noise_seed])
        outlier = rng_out.random(len(z)) < config.outlier_fraction
        n_out = int(outlier.sum())
        if config.camera == "stereo":
            uL = rng_out.uniform(0.0, 2.0 * cm.cx, n_out)
            z[outlier] = np.stack([uL, rng_out.uniform(0.0, 1.0, n_out) * uL, rng_out.uniform(0.0, 2.0 * cm.cy, n_out)], -1)
        else:
            z[outlier] = rng_out.uniform(-tan_half, tan_half, (n_out, 2))

    bounds = np.searchsorted(k_idx, np.arange(len(times) + 1))
    frames = []
    for k in range(len(times)):
        sl = slice(bounds[k], bounds[k + 1])
        order = np.argsort(obs_tid[sl], kind="stable")
        frames.append(FrameObservations(track_ids=obs_tid[sl][order], feature_ids=f_idx[sl][order],
                                        z=z[sl][order], z_true=z_true[sl][order], outlier=outlier[sl][order]))

    n_tracks = int(tid.max()) + 1 if tid.size and tid.max() >= 0 else 0
    _, first = np.unique(obs_tid, return_index=True)  # ids are 0..n_tracks-1; first occurrence in time
    track_feature, track_first = f_idx[first].astype(np.int64), k_idx[first].astype(np.int64)
    return VoDataset(config=config, map_seed=map_seed, noise_seed=noise_seed, times=times, T_world_cam=T,
                     points_world=pts, frames=frames, track_feature_ids=track_feature,
                     track_first_frame=track_first,
                     track_lengths=np.bincount(obs_tid, minlength=n_tracks).astype(np.int64))

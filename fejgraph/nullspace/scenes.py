"""The small instances behind ``fejgraph nullspace``: a stereo or monocular VO window and a VINS window.

Each is a :class:`~fejgraph.nullspace.problem.NullspaceProblem` with no prior, KEEP on the first
pose or clone: the truth, ``new = x(k')`` (truth perturbed) and ``old = x(k)`` (``new`` perturbed
again), ``x_M`` and ``x_R`` from the tracks, and the measurements at the truth plus noise.
"""
from __future__ import annotations

import gtsam
import numpy as np

from custom_factors.kernels import MonoProjection, StereoProjection
from custom_factors.lie import se3_exp, se3_inv, so3_exp
from fejgraph.nullspace.analytic import BIAS, POINT, POSE, VELOCITY
from fejgraph.nullspace.problem import KernelGroup, NativeFactor, NullspaceProblem

__all__ = ["PROBLEMS", "vo_instance", "vins_instance", "make_problem"]

PROBLEMS = ("vo-stereo", "vo-mono", "vins")


def _perturb_pose(T, rng, sig_rot, sig_trans):
    xi = np.concatenate([rng.normal(0, sig_rot, 3), rng.normal(0, sig_trans, 3)])
    return T @ se3_exp(xi)


def _look_at(position, target, up=(0.0, 0.0, 1.0)):
    """Camera-to-world pose (z forward, x right, y down) at ``position`` looking at ``target``."""
    z = np.asarray(target, float) - position
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = position
    return T


def _tracks(rng, n_frames, n_points, min_len, n_only_first=0, frac_from_first=0.35):
    """Contiguous tracks [first, last]: ``n_only_first`` seen by frame 0 alone (x_M landmarks), about
    ``frac_from_first`` starting at frame 0 and continuing (x_R), the rest later (x_N).
    Resampled until every frame sees >= 6 points and consecutive frames share >= 4."""
    for _ in range(1000):
        tr = []
        n_first = max(4, int(round(frac_from_first * n_points)))
        for j in range(n_points):
            if j < n_only_first:
                tr.append((0, 0))
                continue
            ln = max(min_len, 2)
            first = 0 if j < n_only_first + n_first else int(rng.integers(1, n_frames - ln + 1))
            last = int(rng.integers(first + ln - 1, n_frames))
            tr.append((first, last))
        seen = np.zeros((n_frames, n_points), bool)
        for j, (a, b) in enumerate(tr):
            seen[a:b + 1, j] = True
        if seen.sum(1).min() >= 6 and all((seen[i] & seen[i + 1]).sum() >= 4 for i in range(n_frames - 1)):
            return tr
    raise RuntimeError("could not draw a connected track set; use more points")


def _split_states(tracks, pose_keys_of_frame0, point_keys):
    """x_M = frame-0 states + landmarks seen only by frame 0; x_R landmarks = seen by frame 0 and later."""
    marg = set(pose_keys_of_frame0)
    blanket = set()
    for j, (a, b) in enumerate(tracks):
        if a == 0 and b == 0:
            marg.add(point_keys[j])
        elif a == 0:
            blanket.add(point_keys[j])
    return marg, blanket


def vo_instance(camera: str = "stereo", n_poses: int = 6, n_points: int = 25, seed: int = 0, *,
                sigma_rot_new: float = np.deg2rad(0.5), sigma_trans_new: float = 0.02,
                sigma_rot_old: float = np.deg2rad(1.0), sigma_trans_old: float = 0.03,
                sigma_point: float = 0.05) -> NullspaceProblem:
    """Small VO window with no prior (Dong-Si & Mourikis Sec. 3), KEEP on pose 0.

    Cameras on an arc of radius 6.5 m (about 40 deg) look at a cloud of points in a 3 m cube at
    the origin (depths 5-8 m). Stereo: ``StereoProjection`` fx = fy = 500, cx = cy = 207.1,
    b = 0.12, 1 px; mono: ``MonoProjection`` in normalized coordinates, 1 px / 500.
    Every point is tracked over contiguous poses (mono: at least 2; stereo: 3 points are seen by
    pose 0 only). ``x_M`` = pose 0 and the points only it sees; ``x_R`` = the points pose 0 shares
    with later poses (landmarks only, as in KEEP VO); ``S_m`` = the measurements from pose 0.
    ``new = x(k')`` is the truth perturbed by (0.5 deg, 2 cm, 5 cm points); ``old = x(k)`` is
    ``new`` perturbed by (1 deg, 3 cm, 5 cm points).
    """
    if camera not in ("stereo", "mono"):
        raise ValueError(f"camera must be 'stereo' or 'mono', got {camera!r}")
    rng = np.random.default_rng(seed)
    X, L = gtsam.symbol_shorthand.X, gtsam.symbol_shorthand.L
    angles = np.linspace(-0.35, 0.35, n_poses) + rng.normal(0, 0.02, n_poses)
    poses = []
    for i, a in enumerate(angles):
        pos = np.array([6.5 * np.cos(a), 6.5 * np.sin(a), 0.4 * np.sin(2.0 * i / max(1, n_poses - 1))])
        poses.append(_look_at(pos, rng.normal(0, 0.2, 3)))
    points = rng.uniform(-1.5, 1.5, (n_points, 3))
    tracks = _tracks(rng, n_poses, n_points, min_len=2 if camera == "mono" else 1,
                     n_only_first=3 if camera == "stereo" else 0)
    pk = [int(X(i)) for i in range(n_poses)]
    lk = [int(L(j)) for j in range(n_points)]
    if camera == "stereo":
        kernel = StereoProjection(fx=500.0, fy=500.0, cx=207.1, cy=207.1, baseline=0.12)
        sqrt_info, noise = np.eye(3), 1.0
    else:
        kernel = MonoProjection()
        sqrt_info, noise = 500.0 * np.eye(2), 1.0 / 500.0
    obs = [(i, j) for j, (a, b) in enumerate(tracks) for i in range(a, b + 1)]
    keys = np.array([(pk[i], lk[j]) for i, j in obs], dtype=np.int64)
    T = np.stack([poses[i] for i, _ in obs])
    P = np.stack([points[j] for _, j in obs])
    p_c = kernel.camera_points((T, P))
    if np.any(p_c[:, 2] < 4.0) or np.any(np.abs(p_c[:, :2] / p_c[:, 2:3]) > 0.4):
        raise RuntimeError("a point falls outside a camera's view; change the seed")
    e0, _ = kernel.evaluate({"z": np.zeros((len(obs), kernel.residual_dim))}, (T, P), jacobians=False)
    meas = {"z": e0 + rng.normal(0, noise, e0.shape)}

    truth = {**dict(zip(pk, poses)), **dict(zip(lk, points))}
    new, old = {}, {}
    for k in pk:
        new[k] = _perturb_pose(truth[k], rng, sigma_rot_new, sigma_trans_new)
        old[k] = _perturb_pose(new[k], rng, sigma_rot_old, sigma_trans_old)
    for k in lk:
        new[k] = truth[k] + rng.normal(0, sigma_point, 3)
        old[k] = new[k] + rng.normal(0, sigma_point, 3)
    marg, blanket = _split_states(tracks, [pk[0]], lk)
    in_marg = np.array([(int(a) in marg) or (int(b) in marg) for a, b in keys])
    ordering = pk + lk
    kinds = {**{k: POSE for k in pk}, **{k: POINT for k in lk}}
    dims = {**{k: 6 for k in pk}, **{k: 3 for k in lk}}
    directions = ("translation", "rotation") + (("scale",) if camera == "mono" else ())
    return NullspaceProblem(f"vo-{camera}", ordering, dims, kinds, truth, new, old, frozenset(marg),
                            frozenset(blanket), [KernelGroup(kernel, keys, meas, sqrt_info, in_marg)], [],
                            directions, {"n_measurements": len(obs), "tracks": tracks, "seed": seed})


# VINS: OpenVINS default IMU noise, EuRoC-like focal length
_GYRO_WHITE, _GYRO_WALK, _ACC_WHITE, _ACC_WALK = 1.6968e-4, 1.9393e-5, 2.0e-3, 3.0e-3


def _imu_params():
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(9.81)
    p.setGyroscopeCovariance(_GYRO_WHITE ** 2 * np.eye(3))
    p.setAccelerometerCovariance(_ACC_WHITE ** 2 * np.eye(3))
    p.setIntegrationCovariance(1e-8 * np.eye(3))
    p.setBiasOmegaCovariance(_GYRO_WALK ** 2 * np.eye(3))
    p.setBiasAccCovariance(_ACC_WALK ** 2 * np.eye(3))
    return p


def vins_instance(n_clones: int = 5, n_points: int = 25, seed: int = 0, *, dt: float = 0.2, imu_rate: float = 200.0,
                  sigma_rot_new: float = np.deg2rad(0.5), sigma_trans_new: float = 0.02,
                  sigma_rot_old: float = np.deg2rad(1.0), sigma_trans_old: float = 0.03,
                  sigma_vel: float = 0.03, sigma_point: float = 0.05,
                  sigma_bias: tuple = (0.01, 1e-3)) -> NullspaceProblem:
    """Small VINS window with no prior (Chen et al. Sec. 2.2): clones (X_i, V_i, B_i), KEEP on clone 0.

    IMU: a smooth synthetic motion (specific force and angular rate varying sinusoidally in the body
    frame, about 1 m/s and 0.3 rad/s) is integrated by ``PreintegratedCombinedMeasurements``
    (gravity 9.81 along -z, OpenVINS noise, ``imu_rate`` Hz, ``dt`` s between clones) with the true
    bias as ``biasHat``; the truth of clone i+1 is ``pim.predict(clone i, bias)``, so the IMU
    factors are exactly consistent with it. ``CombinedImuFactor(X_i, V_i, X_j, V_j, B_i, B_j)``
    between consecutive clones; Jacobians from its ``linearize()`` (whitened ``A``).
    Vision: ``MonoProjection`` (normalized, 1 px at f = 500) with a body-to-camera extrinsic
    (camera looking along body x, offset of a few cm), points 5-7 m in front of the middle clone,
    every track at least 2 clones long (a point seen by one clone only would add its depth to the
    nullspace), so ``x_M`` = (X_0, V_0, B_0) and ``x_R`` = (X_1, V_1, B_1) + the points clone 0
    shares. ``S_m`` = the IMU factor 0-1 and clone 0's projections. Biases are never FEJ'ed.
    """
    rng = np.random.default_rng(seed)
    X, V, B, L = (gtsam.symbol_shorthand.X, gtsam.symbol_shorthand.V, gtsam.symbol_shorthand.B,
                  gtsam.symbol_shorthand.L)
    params = _imu_params()
    bias = np.array([0.05, -0.04, 0.03, 0.004, -0.003, 0.002])   # [acc, gyro]
    bias_g = gtsam.imuBias.ConstantBias(bias[:3], bias[3:])
    n_sub = int(round(dt * imu_rate))
    h = dt / n_sub
    R0 = so3_exp(np.array([0.04, -0.03, 0.3]))
    nav = gtsam.NavState(gtsam.Rot3(R0), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.3, 0.1]))
    navs, pims = [nav], []
    for i in range(n_clones - 1):
        pim = gtsam.PreintegratedCombinedMeasurements(params, bias_g)
        for s in range(n_sub):
            t = i * dt + (s + 0.5) * h
            acc = np.array([0.6 * np.sin(2.1 * t), 0.5 * np.cos(1.7 * t), 9.81 + 0.4 * np.sin(2.9 * t)]) + bias[:3]
            gyr = np.array([0.25 * np.sin(1.3 * t), 0.2 * np.cos(1.1 * t), 0.3 + 0.1 * np.sin(t)]) + bias[3:]
            pim.integrateMeasurement(acc, gyr, h)
        pims.append(pim)
        nav = pim.predict(nav, bias_g)
        navs.append(nav)
    poses = [n.pose().matrix() for n in navs]
    vels = [np.asarray(n.velocity(), float) for n in navs]

    T_bc = np.eye(4)
    T_bc[:3, :3] = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    T_bc[:3, :3] = T_bc[:3, :3] @ so3_exp(np.array([0.02, -0.03, 0.01]))
    T_bc[:3, 3] = [0.05, -0.02, 0.01]
    kernel = MonoProjection(T_body_cam=T_bc)
    T_wc_mid = poses[n_clones // 2] @ T_bc
    points = []
    while len(points) < n_points:
        xy = rng.uniform([-0.45, -0.3], [0.45, 0.3])
        depth = rng.uniform(5.0, 7.0)
        p = T_wc_mid[:3, :3] @ (depth * np.array([xy[0], xy[1], 1.0])) + T_wc_mid[:3, 3]
        pc = np.stack([(se3_inv(Tb @ T_bc) @ np.append(p, 1.0))[:3] for Tb in poses])
        if pc[:, 2].min() > 3.0 and np.abs(pc[:, 0] / pc[:, 2]).max() < 0.7 and np.abs(pc[:, 1] / pc[:, 2]).max() < 0.45:
            points.append(p)
    points = np.array(points)
    tracks = _tracks(rng, n_clones, n_points, min_len=2)

    xk = [int(X(i)) for i in range(n_clones)]
    vk = [int(V(i)) for i in range(n_clones)]
    bk = [int(B(i)) for i in range(n_clones)]
    lk = [int(L(j)) for j in range(n_points)]
    obs = [(i, j) for j, (a, b) in enumerate(tracks) for i in range(a, b + 1)]
    keys = np.array([(xk[i], lk[j]) for i, j in obs], dtype=np.int64)
    Tobs = np.stack([poses[i] for i, _ in obs])
    Pobs = np.stack([points[j] for _, j in obs])
    e0, _ = kernel.evaluate({"z": np.zeros((len(obs), 2))}, (Tobs, Pobs), jacobians=False)
    meas = {"z": e0 + rng.normal(0, 1.0 / 500.0, e0.shape)}

    truth = {**dict(zip(xk, poses)), **dict(zip(vk, vels)), **{k: bias.copy() for k in bk},
             **dict(zip(lk, points))}
    new, old = {}, {}
    sb = np.repeat(np.asarray(sigma_bias, float), 3)
    for i in range(n_clones):
        new[xk[i]] = _perturb_pose(truth[xk[i]], rng, sigma_rot_new, sigma_trans_new)
        old[xk[i]] = _perturb_pose(new[xk[i]], rng, sigma_rot_old, sigma_trans_old)
        new[vk[i]] = truth[vk[i]] + rng.normal(0, sigma_vel, 3)
        old[vk[i]] = new[vk[i]] + rng.normal(0, sigma_vel, 3)
        new[bk[i]] = truth[bk[i]] + rng.normal(0, 1, 6) * sb
        old[bk[i]] = new[bk[i]] + rng.normal(0, 1, 6) * sb
    for k in lk:
        new[k] = truth[k] + rng.normal(0, sigma_point, 3)
        old[k] = new[k] + rng.normal(0, sigma_point, 3)

    marg, blanket = _split_states(tracks, [xk[0], vk[0], bk[0]], lk)
    blanket |= {xk[1], vk[1], bk[1]}
    in_marg = np.array([(int(a) in marg) or (int(b) in marg) for a, b in keys])
    natives = [NativeFactor(gtsam.CombinedImuFactor(xk[i], vk[i], xk[i + 1], vk[i + 1], bk[i], bk[i + 1], pims[i]),
                             in_marg=(i == 0)) for i in range(n_clones - 1)]
    ordering = [k for i in range(n_clones) for k in (xk[i], vk[i], bk[i])] + lk
    kinds = {**{k: POSE for k in xk}, **{k: VELOCITY for k in vk}, **{k: BIAS for k in bk}, **{k: POINT for k in lk}}
    dims = {**{k: 6 for k in xk}, **{k: 3 for k in vk}, **{k: 6 for k in bk}, **{k: 3 for k in lk}}
    return NullspaceProblem("vins", ordering, dims, kinds, truth, new, old, frozenset(marg), frozenset(blanket),
                            [KernelGroup(kernel, keys, meas, 500.0 * np.eye(2), in_marg)], natives,
                            ("translation", "yaw"),
                            {"n_measurements": len(obs), "tracks": tracks, "seed": seed, "dt": dt,
                             "imu_rate": imu_rate})


def make_problem(problem: str, seed: int = 0) -> NullspaceProblem:
    """The instance behind ``fejgraph nullspace --problem P``."""
    if problem == "vo-stereo":
        return vo_instance("stereo", seed=seed)
    if problem == "vo-mono":
        return vo_instance("mono", seed=seed)
    if problem == "vins":
        return vins_instance(seed=seed)
    raise ValueError(f"problem must be one of {PROBLEMS}, got {problem!r}")

"""Rank and nullspace diagnostics of stacked whitened Jacobians (DESIGN.md, "Nullspace diagnostics").

The information matrix of an estimator is ``A = J^T J`` with ``J`` the whitened Jacobians of all
its measurements stacked over all states (Dong-Si & Mourikis eq. 22-27; Chen et al. eq. 44-47):

- **BATCH** ``J(k')``: every Jacobian at the newest estimate ``x(k')`` (eq. 19 / 44);
- **STANDARD** ``J(k, k')``: the marginalized measurements ``S_m`` (all that involve ``x_M``) at
  the estimate ``x(k)`` of the marginalization time, the rest at ``x(k')`` (eq. 20 / 46): the
  states of ``x_R`` then appear with two estimates;
- **FEJ**: as STANDARD, but every Jacobian of a ``x_R`` state that lies in the nullspace (poses,
  velocities, landmarks; not biases) at its first estimate ``x_R(k)`` (Chen et al. eq. 52, Alg. 1):
  one estimate per state.

``rank(A) = rank(J)``, so the rank is taken from ``J`` by column-pivoted QR (never from the
normal equations: Cholesky squares the conditioning and blurs the gap between null and weak
directions). The tolerance is relative to the largest ``|R_ii|``; the gap ``|R_rr| / |R_{r+1,r+1}|``
(last kept over first dropped diagonal) tells how clean the decision is.

Charts. GTSAM's Pose3 chart perturbs ``T = (R, t)`` as ``T Exp([w, v]) ~ (R Exp(w), t + R v)``
(body-frame translation); the papers' "world" chart as ``(R Exp(w), t + dt)``. Hence
``v = R^T dt`` and, for the Jacobian columns of a pose block linearized at ``R``,
``H_world = H_gtsam diag(I, R^T)`` (:func:`pose_jacobian_to_world`); tangent vectors map as
``[w; dt] = [w; R v]``. Points and velocities are additive in both. Each factor's block is
converted with the rotation *at which that block was linearized*, which is why the charts give
different counts once two estimates of a pose mix (VINS STANDARD: 1 in GTSAM's chart, 3 in the
world chart).

Analytic nullspace (:func:`analytic_nullspace`), for a world translation ``d``, a world
rotation ``Exp(eps a)`` about the origin (``T -> (Exp(eps a) R, Exp(eps a) t)``,
``p -> Exp(eps a) p``) and a scale ``(1 + eps)``:

=============  ========================  ======================  ===========  ==========
direction      pose, GTSAM ``[w; v]``    pose, world ``[w; dt]`` point        velocity
=============  ========================  ======================  ===========  ==========
translation d  ``[0; R^T d]``            ``[0; d]``              ``d``        ``0``
rotation a     ``[R^T a; R^T (a x t)]``  ``[R^T a; a x t]``      ``a x p``    ``a x v``
scale          ``[0; R^T t]``            ``[0; t]``              ``p``        ``v``
=============  ========================  ======================  ===========  ==========

biases 0 everywhere. VO: translation + rotation (Dong-Si eq. 37), plus scale for monocular VO;
VINS: translation + yaw ``a = e_z`` about gravity (Chen et al. eq. 49-51, 71).

The spurious information of STANDARD grows with the difference between ``x(k)`` and ``x(k')``:
with the instances' default (1 deg, 3 cm, 5 cm) its singular values sit near 1e-4 (VO) and 1e-6
(VINS, whose weakest genuine direction is 3e-7) of the largest, far above the round-off of the
true null directions (1e-17). They shrink linearly with that difference: scaled down 1e4 times,
VINS's fall under ``DEFAULT_RTOL`` and STANDARD reads as 4, so read a count with its gap.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np
import scipy.linalg

from custom_factors.kernels import MonoProjection, StereoProjection
from custom_factors.lie import se3_exp, se3_inv, skew, so3_exp

__all__ = [
    "DEFAULT_RTOL", "VARIANTS", "CHARTS", "PROBLEMS", "GAUGE_SIGMAS",
    "RankResult", "NullspaceReport", "NullspaceProblem",
    "stack_jacobian", "numerical_rank", "nullspace_report",
    "pose_jacobian_to_world", "pose_tangent_to_world", "pose_tangent_to_gtsam",
    "analytic_nullspace", "vo_instance", "vins_instance", "make_problem", "nullspace_summary",
]

#: Rank tolerance relative to the largest |R_ii| of the pivoted QR.
DEFAULT_RTOL = 1e-9
VARIANTS = ("batch", "standard", "fej")
CHARTS = ("gtsam", "world")
PROBLEMS = ("vo-stereo", "vo-mono", "vins")
POSE, POINT, VELOCITY, BIAS = "pose", "point", "velocity", "bias"
#: sigmas ``[rot (rad) x3, trans (m) x3]`` of the prior on the first pose that fixes the VO gauge
#: (the 6 directions of :func:`analytic_nullspace`'s ``translation`` and ``rotation``)
GAUGE_SIGMAS = np.array([1e-3] * 3 + [1e-3] * 3)


# --------------------------------------------------------------------------- core
def stack_jacobian(blocks, key_dims: Mapping[int, int], ordering: Sequence[int]) -> np.ndarray:
    """Stack whitened Jacobian blocks into one dense ``J`` with columns in ``ordering``.

    Each block is either a mapping ``{key: (m, d_key) array}`` (one factor) or a tuple
    ``(keys, H)`` of an ``(N, n_keys)`` key array and a list of ``(N, m, d_k)`` arrays (N factors
    of one type, the batched kernels' layout). Rows must already be whitened.
    """
    offs, D = {}, 0
    for k in ordering:
        offs[k] = D
        D += int(key_dims[k])

    def col(k):
        if k not in offs:
            raise KeyError(f"key {gtsam.DefaultKeyFormatter(int(k))} of a Jacobian block is not in the ordering")
        return offs[k]

    parts = []
    for blk in blocks:
        if isinstance(blk, Mapping):
            H0 = next(iter(blk.values()))
            Jb = np.zeros((H0.shape[0], D))
            for k, H in blk.items():
                d = int(key_dims[k])
                if H.shape != (H0.shape[0], d):
                    raise ValueError(f"block of key {gtsam.DefaultKeyFormatter(int(k))} has shape {H.shape}, "
                                     f"expected {(H0.shape[0], d)}")
                Jb[:, col(k):col(k) + d] += H
            parts.append(Jb)
        else:
            keys, Hs = blk
            keys = np.asarray(keys, dtype=np.int64).reshape(len(Hs[0]), -1)
            N, m = Hs[0].shape[:2]
            Jb = np.zeros((N, m, D))
            n_idx = np.arange(N)[:, None, None]
            m_idx = np.arange(m)[None, :, None]
            for j, H in enumerate(Hs):
                d = H.shape[2]
                start = np.array([col(int(k)) for k in keys[:, j]])
                Jb[n_idx, m_idx, (start[:, None] + np.arange(d))[:, None, :]] += H
            parts.append(Jb.reshape(N * m, D))
    return np.vstack(parts) if parts else np.zeros((0, D))


@dataclass
class RankResult:
    """Numerical rank of ``J`` from column-pivoted QR ``J P = Q R``.

    ``diag`` holds ``|R_ii|`` (non-increasing, padded with zeros to the column count),
    ``rank = #{i : |R_ii| > rtol |R_00|}``, ``gap = |R_{r-1}| / |R_r|`` (inf when nothing is dropped
    or the first dropped diagonal is exactly 0).
    """

    rank: int
    n_cols: int
    rtol: float
    tol: float
    scale: float
    gap: float
    last_kept: float      # |R_{r-1}| / |R_00|
    first_dropped: float  # |R_r| / |R_00|
    diag: np.ndarray = field(repr=False)

    @property
    def nullity(self) -> int:
        return self.n_cols - self.rank


def numerical_rank(J: np.ndarray, rtol: float = DEFAULT_RTOL) -> RankResult:
    """Rank of ``J`` by column-pivoted Householder QR (``scipy.linalg.qr(pivoting=True)``)."""
    J = np.asarray(J, dtype=float)
    n = J.shape[1]
    if J.shape[0] == 0 or n == 0:
        return RankResult(0, n, rtol, 0.0, 0.0, np.inf, 0.0, 0.0, np.zeros(n))
    R, _ = scipy.linalg.qr(J, mode="r", pivoting=True)
    d = np.zeros(n)
    k = min(R.shape)
    d[:k] = np.abs(np.diag(R[:k, :k]))
    scale = float(d[0])
    tol = rtol * scale
    rank = int(np.sum(d > tol))
    if scale == 0.0:
        return RankResult(0, n, rtol, tol, scale, np.inf, 0.0, 0.0, d)
    last = d[rank - 1] / scale if rank > 0 else np.inf
    first = d[rank] / scale if rank < n else 0.0
    gap = (last / first) if first > 0 else np.inf
    return RankResult(rank, n, rtol, tol, scale, float(gap), float(last), float(first), d)


@dataclass
class NullspaceReport:
    """Rank, nullity and the analytic directions' residuals for one ``J``.

    ``residual_norms[name] = max_i ||J n_i|| / ||n_i||`` over the columns of that direction set,
    ``relative_residuals[name]`` the same divided by ``||J||_2``; ``in_nullspace[name]`` the
    dimension of ``span(N_name)`` inside the numerical nullspace (singular values of ``J Q_N``,
    ``Q_N`` an orthonormal basis, below ``rtol ||J||_2``); ``analytic_in_nullspace`` the same for
    all directions together; ``rank_svd`` the count of singular values above ``rtol s_max``, a
    cross-check of the QR rank.
    """

    dim: int
    rank: int
    nullity: int
    rank_svd: int
    gap: float
    rtol: float
    last_kept: float
    first_dropped: float
    residual_norms: dict
    relative_residuals: dict
    in_nullspace: dict
    analytic_in_nullspace: int

    def as_dict(self) -> dict:
        f = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731  (JSON: no inf)
        return {"dim": self.dim, "rank": self.rank, "nullity": self.nullity, "rank_svd": self.rank_svd,
                "gap": f(self.gap),
                "rtol": self.rtol, "last_kept_rel": f(self.last_kept), "first_dropped_rel": f(self.first_dropped),
                "residual_norms": {k: f(v) for k, v in self.residual_norms.items()},
                "relative_residuals": {k: f(v) for k, v in self.relative_residuals.items()},
                "in_nullspace": dict(self.in_nullspace), "analytic_in_nullspace": self.analytic_in_nullspace}


def nullspace_report(J: np.ndarray, N_analytic: Mapping[str, np.ndarray], rtol: float = DEFAULT_RTOL) -> NullspaceReport:
    """Rank of ``J`` (pivoted QR) and ``||J n|| / ||n||`` for each analytic direction set ((D,) or (D, k))."""
    J = np.asarray(J, dtype=float)
    rr = numerical_rank(J, rtol)
    s = np.linalg.svd(J, compute_uv=False) if J.size else np.zeros(1)
    norm_J = float(s[0])
    rank_svd = int(np.sum(s > rtol * norm_J)) if norm_J > 0 else 0
    res, rel, inn = {}, {}, {}
    all_cols = []
    for name, N in N_analytic.items():
        N = np.asarray(N, dtype=float).reshape(J.shape[1], -1)
        all_cols.append(N)
        r = np.linalg.norm(J @ N, axis=0) / np.linalg.norm(N, axis=0)
        res[name] = float(r.max())
        rel[name] = res[name] / norm_J if norm_J > 0 else 0.0
        inn[name] = _dim_in_null(J, N, rtol * norm_J)
    total = _dim_in_null(J, np.hstack(all_cols), rtol * norm_J) if all_cols else 0
    return NullspaceReport(J.shape[1], rr.rank, rr.nullity, rank_svd, rr.gap, rtol, rr.last_kept, rr.first_dropped,
                           res, rel, inn, total)


def _dim_in_null(J, N, tol):
    Q, _ = np.linalg.qr(N)
    s = np.linalg.svd(J @ Q, compute_uv=False)
    s = np.concatenate([s, np.zeros(Q.shape[1] - len(s))])
    return int(np.sum(s <= tol))


# --------------------------------------------------------------------------- charts
def _diag_I_Rt(R):
    R = np.asarray(R, dtype=float)
    M = np.zeros(R.shape[:-2] + (6, 6))
    M[..., :3, :3] = np.eye(3)
    M[..., 3:, 3:] = np.swapaxes(R, -1, -2)
    return M


def pose_jacobian_to_world(H: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Pose columns from GTSAM's chart to the world chart: ``H_world = H diag(I, R^T)`` (``v = R^T dt``).

    ``H`` is (..., m, 6) in ``[w, v]`` order, ``R`` the (..., 3, 3) rotation at which ``H`` was linearized.
    """
    return np.asarray(H) @ _diag_I_Rt(R)


def pose_tangent_to_world(xi: np.ndarray, R: np.ndarray) -> np.ndarray:
    """GTSAM tangent ``[w; v]`` (6,) or (6, k) to the world chart ``[w; R v]``."""
    out = np.array(xi, dtype=float)
    out[3:6] = np.asarray(R) @ out[3:6]
    return out


def pose_tangent_to_gtsam(xi_world: np.ndarray, R: np.ndarray) -> np.ndarray:
    """World tangent ``[w; dt]`` to GTSAM's ``[w; R^T dt]``."""
    out = np.array(xi_world, dtype=float)
    out[3:6] = np.asarray(R).T @ out[3:6]
    return out


# --------------------------------------------------------------------------- analytic nullspace
def analytic_nullspace(point: Mapping[int, object], kinds: Mapping[int, str], key_dims: Mapping[int, int],
                       ordering: Sequence[int], chart: str = "gtsam",
                       directions: Sequence[str] = ("translation", "rotation")) -> dict[str, np.ndarray]:
    """Analytic nullspace columns at ``point`` (key -> 4x4 pose / 3-vector / 6-vector) in ``chart``.

    ``directions`` from ``translation`` (3), ``rotation`` (3, about the world axes), ``yaw``
    (1, about gravity ``e_z``) and ``scale`` (1); formulas in the module docstring
    (Dong-Si & Mourikis eq. 37, Chen et al. eq. 71, both charts).
    """
    if chart not in CHARTS:
        raise ValueError(f"chart must be one of {CHARTS}, got {chart!r}")
    D = sum(int(key_dims[k]) for k in ordering)
    out = {}
    for name in directions:
        if name == "translation":
            axes = np.eye(3)
        elif name == "rotation":
            axes = np.eye(3)
        elif name == "yaw":
            axes = np.array([[0.0], [0.0], [1.0]])
        elif name == "scale":
            axes = None
        else:
            raise ValueError(f"unknown nullspace direction {name!r}")
        k = 1 if axes is None else axes.shape[1]
        N = np.zeros((D, k))
        off = 0
        for key in ordering:
            kind, d, x = kinds[key], int(key_dims[key]), point[key]
            blk = N[off:off + d]
            if kind == POSE:
                R, t = x[:3, :3], x[:3, 3]
                if name == "translation":
                    blk[3:] = axes if chart == "world" else R.T @ axes
                elif name in ("rotation", "yaw"):
                    blk[:3] = R.T @ axes
                    at = -skew(t) @ axes             # a x t
                    blk[3:] = at if chart == "world" else R.T @ at
                else:
                    blk[3:, 0] = t if chart == "world" else R.T @ t
            elif kind in (POINT, VELOCITY):
                x = np.asarray(x, dtype=float)
                if name == "translation":
                    if kind == POINT:
                        blk[:] = axes
                elif name in ("rotation", "yaw"):
                    blk[:] = -skew(x) @ axes         # a x p, a x v
                else:
                    blk[:, 0] = x
            elif kind != BIAS:
                raise ValueError(f"unknown state kind {kind!r}")
            off += d
        out[name] = N
    return out


# --------------------------------------------------------------------------- problem instances
@dataclass
class _KernelGroup:
    """N factors of one kernel type: keys (N, n_keys), meas dict, whitening ``sqrt_info`` (m, m)."""

    kernel: object
    keys: np.ndarray
    meas: dict
    sqrt_info: np.ndarray
    in_marg: np.ndarray   # (N,) bool: factor belongs to S_m (involves x_M)


@dataclass
class _NativeFactor:
    factor: object        # a gtsam.NoiseModelFactor (linearize() gives whitened A)
    in_marg: bool


@dataclass
class NullspaceProblem:
    """A small estimation instance with two estimates ``old = x(k)`` and ``new = x(k')`` and no prior.

    ``marginalized`` is ``x_M``, ``blanket`` is ``x_R``; :meth:`jacobian` builds BATCH, STANDARD
    or FEJ (module docstring) in either chart, :meth:`report` compares it with the analytic nullspace.
    """

    name: str
    ordering: list
    key_dims: dict
    kinds: dict
    truth: dict
    new: dict
    old: dict
    marginalized: frozenset
    blanket: frozenset
    groups: list
    natives: list
    directions: tuple
    info: dict = field(default_factory=dict)

    # which estimate each (factor, key) uses
    def _use_old(self, variant: str, in_marg: bool, key: int) -> bool:
        if variant == "batch":
            return False
        if in_marg:
            return True
        if variant == "fej":
            return key in self.blanket and self.kinds[key] != BIAS
        if variant == "standard":
            return False
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")

    def state_point(self, variant: str) -> dict:
        """The estimate of each state that the variant's Jacobians use (x_M at ``old``; FEJ: x_R too)."""
        pt = {}
        for k in self.ordering:
            old = variant != "batch" and (k in self.marginalized or
                                          (variant == "fej" and k in self.blanket and self.kinds[k] != BIAS))
            pt[k] = self.old[k] if old else self.new[k]
        return pt

    def blocks(self, variant: str, chart: str = "gtsam") -> list:
        if chart not in CHARTS:
            raise ValueError(f"chart must be one of {CHARTS}, got {chart!r}")
        out = []
        for g in self.groups:
            n_keys = g.keys.shape[1]
            cur, lin = [], []
            for j in range(n_keys):
                ks = g.keys[:, j]
                cur.append(np.stack([self.new[int(k)] for k in ks]))
                lin.append(np.stack([(self.old if self._use_old(variant, bool(m), int(k)) else self.new)[int(k)]
                                     for k, m in zip(ks, g.in_marg)]))
            _, Hs = g.kernel.evaluate(g.meas, tuple(cur), tuple(lin))
            Hs = [g.sqrt_info @ H for H in Hs]
            if chart == "world":
                Hs = [pose_jacobian_to_world(H, lin[j][:, :3, :3]) if self.kinds[int(g.keys[0, j])] == POSE else H
                      for j, H in enumerate(Hs)]
            out.append((g.keys, Hs))
        for nf in self.natives:
            keys = [int(k) for k in nf.factor.keys()]
            pt = {k: (self.old if self._use_old(variant, nf.in_marg, k) else self.new)[k] for k in keys}
            A, _ = nf.factor.linearize(_to_values(pt, self.kinds)).jacobian()
            blk, c = {}, 0
            for k in keys:
                d = self.key_dims[k]
                H = A[:, c:c + d]
                if chart == "world" and self.kinds[k] == POSE:
                    H = pose_jacobian_to_world(H, pt[k][:3, :3])
                blk[k] = H
                c += d
            out.append(blk)
        return out

    def jacobian(self, variant: str, chart: str = "gtsam") -> np.ndarray:
        """Stacked whitened Jacobian of every measurement for ``variant`` in ``chart``."""
        return stack_jacobian(self.blocks(variant, chart), self.key_dims, self.ordering)

    def nullspace(self, variant: str, chart: str = "gtsam") -> dict:
        """Analytic nullspace columns at :meth:`state_point` in ``chart``."""
        return analytic_nullspace(self.state_point(variant), self.kinds, self.key_dims, self.ordering,
                                  chart, self.directions)

    def report(self, variant: str, chart: str = "gtsam", rtol: float = DEFAULT_RTOL) -> NullspaceReport:
        return nullspace_report(self.jacobian(variant, chart), self.nullspace(variant, chart), rtol)


def _to_values(pt: Mapping[int, object], kinds: Mapping[int, str]) -> gtsam.Values:
    v = gtsam.Values()
    for k, x in pt.items():
        kind = kinds[k]
        if kind == POSE:
            v.insert(k, gtsam.Pose3(x))
        elif kind == BIAS:
            v.insert(k, gtsam.imuBias.ConstantBias(np.asarray(x[:3]), np.asarray(x[3:])))
        else:
            v.insert(k, np.asarray(x, dtype=float))
    return v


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
                            frozenset(blanket), [_KernelGroup(kernel, keys, meas, sqrt_info, in_marg)], [],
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
    natives = [_NativeFactor(gtsam.CombinedImuFactor(xk[i], vk[i], xk[i + 1], vk[i + 1], bk[i], bk[i + 1], pims[i]),
                             in_marg=(i == 0)) for i in range(n_clones - 1)]
    ordering = [k for i in range(n_clones) for k in (xk[i], vk[i], bk[i])] + lk
    kinds = {**{k: POSE for k in xk}, **{k: VELOCITY for k in vk}, **{k: BIAS for k in bk}, **{k: POINT for k in lk}}
    dims = {**{k: 6 for k in xk}, **{k: 3 for k in vk}, **{k: 6 for k in bk}, **{k: 3 for k in lk}}
    return NullspaceProblem("vins", ordering, dims, kinds, truth, new, old, frozenset(marg), frozenset(blanket),
                            [_KernelGroup(kernel, keys, meas, 500.0 * np.eye(2), in_marg)], natives,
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


def nullspace_summary(problem: str, seed: int = 0, rtol: float = DEFAULT_RTOL) -> dict:
    """Nullspace dimension of BATCH, STANDARD and FEJ on ``problem`` in both charts (JSON-ready).

    ``{"batch": d, "standard": d, "fej": d, "world": {...}, "details": {...}}``: GTSAM's Pose3
    chart at the top level, the world chart under ``"world"``; ``details`` holds, per chart and
    variant, rank, nullity, the QR gap and each analytic direction's residual.
    """
    prob = make_problem(problem, seed)
    out, world = {}, {}
    details = {"problem": problem, "seed": seed, "rtol": rtol, "n_states": len(prob.ordering),
               "dim": int(sum(prob.key_dims.values())), "n_measurements": prob.info["n_measurements"],
               "n_marginalized": len(prob.marginalized), "n_blanket": len(prob.blanket),
               "directions": list(prob.directions), "gtsam": {}, "world": {}}
    for chart, dst in (("gtsam", out), ("world", world)):
        for v in VARIANTS:
            rep = prob.report(v, chart, rtol)
            dst[v] = rep.nullity
            details[chart][v] = rep.as_dict()
    out["world"] = world
    out["details"] = details
    return out

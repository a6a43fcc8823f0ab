"""GTSAM's camera factors evaluated in bulk: one compiled pass per group instead of one C++ call per factor.

``GenericStereoFactor3D`` (``Cal3_S2Stereo``) and ``GenericProjectionFactorCal3_S2`` on
``(Pose3, Point3)`` are the bulk of a visual window. A factor is *batched* when its
calibration, noise model and robust estimator are read from it and a probe confirms the
bulk evaluation reproduces ``factor.linearize`` (whitened ``A`` and ``b``) and ``factor.error``
at an inlier, an outlier and a point behind the camera (GTSAM's Python API does not expose
``body_P_sensor`` or the cheirality flags of stereo factors; the probe rejects any factor
they change). Anything else stays on GTSAM's own linearization.

The model, as GTSAM's (``StereoCamera::project``, ``PinholeCamera::project``):
``q = R^T (p - t)`` (camera frame), stereo ``h = (c_x + f_x q_x/q_z, c_x + f_x (q_x - b)/q_z,
c_y + f_y q_y/q_z)``, mono ``h = (f_x q_x/q_z + s q_y/q_z + c_x, f_y q_y/q_z + c_y)``; the
error ``e = h - z`` whitened by the noise model's ``R``; behind the camera (``q_z <= 0``)
``e = 2 f_x`` in every row with zero Jacobians. Robust models reweight ``A`` and ``e`` by
``sqrt(w(||R e||))`` (GTSAM's block reweighting) and cost ``rho(||R e||)``; Gaussian ones
cost ``0.5 ||R e||^2``. Under FEJ the Jacobian (and its robust weight) is taken at the mixed
point ``x_bar``, the residual (and its weight) at ``x`` (:mod:`fejgraph.engine.linearize`).
"""
from __future__ import annotations

import re

import gtsam
import numpy as np

from custom_factors._camera_jit import camera_jacobians, camera_points

__all__ = ["batch_signature", "body_candidates", "verify_bulk", "describe", "measured", "signature_key", "CAMERA_TYPES",
           "CameraBatch", "CameraBatches"]

_I4 = np.eye(4)
_FLOAT = re.compile(r"[-+]?\d\.\d+e[-+]\d+")
CAMERA_TYPES = (gtsam.GenericStereoFactor3D, gtsam.GenericProjectionFactorCal3_S2)
_PROBE_POSE = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, -0.2, 0.3), gtsam.Point3(0.2, -0.1, 0.3))


def _robust_of(model):
    """``(name, k)`` of a supported robust estimator, ``None`` for a Gaussian model, ``False`` if unsupported."""
    if not isinstance(model, gtsam.noiseModel.Robust):
        return None
    rob = model.robust()
    big = 1e6
    if isinstance(rob, gtsam.noiseModel.mEstimator.Huber):
        return ("huber", float(rob.weight(big)) * big)
    if isinstance(rob, gtsam.noiseModel.mEstimator.Cauchy):
        w = float(rob.weight(1.0))
        return ("cauchy", float(np.sqrt(w / (1.0 - w))))
    return False


def _sqrt_weight(robust, r: np.ndarray) -> np.ndarray:
    kind, k = robust
    if kind == "huber":
        return np.sqrt(np.where(r <= k, 1.0, k / np.maximum(r, 1e-300)))
    return np.sqrt(k * k / (k * k + r * r))


def _loss(robust, r: np.ndarray) -> np.ndarray:
    if robust is None:
        return 0.5 * r * r
    kind, k = robust
    if kind == "huber":
        return np.where(r <= k, 0.5 * r * r, k * r - 0.5 * k * k)
    return 0.5 * k * k * np.log1p((r / k) ** 2)


def describe(f):
    """``(kind, calibration, R, robust)`` read from ``f``, or ``None`` if ``f`` is not a supported type."""
    if isinstance(f, gtsam.GenericStereoFactor3D):
        K = f.calibration()
        kind, cal = "stereo", (K.fx(), K.fy(), K.skew(), K.px(), K.py(), K.baseline())
    elif isinstance(f, gtsam.GenericProjectionFactorCal3_S2):
        if f.throwCheirality():
            return None
        K = f.calibration()
        kind, cal = "mono", (K.fx(), K.fy(), K.skew(), K.px(), K.py(), 0.0)
    else:
        return None
    model = f.noiseModel()
    robust = _robust_of(model)
    if robust is False:
        return None
    base = model.noise() if robust is not None else model
    if base.isConstrained():
        return None
    return kind, tuple(float(c) for c in cal), np.asarray(base.R(), float), robust


def body_candidates(f) -> list:
    """Candidates for the factor's ``body_P_sensor`` (4x4), read from its serialization: GTSAM's Python
    API has no accessor, the archive ends with the optional pose's rotation and translation. Each
    candidate is only a guess; the probes decide (:func:`batch_signature`, :func:`verify_bulk`)."""
    nums = [float(x) for x in _FLOAT.findall(f.serialize())]
    if len(nums) < 12:
        return []
    r, t = np.array(nums[-12:-3]), np.array(nums[-3:])
    out = []
    for R in (r.reshape(3, 3), r.reshape(3, 3).T):
        if np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, t
            out.append(T)
    return out


def batch_signature(f, pose_key: int, point_key: int, body: np.ndarray | None = None):
    """The bulk group ``f`` belongs to (a hashable tuple) if its evaluation is verified (module docstring),
    else ``None``. ``pose_key``, ``point_key``: its keys (a Pose3 and a Point3); ``body``: the
    ``body_P_sensor`` to test (default: none, then the candidates of :func:`body_candidates`)."""
    d = describe(f)
    if d is None:
        return None
    if body is None:
        for B in [_I4] + body_candidates(f):
            sig = batch_signature(f, pose_key, point_key, B)
            if sig is not None:
                return sig
        return None
    kind, cal, R, robust = d
    batch = CameraBatch(kind, cal, R, robust, np.zeros(1, np.int64), np.zeros(1, np.int64), measured(f, kind)[None],
                        body)
    z = batch.z[0]
    pose = _PROBE_POSE.compose(gtsam.Pose3(body).inverse())     # the camera at _PROBE_POSE
    # a point on the measured ray at depth 4 (inlier), moved sideways (outlier), and behind the camera
    ray = np.array([(z[0] - cal[3]) / cal[0], (z[-1] - cal[4]) / cal[1], 1.0])
    for q in (4.0 * ray + np.array([1e-3, -2e-3, 0.0]), 4.0 * ray + np.array([0.7, 0.4, 0.0]), -ray):
        p = _PROBE_POSE.transformFrom(q)
        vals = gtsam.Values()
        vals.insert(pose_key, pose)
        vals.insert(point_key, gtsam.Point3(*p))
        try:
            lin = f.linearize(vals)
            err = f.error(vals)
        except RuntimeError:
            return None          # GTSAM throws here (a cheirality exception): keep GTSAM's behaviour
        Ab = np.asarray(lin.augmentedJacobian(), float)
        cols = [int(k) for k in lin.keys()]
        T = pose.matrix()[None]
        e, Hs = batch.whitened(T, p[None], T, p[None])
        A = np.concatenate(Hs if cols == [pose_key, point_key] else Hs[::-1], axis=2)[0]
        scale = 1.0 + np.abs(Ab).max()
        if not (np.allclose(A, Ab[:, :-1], rtol=1e-9, atol=1e-9 * scale)
                and np.allclose(-e[0], Ab[:, -1], rtol=1e-9, atol=1e-9 * scale)
                and abs(batch.errors(T, p[None]).sum() - err) <= 1e-9 * (1.0 + abs(err))):
            return None
    return kind, cal, R.tobytes(), robust, np.ascontiguousarray(body, float).tobytes()


class CameraBatch:
    """``N`` camera factors of one signature; poses and points given per factor as arrays."""

    def __init__(self, kind: str, cal: tuple, R: np.ndarray, robust, pose_idx: np.ndarray, point_idx: np.ndarray,
                 z: np.ndarray, body: np.ndarray | None = None):
        self.kind, self.cal, self.R, self.robust = kind, cal, R, robust
        self.body = _I4 if body is None else np.ascontiguousarray(body, float)   # body_P_sensor
        self.mode = 1 if kind == "stereo" else 0
        self.m = 3 if kind == "stereo" else 2
        self.pose_idx, self.point_idx, self.z = pose_idx, point_idx, z
        off = R - np.diag(np.diag(R))
        self.R_diag = np.diag(R).copy() if not off.any() else None
        self.unit = self.R_diag is not None and bool(np.all(self.R_diag == 1.0))   # whitening is the identity

    def _project(self, q: np.ndarray) -> np.ndarray:
        fx, fy, s, cx, cy, b = self.cal
        with np.errstate(divide="ignore", invalid="ignore"):
            iz = 1.0 / q[:, 2]
            if self.mode == 1:
                h = np.stack([cx + fx * q[:, 0] * iz, cx + fx * (q[:, 0] - b) * iz, cy + fy * q[:, 1] * iz], axis=1)
            else:
                x, y = q[:, 0] * iz, q[:, 1] * iz
                h = np.stack([fx * x + s * y + cx, fy * y + cy], axis=1)
        e = h - self.z
        e[q[:, 2] <= 0] = 2.0 * fx
        return e

    def _whiten(self, e: np.ndarray) -> np.ndarray:
        if self.unit:
            return e
        return e * self.R_diag if self.R_diag is not None else e @ self.R.T

    def _whiten_rows(self, H: np.ndarray) -> np.ndarray:
        """``R H`` per factor, ``H`` (N, m, d)."""
        if self.unit:
            return H
        if self.R_diag is not None:
            H *= self.R_diag[None, :, None]
            return H
        return np.einsum("ij,njk->nik", self.R, H)

    def _calibrate(self, H: np.ndarray) -> np.ndarray:
        """``[[f_x, s], [0, f_y]] H`` per factor: normalized mono Jacobians to pixels."""
        fx, fy, s = self.cal[0], self.cal[1], self.cal[2]
        out = np.empty_like(H)
        out[:, 0] = fx * H[:, 0] + s * H[:, 1]
        out[:, 1] = fy * H[:, 1]
        return out

    def errors(self, T: np.ndarray, p: np.ndarray) -> np.ndarray:
        """GTSAM's ``error`` of every factor at poses ``T`` (N, 4, 4) and points ``p`` (N, 3)."""
        ew = self._whiten(self._project(camera_points(T, p, self.body)))
        return _loss(self.robust, np.sqrt(np.einsum("ij,ij->i", ew, ew)))

    def whitened(self, Tc, pc, Tl, pl):
        """``(e, [A_pose, A_point])``: the whitened (robust-weighted) error at ``(Tc, pc)`` and Jacobians at
        ``(Tl, pl)``, as GTSAM's ``linearize`` gives them (``e = -b``)."""
        fx, fy, _, _, _, b = self.cal
        q, Hp, Hl = camera_jacobians(Tc, pc, Tl, pl, self.body, self.mode, fx, fy, b)
        if self.mode == 0:
            Hp, Hl = self._calibrate(Hp), self._calibrate(Hl)
        ql = None if (Tl is Tc and pl is pc) else camera_points(Tl, pl, self.body)   # the linearization point
        behind_l = (q if ql is None else ql)[:, 2] <= 0
        if behind_l.any():
            Hp[behind_l] = 0.0
            Hl[behind_l] = 0.0
        ew = self._whiten(self._project(q))
        Hp, Hl = self._whiten_rows(Hp), self._whiten_rows(Hl)
        if self.robust is not None:
            wb = _sqrt_weight(self.robust, np.sqrt(np.einsum("ij,ij->i", ew, ew)))
            if ql is None:
                wa = wb
            else:
                el = self._whiten(self._project(ql))
                wa = _sqrt_weight(self.robust, np.sqrt(np.einsum("ij,ij->i", el, el)))
            ew = ew * wb[:, None]
            Hp = Hp * wa[:, None, None]
            Hl = Hl * wa[:, None, None]
        return ew, [Hp, Hl]


def _pose_rows(values: gtsam.Values) -> np.ndarray:
    """Every Pose3 of ``values`` as (n, 4, 4), in sorted key order (``gtsam.utilities.extractPose3``)."""
    rows = np.asarray(gtsam.utilities.extractPose3(values), float).reshape(-1, 12)
    T = np.zeros((len(rows), 4, 4))
    T[:, :3, :3] = rows[:, :9].reshape(-1, 3, 3)
    T[:, :3, 3] = rows[:, 9:]
    T[:, 3, 3] = 1.0
    return T


class KeyTypes:
    """Every key of a window with whether its value is a Pose3 and its dimension, as sorted arrays."""

    def __init__(self, keys, is_pose, dims):
        keys = np.asarray(keys, np.uint64)
        order = np.argsort(keys, kind="stable")
        self.keys = keys[order]
        self.is_pose = np.asarray(is_pose, bool)[order]
        self.dims = np.asarray(dims, np.int64)[order]

    @classmethod
    def of(cls, core) -> "KeyTypes":
        keys = list(core.dims)
        known = core.types
        names = [known.get(k) or core.type_of(k) for k in keys]
        return cls(keys, np.fromiter(map("Pose3".__eq__, names), bool, len(keys)),
                   np.fromiter(core.dims.values(), np.int64, len(keys)))

    def subset(self, keys) -> "KeyTypes":
        """The entries of ``keys`` (all of them known)."""
        keys = np.asarray(keys, np.uint64)
        pos = np.searchsorted(self.keys, keys)
        return KeyTypes(keys, self.is_pose[pos], self.dims[pos])


class _Reader:
    """Reads the Pose3 or Point3 of a fixed key list from ``gtsam.Values`` in one C++ call where it is safe.

    ``key_types``: a :class:`KeyTypes` of every value that will be read from.
    """

    def __init__(self, keys, pose: bool, key_types: KeyTypes):
        keys = np.asarray(keys, np.uint64)
        self.keys, self.pose = keys.tolist(), pose
        same = key_types.keys[key_types.is_pose if pose else ~key_types.is_pose]
        rows = np.searchsorted(same, keys)
        if len(same):
            rows = np.where(same[np.minimum(rows, len(same) - 1)] == keys, rows, -1)
        self.rows = np.asarray(rows, np.int64) if len(same) else np.full(len(keys), -1, np.int64)
        # extractPoint3 reads every vector value as a Point3 (a Point2 out of bounds), so it is used
        # only where every value that is not a Pose3 is a 3-vector
        self.bulk = pose or bool(np.all(key_types.is_pose | (key_types.dims == 3)))
        self.n_same = len(same)

    def read(self, values: gtsam.Values) -> np.ndarray:
        if self.pose:
            return _pose_rows(values)[self.rows]
        if self.bulk:
            P = np.asarray(gtsam.utilities.extractPoint3(values), float).reshape(-1, 3)
            if len(P) == self.n_same:
                return P[self.rows]
        return np.array([values.atPoint3(k) for k in self.keys], float).reshape(-1, 3)


#: signatures whose bulk evaluation passed the full probe (:func:`batch_signature`) in this process
_VERIFIED: dict = {}


def signature_key(d) -> tuple:
    """The hashable signature of :func:`describe`'s ``(kind, calibration, R, robust)``."""
    kind, cal, R, robust = d
    return kind, cal, R.tobytes(), robust


def measured(f, kind: str) -> np.ndarray:
    """The factor's measurement: ``(u_L, u_R, v)`` (stereo) or ``(u, v)`` (mono)."""
    return np.asarray(f.measured().vector() if kind == "stereo" else f.measured(), float)


def _matches(core, key: tuple, body: np.ndarray, slots: list, z: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(ok, in_front)`` per slot: the bulk ``unwhitenedError`` with ``body`` equals GTSAM's at the estimate
    (``z``: the factors' measurements, one row per slot, if the caller has them)."""
    factors, slot_keys, values = core.factors, core.slot_keys, core.values
    kind, cal, Rb, robust = key
    m = 3 if kind == "stereo" else 2
    if z is None:
        z = np.array([measured(factors[i], kind) for i in slots]).reshape(-1, m)
    poses: dict = {}                      # the factors of a step share few poses: each read once
    for i in slots:
        k = slot_keys[i][0]
        if k not in poses:
            poses[k] = values.atPose3(k).matrix()
    T = np.array([poses[slot_keys[i][0]] for i in slots]).reshape(-1, 4, 4)
    p = np.array([values.atPoint3(slot_keys[i][1]) for i in slots], float).reshape(-1, 3)
    q = camera_points(T, p, body)
    mine = CameraBatch(kind, cal, np.frombuffer(Rb).reshape(m, m), robust, None, None, z, body)._project(q)
    theirs = np.array([factors[i].unwhitenedError(values) for i in slots], float).reshape(-1, m)
    front = q[:, 2] > 0
    return (np.abs(mine - theirs) <= 1e-9 * (1.0 + np.abs(theirs))).all(axis=1) & front, front


def verify_bulk(core, key: tuple, slots: list, bodies: list, z: np.ndarray | None = None) -> list:
    """The bulk signature of each of ``slots`` (camera factors described by ``key``), ``None`` where the
    factor stays on GTSAM's linearization.

    Each factor is checked against GTSAM's ``unwhitenedError`` at the window's estimate with the
    ``body_P_sensor`` candidates in ``bodies`` (the last one that matched first, identity if none has;
    the list learns the ones found), then alone with its own serialized candidates
    (:func:`batch_signature`), as is a factor whose point is behind the camera there; a candidate
    found that way is tried at once on the factors still unchecked. Each signature (calibration,
    noise model, robust estimator, ``body_P_sensor``) is probed in full once per process, on a
    factor that matched it. ``z``: the factors' measurements (one row per slot), if the caller has them.
    """
    factors = core.factors
    out: list = [None] * len(slots)
    todo = list(range(len(slots)))
    if not any(np.array_equal(b, _I4) for b in bodies):
        bodies.append(_I4)

    def try_body(body, todo):
        ok, _ = _matches(core, key, body, [slots[n] for n in todo], None if z is None else z[todo])
        hit = [n for n, good in zip(todo, ok) if good]
        if not hit:
            return todo
        sig = key + (np.ascontiguousarray(body, float).tobytes(),)
        if sig not in _VERIFIED:
            i = slots[hit[0]]
            _VERIFIED[sig] = batch_signature(factors[i], *core.slot_keys[i], body=body) is not None
        if not _VERIFIED[sig]:
            return todo
        for n in hit:
            out[n] = sig
        for j, b in enumerate(bodies):           # the body that matched is tried first next time
            if b is body:
                bodies.insert(0, bodies.pop(j))
                break
        return [n for n, good in zip(todo, ok) if not good]

    for body in list(bodies):
        if not todo:
            break
        todo = try_body(body, todo)
    while todo:                                  # a new body_P_sensor, or the point behind the camera
        n = todo.pop(0)
        i = slots[n]
        sig = batch_signature(factors[i], *core.slot_keys[i])
        if sig is None or sig[:4] != key:
            continue
        _VERIFIED[sig] = True
        out[n] = sig
        body = np.frombuffer(sig[4]).reshape(4, 4)
        if not any(np.array_equal(body, b) for b in bodies):
            body = body.copy()
            bodies.append(body)
            if todo:
                todo = try_body(body, todo)
    return out


class CameraBatches:
    """The batched camera factors of a window, grouped by signature (:class:`~fejgraph.engine.slot_table.SlotTable`).

    ``offsets_of(keys)``: the keys' column offsets in the block system (:class:`fejgraph.solve.BlockSystem`'s
    convention), for an array of keys.
    """

    def __init__(self, core, table, slots: np.ndarray, offsets_of):
        self.slots = slots
        pk, qk = table.pose[slots], table.point[slots]
        pose_keys, pose_inv = np.unique(pk, return_inverse=True)
        point_keys, point_inv = np.unique(qk, return_inverse=True)
        pose_inv, point_inv = pose_inv.ravel(), point_inv.ravel()
        types = KeyTypes.of(core)
        pose_off, point_off = offsets_of(pose_keys), offsets_of(point_keys)
        self.poses = _Reader(pose_keys, True, types)
        self.points = _Reader(point_keys, False, types)
        first_keys = np.asarray(core.first.keys(), np.uint64) if core.first.size() else np.zeros(0, np.uint64)
        first_types = types.subset(first_keys)
        fp = np.flatnonzero(np.isin(pose_keys, first_keys))
        fq = np.flatnonzero(np.isin(point_keys, first_keys))
        self.first_poses = (fp, _Reader(pose_keys[fp], True, first_types)) if len(fp) else None
        self.first_points = (fq, _Reader(point_keys[fq], False, first_types)) if len(fq) else None
        sig = table.sig[slots]
        self.batches = []
        for sid in np.unique(sig):
            sel = np.nonzero(sig == sid)[0]
            kind, cal, Rb, robust, Bb = table.signatures[int(sid)]
            m = 3 if kind == "stereo" else 2
            b = CameraBatch(kind, cal, np.frombuffer(Rb).reshape(m, m), robust, pose_inv[sel], point_inv[sel],
                            table.z[slots[sel], :m], np.frombuffer(Bb).reshape(4, 4))
            b.offsets = np.stack([pose_off[b.pose_idx], point_off[b.point_idx]], axis=1)
            self.batches.append(b)
        self._last = self._first = None

    def _read(self, values: gtsam.Values):
        """``(T, p)`` of every pose and point at ``values`` (read-only arrays). The last ``values`` read is
        remembered: Levenberg-Marquardt builds its next system at the candidate whose error it took. A
        ``gtsam.Values`` changed in place (the window's own, by ``insert`` or ``marginalize``) changes the
        window's structure, hence its layout and this object."""
        last = self._last
        if last is not None and last[0] is values:
            return last[1], last[2]
        T, p = self.poses.read(values), self.points.read(values)
        T.flags.writeable = p.flags.writeable = False
        self._last = (values, T, p)
        return T, p

    def _first_rows(self, first: gtsam.Values):
        """The first estimates' pose and point rows (read once per ``first``, which is fixed with the layout)."""
        c = self._first
        if c is None or c[0] is not first:
            c = self._first = (first, None if self.first_poses is None else self.first_poses[1].read(first),
                               None if self.first_points is None else self.first_points[1].read(first))
        return c[1], c[2]

    def _arrays(self, values: gtsam.Values, first: gtsam.Values | None):
        T, p = self._read(values)
        if first is None:
            return T, p, T, p
        Tl, pl = T, p
        fT, fp = self._first_rows(first)
        if fT is not None:
            Tl = T.copy()
            Tl[self.first_poses[0]] = fT
        if fp is not None:
            pl = p.copy()
            pl[self.first_points[0]] = fp
        return T, p, Tl, pl

    def blocks(self, values: gtsam.Values, first: gtsam.Values | None):
        """Per group ``(offsets, e, [A_pose, A_point])``: residuals at ``values``, Jacobians at the mixed point."""
        T, p, Tl, pl = self._arrays(values, first)
        out = []
        for b in self.batches:
            ti, qi = b.pose_idx, b.point_idx
            Tc, pc = T[ti], p[qi]
            e, Hs = b.whitened(Tc, pc, Tc if Tl is T else Tl[ti], pc if pl is p else pl[qi])
            out.append((b.offsets, e, Hs))
        return out

    def error(self, values: gtsam.Values) -> float:
        """GTSAM's error of the batched factors at ``values``."""
        T, p = self._read(values)
        return float(sum(b.errors(T[b.pose_idx], p[b.point_idx]).sum() for b in self.batches))

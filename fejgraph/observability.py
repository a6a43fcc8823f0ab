"""Online observability monitor: information an estimator holds along directions no measurement can see.

For VO the global translation and rotation (6 directions), for VINS the global position and yaw
(4), are unobservable: the true information matrix ``Lambda`` has them in its nullspace,
``Lambda N = 0`` (Dong-Si & Mourikis eq. 37; Chen et al. eq. 71). An estimator whose factors are
linearized at two estimates of one state gains information along ``N`` that no measurement
carries (Dong-Si & Mourikis eq. 27; Chen et al. eq. 46-48), and turns overconfident. This module
measures that information without any ground truth, on the smoother's own linear system.

Directions. ``N`` (:func:`fejgraph.nullspace.analytic_nullspace`, GTSAM's chart) is evaluated at the
point where the smoother evaluates its Jacobians: the *mixed point* ``x_bar`` (first estimates
where a key has one, the estimate elsewhere, :func:`fejgraph.engine.linearize.mixed_point`). For
FEJ every Jacobian is taken there, so ``N(x_bar)`` is exact; STANDARD and BATCH have no first
estimates and ``x_bar`` is the current estimate.

Measure. For a group of ``k`` directions ``N`` (``n`` tangent dimensions in all), the mean
information along the subspace against the mean information per dimension,

    ``rho = [tr((N^T N)^-1 N^T Lambda N) / k] / [tr(Lambda) / n]``,

is invariant to the basis of ``N`` and to a common scaling of ``Lambda``: 0 for an exact nullspace
(FEJ and BATCH: rounding, about 1e-12 and below), of order 1 when the directions are as well
determined as an average direction. ``N^T Lambda N = sum_f (A_f N_f)^T (A_f N_f)`` is a sum of
non-negative per-factor terms, so it is computed without cancellation from the whitened Jacobians
(``sparseJacobian_`` of the Jacobian-form factors, the information of the Hessian-form ones).

Reported per marginalization for the new marginal prior and for the whole window
(:class:`SpuriousInformation`); :class:`ObservabilityMonitor` keeps the record and warns once
when ``rho`` passes a threshold.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Protocol

import gtsam
import numpy as np
import scipy.sparse as sp

from fejgraph.engine.linearize import mixed_point
from fejgraph.nullspace import BIAS, POINT, POSE, VELOCITY, analytic_nullspace

__all__ = ["DIRECTIONS", "SpuriousInformation", "spurious_information", "injected_information",
           "MarginalPrior", "MarginalPriors", "EnginePriors", "marginal_priors",
           "nullspace_columns", "ObservabilityMonitor", "key_kind"]

#: the unobservable directions per problem
DIRECTIONS = {"vo": ("translation", "rotation"), "vins": ("translation", "yaw")}


@dataclass(frozen=True)
class SpuriousInformation:
    """``rho`` (module docstring) per direction group and over all directions, for one linear system."""

    groups: dict                #: direction group -> rho
    total: float                #: rho over all directions together
    trace_per_dim: float        #: tr(Lambda) / n
    dims: int                   #: n

    def as_dict(self) -> dict:
        return {"groups": dict(self.groups), "total": self.total, "trace_per_dim": self.trace_per_dim,
                "dims": self.dims}


def key_kind(key: int, type_name: str, dim: int) -> str | None:
    """The state kind of a key for the analytic nullspace, from its GTSAM type name, and for 3-vectors from the symbol letter (``v``: velocity, ``b``:
    bias, otherwise a point). ``None``: a kind the directions do not move (calibrations, anything
    else): it is held at zero."""
    if type_name == "Pose3":
        return POSE
    if type_name in ("Bias", "imuBias") or type_name.startswith("ConstantBias"):
        return BIAS
    if type_name in ("Point3", "Vector") and dim == 3:
        return {ord("v"): VELOCITY, ord("b"): BIAS}.get(gtsam.Symbol(key).chr(), POINT)
    return None


def _nullspace(points: dict, kinds: dict, dims: dict, keys, directions) -> dict:
    """Analytic nullspace columns over ``keys`` at ``points`` (key -> 4x4 pose / 3-vector / None);
    kinds the directions do not move (``None``) get zero rows."""
    kk = {k: (kinds[k] if kinds[k] is not None else BIAS) for k in keys}
    return analytic_nullspace(points, kk, dims, list(keys), "gtsam", directions)


def _gtsam_points(core, keys, point: gtsam.Values) -> tuple[dict, dict, dict]:
    kinds, pts, dims = {}, {}, {}
    for k in keys:
        dims[k] = core.dims[k]
        kinds[k] = kind = key_kind(k, core.type_of(k), dims[k])
        if kind == POSE:
            pts[k] = point.atPose3(k).matrix()
        elif kind in (POINT, VELOCITY):
            pts[k] = np.asarray(point.atVector(k), float)
        else:
            pts[k] = None
    return pts, kinds, dims


def nullspace_columns(core, keys, point: gtsam.Values, directions=DIRECTIONS["vo"]) -> dict[str, np.ndarray]:
    """Analytic nullspace columns (direction group -> ``(n, k)``, GTSAM's chart) over ``keys`` of a
    :class:`fejgraph.engine.Smoother` ``core`` at ``point``; zero rows for kinds the directions do not move."""
    pts, kinds, dims = _gtsam_points(core, keys, point)
    return _nullspace(pts, kinds, dims, keys, directions)


def _directions(core, keys, point: gtsam.Values, directions) -> tuple[dict, list, dict]:
    """:func:`nullspace_columns`, the ordering and the tangent dimensions."""
    pts, kinds, dims = _gtsam_points(core, keys, point)
    return _nullspace(pts, kinds, dims, keys, directions), list(keys), dims


def _rho(M: np.ndarray, G: np.ndarray, trace_per_dim: float) -> float:
    k = M.shape[0]
    if trace_per_dim <= 0 or k == 0:
        return float("nan")
    return float(np.trace(np.linalg.solve(G, M)) / k / trace_per_dim)


def _summary(NtHN: np.ndarray, N: dict, Nall: np.ndarray, trace: float, n: int) -> SpuriousInformation:
    tpd = trace / n if n else 0.0
    groups, o = {}, 0
    for name, Ng in N.items():
        k = Ng.shape[1]
        sl = slice(o, o + k)
        groups[name] = _rho(NtHN[sl, sl], Ng.T @ Ng, tpd)
        o += k
    return SpuriousInformation(groups, _rho(NtHN, Nall.T @ Nall, tpd), tpd, n)


class _Columns:
    def __init__(self, ordering, dims):
        self.index, o = {}, 0
        for k in ordering:
            self.index[k] = o
            o += dims[k]
        self.n = o

    def of(self, keys, dims) -> np.ndarray:
        return np.concatenate([self.index[k] + np.arange(dims[k]) for k in keys]) if keys else np.zeros(0, int)


def _jacobian_part(lin: gtsam.GaussianFactorGraph, cols: _Columns, dims, Nall) -> tuple[np.ndarray, float]:
    """``sum_f (A_f N)^T (A_f N)`` and ``sum_f ||A_f||_F^2`` over a graph of Jacobian factors."""
    k = Nall.shape[1]
    if not lin.size():
        return np.zeros((k, k)), 0.0
    keys = sorted(int(x) for x in lin.keyVector())
    if not keys:
        return np.zeros((k, k)), 0.0
    cmap = cols.of(keys, dims)
    S = lin.sparseJacobian_()
    i, j, v = S[0].astype(np.int64) - 1, S[1].astype(np.int64) - 1, S[2]
    a = j < len(cmap)                               # drop the b column
    i, j, v = i[a], j[a], v[a]
    if not len(v):
        return np.zeros((k, k)), 0.0
    A = sp.csr_matrix((v, (i, cmap[j])), shape=(int(i.max()) + 1, cols.n))
    AN = A @ Nall
    return AN.T @ AN, float(v @ v)


def _hessian_part(lin: gtsam.GaussianFactorGraph, cols: _Columns, dims, Nall) -> tuple[np.ndarray, float]:
    k = Nall.shape[1]
    M, tr = np.zeros((k, k)), 0.0
    for t in range(lin.size()):
        f = lin.at(t)
        if f is None or f.empty():
            continue
        ix = cols.of([int(x) for x in f.keys()], dims)
        info = np.asarray(gtsam.HessianFactor(f).information(), float) if not isinstance(f, gtsam.HessianFactor) \
            else np.asarray(f.information(), float)
        Nf = Nall[ix]
        M += Nf.T @ info @ Nf
        tr += float(np.trace(info))
    return M, tr


def _split(core, slots):
    """Jacobian-form factors and the others (marginal priors, smart factors) of ``slots``, each split by
    whether the factor touches a first estimate (linearized at the mixed point) or not."""
    jf, jm, hf, hm = (gtsam.NonlinearFactorGraph() for _ in range(4))
    for i in slots:
        f = core.factors[i]
        if f is None:
            continue
        fe = i in core.fe_slots
        if isinstance(f, gtsam.NoiseModelFactor):
            (jm if fe else jf).push_back(f)
        else:
            (hm if fe else hf).push_back(f)
    return jf, jm, hf, hm


def _measure(core, slots, keys, directions) -> SpuriousInformation:
    mixed = mixed_point(core.values, core.first)
    N, ordering, dims = _directions(core, keys, mixed, directions)
    Nall = np.hstack(list(N.values()))
    cols = _Columns(ordering, dims)
    free = [k for k in ordering if k not in core.frozen]
    jf, jm, hf, hm = _split(core, slots)
    M, tr = np.zeros((Nall.shape[1],) * 2), 0.0
    for graph, point, part in ((jf, core.values, _jacobian_part), (jm, mixed, _jacobian_part),
                               (hf, core.values, _hessian_part), (hm, mixed, _hessian_part)):
        if graph.size():
            m, t = part(graph.linearize(point), cols, dims, Nall)
            M += m
            tr += t
    if len(free) != len(ordering):                 # frozen keys (FIXED) take no step: rows out
        keep = cols.of(free, dims)
        Nall = Nall[keep]
        N = {name: Ng[keep] for name, Ng in N.items()}
    return _summary(M, N, Nall, tr, cols.n if len(free) == len(ordering) else len(cols.of(free, dims)))


def spurious_information(core, directions=DIRECTIONS["vo"], prior_slots=None) -> dict[str, SpuriousInformation]:
    """``rho`` of the window (every factor) and of the marginal priors (``prior_slots``, default the
    core's current ones) of :class:`fejgraph.engine.Smoother` ``core`` (module docstring)."""
    slots = [i for i, f in enumerate(core.factors) if f is not None]
    out = {"window": _measure(core, slots, list(core.dims), directions)}
    ps = sorted(core.prior_slots if prior_slots is None else prior_slots)
    if ps:
        pkeys = sorted({k for i in ps for k in core.slot_keys[i]})
        out["prior"] = _measure(core, ps, pkeys, directions)
    return out


@dataclass(frozen=True)
class MarginalPrior:
    """One marginal prior as the monitor reads it: its keys (in its information's order), their kinds
    (:func:`key_kind`) and tangent dimensions, its information ``Lambda_p``, and two points (key ->
    4x4 pose / 3-vector / None for kinds the directions do not move): ``now``, where the window
    takes its Jacobians (``x_bar``), and ``then``, where the prior took them when it was made (``x_p``)."""

    keys: list
    kinds: dict
    dims: dict
    info: np.ndarray
    now: dict
    then: dict


class MarginalPriors(Protocol):
    """What :func:`injected_information` reads of an estimator core: its marginal priors, each with
    the points of its Jacobians now and when it was made, and (for a core whose priors do not keep
    that point) the moment new priors exist. ``core``: the core it reads."""

    core: object

    def priors(self) -> list[MarginalPrior]: ...

    def made(self, prior_slots) -> None: ...


class EnginePriors:
    """:class:`MarginalPriors` of a :class:`fejgraph.engine.Smoother`, from its public attributes: the
    priors are the factors at ``core.prior_slots`` (a constant Jacobian); ``x_bar`` is the mixed point
    (:func:`fejgraph.engine.linearize.mixed_point`); ``x_p`` is recorded here by :meth:`made` (``points``:
    slot -> ``gtsam.Values``), since the core does not keep it."""

    def __init__(self, core, points: dict | None = None):
        self.core = core
        self.points = {} if points is None else points

    def made(self, prior_slots) -> None:
        core = self.core
        mixed = mixed_point(core.values, core.first)
        self.points = {s: v for s, v in self.points.items() if s in core.prior_slots}
        for s in prior_slots:
            self.points[s] = mixed.extract([int(k) for k in core.slot_keys[s]])

    def priors(self) -> list[MarginalPrior]:
        core = self.core
        slots = sorted(s for s in core.prior_slots if s in self.points)
        if not slots:
            return []
        mixed = mixed_point(core.values, core.first)
        out = []
        for s in slots:
            lin = core.factors[s].linearize(core.values)
            hf = lin if isinstance(lin, gtsam.HessianFactor) else gtsam.HessianFactor(lin)
            keys = [int(k) for k in lin.keys()]
            now, kinds, dims = _gtsam_points(core, keys, mixed)
            then, _, _ = _gtsam_points(core, keys, self.points[s])
            out.append(MarginalPrior(keys, kinds, dims, np.asarray(hf.information(), float), now, then))
        return out


def marginal_priors(core) -> MarginalPriors:
    """The :class:`MarginalPriors` of a :class:`fejgraph.engine.Smoother`: :class:`EnginePriors`."""
    return EnginePriors(core)


def injected_information(priors: MarginalPriors, directions=DIRECTIONS["vo"]) -> float:
    """``rho`` of the information the marginal priors hold along ``N`` at the window's Jacobian point
    ``x_bar`` beyond what they held at their own Jacobian point ``x_p`` (:class:`MarginalPrior`):

        ``Delta = sum_p N(x_bar)^T Lambda_p N(x_bar) - N(x_p)^T Lambda_p N(x_p)``,
        ``rho = lambda_max(G^-1/2 Delta G^-1/2) / [sum_p tr(Lambda_p) / sum_p n_p]``, ``G = N^T N``:

    the largest information gained along one unit direction of span(N), against the priors' mean
    information per dimension (a gain in one direction is not hidden by a loss in another).

    Every other factor is linearized at ``x_bar`` and has ``N(x_bar)`` in its Jacobian's nullspace
    (absolute factors such as a gauge prior hold the same information in both terms), so ``Delta``
    is the information the window gains along ``N`` from two linearization points of one state
    (Dong-Si & Mourikis eq. 27). FEJ keeps ``x_bar = x_p`` on every prior key: 0. NaN without priors."""
    k = sum(3 if d in ("translation", "rotation") else 1 for d in directions)
    D, G, tr, n = np.zeros((k, k)), np.zeros((k, k)), 0.0, 0
    for p in priors.priors():
        N_now = np.hstack(list(_nullspace(p.now, p.kinds, p.dims, p.keys, directions).values()))
        N_then = np.hstack(list(_nullspace(p.then, p.kinds, p.dims, p.keys, directions).values()))
        D += N_now.T @ p.info @ N_now - N_then.T @ p.info @ N_then
        G += N_now.T @ N_now
        tr += float(np.trace(p.info))
        n += p.info.shape[0]
    if not n or tr <= 0:
        return float("nan")
    w, V = np.linalg.eigh(G)
    Gi = V @ np.diag(1.0 / np.sqrt(np.maximum(w, 1e-300))) @ V.T
    return float(np.linalg.eigvalsh(Gi @ D @ Gi)[-1] / (tr / n))


@dataclass
class ObservabilityMonitor:
    """Spurious information of a :class:`fejgraph.engine.Smoother`, recorded at every marginalization.

    Attach with ``core.monitor = ObservabilityMonitor(...)``; the core calls :meth:`before` just
    before marginalizing (the estimate has moved since the priors were made: what the coming
    marginalization bakes in) and :meth:`after` once the new priors exist (their Jacobian point is
    recorded). Per record: :func:`injected_information` (``injected``), and with ``window=True``
    also the absolute :func:`spurious_information` of the window (which includes the information of
    absolute factors such as the gauge prior: a floor, not an error; it costs one sparse Jacobian of
    the window). ``threshold``: warn once (``RuntimeWarning``) when ``injected`` passes it; the
    default 1e-6 lies orders above FEJ's value (0) and rounding, and below STANDARD's on the studies.
    """

    directions: tuple = DIRECTIONS["vo"]
    threshold: float = 1e-6
    window: bool = False
    injected: list = field(default_factory=list)    #: injected rho per marginalization (NaN: no prior yet)
    absolute: list = field(default_factory=list)    #: spurious_information(...)["window"] per record, if window
    source: MarginalPriors | None = field(default=None, repr=False)  #: the core's priors (marginal_priors)
    warned: bool = False

    def _priors(self, core) -> MarginalPriors:
        if self.source is None or self.source.core is not core:
            self.source = marginal_priors(core)
        return self.source

    def before(self, core) -> None:
        source = self._priors(core)
        r = injected_information(source, self.directions)
        self.injected.append(r)
        if self.window:
            self.absolute.append(spurious_information(core, self.directions, prior_slots=())["window"])
        self._warn(r)

    def _warn(self, r: float) -> None:
        if not self.warned and r > self.threshold:
            self.warned = True
            warnings.warn(f"observability monitor: the marginal priors gained information along the unobservable "
                          f"directions ({', '.join(self.directions)}): rho = {r:.3g} > {self.threshold:g} "
                          "(two linearization points of one state; FEJ keeps it at 0): the covariance is "
                          "overconfident", RuntimeWarning, stacklevel=3)

    def after(self, core, prior_slots=()) -> None:
        self._priors(core).made(prior_slots)

    def series(self) -> np.ndarray:
        return np.asarray(self.injected, float)

    def summary(self) -> dict:
        """Mean, max and last ``injected`` over the records that had priors, and the count."""
        x = self.series()
        x = x[np.isfinite(x)]
        return {"records": int(len(x)), "mean": float(x.mean()) if len(x) else float("nan"),
                "max": float(x.max()) if len(x) else float("nan"), "last": float(x[-1]) if len(x) else float("nan")}

"""Where STANDARD's spurious information goes in the VO room, and how the landmark-exit rule changes it.

    python -m sims.vo_spurious --camera stereo --runs 6 --duration 60 --seed 0 \\
        --exits last-observer,first-observer,track-end --out docs/figures/vo_stereo_spurious

For each run (seeds :func:`sims.montecarlo.run_seeds`, the same as ``fejgraph vo``), variant (FEJ,
STANDARD) and landmark-exit rule (:mod:`fejgraph.backends.vo_landmark_exit`), on the engine core:

- **spurious information per nullspace direction.** Alongside the estimator, every marginal
  prior is recomputed without the gauge prior (the Schur complement of the marginalized *vision*
  factors, linearized where the estimator linearizes them, and of the earlier gauge-free priors):
  the priors then hold no real information along the VO nullspace (Dong-Si & Mourikis eq. 37:
  3 world translations, 3 rotations about the world axes through the origin; vision factors
  contribute none, each at its own linearization point). After every step
  ``S_d = sum_p n_d^T Lambda_p n_d`` over those priors, ``n_d`` the analytic direction at the
  estimator's current linearization point: 0 for FEJ (one estimate per state), and for STANDARD
  the information the estimator wrongly has along ``d`` (eq. 21: global orientation "observable").
  Reported as the mean of ``S_d`` over steps and runs and as ``1 / sqrt(S_d)``, the standard
  deviation the estimator believes it has for a global rotation (deg) / translation (m) along ``d``.
- **error per world axis** of the latest pose: position ``p_true - p_est`` and orientation
  ``Log(R_true R_est^T)`` (world frame; x, y horizontal, z vertical), RMSE over runs and steps
  (Dong-Si & Mourikis Fig. 1: S-VO's position error mostly vertical).
- ANEES (6, rot, pos) as in ``fejgraph vo``.

Writes ``OUT.md`` (tables) and ``OUT.png`` (``S_d`` over time), and the per-run series to
``CACHE/<name of OUT>.npz``; each finished run is kept in ``--cache`` and reused by the next call
with the same settings.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
from pathlib import Path

import gtsam
import numpy as np

from fejgraph.backends.vo_landmark_exit import LandmarkExitBackend
from fejgraph.io.results import atomic_write, save_figure, write_npz, write_text
from fejgraph.landmarks import VISION_FACTORS
from fejgraph.metrics import so3_log, summarize_runs
from fejgraph.observability import DIRECTIONS as _DIRECTIONS, nullspace_columns
from fejgraph.variants import Variant

DIRECTIONS = ("tx", "ty", "tz", "rx", "ry", "rz")
DIRECTIONS_VO = _DIRECTIONS["vo"]  #: the direction groups of fejgraph.observability (translation, rotation)


class SpuriousInfoBackend(LandmarkExitBackend):
    """:class:`LandmarkExitBackend` that keeps gauge-free copies of its marginal priors (module docstring)
    and records ``S_d`` (:data:`DIRECTIONS`) after every step in :attr:`spurious` (NaN before the first
    marginalization)."""

    def __init__(self, variant: Variant, camera, mono: bool, window: int | None = 40, exit: str = "last-observer"):
        super().__init__(variant, camera, mono, window, exit)
        self.shadow: list[tuple[tuple[int, ...], np.ndarray]] = []
        self.spurious: list[np.ndarray] = []
        self._marginalize = self.core.marginalize
        self.core.marginalize = self._recording_marginalize

    def _recording_marginalize(self, keys_M):
        core = self.core
        M = [int(k) for k in keys_M]
        mset = set(M)
        lp = core.linearization_point()
        g = gtsam.NonlinearFactorGraph()
        for i in sorted(core.slots_touching(M)):
            if isinstance(core.factors[i], VISION_FACTORS):
                g.push_back(core.factors[i])
        touching = [p for p in self.shadow if mset & set(p[0])]
        self.shadow = [p for p in self.shadow if not mset & set(p[0])]
        keys = list(M)
        for f in range(g.size()):
            keys += [int(k) for k in g.at(f).keys() if int(k) not in keys]
        for pk, _ in touching:
            keys += [k for k in pk if k not in keys]
        off, o = {}, 0
        for k in keys:
            off[k] = o
            o += core.dims[k]
        H = np.zeros((o, o))
        if g.size():
            lin = g.linearize(lp)
            present = [k for k in keys if k in {int(x) for x in lin.keyVector()}]
            order = gtsam.Ordering()
            for k in present:
                order.push_back(k)
            Hg = np.asarray(lin.augmentedHessian(order))[:-1, :-1]
            idx = np.concatenate([np.arange(off[k], off[k] + core.dims[k]) for k in present])
            H[np.ix_(idx, idx)] += Hg
        for pk, Hp in touching:
            idx = np.concatenate([np.arange(off[k], off[k] + core.dims[k]) for k in pk])
            H[np.ix_(idx, idx)] += Hp
        dM = sum(core.dims[k] for k in M)
        R = [k for k in keys if k not in mset]
        if R:
            Hmm, Hmr, Hrr = H[:dM, :dM], H[:dM, dM:], H[dM:, dM:]
            lam = Hrr - Hmr.T @ np.linalg.lstsq(Hmm, Hmr, rcond=None)[0]
            self.shadow.append((tuple(R), 0.5 * (lam + lam.T)))
        return self._marginalize(keys_M)

    def slide(self, k: int) -> None:
        super().slide(k)
        self.spurious.append(self.spurious_information())

    def spurious_information(self) -> np.ndarray:
        """``S_d`` for :data:`DIRECTIONS` at the current linearization point (NaN: no prior yet)."""
        if not self.shadow:
            return np.full(6, np.nan)
        lp = self.core.linearization_point()
        S = np.zeros(6)
        for pk, Hp in self.shadow:
            N = nullspace_columns(self.core, pk, lp, DIRECTIONS_VO)
            Nd = np.hstack([N["translation"], N["rotation"]])
            S += np.einsum("id,ij,jd->d", Nd, Hp, Nd)
        return S


def world_axis_errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) world-frame position errors ``p_true - p_est`` and (K, 3) orientation errors
    ``Log(R_true R_est^T)`` [rad]."""
    dp = T_true[:, :3, 3] - T_est[:, :3, 3]
    dth = so3_log(T_true[:, :3, :3] @ np.swapaxes(T_est[:, :3, :3], -1, -2))
    return dp, dth


def one_run(k: int, seed: int, camera: str, duration_s: float, window: int, variant: str, exit: str,
            cache: str | None = None) -> dict:
    """One run of one (variant, exit); with ``cache`` (a folder) the result is kept there and reused."""
    import pickle

    path = None if cache is None else Path(cache) / f"{camera}_{duration_s:g}s_w{window}_seed{seed}_{exit}_{variant}_{k}.pkl"
    if path is not None and path.exists():
        return pickle.loads(path.read_bytes())
    out = _one_run(k, seed, camera, duration_s, window, variant, exit)
    if path is not None:
        data = pickle.dumps(out)
        atomic_write(path, lambda f: f.write(data), binary=True)
    return out


def _one_run(k: int, seed: int, camera: str, duration_s: float, window: int, variant: str, exit: str) -> dict:
    from fejgraph.blas_threads import limit_blas_threads
    from sims.montecarlo import run_seeds
    from sims.vo_room import VoRoomConfig, build_vo_room
    from sims.vo_run import run_vo

    limit_blas_threads(1)
    map_seed, noise_seed = run_seeds(seed, k)
    ds = build_vo_room(VoRoomConfig(camera=camera, duration_s=duration_s, window=window), map_seed, noise_seed)
    be = SpuriousInfoBackend(Variant.parse(variant), ds.camera_model, camera == "mono", window, exit)
    try:
        rec = run_vo(ds, be)
    except Exception as exc:  # a run that fails is reported, not fatal
        return {"k": k, "variant": variant, "exit": exit, "error": f"{type(exc).__name__}: {exc}"}
    n = len(rec.t)
    S = np.full((n, 6), np.nan)
    S[n - len(be.spurious):] = np.array(be.spurious) if be.spurious else np.nan
    return {"k": k, "variant": variant, "exit": exit, "rec": rec, "S": S}


def _fmt(x: float) -> str:
    return "-" if not np.isfinite(x) else (f"{x:.3g}" if abs(x) < 1e5 else f"{x:.2e}")


def report(results: list[dict], args) -> str:
    lines = [f"# STANDARD's spurious information and per-axis error, VO room {args.camera}, "
             f"{args.runs} runs of {args.duration:g} s, window {args.window}, base seed {args.seed}", "",
             f"`python -m sims.vo_spurious --camera {args.camera} --runs {args.runs} --duration {args.duration:g} "
             f"--seed {args.seed} --exits {args.exits} --out {args.out}`", "",
             "Landmark exit rules: `sims/vo_landmark_exit.py`; method: `sims/vo_spurious.py`.", ""]
    groups: dict = {}
    for r in results:
        groups.setdefault((r["exit"], r["variant"]), []).append(r)
    exits = list(dict.fromkeys(r["exit"] for r in results))
    lines += ["## Consistency and accuracy", "",
              "| exit rule | variant | runs ok / failed | ANEES (6) | ANEES rot / pos | RMSE rot [deg] | RMSE pos [m] | STANDARD / FEJ |",
              "|---|---|---|---|---|---|---|---|"]
    anees = {}
    for (ex, v), rs in groups.items():
        ok = [r for r in rs if "rec" in r]
        if not ok:
            lines.append(f"| {ex} | {v} | 0 / {len(rs)} | - | - | - | - | |")
            continue
        s = summarize_runs([r["rec"] for r in ok])
        anees[(ex, v)] = s["anees"]
        ratio = ""
        if v == "standard" and (ex, "fej") in anees:
            ratio = f"{s['anees'] / anees[(ex, 'fej')]:.3g}"
        lines.append(f"| {ex} | {v} | {len(ok)} / {len(rs) - len(ok)} | {_fmt(s['anees'])} | "
                     f"{_fmt(s['anees_rot'])} / {_fmt(s['anees_pos'])} | {_fmt(s['rmse_rot_deg'])} | "
                     f"{_fmt(s['rmse_pos_m'])} | {ratio} |")
    lines += ["", "## Error per world axis (RMSE over runs and steps; z is vertical)", "",
              "| exit rule | variant | pos x / y / z [m] | rot x / y / z [deg] |", "|---|---|---|---|"]
    for (ex, v), rs in groups.items():
        ok = [r for r in rs if "rec" in r]
        if not ok:
            continue
        dp = np.concatenate([world_axis_errors(r["rec"].T_est, r["rec"].T_true)[0] for r in ok])
        dth = np.concatenate([world_axis_errors(r["rec"].T_est, r["rec"].T_true)[1] for r in ok])
        pr, rr = np.sqrt((dp ** 2).mean(0)), np.degrees(np.sqrt((dth ** 2).mean(0)))
        lines.append(f"| {ex} | {v} | {' / '.join(_fmt(x) for x in pr)} | {' / '.join(_fmt(x) for x in rr)} |")
    lines += ["", "## Spurious information along the nullspace (gauge-free priors, mean over steps and runs)", "",
              "`S_d` [1/m^2 for t, 1/rad^2 for r]; in brackets `1/sqrt(S_d)`, the global uncertainty the "
              "estimator believes it has along `d` [m, deg] (FEJ: 0, i.e. infinite).", "",
              "| exit rule | variant | " + " | ".join(DIRECTIONS) + " |", "|---|---|" + "---|" * 6]
    for (ex, v), rs in groups.items():
        ok = [r for r in rs if "rec" in r]
        if not ok:
            continue
        S = np.nanmean(np.concatenate([r["S"] for r in ok]), axis=0)
        cells = []
        for d, x in zip(DIRECTIONS, S):
            sig = 1 / np.sqrt(x) if x > 0 else np.inf
            sig = np.degrees(sig) if d.startswith("r") else sig
            cells.append(f"{_fmt(x)} ({_fmt(sig)})")
        lines.append(f"| {ex} | {v} | " + " | ".join(cells) + " |")
    failed = [r for r in results if "error" in r]
    if failed:
        lines += ["", "Failed runs:", ""] + [f"- run {r['k']} {r['exit']} {r['variant']}: {r['error']}" for r in failed]
    del exits
    return "\n".join(lines) + "\n"


def plot(results: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    std = [r for r in results if "rec" in r and r["variant"] == "standard"]
    exits = list(dict.fromkeys(r["exit"] for r in std))
    fig, axes = plt.subplots(1, max(1, len(exits)), figsize=(5 * max(1, len(exits)), 3.6), squeeze=False)
    for ax, ex in zip(axes[0], exits):
        rs = [r for r in std if r["exit"] == ex]
        K = min(len(r["S"]) for r in rs)
        S = np.nanmean(np.stack([r["S"][:K] for r in rs]), axis=0)
        t = rs[0]["rec"].t[:K]
        for j, d in enumerate(DIRECTIONS):
            ax.semilogy(t, np.maximum(S[:, j], 1e-12), label=d, ls="-" if d.startswith("r") else "--")
        ax.set_title(f"STANDARD, {ex}")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("spurious information S_d")
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--camera", choices=("stereo", "mono"), default="stereo")
    p.add_argument("--runs", type=int, default=6)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--window", type=int, default=40)
    p.add_argument("--variants", default="fej,standard")
    p.add_argument("--exits", default="last-observer,first-observer,track-end")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("docs/figures/vo_stereo_spurious"))
    p.add_argument("--cache", default="results/vo-spurious-cache", help="folder of finished runs, reused")
    a = p.parse_args(argv)
    tasks = [(k, a.seed, a.camera, a.duration, a.window, v, ex, a.cache)
             for ex in a.exits.split(",") for v in a.variants.split(",") for k in range(a.runs)]
    with cf.ProcessPoolExecutor(a.workers) as pool:
        results = list(pool.map(one_run, *zip(*tasks)))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    text = report(results, a)
    write_text(a.out.with_suffix(".md"), text)
    write_npz(Path(a.cache) / f"{a.out.name}.npz", compressed=True, **{
        f"{r['exit']}_{r['variant']}_run{r['k']}_{name}": arr for r in results if "rec" in r
        for name, arr in (("S", r["S"]), ("T_est", r["rec"].T_est), ("T_true", r["rec"].T_true), ("P", r["rec"].P))})
    plot(results, a.out.with_suffix(".png"))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

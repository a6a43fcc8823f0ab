"""Where each policy's visual information goes on a VINS run: prior, dropped, or still in the window.

``python -m sims.vins_drop_bookkeeping --duration 60 --runs 1 --out docs/figures/vins_drop_bookkeeping.md``

For each (policy, N, ended-tracks rule) it runs the study's FEJ back end (:mod:`fejgraph.backends.vins`, with :mod:`sims.vins_run`'s
front end and seeds as ``fejgraph vins --trajectory gore``) and counts, per marginalization,
the vision measurements the frame brought, those dropped (removed without marginalization: the
policy's drops and the landmarks it discards) and those marginalized into the prior (the rest of
what left the window); per landmark, the frames it stayed in the state and how it left
(marginalized, discarded, or still active at the end). The true tracks (consecutive frames a
point is visible) give the track length against the window. Also the run's ATE (unaligned and
position+yaw aligned) and ANEES, so each bookkeeping row sits beside its accuracy.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fejgraph.backends.vins import BackendStats, SmootherVinsBackend

VARIANTS = (("keep", 1, "remain"), ("marg", 1, "remain"), ("drop", 1, "remain"), ("drop", 1, "marginalize"))


def vision_count(core) -> int:
    """Vision factors (:func:`fejgraph.landmarks.is_vision`) in the window of ``core``."""
    from fejgraph.landmarks import is_vision

    return sum(1 for slot, f in enumerate(core.factors) if f is not None and is_vision(core, slot))


@dataclass
class _Log(BackendStats):
    marg: list = field(default_factory=list)   # per marginalization: (dropped, landmarks marginalized, discarded)

    def count(self, res) -> None:
        super().count(res)
        self.marg.append((res.dropped_measurements, len(res.landmarks_marginalized), len(res.landmarks_discarded)))


class BookkeepingBackend(SmootherVinsBackend):
    """:class:`SmootherVinsBackend` that records where every vision measurement and landmark went."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.stats = _Log()
        self.born: dict[int, int] = {}
        self.left: dict[int, int] = {}          # landmark -> step it left the state
        self.rows: list[tuple[int, int, int, int]] = []   # per step: new, dropped, marginalized, marginalizations

    def step(self, k, keys, guess, new_landmarks, measurements):
        from fejgraph.backends.measurements import MonoObs

        n0 = vision_count(self.smoother)
        n_new = sum(isinstance(m, MonoObs) for m in measurements)
        before = len(self.stats.marg)
        ms = super().step(k, keys, guess, new_landmarks, measurements)
        self.born.update({int(lk): k for lk in new_landmarks})
        done = self.stats.marg[before:]
        dropped = sum(d for d, _, _ in done)
        gone = n0 + n_new - vision_count(self.smoother)
        self.rows.append((n_new, dropped, gone - dropped, len(done)))
        return ms

    def pop_removed(self):
        out = super().pop_removed()
        self.left.update({int(lk): len(self.rows) - 1 for lk in out})
        return out


def true_track_lengths(ds) -> np.ndarray:
    """Lengths (frames) of the runs of consecutive frames in which each point is observed."""
    last: dict[int, tuple[int, int]] = {}
    out = []
    for k, fr in enumerate(ds.frames):
        for fid in fr.feature_ids.tolist():
            start, prev = last.get(fid, (k, k - 1))
            if prev != k - 1:
                out.append(prev - start + 1)
                start = k
            last[fid] = (start, k)
    out += [prev - start + 1 for start, prev in last.values()]
    return np.asarray(out)


def run_one(ds, policy: str, clones: int, ended: str, window: int) -> dict:
    from fejgraph.metrics import summarize_runs
    from fejgraph.trajectory_metrics import Alignment, aligned_pose_errors
    from fejgraph.backends.vins import VinsCamera, WindowSchedule
    from sims.vins_run import run_vins

    be = BookkeepingBackend("fej", policy, VinsCamera.from_dataset(ds), WindowSchedule(window, clones),
                            ended_tracks=ended)
    marg_lms: set[int] = set()
    orig = be.stats.count

    def count(res):
        marg_lms.update(int(k) for k in res.landmarks_marginalized)
        orig(res)
    be.stats.count = count
    rec = run_vins(ds, be)
    s = summarize_runs([rec])
    rot, pos = aligned_pose_errors(rec.T_est, rec.T_true, Alignment.POS_YAW)
    rows = np.asarray(be.rows, float)
    m = rows[rows[:, 3] > 0]
    life = np.asarray([be.left.get(lk, len(be.rows) - 1) - b for lk, b in be.born.items()], float)
    n_marg = sum(1 for lk in be.born if lk in marg_lms)
    n_left = sum(1 for lk in be.born if lk in be.left)
    total = rows[:, 0].sum()
    return {"policy": policy, "clones": clones, "ended_tracks": ended,
            "meas_per_frame": float(rows[:, 0].mean()), "dropped_per_marg": float(m[:, 1].mean()),
            "to_prior_per_marg": float(m[:, 2].mean()), "dropped_frac": float(rows[:, 1].sum() / total),
            "to_prior_frac": float(rows[:, 2].sum() / total),
            "landmarks": len(be.born), "landmarks_marginalized": n_marg, "landmarks_discarded": n_left - n_marg,
            "life_mean": float(life.mean()), "life_median": float(np.median(life)),
            "ate_rot_deg": s["rmse_rot_deg"], "ate_pos_m": s["rmse_pos_m"],
            "ate_pos_m_posyaw": float(np.sqrt(np.mean(pos**2))), "ate_rot_deg_posyaw": float(np.sqrt(np.mean(rot**2))),
            "anees_rot": s["anees_rot"], "anees_pos": s["anees_pos"]}


def markdown(rows: list[dict], tracks: np.ndarray, window: int, cmd: str) -> str:
    head = ("| policy | N | ended tracks | meas./frame | dropped / marg. | to prior / marg. | dropped % | to prior % "
            "| landmarks (marg. / disc.) | frames in state (mean / median) | ATE deg / m | aligned deg / m | ANEES rot / pos |\n"
            "|" + "---|" * 13 + "\n")
    body = "".join(
        f"| {r['policy'].upper()} | {r['clones']} | {r['ended_tracks']} | {r['meas_per_frame']:.1f} | "
        f"{r['dropped_per_marg']:.1f} | {r['to_prior_per_marg']:.1f} | {100 * r['dropped_frac']:.0f} | "
        f"{100 * r['to_prior_frac']:.0f} | {r['landmarks']} ({r['landmarks_marginalized']} / {r['landmarks_discarded']}) | "
        f"{r['life_mean']:.1f} / {r['life_median']:.0f} | {r['ate_rot_deg']:.3f} / {r['ate_pos_m']:.3f} | "
        f"{r['ate_rot_deg_posyaw']:.3f} / {r['ate_pos_m_posyaw']:.3f} | {r['anees_rot']:.2f} / {r['anees_pos']:.2f} |\n"
        for r in rows)
    return (f"```\n{cmd}\n```\n\n{head}{body}\nTrue tracks (consecutive frames a point is visible): {len(tracks)}, "
            f"mean {tracks.mean():.1f}, median {np.median(tracks):.0f}, 90th percentile {np.percentile(tracks, 90):.0f} frames; "
            f"window {window} clones (+ N before each marginalization); {100 * np.mean(tracks > window + 1):.0f} % of the "
            f"tracks outlive the window.\n")


def main(argv=None) -> int:
    from fejgraph.blas_threads import limit_blas_threads
    from sims.montecarlo import run_seeds
    from sims.vins import VinsSimConfig, build_vins_sim
    from sims.vins_experiment import _trajectory

    p = argparse.ArgumentParser(prog="python -m sims.vins_drop_bookkeeping", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    p.add_argument("--run", type=int, default=0, help="run index of the study's seeds (default 0)")
    p.add_argument("--seed", type=int, default=0, help="the study's base seed (default 0)")
    p.add_argument("--noise-px", type=float, default=1.0)
    p.add_argument("--window", type=int, default=10)
    p.add_argument("--variants", default=",".join(f"{a}:{b}:{c}" for a, b, c in VARIANTS),
                   help="policy:N:ended-tracks,... (default: %(default)s)")
    p.add_argument("--out", type=Path, required=True, help="markdown file to write")
    a = p.parse_args(argv)
    limit_blas_threads(1)
    variants = []
    from fejgraph.policies import Policy
    from fejgraph.backends.vins import ENDED_TRACKS

    for v in a.variants.split(","):
        try:
            pol, n, ended = v.split(":")
            variants.append((Policy.parse(pol).value, int(n), ended))
        except ValueError:
            p.error(f"--variants entry {v!r} is not policy:N:ended-tracks (e.g. drop:1:marginalize)")
        if ended not in ENDED_TRACKS or variants[-1][1] < 1:
            p.error(f"--variants entry {v!r}: N must be >= 1 and ended-tracks one of {', '.join(ENDED_TRACKS)}")
    ms, ns = run_seeds(a.seed, a.run)
    ds = build_vins_sim(_trajectory("gore", 120.0), VinsSimConfig(noise_px=a.noise_px, duration_s=a.duration), ms, ns)
    rows = []
    for pol, n, ended in variants:
        rows.append(run_one(ds, pol, n, ended, a.window))
        print(rows[-1], file=sys.stderr, flush=True)
    cmd = "python -m sims.vins_drop_bookkeeping " + " ".join(sys.argv[1:] if argv is None else argv)
    from fejgraph.io.results import write_text

    a.out.parent.mkdir(parents=True, exist_ok=True)
    write_text(a.out, f"# VINS bookkeeping, Gore, run {a.run} (seed {a.seed}), {a.duration:g} s, {a.noise_px:g} px, FEJ\n\n"
                     + markdown(rows, true_track_lengths(ds), a.window, cmd))
    print(a.out.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

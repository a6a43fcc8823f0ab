"""Two VINS study folders on the same seeds (e.g. ``--core kernels`` and ``--core engine``), one row a variant.

For the runs both folders hold: the study's Table-1 figures of each (ATE, pos+yaw aligned ATE, ANEES
orientation / position, step time: :func:`sims.vins_report._row` of those runs), the per-run
difference of the 6-dof ANEES (:func:`fejgraph.metrics.summarize_runs` of each run, as
``bench/compare_runs.py``) and the largest distance between the two estimates' positions.

    python bench/vins_cores_table.py results/gore-px1-km results/gore-px1-km-engine [VARIANT ...]
"""
import sys
from pathlib import Path

import numpy as np

from fejgraph.io.results import load_runs
from fejgraph.metrics import summarize_runs
from sims.vins_experiment import VariantSpec
from sims.vins_report import _row


def _spec(name: str) -> VariantSpec:
    pol, fej, n, px = name.split("-")
    return VariantSpec(name=name, kind="smoother", policy=pol, fej=fej == "fej", clones=int(n[1:]), noise_px=float(px[2:]))


def table(a_dir: Path, b_dir: Path, only: list[str]) -> None:
    ra, rb = load_runs(a_dir), load_runs(b_dir)
    print(f"a = {a_dir}, b = {b_dir}; each cell a -> b\n")
    print("| variant | runs | ATE deg / m | pos+yaw aligned deg / m | ANEES rot / pos | 6-dof ANEES per run | "
          "per-run ANEES difference | largest position difference m | step ms |")
    print("|---|---|---|---|---|---|---|---|---|")
    for v in sorted(set(ra) & set(rb)):
        if only and v not in only:
            continue
        common = sorted({r.run_index for r in ra[v]} & {r.run_index for r in rb[v]})
        A = [r for r in sorted(ra[v], key=lambda r: r.run_index) if r.run_index in common]
        B = [r for r in sorted(rb[v], key=lambda r: r.run_index) if r.run_index in common]
        if not common:
            continue
        spec = _spec(v)
        xa, xb = _row(spec, A, []), _row(spec, B, [])
        ea = np.array([summarize_runs([r])["anees"] for r in A])
        eb = np.array([summarize_runs([r])["anees"] for r in B])
        n = min(min(len(r.T_est) for r in A), min(len(r.T_est) for r in B))
        dp = max(float(np.abs(x.T_est[:n, :3, 3] - y.T_est[:n, :3, 3]).max()) for x, y in zip(A, B))
        rel = (eb - ea) / ea
        per = ", ".join(f"{x:.3g} -> {y:.3g}" for x, y in zip(ea, eb))
        c = [f"{xa[k]:.3f} / {xa[j]:.3f} -> {xb[k]:.3f} / {xb[j]:.3f}" for k, j in
             (("ate_rot_deg", "ate_pos_m"), ("ate_rot_deg_posyaw", "ate_pos_m_posyaw"))]
        c.append(f"{xa['anees_rot']:.3g} / {xa['anees_pos']:.3g} -> {xb['anees_rot']:.3g} / {xb['anees_pos']:.3g}")
        print(f"| {v} | {','.join(map(str, common))} | {' | '.join(c)} | {per} | "
              f"{', '.join(f'{100 * x:+.1f} %' for x in rel)} | {dp:.2g} | "
              f"{xa['step_ms_mean']:.1f} -> {xb['step_ms_mean']:.1f} |")


if __name__ == "__main__":
    table(Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3:])

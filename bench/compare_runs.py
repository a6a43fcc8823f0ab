"""Per-run comparison of two VO or VINS sweep folders run on the same seeds (e.g. by two versions).

For every variant and run present in both folders: each run's ANEES (6-dof NEES of the latest pose,
averaged over time) and position RMSE (:func:`fejgraph.metrics.summarize_runs` of that run alone), the
largest distance between the two estimates' positions; then the mean ANEES of both and the mean and
spread of the per-run difference. Runs are read with :func:`fejgraph.io.results.read_run`.

    python bench/compare_runs.py results/before results/after
"""
import sys
from pathlib import Path

import numpy as np

from fejgraph.io.results import read_run
from fejgraph.metrics import summarize_runs


def compare(a_dir: Path, b_dir: Path) -> None:
    for var_dir in sorted(p for p in (a_dir / "runs").iterdir() if p.is_dir()):
        rows = []
        for fa in sorted(var_dir.glob("run_*.npz")):
            if fa.name.endswith(".partial.npz"):
                continue
            fb = b_dir / "runs" / var_dir.name / fa.name
            if not fb.exists():
                continue
            A, B = read_run(fa), read_run(fb)
            sa, sb = summarize_runs([A]), summarize_runs([B])
            dp = float(np.abs(A.T_est[:, :3, 3] - B.T_est[:, :3, 3]).max())
            rows.append((fa.name, sa["anees"], sb["anees"], dp, sa["rmse_pos_m"], sb["rmse_pos_m"]))
        if not rows:
            continue
        r = np.array([x[1:] for x in rows])
        print(f"## {var_dir.name}: {len(rows)} runs")
        print("run        ANEES a   ANEES b   max|dp| m  RMSE a  RMSE b")
        for x in rows:
            print(f"{x[0]:10s} {x[1]:8.3f} {x[2]:8.3f} {x[3]:9.2e} {x[4]:7.3f} {x[5]:7.3f}")
        d = r[:, 1] - r[:, 0]
        sd = (lambda x: x.std(ddof=1)) if len(d) > 1 else (lambda x: 0.0)
        print(f"mean ANEES a {r[:, 0].mean():.3f} b {r[:, 1].mean():.3f}  (b-a: mean {d.mean():+.3f}, sd of the "
              f"per-run difference {sd(d):.3f}, se {sd(d) / np.sqrt(len(d)):.3f}); run-to-run sd of a "
              f"{sd(r[:, 0]):.3f}; mean RMSE a {r[:, 3].mean():.3f} b {r[:, 4].mean():.3f}")


if __name__ == "__main__":
    compare(Path(sys.argv[1]), Path(sys.argv[2]))

"""Per-run comparison of two VO sweep folders run on the same seeds (e.g. ``--core kernels`` and ``--core engine``).

For every variant and run present in both folders: each run's ANEES (6-dof NEES of the latest pose,
averaged over time), the largest distance between the two estimates' positions, and each one's
position RMSE; then the mean ANEES of both and the mean and spread of the per-run difference.

    python bench/compare_runs.py results/cores-kernels results/cores-engine
"""
import sys, glob, os
import numpy as np
from fejgraph.metrics import nees, pose_errors
a_dir, b_dir = sys.argv[1], sys.argv[2]
for var in sorted(os.listdir(os.path.join(a_dir, "runs"))):
    rows = []
    for fa in sorted(glob.glob(os.path.join(a_dir, "runs", var, "run_*.npz"))):
        fb = os.path.join(b_dir, "runs", var, os.path.basename(fa))
        if not os.path.exists(fb):
            continue
        A, B = np.load(fa), np.load(fb)
        na = float(np.nanmean(nees(pose_errors(A["T_est"], A["T_true"]), A["P"])))
        nb = float(np.nanmean(nees(pose_errors(B["T_est"], B["T_true"]), B["P"])))
        dT = float(np.abs(A["T_est"][:, :3, 3] - B["T_est"][:, :3, 3]).max())
        ea = float(np.sqrt(np.mean(np.sum((A["T_est"][:, :3, 3] - A["T_true"][:, :3, 3])**2, 1))))
        eb = float(np.sqrt(np.mean(np.sum((B["T_est"][:, :3, 3] - B["T_true"][:, :3, 3])**2, 1))))
        rows.append((os.path.basename(fa), na, nb, dT, ea, eb, float(np.median(A["step_ms"])), float(np.median(B["step_ms"]))))
    if not rows:
        continue
    r = np.array([x[1:] for x in rows])
    print(f"## {var}: {len(rows)} runs")
    print("run        ANEES a   ANEES b   max|dp| m  RMSE a  RMSE b")
    for x in rows:
        print(f"{x[0]:10s} {x[1]:8.3f} {x[2]:8.3f} {x[3]:9.2e} {x[4]:7.3f} {x[5]:7.3f}")
    d = r[:, 1] - r[:, 0]
    print(f"mean ANEES a {r[:,0].mean():.3f} b {r[:,1].mean():.3f}  (b-a: mean {d.mean():+.3f}, sd of the per-run difference {d.std(ddof=1) if len(d)>1 else 0:.3f}, "
          f"se {d.std(ddof=1)/np.sqrt(len(d)) if len(d)>1 else 0:.3f}); run-to-run sd of a {r[:,0].std(ddof=1) if len(d)>1 else 0:.3f}; "
          f"mean RMSE a {r[:,3].mean():.3f} b {r[:,4].mean():.3f}")

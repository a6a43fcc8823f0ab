"""fejgraph's drop-in on GTSAM's example ports: this checkout against another git revision, in alternating processes.

Each round runs, for this tree and for ``--base`` (``git archive`` of that revision into a temporary
folder), one process that replays every port ``--repeat`` times through ``fejgraph.FixedLagSmoother`` and
``gtsam.BatchFixedLagSmoother`` (interleaved) and reports the median update process CPU time (per step
the minimum over the repeats). The rounds alternate the two trees, so a load change on the machine falls
on both; printed per port: the minimum over the rounds of each median, their ratio, and fejgraph / BFLS.

    python bench/ab_gtsam_ports.py --base 1778098 --rounds 3
    python bench/ab_gtsam_ports.py --base main --ports Pose2ISAM2Example,IMUKittiExampleGPS[QR]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PORTS = "Pose2ISAM2Example,Pose3ISAM2Example,VisualISAM2Example,ImuFactorISAM2Example_X1deferred," \
                "IMUKittiExampleGPS[QR]"

CHILD = r'''
import json, os, sys
os.environ.setdefault("MPLBACKEND", "Agg")
import gtsam, numpy as np
from fejgraph.fixed_lag import FixedLagSmoother
from sims.gtsam_ports import build_port
from sims.gtsam_ports.replay import replay
steps, lag, repeat = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
out = {}
for name in sys.argv[1].split(","):
    qr = name.endswith("[QR]")
    port = build_port(name[:-4] if qr else name, n_steps=steps, lag_steps=lag)
    lm = gtsam.LevenbergMarquardtParams()
    if qr:
        lm.setLinearSolverType("MULTIFRONTAL_QR")
    runs = {"fej": [], "bfls": []}
    for _ in range(repeat):
        runs["fej"].append(replay(lambda: FixedLagSmoother(port.lag, lm), port.steps, keep_estimates=False).times_ms)
        runs["bfls"].append(replay(lambda: gtsam.BatchFixedLagSmoother(port.lag, lm), port.steps,
                                   keep_estimates=False).times_ms)
    med = {}
    for k, ts in runs.items():
        n = min(len(t) for t in ts)
        med[k] = float(np.median(np.min(np.vstack([t[:n] for t in ts]), axis=0))) if n else float("nan")
    out[name] = med
print(json.dumps(out))
'''


def _archive(rev: str, into: Path) -> None:
    data = subprocess.run(["git", "-C", str(ROOT), "archive", rev], check=True, capture_output=True).stdout
    tar = into / "src.tar"
    tar.write_bytes(data)  # a temporary folder of this run only
    with tarfile.open(tar) as t:
        t.extractall(into, filter="data")


def _run(tree: Path, ports: str, args) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    o = subprocess.run([sys.executable, "-c", CHILD, ports, str(args.steps), str(args.lag), str(args.repeat)],
                       env=env, cwd=str(tree), capture_output=True, text=True)
    if o.returncode:
        sys.exit(f"ab_gtsam_ports: the run in {tree} failed:\n{o.stderr[-2000:]}")
    return json.loads(o.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=True, help="git revision to compare with (e.g. main, a commit hash)")
    ap.add_argument("--ports", default=DEFAULT_PORTS, help="comma-separated ports; a [QR] suffix: MULTIFRONTAL_QR")
    ap.add_argument("--rounds", type=int, default=3, help="alternations of the two trees")
    ap.add_argument("--repeat", type=int, default=3, help="replays per smoother and process")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--lag", type=int, default=6)
    args = ap.parse_args(argv)
    if min(args.rounds, args.repeat, args.steps, args.lag) < 1:
        ap.error("--rounds, --repeat, --steps and --lag must be >= 1")
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        try:
            _archive(args.base, base)
        except subprocess.CalledProcessError as exc:
            ap.error(f"--base {args.base}: git archive failed: {exc.stderr.decode().strip()}")
        res = {"new": [], "base": []}
        for _ in range(args.rounds):
            res["new"].append(_run(ROOT, args.ports, args))
            res["base"].append(_run(base, args.ports, args))
    print(f"fejgraph FEJ median update [ms], process CPU, min over {args.rounds} rounds; this tree vs {args.base}")
    for p in args.ports.split(","):
        new = min(r[p]["fej"] for r in res["new"])
        old = min(r[p]["fej"] for r in res["base"])
        bfls = min(min(r[p]["bfls"] for r in res[t]) for t in res)
        print(f"   {p:36s} new {new:7.3f}  base {old:7.3f}  new/base {new / old:5.2f}   BFLS {bfls:7.3f}  "
              f"new/BFLS {new / bfls:5.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Replay of saved runs ``DIR/runs/<variant>/run_<k>.npz`` (trajectories, covariance ellipsoids, NEES
and error series; the files hold no window state)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

from fejgraph.errors import DataFormatError
from fejgraph.metrics import RunRecord
from fejgraph.viz.viewer.logger import RerunLogger, RerunOptions
from fejgraph.viz.viewer.recording import open_recording

__all__ = ["ReplayResult", "load_results_run", "log_results_dir"]


@dataclass(frozen=True)
class ReplayResult:
    """What :func:`log_results_dir` logged: run index, steps per variant, the ``.rrd`` written (if any)."""

    run: int
    steps: Mapping[str, int]
    save: Path | None
    skipped: tuple[Path, ...] = ()   #: run files that could not be read


def load_results_run(path: str | Path) -> RunRecord:
    """One saved run ``run_<k>.npz`` as a :class:`RunRecord`, validated (:func:`fejgraph.io.results.read_run`)."""
    from fejgraph.io.results import read_run

    return read_run(path)


def _find_runs(out_dir: Path, variant: str | Sequence[str] | None, run: int) -> dict[str, Path]:
    root = out_dir / "runs"
    if not root.is_dir():
        raise DataFormatError(out_dir, None, None, "no saved runs (expected runs/<variant>/run_<k>.npz)")
    if isinstance(variant, str):
        names = [variant]
    elif variant is not None:
        names = list(variant)
    else:  # the sweep's order when sweep.json says it, then the rest alphabetically
        names = sorted(p.name for p in root.iterdir() if p.is_dir())
        try:
            from fejgraph.io.results import read_json

            order = list(read_json(out_dir / "sweep.json")["config"]["montecarlo"]["variants"])
        except (DataFormatError, KeyError, TypeError):  # no order to keep: alphabetical
            order = []
        names = [v for v in order if v in names] + [v for v in names if v not in order]
    found = {v: root / v / f"run_{run}.npz" for v in names if (root / v / f"run_{run}.npz").is_file()}
    if not found:
        have = sorted(p.relative_to(root).as_posix() for p in root.glob("*/run_*.npz"))[:8]
        raise DataFormatError(out_dir, None, None, f"no run_{run}.npz for variant(s) {', '.join(names) or '(none)'}; "
                              f"found {', '.join(have) or 'nothing'}")
    return found


def log_results_dir(out_dir: str | Path, variant: str | Sequence[str] | None = None, run: int = 0,
                    save: str | Path | None = None, *, recording=None,
                    options: RerunOptions = RerunOptions()) -> ReplayResult:
    """Replay run ``run`` of every variant (or ``variant``) saved in ``out_dir`` into one recording.

    Writes ``save`` (an ``.rrd`` file) if given, else logs to ``recording`` if given, else spawns a
    viewer. Per step: truth and estimated trajectories, the latest pose's position ellipsoid and
    the NEES / error / step-time series. A run file that cannot be read is left out with a
    warning naming it (``ReplayResult.skipped``). Raises :class:`fejgraph.errors.DataFormatError`
    if the run is not there, or no file of it can be read.
    """
    import warnings

    out_dir = Path(out_dir)
    files = _find_runs(out_dir, variant, int(run))
    records, bad = {}, []
    for v, p in files.items():
        try:
            records[v] = load_results_run(p)
        except DataFormatError as exc:
            bad.append(exc)
    if not records:
        raise DataFormatError(out_dir, None, None, f"no readable run_{run}.npz: " + "; ".join(map(str, bad)))
    for exc in bad:
        warnings.warn(f"{exc}; left out", stacklevel=2)
    skipped = [exc.path for exc in bad]
    rec = recording if recording is not None else open_recording(save, spawn=save is None,
                                                                 recording_id=f"{out_dir.name}-run{run}")
    log = RerunLogger(rec, options)
    n = max(len(r) for r in records.values())
    for k in range(n):  # step-major, so that a viewer watching live sees the variants side by side
        for v, r in records.items():
            if k < len(r):
                log.log_step(v, k, r.t[k], r.T_true[k], r.T_est[k], r.P[k], r.step_ms[k])
    if recording is None:
        log.close()
    else:
        rec.flush()
    return ReplayResult(int(run), {v: log.steps_logged(v) for v in records}, Path(save) if save is not None else None,
                        tuple(skipped))

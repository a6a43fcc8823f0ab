"""The summary of a sweep folder (``summary.json``), from the run files on disk alone."""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from fejgraph.errors import DataFormatError
from fejgraph.io.results import (Unreadable, jsonable, load_failures, load_partials, load_runs, read_json,
                                 write_json)
from fejgraph.metrics import RunRecord, summarize_runs

__all__ = ["SUMMARY_KEYS", "until_failure", "summarize_dir", "saved_config", "warn_unreadable", "write_summary"]

SUMMARY_KEYS = ("anees", "anees_rot", "anees_pos", "rmse_rot_deg", "rmse_pos_m",
                "step_ms_median", "step_ms_p95")


def until_failure(partials: list[RunRecord]) -> dict | None:
    """Pooled over every completed (run, step) of the failed runs: ``anees``, ``anees_rot``,
    ``anees_pos`` (means of the per-step NEES; unlike :func:`fejgraph.metrics.summarize_runs`,
    which averages over runs then time, longer runs weigh more), ``runs``, ``steps`` and
    ``nonfinite`` (steps whose NEES is not finite, e.g. a singular covariance just before the
    failure; left out of the means); None without partial runs."""
    from fejgraph.metrics import nees, nees_pos_world, nees_rot, pose_errors

    recs = [r for r in partials if len(r)]
    if not recs:
        return None
    xi = [pose_errors(r.T_est, r.T_true) for r in recs]
    e = np.concatenate([nees(x, r.P) for x, r in zip(xi, recs)])
    e_rot = np.concatenate([nees_rot(x, r.P) for x, r in zip(xi, recs)])
    e_pos = np.concatenate([nees_pos_world(r.T_est, r.T_true, r.P) for r in recs])
    ok = np.isfinite(e) & np.isfinite(e_rot) & np.isfinite(e_pos)
    mean = (lambda x: float(x[ok].mean())) if ok.any() else (lambda x: None)
    return {"runs": len(recs), "steps": int(e.size), "nonfinite": int((~ok).sum()), "anees": mean(e),
            "anees_rot": mean(e_rot), "anees_pos": mean(e_pos)}


def summarize_dir(out_dir: str | Path, variants: Iterable[str] | None = None,
                  runs: Iterable[int] | None = None, unreadable: list | None = None) -> dict[str, dict | None]:
    """:func:`fejgraph.metrics.summarize_runs` for every variant on disk (None if no run succeeded);
    ``unreadable``: see :func:`fejgraph.io.results.load_runs`."""
    recs = load_runs(out_dir, variants, runs, unreadable)
    return {v: (summarize_runs(r) if r else None) for v, r in recs.items()}


def saved_config(out_dir: str | Path, unreadable: list | None = None) -> dict:
    """The ``config`` of ``OUT/sweep.json``, else of ``OUT/summary.json``, else ``{}``. A file that
    cannot be read raises :class:`DataFormatError`, or with ``unreadable`` is recorded there and skipped."""
    for name in ("sweep.json", "summary.json"):
        path = Path(out_dir) / name
        if path.exists():
            try:
                cfg = read_json(path).get("config", {})
                if not isinstance(cfg, dict):
                    raise DataFormatError(path, None, "config", "not a JSON object")
                return cfg
            except DataFormatError as exc:
                if unreadable is None:
                    raise
                unreadable.append(Unreadable(path, exc.reason))
    return {}


def warn_unreadable(out_dir: str | Path, unreadable: Sequence[Unreadable]) -> list[dict]:
    """Warn once per file that could not be read (it is left out); returns them as JSON entries
    ``{"file": path relative to out_dir, "reason"}``."""
    out = []
    for u in unreadable:
        try:
            rel = Path(u.path).relative_to(out_dir).as_posix()
        except ValueError:
            rel = str(u.path)
        warnings.warn(f"{u.path}: {u.reason}; left out", stacklevel=3)
        out.append({"file": rel, "reason": u.reason})
    return out


def write_summary(out_dir: str | Path, config: Mapping | None = None, variants: Iterable[str] | None = None,
                  runs: Iterable[int] | None = None) -> dict:
    """Summarize the runs on disk and write ``OUT/summary.json``; returns what was written.

    ``config`` defaults to the one in ``OUT/sweep.json`` (or an existing ``summary.json``),
    so a report can regenerate the summary from disk alone. Layout::

        {"config": {...},
         "variants": {NAME: {"anees", "anees_rot", "anees_pos", "rmse_rot_deg", "rmse_pos_m",
                             "step_ms_median", "step_ms_p95", "runs_ok", "runs_failed"}},
         "details": {NAME: {"n_steps", "truncated", "note", "nees_band_95", "failures": [...],
                            "until_failure": {"runs", "steps", "anees", ...} | null,
                            "spurious_information": {"median", "max"} | null}},
         "unreadable": [{"file", "reason"}, ...]}

    ``spurious_information``: the observability monitor's injected information per marginalization
    (:mod:`fejgraph.observability`), the median over runs of each run's median and the maximum.
    ``until_failure`` pools the steps that failed runs completed before they raised (see
    :func:`until_failure`); the main metrics are over successful runs only. A file that cannot
    be read is left out with a warning naming it, and listed under ``unreadable``.

    Metrics of a variant without a successful run, and non-finite values, are ``null``.
    """
    out_dir = Path(out_dir)
    bad: list[Unreadable] = []
    if config is None:
        config = saved_config(out_dir, bad)
    sums = summarize_dir(out_dir, variants, runs, bad)
    fails = load_failures(out_dir, variants, runs, bad)
    partials = load_partials(out_dir, variants, runs, bad)
    result: dict = {"config": config, "variants": {}, "details": {}}
    for v in sorted(set(sums) | set(fails)):
        s, f = sums.get(v), fails.get(v, [])
        entry = {k: (s[k] if s else None) for k in SUMMARY_KEYS}
        entry["runs_ok"] = s["n_runs"] if s else 0
        entry["runs_failed"] = len(f)
        result["variants"][v] = entry
        result["details"][v] = {
            "n_steps": s["n_steps"] if s else 0,
            "truncated": s["truncated"] if s else False,
            "note": s["note"] if s else "no successful run",
            "nees_band_95": list(s["band"]["nees"]) if s else None,
            "failures": [{"run_index": x.get("run_index"), "scope": x.get("scope"), "error": x.get("error"),
                          "completed_steps": x.get("completed_steps")} for x in f],
            "until_failure": until_failure(partials.get(v, [])),
            "spurious_information": ({"median": s["spurious_info_median"], "max": s["spurious_info_max"]}
                                     if s and "spurious_info_median" in s else None),
        }
    result["unreadable"] = warn_unreadable(out_dir, bad)
    result = jsonable(result)
    write_json(out_dir / "summary.json", result)
    return result

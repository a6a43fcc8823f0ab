"""Everything a sweep checks before it writes: counts and addresses in range, a folder it may start or
resume in, and (on resume) the same settings as the sweep there."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from fejgraph.errors import DataFormatError
from fejgraph.io.results import check_output_dir, jsonable, read_json
from sims.montecarlo.outcomes import ResumeError, SweepError

__all__ = ["MAX_RUNS", "MAX_WORKERS", "check_sweep_settings", "resumable_config", "check_fresh_folder",
           "check_sweep_folder", "check_same_sweep"]


#: Most runs of one sweep (the papers use 20 and 50), and most local worker processes.
MAX_RUNS, MAX_WORKERS = 10_000, 256


def check_sweep_settings(n_runs: int, seed: int, workers: int | None = None, scheduler: str | None = None) -> None:
    """Raise :class:`SweepError` naming the first of these out of range: ``n_runs`` in
    ``[1, MAX_RUNS]``, ``seed >= 0`` (an integer), ``workers`` in ``[1, MAX_WORKERS]`` (None: the
    core count) and ``scheduler`` of the form ``tcp://HOST:PORT`` (any ``scheme://``)."""
    import numbers
    from urllib.parse import urlsplit

    for name, v, lo, hi in (("runs", n_runs, 1, MAX_RUNS), ("workers", workers, 1, MAX_WORKERS), ("seed", seed, 0, None)):
        if v is None and name == "workers":
            continue
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < lo or (hi is not None and v > hi):
            rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
            raise SweepError(f"{name} must be an integer {rng}, got {v!r}")
    if scheduler is not None:
        try:
            u = urlsplit(str(scheduler))
            ok = bool(u.scheme and u.hostname and u.port)
        except ValueError:
            ok = False
        if not ok:
            raise SweepError(f"scheduler address {scheduler!r} is not of the form tcp://HOST:PORT")


def resumable_config(out_dir: str | Path, experiment: str | None = None) -> dict:
    """The ``config`` of the sweep saved in ``out_dir`` (its ``sweep.json``), checked to be one of
    ``experiment`` (if given). Raises :class:`ResumeError` when there is nothing to resume (no folder,
    no ``sweep.json``) or the folder holds another study; :class:`DataFormatError` if ``sweep.json``
    cannot be read. Nothing is written."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise ResumeError(f"nothing to resume in {out_dir}: no such folder")
    sweep_file = out_dir / "sweep.json"
    if not sweep_file.is_file():
        raise ResumeError(f"nothing to resume in {out_dir}: no sweep.json, so the sweep's settings are unknown "
                          "(start a new folder, or replace this one with overwrite)")
    cfg = read_json(sweep_file).get("config")
    if not isinstance(cfg, dict) or not isinstance(cfg.get("montecarlo"), dict):
        raise DataFormatError(sweep_file, None, "config", "no Monte-Carlo sweep configuration")
    held = cfg.get("experiment")
    if experiment is not None and held != experiment:
        raise ResumeError(f"{out_dir} holds a {held!r} sweep, not a {experiment!r} one ({sweep_file}); "
                          "resume it with its own command, or choose another folder")
    return cfg


def check_fresh_folder(out_dir: str | Path, overwrite: bool = False) -> None:
    """Refuse (:class:`ResumeError`) to start a sweep in a folder that already holds one (a
    ``sweep.json`` or run files, of any study) unless ``overwrite``."""
    out_dir = Path(out_dir)
    runs = out_dir / "runs"
    has_runs = runs.is_dir() and any(runs.rglob("run_*"))
    if overwrite or not (has_runs or (out_dir / "sweep.json").exists()):
        return
    try:
        held = read_json(out_dir / "sweep.json").get("config", {}).get("experiment")
    except (DataFormatError, AttributeError):
        held = None
    what = f"a {held!r} sweep" if held else ("runs" if has_runs else "a sweep")
    raise ResumeError(f"{out_dir} already holds {what}: continue it with resume (--resume) or replace it "
                      "with overwrite (--overwrite)")


def check_sweep_folder(out_dir: str | Path, experiment: str | None, resume: bool = False,
                       overwrite: bool = False) -> None:
    """Everything about ``out_dir`` a sweep checks before it runs, with nothing written: with
    ``resume``, :func:`resumable_config`; else :func:`check_fresh_folder`; and that files can be
    written there (:func:`fejgraph.io.results.check_output_dir`)."""
    if resume:
        resumable_config(out_dir, experiment)
    else:
        check_fresh_folder(out_dir, overwrite)
    check_output_dir(out_dir)


def _flat(d: Any, prefix: str = "") -> dict:
    """``{"a.b": leaf}`` of nested dicts (lists and other values are leaves)."""
    if not isinstance(d, dict):
        return {prefix.rstrip("."): d}
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) and v else {f"{prefix}{k}": v})
    return out


def check_same_sweep(sweep_file: Path, old: dict, seed: int, fixed_map: bool, params: dict,
                     may_change: Sequence[str]) -> None:
    """Raise :class:`ResumeError` naming every setting that differs from the saved sweep's, except
    the ``params`` entries ``may_change`` (dotted paths, e.g. ``"variants"``, ``"study.clones"``)."""
    diffs = [f"{name}={old.get(name)!r} there, {new!r} now" for name, new in (("seed", seed), ("fixed_map", fixed_map))
             if old.get(name, new) != new]
    a, b = _flat(jsonable(old.get("params") or {})), _flat(jsonable(params))
    for key in sorted(set(a) | set(b)):
        if key not in may_change and a.get(key) != b.get(key):
            diffs.append(f"{key}={a.get(key)!r} there, {b.get(key)!r} now")
    if diffs:
        raise ResumeError(f"{sweep_file}: the sweep there has other settings ({'; '.join(diffs)}); resume with "
                          "the same settings, or start a new folder")

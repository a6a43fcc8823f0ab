"""Results folders of every study: atomic writers and validated readers.

Layout of a Monte-Carlo results folder (``fejgraph report`` rebuilds everything from it)::

    OUT/sweep.json                           config and per-run seeds, written when the sweep starts
    OUT/runs/<variant>/run_<k>.npz           t, T_true, T_est, P, step_ms, run_index, map_seed,
                                             noise_seed, extra_<name>...
    OUT/runs/<variant>/run_<k>.failed.json   error, traceback, seeds, scope, completed_steps
    OUT/runs/<variant>/run_<k>.partial.npz   the steps a failed run completed
    OUT/summary.json                         the summary of the runs on disk

Writers: each file is written to a temporary file beside it, flushed to disk and renamed over
the target (``os.replace``), so that neither a reader nor a killed writer ever sees half a file.

Readers validate what they load: a run file must hold ``t`` (n,) strictly increasing,
``T_true``/``T_est`` (n,4,4), ``P`` (n,6,6), ``step_ms`` (n,), all finite (a partial run may
hold non-finite estimates: they are the diagnostics of its failure); a JSON file must parse to
an object. Failures raise :class:`~fejgraph.errors.DataFormatError` naming the file and field.
The folder loaders (:func:`load_runs` ...) take ``unreadable``, a list: bad files are then
appended to it as :class:`Unreadable` and left out instead of raising.
"""
from __future__ import annotations

import dataclasses
import enum
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, NamedTuple

import numpy as np

from fejgraph.errors import DataFormatError, OutputPathError
from fejgraph.metrics import RunRecord

__all__ = ["Unreadable", "jsonable", "atomic_write", "write_json", "write_text", "save_figure", "read_json",
           "check_output_dir", "check_output_file", "check_study_folder", "write_npz", "read_npz", "run_path", "write_run", "read_run", "read_failure",
           "scan_runs", "load_runs", "load_failures", "load_partials", "RUN_ARRAYS"]

RUN_ARRAYS = ("t", "T_true", "T_est", "P", "step_ms")
#: File name suffix of each kind of run file.
SUFFIX = {"ok": ".npz", "failed": ".failed.json", "partial": ".partial.npz"}


class Unreadable(NamedTuple):
    """A results file that could not be read, and why."""

    path: Path
    reason: str


# ---------------------------------------------------------------------------- writers

def jsonable(x: Any) -> Any:
    """JSON-ready copy: dataclasses, Enums, numpy, Paths; non-finite floats become None."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return jsonable(dataclasses.asdict(x))
    if isinstance(x, enum.Enum):
        return x.name
    if isinstance(x, Mapping):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, set)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.generic):
        return jsonable(x.item())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Path):
        return str(x)
    if x is None or isinstance(x, (bool, int, str)):
        return x
    return repr(x)


def atomic_write(path: str | Path, write: Callable[[Any], None], binary: bool = False) -> None:
    """Call ``write(f)`` on a temporary file beside ``path`` (same suffix), fsync, rename it to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: str | Path, obj: Any) -> None:
    """``obj`` as indented JSON (:func:`jsonable`: NaN/inf as null), atomically."""
    text = json.dumps(jsonable(obj), indent=2, allow_nan=False) + "\n"
    atomic_write(path, lambda f: f.write(text))


def write_text(path: str | Path, text: str) -> None:
    """A text file, atomically."""
    atomic_write(path, lambda f: f.write(text))


def save_figure(fig, path: str | Path, **savefig_kw) -> None:
    """``fig.savefig`` (a matplotlib Figure), atomically; the format follows ``path``'s suffix."""
    path = Path(path)
    fmt = savefig_kw.pop("format", path.suffix.lstrip(".") or None)
    atomic_write(path, lambda f: fig.savefig(f, format=fmt, **savefig_kw), binary=True)


def _probe(folder: Path, what: str) -> None:
    """Create and delete a temporary file in ``folder``, or raise naming it."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".fejgraph-probe.")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise OutputPathError(f"{what} {folder}: cannot write there ({exc.strerror or exc})") from None


def check_output_dir(path: str | Path, what: str = "output folder") -> Path:
    """Check, creating nothing, that the folder ``path`` can be made and written: it is a folder
    or does not exist yet, and its nearest existing ancestor is a writable folder.

    Raises :class:`~fejgraph.errors.OutputPathError` naming the path (a file, under a file, no
    permission, read-only file system): call it before computing anything.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputPathError(f"{what} {path}: exists and is not a folder")
    base = path
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise OutputPathError(f"{what} {path}: {base} is not a folder")
    _probe(base, f"{what} {path}:" if base != path else what)
    return path
def check_output_file(path: str | Path, what: str = "output file") -> Path:
    """Check that the file ``path`` can be written: not a folder, its folder creatable and writable."""
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{what} {path}: is a folder, expected a file name")
    check_output_dir(path.parent, f"{what} {path}: folder")
    return path


def check_study_folder(out_dir: str | Path, experiment: str) -> Path:
    """Before anything runs: ``out_dir`` must be writable (:func:`check_output_dir`) and must not
    hold another study's results (a ``sweep.json`` or ``summary.json`` whose ``config.experiment``
    differs), which would be written over. Raises :class:`~fejgraph.errors.OutputPathError`."""
    out_dir = check_output_dir(out_dir)
    for name in ("sweep.json", "summary.json"):
        if (out_dir / name).is_file():
            try:
                held = read_json(out_dir / name).get("config", {}).get("experiment")
            except (DataFormatError, AttributeError):
                held = "unknown"
            if held != experiment:
                raise OutputPathError(f"output folder {out_dir} holds the results of another study ({held!r} in "
                                      f"{name}); choose another folder")
    return out_dir


# ---------------------------------------------------------------------------- readers

def read_json(path: str | Path) -> dict:
    """A JSON object from ``path``; :class:`DataFormatError` if unreadable, not JSON or not an object."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise DataFormatError(path, None, None, f"cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise DataFormatError(path, None, None, "not UTF-8 text") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        what = "empty file" if not text.strip() else f"not valid JSON ({exc.msg})"
        raise DataFormatError(path, exc.lineno if text.strip() else None, None, what) from None
    if not isinstance(obj, dict):
        raise DataFormatError(path, None, None, f"expected a JSON object, found {type(obj).__name__}")
    return obj


def run_path(out_dir: str | Path, variant: str, k: int, kind: str = "ok") -> Path:
    """``OUT/runs/<variant>/run_<k><suffix>`` of ``kind`` ``"ok"``, ``"failed"`` or ``"partial"``."""
    return Path(out_dir) / "runs" / variant / f"run_{int(k)}{SUFFIX[kind]}"


def write_run(path: str | Path, rec: RunRecord, k: int) -> None:
    """One run's arrays (:data:`RUN_ARRAYS`, seeds, ``extra_<name>``) as ``.npz``, atomically."""
    arrays = {"t": rec.t, "T_true": rec.T_true, "T_est": rec.T_est, "P": rec.P, "step_ms": rec.step_ms,
              "run_index": np.int64(k), "map_seed": np.int64(rec.map_seed), "noise_seed": np.int64(rec.noise_seed)}
    arrays.update({f"extra_{name}": np.asarray(v) for name, v in rec.extras.items()})
    write_npz(path, **arrays)


def write_npz(path: str | Path, compressed: bool = False, **arrays) -> None:
    """Arrays as an ``.npz`` file, atomically."""
    save = np.savez_compressed if compressed else np.savez
    atomic_write(path, lambda f: save(f, **arrays), binary=True)


def read_npz(path: str | Path, shapes: Mapping[str, tuple], finite: Iterable[str] = (),
             min_len: int = 1) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file (pickled objects refused), checked: each name of ``shapes``
    present, numeric, with that shape, where ``"n"`` is one common length >= ``min_len``; those of
    ``finite`` all finite. Else :class:`DataFormatError` naming the file and the array."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # noqa: BLE001 - zipfile, pickle, EOF, OS: every way a file can be broken
        raise DataFormatError(path, None, None, f"unreadable .npz file ({type(exc).__name__}: {exc})") from None
    missing = [k for k in shapes if k not in arrays]
    if missing:
        raise DataFormatError(path, None, missing[0], f"missing array(s) {missing}")
    n = None
    for k, shape in shapes.items():
        a = arrays[k]
        if n is None and "n" in shape and a.ndim == len(shape):
            n = a.shape[shape.index("n")]
        want = tuple(n if d == "n" else d for d in shape)
        if a.shape != want or not (np.issubdtype(a.dtype, np.number) or a.dtype == bool):
            raise DataFormatError(path, None, k, f"shape {a.shape} ({a.dtype}), expected {want} numbers")
    if n is not None and n < min_len:
        raise DataFormatError(path, None, next(k for k, s in shapes.items() if "n" in s), f"{n} entries, expected >= {min_len}")
    for k in finite:
        bad = ~np.isfinite(arrays[k])
        if bad.any():
            raise DataFormatError(path, None, k, f"not finite at index {int(np.argwhere(bad)[0][0])}")
    return arrays


_RUN_SHAPES = {"t": ("n",), "T_true": ("n", 4, 4), "T_est": ("n", 4, 4), "P": ("n", 6, 6), "step_ms": ("n",)}


def read_run(path: str | Path, partial: bool = False) -> RunRecord:
    """One saved run (module docstring: what is validated); ``partial``: a ``run_<k>.partial.npz``."""
    z = read_npz(path, _RUN_SHAPES, ("t", "T_true", "step_ms") if partial else RUN_ARRAYS)
    if np.any(np.diff(z["t"]) <= 0):
        raise DataFormatError(path, None, "t", f"not increasing at index {int(np.flatnonzero(np.diff(z['t']) <= 0)[0]) + 1}")
    meta = {}
    for k in ("run_index", "map_seed", "noise_seed"):
        a = z.get(k)
        if a is not None and (a.shape != () or not np.issubdtype(a.dtype, np.integer)):
            raise DataFormatError(path, None, k, f"expected an integer, found {a.dtype} of shape {a.shape}")
        meta[k] = None if a is None else int(a)
    extras = {k[len("extra_"):]: a for k, a in z.items() if k.startswith("extra_")}
    return RunRecord(*(z[k] for k in RUN_ARRAYS), extras=extras, **meta)


def read_failure(path: str | Path) -> dict:
    """One ``run_<k>.failed.json``: a JSON object with a string ``error``."""
    d = read_json(path)
    if not isinstance(d.get("error"), str):
        raise DataFormatError(path, None, "error", "missing or not a string")
    return d


# ---------------------------------------------------------------------------- folders

def _run_index(path: Path) -> int | None:
    stem = path.name.split(".")[0]
    if not stem.startswith("run_"):
        return None
    try:
        return int(stem[4:])
    except ValueError:
        return None


def scan_runs(out_dir: str | Path, kind: str, variants: Iterable[str] | None = None,
              runs: Iterable[int] | None = None) -> dict[str, list[tuple[int, Path]]]:
    """``{variant: [(k, path), ...]}`` of the run files of ``kind`` on disk, in run order."""
    root, suffix = Path(out_dir) / "runs", SUFFIX[kind]
    wanted = None if runs is None else set(runs)
    names = list(variants) if variants is not None else (
        sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else [])
    out: dict[str, list[tuple[int, Path]]] = {}
    for v in names:
        d, found = root / v, []
        for p in (d.glob(f"run_*{suffix}") if d.is_dir() else ()):
            k = _run_index(p)
            if k is not None and p.name == f"run_{k}{suffix}" and (wanted is None or k in wanted):
                found.append((k, p))
        out[v] = sorted(found)
    return out


def _load(out_dir, kind: str, read: Callable[[Path], Any], variants, runs, unreadable: list | None) -> dict:
    out = {}
    for v, found in scan_runs(out_dir, kind, variants, runs).items():
        items = []
        for _, p in found:
            try:
                items.append(read(p))
            except DataFormatError as exc:
                if unreadable is None:
                    raise
                unreadable.append(Unreadable(p, exc.reason))
        out[v] = items
    return out


def load_runs(out_dir: str | Path, variants: Iterable[str] | None = None, runs: Iterable[int] | None = None,
              unreadable: list | None = None) -> dict[str, list[RunRecord]]:
    """Every successful run on disk, ``{variant: [RunRecord, ...]}`` in run order.

    ``variants`` / ``runs`` restrict to those names / run indices (default: all found). A bad file
    raises :class:`DataFormatError` naming it, or with ``unreadable`` is recorded there and skipped.
    """
    return _load(out_dir, "ok", read_run, variants, runs, unreadable)


def load_failures(out_dir: str | Path, variants: Iterable[str] | None = None, runs: Iterable[int] | None = None,
                  unreadable: list | None = None) -> dict[str, list[dict]]:
    """Every recorded failure, ``{variant: [{"run_index", "error", "traceback", ...}, ...]}``."""
    return _load(out_dir, "failed", read_failure, variants, runs, unreadable)


def load_partials(out_dir: str | Path, variants: Iterable[str] | None = None, runs: Iterable[int] | None = None,
                  unreadable: list | None = None) -> dict[str, list[RunRecord]]:
    """The completed steps of every failed run that kept them (``run_<k>.partial.npz``)."""
    return _load(out_dir, "partial", lambda p: read_run(p, partial=True), variants, runs, unreadable)

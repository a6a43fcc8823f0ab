"""Shared strict parsing helpers of the I/O layer; every failure is a :class:`DataFormatError`.

A *table* is a text file of data lines (blank lines and comment lines skipped),
each split into fields. Line numbers are 1-based and count every physical line
(``\\n``-separated), so they match what an editor shows.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fejgraph.errors import DataFormatError

INT64_MAX = np.iinfo(np.int64).max


def read_text(path) -> str:
    """Whole file as UTF-8 text (a leading byte-order mark dropped); an unreadable, compressed or
    binary file, or undecodable bytes, raise naming the file (and line)."""
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise DataFormatError(path, None, None, f"cannot read ({e.strerror or e})") from None
    for magic, what in ((b"\x1f\x8b", "gzip"), (b"BZh", "bzip2"), (b"\xfd7zXZ", "xz"), (b"PK\x03\x04", "zip")):
        if data.startswith(magic):
            raise DataFormatError(path, None, None, f"a {what}-compressed file: decompress it first")
    if b"\x00" in data:
        line = data.count(b"\n", 0, data.index(b"\x00")) + 1
        raise DataFormatError(path, line, None, "a binary file (NUL byte), expected text")
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise DataFormatError(path, line, None, f"not UTF-8 text (byte {data[e.start]:#04x})") from None


def data_lines(path, text: str, comment: str | None = "#") -> list[tuple[int, str]]:
    """``(line_number, stripped_line)`` of every non-blank, non-comment line."""
    out = []
    for i, raw in enumerate(text.split("\n"), start=1):
        s = raw.strip()
        if not s or (comment is not None and s.startswith(comment)):
            continue
        out.append((i, s))
    return out


def split_fields(line: str, delimiter: str | None) -> list[str]:
    """Fields of one line: whitespace-split (``delimiter=None``) or split on ``delimiter`` and stripped."""
    if delimiter is None:
        return line.split()
    return [f.strip() for f in line.split(delimiter)]


def parse_float(path, line: int, field: str, token: str) -> float:
    """One finite float, else :class:`DataFormatError` naming line and field."""
    try:
        x = float(token)
    except ValueError:
        raise DataFormatError(path, line, field, f"not a number: {token[:40]!r}") from None
    if not np.isfinite(x):
        raise DataFormatError(path, line, field, f"not finite: {token[:40]!r}")
    return x


def parse_int(path, line: int, field: str, token: str, minimum: int = 0) -> int:
    """One integer in ``[minimum, INT64_MAX]``, else :class:`DataFormatError`."""
    try:
        k = int(token)
    except ValueError:
        raise DataFormatError(path, line, field, f"not an integer: {token[:40]!r}") from None
    if not minimum <= k <= INT64_MAX:
        raise DataFormatError(path, line, field, f"integer {token[:40]} out of range [{minimum}, 2^63)")
    return k


def numeric_table(
    path,
    lines: Sequence[tuple[int, str]],
    names: Sequence[str],
    delimiter: str | None = None,
    exact: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Parse the first ``len(names)`` fields of every line as finite floats.

    Returns ``(values (n, k), line_numbers (n,))``. A line with fewer fields
    raises naming the first missing field; with ``exact`` a line with more
    raises too (extra fields are ignored otherwise).
    """
    k = len(names)
    rows, linenos = [], []
    for lineno, s in lines:
        f = split_fields(s, delimiter)
        if len(f) < k:
            raise DataFormatError(path, lineno, names[len(f)], f"missing column (expected {k} fields, found {len(f)})")
        if exact and len(f) > k:
            raise DataFormatError(path, lineno, None, f"extra column (expected {k} fields, found {len(f)})")
        rows.append(f[:k])
        linenos.append(lineno)
    linenos_a = np.asarray(linenos, dtype=np.int64)
    if not rows:
        return np.zeros((0, k)), linenos_a
    try:
        values = np.array(rows, dtype=float)
    except ValueError:  # locate the bad token, parsing with the same rules
        values = np.array(
            [[parse_float(path, ln, names[j], tok) for j, tok in enumerate(r)] for ln, r in zip(linenos, rows)]
        )
    bad = ~np.isfinite(values)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise DataFormatError(path, int(linenos_a[r]), names[c], f"not finite: {rows[r][c][:40]!r}")
    return values, linenos_a


def check_increasing(path, stamps: np.ndarray, linenos: np.ndarray, field: str) -> None:
    """Raise naming the first line whose ``field`` is not strictly larger than the previous one."""
    if stamps.size > 1:
        bad = np.flatnonzero(np.diff(stamps) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise DataFormatError(
                path, int(linenos[i]), field, f"non-increasing: {stamps[i]!r} after {stamps[i - 1]!r}"
            )


def normalize_quaternions(path, q: np.ndarray, linenos: np.ndarray, field: str, tol: float = 1e-3) -> np.ndarray:
    """Unit quaternions: rows with ``| ||q|| - 1 | > tol`` raise, the others are normalized."""
    norms = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(~(np.abs(norms - 1.0) <= tol))  # NaN-safe
    if bad.size:
        i = int(bad[0])
        raise DataFormatError(path, int(linenos[i]), field, f"quaternion norm {norms[i]:.6g} differs from 1 by more than {tol:g}")
    return q / norms[:, None]


def project_rotations(path, R: np.ndarray, linenos: np.ndarray, field: str, tol: float = 1e-3) -> np.ndarray:
    """Nearest rotations (SVD) of (n,3,3) matrices; raise if ``max|R^T R - I| > tol`` or ``det R < 0``."""
    dev = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2)) if len(R) else np.zeros(0)
    det = np.linalg.det(R) if len(R) else np.zeros(0)
    bad = np.flatnonzero(~((dev <= tol) & (det > 0)))  # NaN-safe (overflowing products)
    if bad.size:
        i = int(bad[0])
        raise DataFormatError(
            path, int(linenos[i]), field, f"not a rotation (max|R^T R - I| = {dev[i]:.3g}, det = {det[i]:.3g})"
        )
    if not len(R):
        return R
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt

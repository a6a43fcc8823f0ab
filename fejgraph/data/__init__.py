"""Reference data shipped with fejgraph (package data; provenance and licences in ``README.md`` here).

Each file is known by a short name: ``gore`` (OpenVINS's ``udel_gore.txt``, the Chen et al. 2023
study's trajectory) and ``euroc-v1_01-gt`` (the EuRoC MAV V1_01_easy ground truth of the IMU body,
TUM layout). ``path(name)`` gives the installed file; ``resolve(spec)`` maps a name to its file
and leaves any other string as a file path, which is how the commands take ``--trajectory gore``
beside ``--trajectory FILE``.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

#: Short name -> file name inside this package.
FILES: dict[str, str] = {
    "gore": "udel_gore.txt",
    "euroc-v1_01-gt": "euroc_V1_01_easy_groundtruth.txt",
}


def path(name: str) -> Path:
    """The installed file of data set ``name`` (one of :data:`FILES`)."""
    try:
        fname = FILES[name]
    except KeyError:
        raise KeyError(f"no packaged data set {name!r}; known: {', '.join(FILES)}") from None
    p = Path(str(resources.files(__name__).joinpath(fname)))
    if not p.is_file():  # a broken install (package data not copied), never a user's error
        raise FileNotFoundError(f"packaged data file {p} is missing: reinstall fejgraph")
    return p


def resolve(spec: str | Path) -> Path:
    """``path(spec)`` when ``spec`` names a packaged data set, else ``Path(spec)`` unchanged."""
    return path(str(spec)) if str(spec) in FILES else Path(spec)

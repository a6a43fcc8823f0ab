"""The rerun SDK, imported on first use (extra ``viz``), and a recording to log into."""
from __future__ import annotations

from pathlib import Path

from fejgraph.errors import FejgraphError

__all__ = ["RerunUnavailableError", "require_rerun", "open_recording", "hex_to_rgb"]


class RerunUnavailableError(FejgraphError, ImportError):
    """rerun-sdk is not installed (extra ``viz``)."""


def require_rerun():
    """The ``rerun`` module; :class:`RerunUnavailableError` (one line, how to install it) when it is missing."""
    try:
        import rerun as rr
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise RerunUnavailableError(f"the rerun viewer needs rerun-sdk (pip install -e \".[viz]\"): {exc}") from None
    return rr


def open_recording(save: str | Path | None = None, spawn: bool = False, *, application_id: str = "fejgraph",
                   recording_id: str | None = None):
    """A new ``rr.RecordingStream`` that writes to ``save`` (an ``.rrd`` file), or spawns a viewer
    (``spawn=True``), or, with neither, buffers in memory (e.g. for ``rec.notebook_show()``)."""
    rr = require_rerun()
    if save is not None and spawn:
        raise ValueError("open_recording: give either save or spawn, not both")
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    if save is not None:
        Path(save).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(save))
    elif spawn:
        rec.spawn()
    return rec


def hex_to_rgb(hex_color: str) -> tuple[int, int, int]:
    """``"#1f77b4"`` -> ``(31, 119, 180)``: a matplotlib hex colour as rerun's 8-bit RGB."""
    h = hex_color.lstrip("#")
    return tuple(int(h[i:i + 2], 16) for i in (0, 2, 4))

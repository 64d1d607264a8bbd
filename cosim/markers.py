"""Empty marker files in the per-user cache that record a check already made (an FMU's fmpy
validation, a reference's feasibility verdict), so that the next run skips it. A marker that
cannot be written only costs the check again, so every failure here is silent."""

from __future__ import annotations

import contextlib
from pathlib import Path


def touch_marker(marker: Path, kept: int) -> None:
    """Create `marker` and keep at most `kept` markers in its folder, the newest (by mtime):
    the folder must not grow without bound, and a dropped marker only costs its check."""
    try:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
        entries = list(marker.parent.iterdir())
        if len(entries) > kept:
            entries.sort(key=lambda p: p.stat().st_mtime)
            for old in entries[:len(entries) - kept]:
                with contextlib.suppress(OSError):
                    old.unlink()
    except OSError:
        pass

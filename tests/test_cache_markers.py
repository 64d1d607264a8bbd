"""The cache's marker folders (fmpy validations, reference verdicts: cosim/markers.py) keep
at most their limit, the newest, and a marker that cannot be written costs nothing but the
check again."""

from __future__ import annotations

import os

from cosim.markers import touch_marker


def test_the_folder_keeps_the_newest_markers_up_to_its_limit(tmp_path) -> None:
    folder = tmp_path / "verdicts"
    for i in range(7):
        touch_marker(folder / f"m{i}", kept=4)
        os.utime(folder / f"m{i}", (1_000_000 + i, 1_000_000 + i))  # distinct, ordered mtimes
    assert sorted(p.name for p in folder.iterdir()) == ["m3", "m4", "m5", "m6"]


def test_an_unwritable_place_is_silent(tmp_path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    touch_marker(blocker / "sub" / "m", kept=4)  # its parent is a file: OSError, swallowed
    assert blocker.read_text() == ""

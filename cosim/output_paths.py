"""Can this output be written? Asked of every output of every command before any work.

A study that runs for an hour, an export that initialises the system, a build that compiles:
each would otherwise find out at its end that `--out` lies under a file, in a read-only
folder or on a read-only file system, and crash there. `check_output_file` and
`check_output_dir` answer in one line (a ScenarioError, exit code 2) before anything runs.

Permission bits do not stop root, so wherever a folder already exists the check creates
(and removes) a probe file in it: what the write will do, on the real file system.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import ScenarioError


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def _nearest_existing(path: Path) -> Path:
    """`path` or its closest ancestor that exists (the folder the write starts in)."""
    ancestor = path
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    return ancestor


def _probe(folder: Path, flag: str, path: Path) -> None:
    """Create and remove a file in `folder`: the only check that holds for root too."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".fivebar-probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ScenarioError(f"{flag} {path}: cannot create a file in {folder} "
                            f"({_reason(exc)}); choose a writable place") from None


def _check_folder_for(path: Path, flag: str, folder: Path) -> None:
    """`folder` (which will hold `path`) exists and takes files, or can be created."""
    ancestor = _nearest_existing(folder)
    if not ancestor.is_dir():
        raise ScenarioError(f"{flag} {path}: {ancestor} is a file, not a directory; choose "
                            "another path")
    _probe(ancestor, flag, path)


def check_output_file(path: Path, flag: str, what: str = "a file name",
                      example: str | None = None, inputs: tuple[Path, ...] = ()) -> None:
    """`path` can be written as a file (replaced atomically if it exists): it is not a
    directory, nor one of the command's `inputs`, and its folder takes files (or can be
    created). `what` and `example` (a file name) say what to give instead of a directory."""
    path = Path(path)
    if path.is_dir():
        hint = f", e.g. {flag} {path / example}" if example else ""
        raise ScenarioError(f"{flag} {path} is a directory; give {what}{hint}")
    _check_not_input(path, flag, inputs)
    _check_folder_for(path, flag, path.parent)


def check_output_dir(path: Path, flag: str, inputs: tuple[Path, ...] = (),
                     files: tuple[str, ...] = ()) -> None:
    """`path` can be used as an output folder: it is a directory that takes files, or it
    can be created; none of the `files` to be written into it is a directory (the build
    would fail at its last rename, a traceback with the partial file left beside it)."""
    path = Path(path)
    _check_not_input(path, flag, inputs)
    if path.exists() and not path.is_dir():
        raise ScenarioError(f"{flag} {path} is a file, not a directory; give a folder for "
                            "the output (it is created if missing)")
    for name in files:
        if (path / name).is_dir():
            raise ScenarioError(f"{flag} {path}: {path / name} is a directory, where the "
                                f"build writes {name}; remove it or give another {flag}")
    _check_folder_for(path, flag, path)


def _check_not_input(path: Path, flag: str, inputs: tuple[Path, ...]) -> None:
    for source in inputs:
        try:
            same = path.exists() and Path(source).exists() and path.samefile(source)
        except OSError:
            same = False
        if same:
            raise ScenarioError(f"{flag} {path} is the input file itself; give another path")

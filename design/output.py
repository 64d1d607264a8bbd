"""Writing the design stage's outputs (the controller FMU, the JSON record) safely.

Every output is checked before the solver runs (so a run never ends with work done and
nothing writable), then written to a partial file in the same directory and moved over the
target with os.replace: the target is either the old file or the new one, never half of
either. A partial file left by a killed run (its process is gone) is removed by the next
write of the same target.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import OutputError


def partial_path(path: Path, pid: int | None = None) -> Path:
    """.NAME.PID.partialSUFFIX next to path (hidden, and ending like the target)."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid() if pid is None else pid}"
                          f".partial{path.suffix}")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return False  # our own leftover: no write of ours is running on this target now
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    return True


def remove_stale_partials(path: Path) -> list[Path]:
    """Remove the partial files of `path` whose writing process no longer runs."""
    path = Path(path)
    prefix, suffix = f".{path.name}.", f".partial{path.suffix}"
    removed = []
    try:
        candidates = list(path.parent.iterdir())
    except OSError:
        return removed
    for p in candidates:
        name = p.name
        if not (name.startswith(prefix) and name.endswith(suffix)):
            continue
        pid = name[len(prefix):len(name) - len(suffix)]
        if pid.isdigit() and not _alive(int(pid)):
            try:
                p.unlink()
                removed.append(p)
            except OSError:
                pass  # not ours to remove (permissions): harmless, it is hidden
    return removed


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def check_writable(path: Path, what: str) -> None:
    """Raise OutputError unless `path` can be (re)written by replace_atomically."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"cannot write {what} {path}: it is a directory; give a file path")
    parent = path.parent
    ancestor = parent
    while not ancestor.exists():  # missing folders are created at write time
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"cannot write {what} {path}: {ancestor} is not a directory")
    if ancestor != parent:
        if not os.access(ancestor, os.W_OK | os.X_OK):
            raise OutputError(f"cannot write {what} {path}: cannot create folders in "
                              f"{ancestor} (permission denied)")
        return
    try:  # the partial file goes in the same folder first: try creating a file there
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"cannot write {what} {path}: cannot create a file in {parent} "
                          f"({_reason(exc)})") from None
    if path.exists():
        try:  # a read-only or immutable target: refuse it now, not after the work
            with open(path, "r+b"):
                pass
        except OSError as exc:
            raise OutputError(f"cannot write {what} {path}: {_reason(exc)} (the file is not "
                              "writable); make it writable or choose another path") from None


def replace_atomically(tmp: Path, path: Path, what: str) -> None:
    """Move the finished partial file tmp over path (keeping path's permission bits)."""
    try:
        if path.exists():
            os.chmod(tmp, path.stat().st_mode & 0o7777)
        os.replace(tmp, path)  # atomic on POSIX and Windows (same directory)
    except OSError as exc:
        raise OutputError(f"cannot write {what} {path}: {_reason(exc)} when replacing it; "
                          "it was not changed") from None
    try:  # make the rename durable
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError:
        pass


def write_bytes_atomically(path: Path, data: bytes, what: str) -> None:
    """Write data to path through a partial file and os.replace."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot write {what} {path}: {_reason(exc)} creating "
                          f"{path.parent}") from None
    remove_stale_partials(path)
    tmp = partial_path(path)
    try:
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        except OSError as exc:
            raise OutputError(f"cannot write {what} {path}: {_reason(exc)} writing "
                              f"{tmp.name}; it was not changed") from None
        replace_atomically(tmp, path, what)
    finally:
        if tmp.exists():
            tmp.unlink()

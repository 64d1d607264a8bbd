"""The zip-entry check every reader of an FMU archive makes before it extracts or rewrites one.

It lives here, with the back-ends that make the archives, because two layers above use it:
the master (cosim/fmu.py, before it extracts an FMU or an SSP) and the design stage
(design/fmu_writer.py, before it rewrites the controller FMU); neither may import the other
(docs/layers.md).
"""

from __future__ import annotations

import stat
import zipfile
from pathlib import Path, PurePosixPath


class UnsafeArchiveError(Exception):
    """An archive entry would land outside the extraction directory, or is a link. The
    master reports it as its FmuArchiveError (cosim/fmu.py), the design stage as FmuError."""


def check_zip_entries(path: Path, zf: zipfile.ZipFile) -> None:
    """Refuse entries that would land outside the extraction directory, or links."""
    for info in zf.infolist():
        name = info.filename
        pure = PurePosixPath(name)
        if (
            "\\" in name
            or name.startswith("/")
            or (len(name) > 1 and name[1] == ":")
            or any(part == ".." for part in pure.parts)
        ):
            raise UnsafeArchiveError(
                f"{path}: refusing to extract the FMU: entry {name!r} is an absolute path or "
                "climbs out of the archive with '..'; rebuild the FMU or obtain it from a "
                "trusted source"
            )
        mode = info.external_attr >> 16
        if stat.S_ISLNK(mode):
            raise UnsafeArchiveError(
                f"{path}: refusing to extract the FMU: entry {name!r} is a symbolic link"
            )

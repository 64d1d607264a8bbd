"""Shared by the tests/test_native_*.py modules: the native FMUs built once per module,
ELF inspection of their binaries, and a directory mixing native and pythonfmu FMUs."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import pytest

from fmu_src.exit_fix import _sections
from fmu_src.native.build import build_native_fmus, find_compiler

NAMES = ("FiveBarPlant.fmu", "FiveBarController.fmu")


@pytest.fixture(scope="module")
def native_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory holding freshly built native FiveBarPlant.fmu and FiveBarController.fmu."""
    if find_compiler() is None:
        pytest.fail("a C compiler is required to build the native FMUs (apt-get install gcc)")
    out = tmp_path_factory.mktemp("native")
    build_native_fmus(out)
    return out


def mixed_dir(root: Path, plant_from: Path, controller_from: Path) -> Path:
    """A directory with the plant FMU of one back-end and the controller of the other."""
    root.mkdir(parents=True, exist_ok=True)
    shutil.copy2(plant_from / NAMES[0], root / NAMES[0])
    shutil.copy2(controller_from / NAMES[1], root / NAMES[1])
    return root


def _section(elf: bytes, name: str) -> tuple[int, int, int, int, int]:
    for s in _sections(elf):
        if s[0] == name:
            return s
    raise KeyError(name)


def _string(elf: bytes, table_offset: int, at: int) -> str:
    end = elf.index(b"\0", table_offset + at)
    return elf[table_offset + at:end].decode()


def needed_libraries(elf: bytes) -> list[str]:
    """DT_NEEDED entries of a little-endian ELF64 shared library."""
    _, _, _, dyn_offset, dyn_size, _ = _section(elf, ".dynamic")
    strtab = _section(elf, ".dynstr")[3]
    needed = []
    for k in range(dyn_size // 16):
        tag, value = struct.unpack_from("<qQ", elf, dyn_offset + 16 * k)
        if tag == 1:  # DT_NEEDED
            needed.append(_string(elf, strtab, value))
    return needed


def required_versions(elf: bytes) -> dict[str, set[str]]:
    """Symbol versions the library needs (.gnu.version_r), by library: {"libm.so.6": {...}}."""
    _, _, _, offset, _, _ = _section(elf, ".gnu.version_r")
    strtab = _section(elf, ".dynstr")[3]
    found: dict[str, set[str]] = {}
    need = offset
    while True:
        _, count, file_name, aux, next_need = struct.unpack_from("<HHIII", elf, need)
        versions = found.setdefault(_string(elf, strtab, file_name), set())
        entry = need + aux
        for _ in range(count):
            _, _, _, name, next_aux = struct.unpack_from("<IHHII", elf, entry)
            versions.add(_string(elf, strtab, name))
            entry += next_aux
        if next_need == 0:
            return found
        need += next_need


def glibc_version(tag: str) -> tuple[int, ...]:
    """GLIBC_2.2.5 -> (2, 2, 5)."""
    return tuple(int(x) for x in tag.removeprefix("GLIBC_").split("."))

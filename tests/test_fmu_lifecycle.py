"""The FMUs survive their host's lifecycle: instantiated again after a run, and at exit.

pythonfmu 0.7.0 re-executes the slave's source at every fmi2Instantiate in the namespace of
its first import; with that import's extraction deleted (fmpy's simulate_fmu deletes it after
each run) the second simulate_fmu segfaulted until the slaves tolerated it.

pythonfmu 0.7.0's Linux binary decrements a reference count inside freed memory at exit
(fmu_src/exit_fix.py); on CI that aborted a run after its log was written ("corrupted
double-linked list"). The build patches it; these tests check the patch and, under valgrind,
that a host that loads both FMUs exits without an invalid access in their binaries, while
pythonfmu's own binary still shows the fault (so the check can fail).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import pythonfmu
from fmu_helpers import VALGRIND_ENV, invalid_accesses_in_fmu_binaries, valgrind_prefix

from fmu_src.exit_fix import (
    ENDBR64,
    RET,
    UNLOAD_SYMBOL,
    ExitFixError,
    patch_fmu,
    patch_library,
    symbol_file_offset,
)

WHEEL_BINARY = (Path(pythonfmu.__file__).parent / "resources" / "binaries" / "linux64"
                / "libpythonfmu-export.so")


def linux_binary(fmu: Path) -> tuple[str, bytes]:
    """pythonfmu's library in the FMU (behind the build's guard, fmu_src/wrapper_guard.py)."""
    with zipfile.ZipFile(fmu) as zf:
        (name,) = [n for n in zf.namelist()
                   if n.startswith("binaries/linux64/") and n.endswith(".pythonfmu.so")]
        return name, zf.read(name)


@pytest.mark.parametrize("kind", ["FiveBarPlant", "FiveBarController"])
def test_built_fmus_carry_the_patched_unload_handler(fmu_dir: Path, kind: str) -> None:
    _, built = linux_binary(fmu_dir / f"{kind}.fmu")
    original = WHEEL_BINARY.read_bytes()
    at = symbol_file_offset(built, UNLOAD_SYMBOL)
    assert built[at:at + 5] == ENDBR64 + bytes([RET])
    assert len(built) == len(original)
    assert [i for i in range(len(built)) if built[i] != original[i]] == [at + 4]


def test_patch_changes_one_byte_and_is_idempotent() -> None:
    original = WHEEL_BINARY.read_bytes()
    patched, changed = patch_library(original)
    assert changed and sum(a != b for a, b in zip(original, patched, strict=True)) == 1
    again, changed_again = patch_library(patched)
    assert again == patched and not changed_again


def test_an_unexpected_binary_is_refused_not_patched(tmp_path: Path) -> None:
    original = WHEEL_BINARY.read_bytes()
    at = symbol_file_offset(original, UNLOAD_SYMBOL)
    other = original[:at] + b"\x55\x48\x89\xe5\x90" + original[at + 5:]  # push rbp; mov ...
    with pytest.raises(ExitFixError, match="onLibraryUnload starts with 554889e590"):
        patch_library(other)
    with pytest.raises(ExitFixError, match="not a little-endian 64-bit ELF"):
        patch_library(b"MZ" + bytes(100))
    with pytest.raises(ExitFixError, match="malformed ELF file"):
        patch_library(original[:4096])  # truncated
    fmu = tmp_path / "Other.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("binaries/linux64/Other.so", other)
    before = fmu.read_bytes()
    with pytest.raises(ExitFixError, match="Other.fmu: binaries/linux64/Other.so: .*pythonfmu"):
        patch_fmu(fmu)
    assert fmu.read_bytes() == before  # nothing written


PROBE = """
import sys
from fmpy import simulate_fmu
for fmu in sys.argv[1:]:
    simulate_fmu(fmu, stop_time=0.005, output_interval=1e-3)
print("simulated", len(sys.argv) - 1)
"""


def invalid_accesses_in(fmus: list[Path], tmp_path: Path, tag: str) -> list[str]:
    """valgrind error records (invalid read/write/free) with a frame in an FMU binary."""
    log = tmp_path / f"valgrind-{tag}.txt"
    probe = tmp_path / "probe.py"
    probe.write_text(PROBE)
    proc = subprocess.run(
        [*valgrind_prefix(log), sys.executable, str(probe), *map(str, fmus)],
        capture_output=True, text=True, timeout=600, env={**os.environ, **VALGRIND_ENV})
    assert proc.returncode == 0 and f"simulated {len(fmus)}" in proc.stdout, proc.stderr[-2000:]
    return invalid_accesses_in_fmu_binaries(log.read_text())


@pytest.mark.slow
def test_a_host_exits_without_invalid_access_in_the_fmu_binaries(
        fmu_dir: Path, controller_fmu: Path, tmp_path: Path) -> None:
    fmus = [fmu_dir / "FiveBarPlant.fmu", controller_fmu]
    assert invalid_accesses_in(fmus, tmp_path, "patched") == []


@pytest.mark.slow
def test_pythonfmus_own_binary_shows_the_fault_the_build_removes(
        plant_fmu: Path, tmp_path: Path) -> None:
    name, _ = linux_binary(plant_fmu)
    unpatched = tmp_path / "Unpatched.fmu"
    with zipfile.ZipFile(plant_fmu) as src, zipfile.ZipFile(unpatched, "w") as out:
        for info in src.infolist():
            data = WHEEL_BINARY.read_bytes() if info.filename == name else src.read(info)
            out.writestr(info, data)
    found = invalid_accesses_in([unpatched], tmp_path, "unpatched")
    assert any("finalizePythonInterpreter" in r and "free'd" in r for r in found), found


SIMULATE_THRICE = """
import json, sys
from fmpy import simulate_fmu
finals = []
for run in range(3):
    result = simulate_fmu(sys.argv[1], stop_time=0.05, output_interval=1e-3,
                          start_values={"tau1": 0.01} if "Plant" in sys.argv[1] else {})
    finals.append([float(result[name][-1]) for name in result.dtype.names[1:]])
print(json.dumps(finals))
"""


@pytest.mark.parametrize("kind", ["FiveBarPlant", "FiveBarController"])
def test_simulate_fmu_runs_again_in_the_same_process(fmu_dir: Path, kind: str) -> None:
    """Each run extracts, instantiates, terminates, frees and deletes its extraction."""
    proc = subprocess.run([sys.executable, "-c", SIMULATE_THRICE, str(fmu_dir / f"{kind}.fmu")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"exit {proc.returncode}: {proc.stderr[-2000:]}"

    first, *others = json.loads(proc.stdout)
    assert all(other == first for other in others)
    assert len(first) > 1 and any(v != 0.0 for v in first)

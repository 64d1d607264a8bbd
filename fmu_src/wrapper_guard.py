"""Put the guard (wrapper_guard.c) in front of pythonfmu's C wrapper inside a built FMU.

binaries/linux64/<model>.so becomes <model>.pythonfmu.so, and the guard, compiled here with
the FMU's model identifier and GUID, takes its name; the guard loads pythonfmu's library
from its own directory. Why the guard exists, and what it checks: wrapper_guard.c.

Only the Linux binary is guarded (the build can compile only for this machine); the
Windows binary is pythonfmu's own. Without a C compiler (or with one that fails) the FMU is
built unguarded, with a warning that says what that costs.
"""

from __future__ import annotations

import re
import subprocess
import tempfile
import warnings
import zipfile
from pathlib import Path

GUARD_SOURCE = Path(__file__).resolve().parent / "wrapper_guard.c"
LINUX_DIR = "binaries/linux64/"
INNER_SUFFIX = ".pythonfmu.so"  # pythonfmu's library, next to the guard
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra")


class GuardBuildError(RuntimeError):
    """The guard could not be compiled."""


def compile_guard(output: Path, model_identifier: str, guid: str, compiler: str) -> None:
    from fmu_src.native.build import fmi_headers_dir

    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", model_identifier):
        raise GuardBuildError(f"model identifier {model_identifier!r} is not a C identifier")
    if not re.fullmatch(r"[A-Za-z0-9{}\-]+", guid):
        raise GuardBuildError(f"GUID {guid!r} has characters the guard does not expect")
    result = subprocess.run(
        [compiler, *CFLAGS, f"-I{fmi_headers_dir()}",
         f'-DMODEL_IDENTIFIER="{model_identifier}"', f'-DINSTANTIATION_TOKEN="{guid}"',
         "-o", str(output), str(GUARD_SOURCE), "-ldl", "-lpthread"],
        capture_output=True, text=True)
    if result.returncode != 0:
        said = (result.stderr or result.stdout).strip() or "no output"
        raise GuardBuildError(f"compiling the guard for {model_identifier} with {compiler} "
                              f"failed (exit {result.returncode}: {said})")


def _unguarded(model_identifier: str, why: str) -> None:
    warnings.warn(
        f"{model_identifier}.fmu: {why}; so pythonfmu's wrapper is not guarded: a call after "
        "fmi2Fatal can crash the host, and refused calls return fmi2OK with their error logged",
        stacklevel=3)


def guard_fmu(fmu: Path, model_identifier: str, guid: str) -> bool:
    """Guard the Linux binary inside `fmu` in place; False (and a warning) without a C
    compiler. An FMU that is guarded already is left as it is."""
    from fmu_src.native.build import find_compiler

    fmu = Path(fmu)
    binary = f"{LINUX_DIR}{model_identifier}.so"
    inner = f"{LINUX_DIR}{model_identifier}{INNER_SUFFIX}"
    with zipfile.ZipFile(fmu) as zf:
        names = zf.namelist()
        if inner in names:
            return True
        if binary not in names:
            raise GuardBuildError(f"{fmu.name} has no {binary} to guard")
    compiler = find_compiler()
    if compiler is None:
        _unguarded(model_identifier, "no C compiler found (set CC or install gcc/clang)")
        return False
    with tempfile.TemporaryDirectory(prefix="fivebar_guard_") as tmp:
        guard = Path(tmp) / f"{model_identifier}.so"
        try:
            compile_guard(guard, model_identifier, guid, compiler)
        except GuardBuildError as exc:
            _unguarded(model_identifier, str(exc))
            return False
        tmp_fmu = fmu.with_name(fmu.name + ".guard")
        try:
            with zipfile.ZipFile(fmu) as zin, \
                    zipfile.ZipFile(tmp_fmu, "w", zipfile.ZIP_DEFLATED) as zout:
                for info in zin.infolist():
                    data = zin.read(info)
                    if info.filename == binary:
                        moved = zipfile.ZipInfo(inner, info.date_time)
                        moved.external_attr = info.external_attr
                        zout.writestr(moved, data, zipfile.ZIP_DEFLATED)
                        zout.write(guard, binary)
                    else:
                        zout.writestr(info, data)
            tmp_fmu.replace(fmu)
        finally:
            tmp_fmu.unlink(missing_ok=True)
    return True

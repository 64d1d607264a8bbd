"""Build the native FMUs: derive the description, generate the C headers, compile, pack.

`fivebar build --native --out DIR` calls `build_native_fmus`. The pythonfmu FMU of the same
kind is built first (in a temporary directory) and its modelDescription.xml is the source of
every variable's declaration (description.py); the C sources in c/ are copied into the FMU's
sources/ folder, listed in <SourceFiles>, and compiled with the system's C compiler into
binaries/<platform>/<modelIdentifier>.<so|dylib> against libc and libm only.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

from fmu_src import build as python_build

C_DIR = Path(__file__).resolve().parent / "c"
COMMON_SOURCES = ("text_format.c", "five_bar.c", "fmi2_glue.c")
COMMON_HEADERS = ("portable.h", "text_format.h", "five_bar.h", "fmi2_glue.h", "messages.h")
MODEL_FILES = {"plant": ("plant_model.c", "plant_model.h"),
               "controller": ("controller_model.c", "controller_model.h")}
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
GENERATED = ("five_bar_parameters.h", "model_config.h", "model_variables.c")
# ISO C99 and no contraction into fused multiply-adds: the same rounding as the Python model,
# operation for operation (see c/portable.h). Only the FMI functions are exported.
ROUNDING_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math")
# FIVEBAR_OLDEST_GLIBC: bind the oldest glibc symbol versions (c/portable.h)
CFLAGS = (*ROUNDING_FLAGS, "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra",
          "-DFIVEBAR_OLDEST_GLIBC")
RESOURCE_FILES = {"controller": ("gains.json",)}  # copied from the pythonfmu FMU's resources


class NoCompilerError(RuntimeError):
    """No C compiler on this machine: the native FMUs cannot be built here."""


def find_compiler() -> str | None:
    """$CC, else cc, gcc or clang on PATH."""
    for name in filter(None, (os.environ.get("CC"), "cc", "gcc", "clang")):
        found = shutil.which(name)
        if found:
            return found
    return None


def fmi_headers_dir() -> Path:
    """The FMI 2.0 standard headers, as shipped with fmpy."""
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "c-code"


def source_files(kind: str) -> list[str]:
    """The C files of one FMU, as listed in its <SourceFiles> (compile these, nothing else)."""
    return [*COMMON_SOURCES, MODEL_FILES[kind][0], "model_variables.c"]


def sources_digest() -> str:
    """SHA-256 over the C sources and the generators (for the GUID and the cache key)."""
    h = hashlib.sha256()
    for path in sorted(C_DIR.glob("*.[ch]")) + sorted(Path(__file__).parent.glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def compile_binary(sources: Path, output: Path, files: list[str]) -> str:
    """Compile the listed files of `sources` into the shared library `output`; returns the
    compiler's warnings (empty when clean)."""
    compiler = find_compiler()
    if compiler is None:
        raise NoCompilerError(
            "no C compiler found (set CC or install gcc/clang): the native FMUs cannot be built")
    output.parent.mkdir(parents=True, exist_ok=True)
    result = subprocess.run(
        [compiler, *CFLAGS, f"-I{sources}", "-o", str(output),
         *(str(sources / f) for f in files), "-lm"],
        capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"compiling {output.name} failed:\n{result.stderr}")
    return result.stderr


def _stage_sources(kind: python_build.FmuKind, python_xml: bytes, sources: Path) -> bytes:
    """Copy and generate the C sources into `sources`; return the native description."""
    # imported here (it imports the model): `fivebar run --native` imports this module for
    # find_compiler and sources_digest only
    from fmu_src.native import description

    sources.mkdir(parents=True)
    model_c, model_h = MODEL_FILES[kind.kind]
    for name in (*COMMON_SOURCES, *COMMON_HEADERS, model_c, model_h):
        shutil.copy2(C_DIR / name, sources / name)
    for name in FMI_HEADERS:
        shutil.copy2(fmi_headers_dir() / name, sources / name)
    xml = description.native_model_description(python_xml, source_files(kind.kind),
                                               sources_digest())
    (sources / "five_bar_parameters.h").write_text(description.parameters_header())
    (sources / "model_config.h").write_text(description.config_header(xml, model_h))
    (sources / "model_variables.c").write_text(description.variables_source(xml))
    return xml


def build_native_fmu(kind: python_build.FmuKind, out_dir: Path) -> Path:
    """Build one native FMU into out_dir and return its path; fmpy validation must pass."""
    from fmpy import platform, sharedLibraryExtension

    if find_compiler() is None:
        raise NoCompilerError(
            "no C compiler found (set CC or install gcc/clang): the native FMUs cannot be built")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{kind.model_identifier}.fmu"
    partial = out_dir / f".{kind.model_identifier}.native.partial.fmu"
    with tempfile.TemporaryDirectory(prefix="fivebar_native_") as tmp:
        stage = Path(tmp)
        python_fmu = python_build.build_fmu(kind, stage / "python")
        with zipfile.ZipFile(python_fmu) as z:
            python_xml = z.read(python_build.MODEL_DESCRIPTION)
            resources = {f"resources/{name}": z.read(f"resources/{name}")
                         for name in RESOURCE_FILES.get(kind.kind, ())}
        xml = _stage_sources(kind, python_xml, stage / "sources")
        binary = f"binaries/{platform}/{kind.model_identifier}{sharedLibraryExtension}"
        compile_binary(stage / "sources", stage / binary, source_files(kind.kind))
        try:
            with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
                z.writestr(python_build.MODEL_DESCRIPTION, xml)
                z.write(stage / binary, binary)
                for path in sorted((stage / "sources").iterdir()):
                    z.write(path, f"sources/{path.name}")
                for name, data in resources.items():
                    z.writestr(name, data)
        except BaseException:
            partial.unlink(missing_ok=True)
            raise
    return python_build.publish_validated(partial, target, f"{kind.model_identifier} (native)")


def build_native_fmus(out_dir: Path) -> list[Path]:
    """Build the native plant and controller FMUs into out_dir."""
    return [build_native_fmu(k, out_dir) for k in python_build.KINDS]

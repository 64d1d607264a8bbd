"""Build the native FMUs: derive the description, generate the C headers, compile, pack.

`fivebar build --native --out DIR` calls `build_native_fmus`. The pythonfmu FMU of the same
kind is built first (in a temporary directory) and its modelDescription.xml is the source of
every variable's declaration (description.py); the C sources in c/ are copied into the FMU's
sources/ folder, listed in <SourceFiles>, and compiled with the system's C compiler into
binaries/<platform>/<modelIdentifier>.<so|dylib> against libc and libm only.

The plant's model is the generic derivation of fmu_src/robots/fivebar.xml (the generated C
of fmu_src/robot/codegen.py and c/robot_plant.c, as `fivebar build --robot fivebar.xml`)
behind today's variables, through the contract layer c/contract_plant.c and its tables
(plant_contract.py); the controller and the trajectory run c/five_bar.c.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

from fmu_src import build as python_build

C_DIR = Path(__file__).resolve().parent / "c"
COMMON_SOURCES = ("text_format.c", "five_bar.c", "fmi2_glue.c", "step_check.c")
COMMON_HEADERS = ("portable.h", "text_format.h", "five_bar.h", "fmi2_glue.h", "messages.h",
                  "step_check.h")
MODEL_FILES = {"plant": ("contract_plant.c", "contract_plant.h"),
               "controller": ("controller_model.c", "controller_model.h"),
               "trajectory": ("trajectory_model.c", "trajectory_model.h")}
# the plant: the glue's helpers (text_format.c, fmi2_glue.c, step_check.c) and the generic
# robot plant with its generated model (robot_model.c), not five_bar.c
PLANT_SOURCES = ("text_format.c", "fmi2_glue.c", "step_check.c", "robot_plant.c",
                 "robot_model.c")
PLANT_HEADERS = ("portable.h", "text_format.h", "fmi2_glue.h", "messages.h", "step_check.h",
                 "robot_plant.h")
# the reference parameters' reading, shared by the controller and the trajectory FMU; the
# controller's gains.json numbers (json_numbers.c, also any robot's controller's)
EXTRA_SOURCES = {"controller": ("reference_config.c", "json_numbers.c", "five_bar_control.c"),
                 "trajectory": ("reference_config.c",)}
EXTRA_HEADERS = {"controller": ("reference_config.h", "json_numbers.h", "five_bar_control.h"),
                 "trajectory": ("reference_config.h",)}
# C generated at build time from fmu_src/robots/fivebar.xml (fmu_src/native/five_bar_torque.py):
# the controller's reduced dynamics, M~ and V~ + G~ + F~ q_a' of the file's derivation
GENERATED_SOURCES = {"controller": ("five_bar_torque_model.c",)}
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
GENERATED = ("five_bar_parameters.h", "model_config.h", "model_variables.c")
# ISO C99 and no contraction into fused multiply-adds: the same rounding as the Python model,
# operation for operation (see c/portable.h). Only the FMI functions are exported.
ROUNDING_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math")
# FIVEBAR_OLDEST_GLIBC: bind the oldest glibc symbol versions (c/portable.h)
CFLAGS = (*ROUNDING_FLAGS, "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra",
          "-DFIVEBAR_OLDEST_GLIBC")
# copied from the pythonfmu FMU's resources when there (reference.csv: built with --reference)
RESOURCE_FILES = {"controller": ("gains.json", "reference.csv"), "trajectory": ("reference.csv",)}


class NoCompilerError(RuntimeError):
    """No working C compiler here (none found, $CC naming none, or the compiler failed
    without a word): the native FMUs cannot be built. Callers report it in one line, exit
    code 2, as a problem of the machine's set-up."""


NO_COMPILER = ("no C compiler found: install gcc or clang (or set CC to a C compiler); the "
               "native FMUs cannot be built without one")


def compiler_command() -> list[str]:
    """The compiler's command: $CC when set (split as a shell would: `CC="ccache gcc"`),
    which must then exist (it is never silently replaced by another compiler), else cc, gcc
    or clang on PATH. Raises NoCompilerError naming what is missing."""
    cc = os.environ.get("CC", "").strip()
    if cc:
        try:
            words = shlex.split(cc)
        except ValueError as exc:
            raise NoCompilerError(f"CC={cc!r} cannot be read as a command ({exc}); set CC "
                                  "to a C compiler, e.g. CC=gcc, or unset it") from None
        found = shutil.which(words[0])
        if found is None:
            why = "not found on PATH" if os.sep not in words[0] else "not an executable file"
            raise NoCompilerError(f"CC={cc!r}: {words[0]} is {why}; set CC to a C compiler, "
                                  "e.g. CC=gcc, or unset it to use cc, gcc or clang from PATH")
        return [found, *words[1:]]
    for name in ("cc", "gcc", "clang"):
        found = shutil.which(name)
        if found:
            return [found]
    raise NoCompilerError(NO_COMPILER)


def find_compiler() -> str | None:
    """The compiler's executable (see compiler_command), or None when there is none."""
    try:
        return compiler_command()[0]
    except NoCompilerError:
        return None


def fmi_headers_dir() -> Path:
    """The FMI 2.0 standard headers, as shipped with fmpy."""
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "c-code"


def source_files(kind: str) -> list[str]:
    """The C files of one FMU, as listed in its <SourceFiles> (compile these, nothing else)."""
    common = PLANT_SOURCES if kind == "plant" else COMMON_SOURCES
    return [*common, *EXTRA_SOURCES.get(kind, ()), *GENERATED_SOURCES.get(kind, ()),
            MODEL_FILES[kind][0], "model_variables.c"]


def derivation_files() -> list[Path]:
    """What the generated plant model and controller dynamics are made from: the robot file,
    the derivation and its generator (fmu_src/robot), and the table of today's parameter
    names."""
    robot = Path(__file__).resolve().parent.parent / "robot"
    from_model = robot.parent / "model" / "file_parameters.py"
    return [robot.parent / "robots" / "fivebar.xml", from_model, *sorted(robot.glob("*.py"))]


def sources_digest() -> str:
    """SHA-256 over the C sources and the generators, the robot file and derivation the
    plant's model and the controller's dynamics come from included (for the GUID and the
    cache key)."""
    h = hashlib.sha256()
    for path in (sorted(C_DIR.glob("*.[ch]")) + sorted(Path(__file__).parent.glob("*.py"))
                 + derivation_files()):
        h.update(path.name.encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def compile_binary(sources: Path, output: Path, files: list[str]) -> str:
    """Compile the listed files of `sources` into the shared library `output`; returns the
    compiler's warnings (empty when clean)."""
    compiler = compiler_command()
    output.parent.mkdir(parents=True, exist_ok=True)
    result = subprocess.run(
        [*compiler, *CFLAGS, f"-I{sources}", "-o", str(output),
         *(str(sources / f) for f in files), "-lm"],
        capture_output=True, text=True)
    said = (result.stderr + result.stdout).strip()
    if result.returncode != 0 or not output.is_file():
        where = "CC" if os.environ.get("CC", "").strip() else "the compiler on PATH"
        # a compiler that fails without a word (CC=false) is not a C compiler: the set-up
        # is at fault, not the sources; one that explains itself is quoted in full
        raise NoCompilerError(
            f"compiling {output.name} with {' '.join(compiler)} failed (exit code "
            f"{result.returncode}){': ' + said if said else ' and printed nothing'}; check "
            f"that {where} is a working C compiler (e.g. CC=gcc)")
    return result.stderr


def _stage_sources(kind: python_build.FmuKind, python_xml: bytes, sources: Path) -> bytes:
    """Copy and generate the C sources into `sources`; return the native description."""
    # imported here (it imports the model): `fivebar run --native` imports this module for
    # find_compiler and sources_digest only
    from fmu_src.native import description

    sources.mkdir(parents=True)
    model_c, model_h = MODEL_FILES[kind.kind]
    if kind.kind == "plant":
        _stage_plant(python_xml, sources)
        copied: tuple[str, ...] = (model_c, model_h)
    else:
        copied = (*COMMON_SOURCES, *COMMON_HEADERS, *EXTRA_SOURCES.get(kind.kind, ()),
                  *EXTRA_HEADERS.get(kind.kind, ()), model_c, model_h)
    for name in copied:
        shutil.copy2(C_DIR / name, sources / name)
    for name in FMI_HEADERS:
        shutil.copy2(fmi_headers_dir() / name, sources / name)
    _generate_sources(kind.kind, sources)
    xml = description.native_model_description(python_xml, source_files(kind.kind),
                                               sources_digest())
    if kind.kind != "plant":
        (sources / "five_bar_parameters.h").write_text(description.parameters_header())
    (sources / "model_config.h").write_text(description.config_header(xml, model_h))
    (sources / "model_variables.c").write_text(description.variables_source(xml))
    return xml


def _generate_sources(kind: str, sources: Path) -> None:
    """Write the kind's GENERATED_SOURCES (and their headers) into `sources`."""
    if kind == "controller":
        from fmu_src.native.five_bar_torque import write_torque_model

        written = write_torque_model(sources)
        assert tuple(written) == GENERATED_SOURCES[kind], written


def _stage_plant(python_xml: bytes, sources: Path) -> None:
    """The plant's generic sources: robot_plant.c and the glue, the generated model of
    fivebar.xml (robot_model.c, robot_config.h) and the contract's tables
    (contract_config.h, from today's value references in the pythonfmu description)."""
    from fmu_src.native import description, plant_contract, robot_build
    from fmu_src.robot import codegen, interface

    model = plant_contract.model()
    row = robot_build.KINDS["plant"]
    for name in (*PLANT_SOURCES, *PLANT_HEADERS):
        if name != "robot_model.c":
            shutil.copy2(C_DIR / name, sources / name)
    functions = row.functions(model)
    codegen.generate_functions(functions, sources, "robot_model", inputs_given=True)
    (sources / "robot_config.h").write_text(robot_build.plant_config(
        model, interface.plant_variables(model), codegen.work_sizes(functions),
        options=plant_contract.robot_options()))
    vr = {v.name: v.value_reference for v in description.variables(python_xml)}
    (sources / "contract_config.h").write_text(plant_contract.contract_header(model, vr))


def build_native_fmu(kind: python_build.FmuKind, out_dir: Path,
                     reference: Path | None = None) -> Path:
    """Build one native FMU into out_dir and return its path; fmpy validation must pass."""
    from fmpy import platform, sharedLibraryExtension

    compiler_command()  # raises NoCompilerError before anything is built
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{kind.model_identifier}.fmu"
    partial = out_dir / f".{kind.model_identifier}.native.partial.fmu"
    with tempfile.TemporaryDirectory(prefix="fivebar_native_") as tmp:
        stage = Path(tmp)
        # only its model description and resources are kept: no guard to compile
        python_fmu = python_build.build_fmu(kind, stage / "python", reference=reference,
                                            guard=False)
        with zipfile.ZipFile(python_fmu) as z:
            python_xml = z.read(python_build.MODEL_DESCRIPTION)
            present = set(z.namelist())
            resources = {f"resources/{name}": z.read(f"resources/{name}")
                         for name in RESOURCE_FILES.get(kind.kind, ())
                         if f"resources/{name}" in present}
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


def build_native_fmus(out_dir: Path, reference: Path | None = None) -> list[Path]:
    """Build the native plant, controller and trajectory FMUs into out_dir."""
    if reference is not None:
        python_build.reference_csv(reference)  # a bad file is refused before anything is built
    return [build_native_fmu(k, out_dir, reference) for k in python_build.KINDS]

"""Build the generic robot FMUs: `<Model>Plant.fmu` and `<Model>Controller.fmu` from a robot file.

`fivebar build --robot R.xml --out DIR [--native]` calls `build_robot_fmus`. Each (kind,
back-end) pair is one entry of `BACKENDS`, so that the parts written separately plug in:

- pythonfmu plant: fmu_src/robot_fmus/plant_slave.py (class RobotPlant), here;
- pythonfmu controller: fmu_src/robot_fmus/controller_slave.py (class RobotController);
- native plant and controller: fmu_src.native.robot_build.build_robot_native(model_path,
  kind, out_dir) -> Path.

A part that is not present is refused with RobotBuildError naming it, before anything is
written. A pythonfmu FMU is built as today's five-bar FMUs (fmu_src/build.py): the sources
(fmu_src/robot, fmu_src/robot_fmus, fmi_glue.py) bundled as the package
`fivebar_bundle_<hash>` and the slave as `fivebar_robot_<kind>_<hash>`, the hash taken over
those sources, the slave and the robot file (FMUs of different robots or sources never share
a module inside one process); the robot file goes into resources/robot.xml, and a controller's
default gains (the interface's baseline starts) into resources/gains.json, as the five-bar's
(fmu_src/build.py; `fivebar design --robot ... --controller` rewrites both). Then pythonfmu's
exit fix, the finished model description, the wrapper guard and fmpy's validation before the
FMU is published (publish_validated: never a half-written or invalid file at the target).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

from fmu_src.build import (
    MODEL_DESCRIPTION,
    _read_entry,
    _rewrite_entry,
    finish_model_description,
    publish_validated,
)
from fmu_src.robot import load_model
from fmu_src.robot.codegen_python import python_module_source
from fmu_src.robot.interface import KINDS, check_runnable, model_identifier, variables
from fmu_src.robot.model import RobotModel

SOURCE_DIR = Path(__file__).resolve().parent
# kind -> (slave file under fmu_src, its class, who writes it)
PYTHON_SLAVES = {
    "plant": ("robot_fmus/plant_slave.py", "RobotPlant", "this builder (helper robot-plant-py)"),
    "controller": ("robot_fmus/controller_slave.py", "RobotController",
                   "helper robot-ctrl-py"),
}
NATIVE_MODULE = "fmu_src.native.robot_build"  # build_robot_native(model_path, kind, out_dir)
ROBOT_RESOURCE = "robot.xml"
GAINS_RESOURCE = "gains.json"  # the controller's default gains (both back-ends read it)
MARKER = 'MODEL_PACKAGE = "fmu_src"'


class RobotBuildError(RuntimeError):
    """A part of the robot FMU build is missing or broken (one line naming it)."""


Builder = Callable[[Path, str, Path], Path]


def default_gains_json(model: RobotModel) -> str:
    """resources/gains.json of a freshly built controller: {"Kp", "Kv", "Ki"} as n x n lists
    of the interface's start values (the baseline), design/robot_fmu_writer.py's format."""
    start = {v.name: v.start for v in variables(model, "controller")}
    n = len(model.actuated)
    return json.dumps({g: [[start[f"{g}[{i},{j}]"] for j in range(1, n + 1)]
                           for i in range(1, n + 1)] for g in ("Kp", "Kv", "Ki")})


# ---------------------------------------------------------------------- pythonfmu back-end
# the generators: build-time only (CasADi); the generated Python goes in instead
NOT_BUNDLED = ("codegen.py", "codegen_control.py", "codegen_python.py")
GENERATED = "robot/generated_kernel.py"  # in the bundle: codegen_python's module of the robot


def _bundled_sources(source_dir: Path) -> list[Path]:
    return ([p for p in sorted((source_dir / "robot").glob("*.py")) if p.name not in NOT_BUNDLED]
            + sorted((source_dir / "robot_fmus").glob("*.py")) + [source_dir / "fmi_glue.py"])


def _python_slave(kind: str, source_dir: Path = SOURCE_DIR) -> Path:
    """The slave file of `kind`, or RobotBuildError naming the missing part."""
    relative, cls, who = PYTHON_SLAVES[kind]
    path = source_dir / relative
    if not path.is_file():
        raise RobotBuildError(f"the pythonfmu robot {kind} (fmu_src/{relative}, class {cls}, "
                              f"from {who}) is not present yet; build only the other kinds")
    text = path.read_text()
    if f"class {cls}(" not in text or MARKER not in text:
        raise RobotBuildError(f"fmu_src/{relative} must define class {cls} and the line "
                              f"{MARKER!r} that the build rewrites")
    return path


def _generator_sources(source_dir: Path) -> list[Path]:
    return [source_dir / "robot" / name for name in NOT_BUNDLED]


def robot_digest(model_path: Path, kind: str, source_dir: Path = SOURCE_DIR) -> str:
    """SHA-256 (hex) over the bundled sources, the generators of the bundled generated
    Python (which changes with them), the kind's slave and the robot file."""
    h = hashlib.sha256()
    for path in (_bundled_sources(source_dir) + _generator_sources(source_dir)
                 + [_python_slave(kind, source_dir)]):
        h.update(path.relative_to(source_dir).as_posix().encode() + b"\0" + path.read_bytes())
    h.update(b"robot\0" + Path(model_path).read_bytes())
    return h.hexdigest()


def build_python_robot_fmu(model_path: Path, kind: str, out_dir: Path,
                           guard: bool = True) -> Path:
    """Build one pythonfmu robot FMU (`kind` plant or controller) into out_dir; fmpy
    validation must pass. `guard` False leaves pythonfmu's binary unguarded (for a build whose
    binary is discarded, as the native build's model description source)."""
    from pythonfmu.builder import FmuBuilder

    from fmu_src.exit_fix import patch_fmu
    from fmu_src.wrapper_guard import guard_fmu

    model_path = Path(model_path)
    model = load_model(model_path)
    identifier = model_identifier(model, kind)
    slave_src = _python_slave(kind).read_text()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = robot_digest(model_path, kind)
    package = f"fivebar_bundle_{digest[:16]}"
    saved_path, saved_modules = list(sys.path), set(sys.modules)
    partial = out_dir / f".{identifier}.partial.fmu"
    with tempfile.TemporaryDirectory(prefix="fivebar_robot_stage_") as tmp:
        stage = Path(tmp)
        pkg_dir = stage / package
        for src in _bundled_sources(SOURCE_DIR):
            dest = pkg_dir / src.relative_to(SOURCE_DIR)
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest)
        # the model's straight-line Python, from the CasADi functions the C comes from
        (pkg_dir / GENERATED).write_text(python_module_source(model))
        (pkg_dir / "__init__.py").write_text(
            f'"""Model code bundled into {identifier} (sources {digest[:16]})."""\n')
        slave = stage / f"fivebar_robot_{kind}_{digest[:16]}.py"
        slave.write_text(slave_src.replace(MARKER, f'MODEL_PACKAGE = "{package}"'))
        shutil.copy2(model_path, stage / ROBOT_RESOURCE)
        (stage / "bundle.json").write_text(json.dumps(
            {"kind": kind, "robot": model.name, "package": package,
             "slave_module": slave.stem, "source_sha256": digest}, indent=2))
        project_files = [pkg_dir, stage / ROBOT_RESOURCE, stage / "bundle.json"]
        if kind == "controller":
            (stage / GAINS_RESOURCE).write_text(default_gains_json(model))
            project_files.append(stage / GAINS_RESOURCE)
        try:
            FmuBuilder.build_FMU(slave, dest=partial, project_files=project_files)
        except BaseException:
            partial.unlink(missing_ok=True)
            raise
        finally:
            # pythonfmu imports the slave in this process: undo that, so that loading the
            # FMU here later runs the FMU's own copy from its resources
            sys.path[:] = saved_path
            for name in set(sys.modules) - saved_modules:
                if name.startswith((package, slave.stem)):
                    del sys.modules[name]
    try:
        patch_fmu(partial)  # pythonfmu 0.7.0's use-after-free at exit; see exit_fix.py
        xml = declare_table(model, kind,
                            finish_model_description(_read_entry(partial, MODEL_DESCRIPTION)))
        _rewrite_entry(partial, MODEL_DESCRIPTION, xml)
        if guard:  # pythonfmu's wrapper after fmi2Fatal, and its statuses: wrapper_guard.c
            guard_fmu(partial, identifier, ET.fromstring(xml).get("guid"))
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    return publish_validated(partial, out_dir / f"{identifier}.fmu", identifier)


def declare_table(model: RobotModel, kind: str, xml: bytes) -> bytes:
    """The model description checked against the interface table (names, value references
    0, 1, 2, ..., causality, variability, unit: the contract both back-ends share), with each
    start written exactly (repr: pythonfmu writes 16 significant digits, which does not give
    back every double, e.g. a link vector of 0.25 cos 30 degrees)."""
    root = ET.fromstring(xml)
    scalars = list(root.find("ModelVariables"))
    declared = [(sv.get("name"), sv.get("valueReference"), sv.get("causality"),
                 sv.get("variability"), sv.find("Real").get("unit")) for sv in scalars]
    table = variables(model, kind)
    expected = [(v.name, str(i), v.causality, v.variability, v.unit)
                for i, v in enumerate(table)]
    if declared != expected:
        first = next(i for i in range(max(len(declared), len(expected)))
                     if i >= len(declared) or i >= len(expected) or declared[i] != expected[i])
        raise RobotBuildError(
            f"{model_identifier(model, kind)}: variable {first} is "
            f"{declared[first] if first < len(declared) else 'missing'}, the interface "
            f"table says {expected[first] if first < len(expected) else 'none'}")
    for sv, v in zip(scalars, table, strict=True):
        real = sv.find("Real")
        given = real.get("start")
        if (given is None) != (v.start is None) or (
                given is not None and abs(float(given) - v.start) > 1e-15 * abs(v.start)):
            raise RobotBuildError(f"{model_identifier(model, kind)}: {v.name} starts at "
                                  f"{given}, the interface table says {v.start}")
        if given is not None:
            real.set("start", repr(float(v.start)))
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True) + b"\n"


# ---------------------------------------------------------------------- native back-end
def _native_builder() -> Builder:
    import importlib

    try:
        module = importlib.import_module(NATIVE_MODULE)
    except ModuleNotFoundError as exc:
        if exc.name not in (NATIVE_MODULE, NATIVE_MODULE.rpartition(".")[0]):
            raise
        raise RobotBuildError("the native robot FMUs (fmu_src/native/robot_build.py, "
                              "build_robot_native, from helper robot-plant-native) are not "
                              "present yet; build without --native") from None
    builder = getattr(module, "build_robot_native", None)
    if builder is None:
        raise RobotBuildError(f"{NATIVE_MODULE} has no build_robot_native(model_path, kind, "
                              "out_dir)")
    return builder


# ---------------------------------------------------------------------- the registry
def _python_builder(kind: str) -> Builder:
    _python_slave(kind)  # present, or refused now, before anything is built
    return build_python_robot_fmu


# (kind, native) -> a function giving the builder, or refusing with the missing part's name
BACKENDS: dict[tuple[str, bool], Callable[[], Builder]] = {
    ("plant", False): lambda: _python_builder("plant"),
    ("controller", False): lambda: _python_builder("controller"),
    ("plant", True): _native_builder,
    ("controller", True): _native_builder,
}


def build_robot_fmus(robot_xml: Path, out_dir: Path, native: bool = False,
                     kinds: tuple[str, ...] = KINDS) -> list[Path]:
    """Build `<Model>Plant.fmu` / `<Model>Controller.fmu` for the robot file into out_dir.

    A bad robot file raises its one-line RobotFileError, one the FMUs cannot run (colliding
    names, no closure, not 2 or 3 DOF) a RobotError, a missing part RobotBuildError, all
    before any FMU is written."""
    for kind in kinds:
        if kind not in KINDS:
            raise RobotBuildError(f"robot FMU kind {kind!r} must be one of {', '.join(KINDS)}")
    robot_xml = Path(robot_xml)
    model = load_model(robot_xml)  # RobotFileError: one line naming file, element, line
    check_runnable(model)  # names that collide, no closure, 2 or 3 DOF: RobotError
    builders = [(kind, BACKENDS[(kind, bool(native))]()) for kind in kinds]
    return [builder(robot_xml, kind, Path(out_dir)) for kind, builder in builders]

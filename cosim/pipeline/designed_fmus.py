"""Filling the per-user FMU cache (cosim/cache.py): the FMUs for the shipped scenario built
from this checkout, then their gains designed (DEMO_DESIGN) into the controller.

This is the step that chains the FMU back-ends, the design stage and the master's cache, so
it is above the design stage and the master (docs/layers.md); where the cache is and its
keys stay in cosim/cache.py, which the sweep workers use too.
"""

from __future__ import annotations

import contextlib
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from cosim.cache import DEMO_DESIGN, FMU_NAMES, cache_key, cache_root
from cosim.errors import CosimError, MissingToolError


def design_gains(controller: Path, record: Path) -> None:
    """Run the design stage on the controller FMU: writes the gains into it and the record
    (DEMO_DESIGN, a Lyapunov design: no vertex co-simulation, which would itself need the
    cached FMUs)."""
    import argparse

    from design.command import add_design_arguments, run_design

    parser = argparse.ArgumentParser(prog="fivebar design")
    add_design_arguments(parser)
    args = parser.parse_args([*DEMO_DESIGN, "--controller", str(controller),
                              "--out", str(record)])
    code = run_design(args)
    if code != 0:
        raise CosimError(f"designing the gains for {controller} failed (exit code {code}); "
                         "see the message above")


def _build(native: bool, out: Path) -> list[Path]:
    if not native:
        from fmu_src.build import build_fmus

        return build_fmus(out)
    from fmu_src.native.build import NoCompilerError, build_native_fmus

    try:
        return build_native_fmus(out)
    except NoCompilerError as exc:
        raise MissingToolError(str(exc)) from None


def ensure_fmus(say: Callable[[str], None] = print, native: bool = False) -> Path:
    """The cache directory holding the FMUs for this checkout, built on first use
    (native: the C FMUs of `fivebar build --native`)."""
    root = cache_root()
    kind = "native " if native else ""
    target = root / f"{'native-' if native else ''}fmus-{cache_key(native)}"
    if all((target / n).is_file() for n in FMU_NAMES):
        return target
    if native:  # no compiler: say so in one line before anything is built
        from fmu_src.native.build import NoCompilerError, compiler_command

        try:
            compiler_command()
        except NoCompilerError as exc:
            raise MissingToolError(str(exc)) from None
    root.mkdir(parents=True, exist_ok=True)
    say(f"building the {kind}FMUs for this checkout into the cache {target} (once per source "
        "version)")
    staging = Path(tempfile.mkdtemp(prefix=".building-", dir=root))
    try:
        built = _build(native, staging)
        if {p.name for p in built} != set(FMU_NAMES):
            missing = sorted(set(FMU_NAMES) - {p.name for p in built})
            raise CosimError(f"the build made no {', '.join(missing)} (is its slave in fmu_src/ "
                             "missing?): the shipped scenarios need it")
        with contextlib.redirect_stdout(sys.stderr):  # the design report is progress here
            design_gains(staging / "FiveBarController.fmu", staging / "design.json")
        say(f"designed the gains ({' '.join(DEMO_DESIGN)}) into the cached "
            "FiveBarController.fmu")
        if target.exists() and not all((target / n).is_file() for n in FMU_NAMES):
            say(f"replacing the incomplete cache entry {target}")
            shutil.rmtree(target, ignore_errors=True)
        try:
            staging.rename(target)
        except OSError:  # another run published it first
            if not all((target / n).is_file() for n in FMU_NAMES):
                raise CosimError(f"could not publish the FMU cache {target}; remove it and "
                                 "run again") from None
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return target


# ---------------------------------------------------------------------------- any robot
ROBOT_FILE, ROBOT_SCENARIO = "robot.xml", "scenario.toml"


def robot_builder() -> Callable[..., list[Path]]:
    """fmu_src/robot_build.py's build_robot_fmus, or a one-line error naming what is missing
    (the generic FMUs are built by another part of issue 17); a part of the build that is
    missing (RobotBuildError, said before anything is written) is the same one line."""
    try:
        from fmu_src.robot_build import RobotBuildError, build_robot_fmus
    except ImportError as exc:
        raise CosimError(f"the robot FMUs cannot be built from this checkout: {exc} "
                         "(fmu_src/robot_build.py, build_robot_fmus, is not here yet); "
                         "nothing was built") from None

    def build(robot: Path, out: Path, native: bool = False) -> list[Path]:
        from fmu_src.native.build import NoCompilerError

        try:
            return build_robot_fmus(robot, out, native=native)
        except RobotBuildError as exc:
            raise MissingToolError(f"{exc}; nothing was built") from None
        except NoCompilerError as exc:  # found on the PATH but failing (CC=/bin/false): the
            raise MissingToolError(str(exc)) from None  # check before the build passed it

    return build


def _robot_key(robot: Path, native: bool) -> str:
    """The five-bar's key (tools, design sources, native compiler) and every source file of
    fmu_src, which the generic FMUs are built from, and the robot file's bytes: a changed
    file or checkout never runs stale FMUs."""
    import hashlib

    from cosim.cache import PROJECT

    h = hashlib.sha256(cache_key(native).encode())
    source = PROJECT / "fmu_src"
    for path in sorted(source.rglob("*")):
        if path.suffix in (".py", ".c", ".h", ".xml") and "__pycache__" not in path.parts:
            h.update(path.relative_to(source).as_posix().encode() + b"\0" + path.read_bytes())
    h.update(b"robot\0" + robot.read_bytes())
    return h.hexdigest()[:16]


def ensure_robot_fmus(robot: Path, say: Callable[[str], None] = print,
                      native: bool = False) -> Path:
    """The cache directory holding `<Model>Plant.fmu`, `<Model>Controller.fmu`, a copy of the
    robot file and the robot's default scenario (scenario.toml, cosim/scenario.py
    `robot_scenario_text`), built on first use. The gains are the controller's defaults (the
    paper's baseline); `fivebar design --robot` designs others."""
    from cosim.scenario import robot_scenario_text
    from fmu_src.robot import load_model
    from fmu_src.robot.interface import model_identifier

    robot = Path(robot)
    model = load_model(robot)  # a bad file is refused before anything is built
    root = cache_root()
    kind = "native " if native else ""
    # the FMUs' <Model> (a C identifier), not the file's free-text name: model="../x" stays
    # a folder of the cache
    name = model_identifier(model, "plant").removesuffix("Plant")
    target = root / f"{'native-' if native else ''}robot-{name}-{_robot_key(robot, native)}"
    if (target / ROBOT_SCENARIO).is_file():  # written last: the entry is complete
        return target
    if native:
        from fmu_src.native.build import NoCompilerError, compiler_command

        try:
            compiler_command()
        except NoCompilerError as exc:
            raise MissingToolError(str(exc)) from None
    build = robot_builder()
    root.mkdir(parents=True, exist_ok=True)
    say(f"building the {kind}FMUs of {robot} into the cache {target} (once per robot file "
        "and source version)")
    staging = Path(tempfile.mkdtemp(prefix=".building-", dir=root))
    try:
        try:
            built = build(robot, staging, native=native)
        except ImportError as exc:  # NoCompilerError is the builder's MissingToolError
            raise CosimError(f"building the robot FMUs failed: {exc}") from None
        shutil.copyfile(robot, staging / ROBOT_FILE)
        plant, controller = _plant_and_controller([Path(p) for p in built], model.name)
        (staging / ROBOT_SCENARIO).write_text(robot_scenario_text(
            model.name, plant, controller, robot_file=ROBOT_FILE, source=robot))
        if target.exists():
            say(f"replacing the incomplete cache entry {target}")
            shutil.rmtree(target, ignore_errors=True)
        try:
            staging.rename(target)
        except OSError:  # another run published it first
            if not (target / ROBOT_SCENARIO).is_file():
                raise CosimError(f"could not publish the FMU cache {target}; remove it and "
                                 "run again") from None
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return target


def _plant_and_controller(built: list[Path], name: str) -> tuple[Path, Path]:
    """The build's `<Model>Plant.fmu` and `<Model>Controller.fmu` (the contract's names)."""
    found = [[p for p in built if p.name.endswith(f"{kind}.fmu")]
             for kind in ("Plant", "Controller")]
    if any(len(f) != 1 for f in found):
        raise CosimError(f"the build of robot {name} made "
                         f"{', '.join(sorted(p.name for p in built)) or 'nothing'}; expected "
                         "one <Model>Plant.fmu and one <Model>Controller.fmu")
    return found[0][0], found[1][0]

"""A scenario is plain data: named FMU instances, their parameters, connections, the time grid.

The TOML format (see cosim/scenarios/paper.toml)::

    connections = ["plant.theta11 -> controller.theta11", ...]

    [simulation]
    start_time = 0.0
    stop_time = 20.0
    step = 1e-3

    [instances.plant]
    fmu = "FiveBarPlant.fmu"          # relative to the scenario file (or to --fmu-dir)
    parameters = { theta11_start = 2.3 }

    [reference]  # optional: the reference of the controller (or trajectory) instances
    kind = "waypoints"                 # circle | waypoints | joint | external
    file = "pick_and_place.csv"        # or waypoints = [[t, x, y], ...]
    instances = ["controller"]         # default

    [scene]      # optional: draw a five-bar in Foxglove's 3D panel
    [summary]    # optional: which variables the end-of-run summary reports

Loading checks only the file itself; `system.build_system` checks it against the FMUs.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .errors import ScenarioError

NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
# a number as the command line may give it: plain decimal, optional exponent, or TOML's
# inf/nan words; no underscores (Python's float() reads "0_1" as 1.0), no hex, no spaces
DECIMAL = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^[+-]?(inf|nan)$")
INTEGER = re.compile(r"^[+-]?\d+$")
CONNECTION = re.compile(r"^\s*([^.\s]+)\.(\S+)\s*->\s*([^.\s]+)\.(\S+)\s*$")
Value = float | int | bool | str


@dataclass(frozen=True)
class Connection:
    source: str  # instance
    output: str  # variable
    target: str
    input: str

    def __str__(self) -> str:
        return f"{self.source}.{self.output} -> {self.target}.{self.input}"


@dataclass(frozen=True)
class InstanceSpec:
    name: str
    fmu: Path
    parameters: dict[str, Value] = field(default_factory=dict)


@dataclass(frozen=True)
class Scenario:
    name: str
    instances: tuple[InstanceSpec, ...]
    connections: tuple[Connection, ...]
    start_time: float = 0.0
    stop_time: float = 1.0
    step: float = 1e-3
    scene: dict[str, Any] | None = None
    summary: dict[str, Any] | None = None
    source: Path | None = None  # the file it was read from
    text: str = ""  # the file's text, attached to the log

    @property
    def steps(self) -> int:
        """N: communication points are t_k = start + k h, k = 0..N."""
        return round((self.stop_time - self.start_time) / self.step)

    def instance(self, name: str) -> InstanceSpec:
        for spec in self.instances:
            if spec.name == name:
                return spec
        raise KeyError(name)

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "source": str(self.source) if self.source else None,
            "start_time": self.start_time, "stop_time": self.stop_time, "step": self.step,
            "steps": self.steps,
            "instances": {s.name: {"fmu": str(s.fmu), "parameters": dict(s.parameters)}
                          for s in self.instances},
            "connections": [str(c) for c in self.connections],
            "scene": self.scene, "summary": self.summary,
        }


def _where(path: Path | None) -> str:
    return f"{path}: " if path else ""


def _number(value: Any, what: str, path: Path | None) -> float:
    """A number from the file (its range is checked by check_time_grid, with the overrides)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(f"{_where(path)}{what} = {value!r} must be a number")
    return float(value)


def parse_decimal(text: str, what: str) -> float:
    """A number given as text on the command line: plain decimal only (see DECIMAL)."""
    if not DECIMAL.match(text.strip()):
        raise ScenarioError(f"{what} {text!r} is not a plain decimal number; give digits with "
                            "an optional point and exponent, e.g. 1.5, -0.25 or 2e-3 (no "
                            "underscores)")
    return float(text)


def parse_connection(text: Any, path: Path | None = None) -> Connection:
    match = CONNECTION.match(text) if isinstance(text, str) else None
    if not match:
        raise ScenarioError(
            f"{_where(path)}connection {text!r} is not of the form "
            "'instance.output -> instance.input'"
        )
    return Connection(*match.groups())


def parse_scenario(data: dict[str, Any], path: Path | None = None, text: str = "",
                   fmu_dir: Path | None = None) -> Scenario:
    """Build a Scenario from parsed TOML; FMU paths are resolved against fmu_dir (default:
    the scenario file's directory, else the working directory)."""
    known = {"simulation", "instances", "connections", "scene", "summary", "reference"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ScenarioError(
            f"{_where(path)}unknown top-level key(s) {', '.join(unknown)}; expected "
            f"{', '.join(sorted(known))}"
        )
    sim = data.get("simulation", {})
    if not isinstance(sim, dict):
        raise ScenarioError(f"{_where(path)}[simulation] must be a table")
    unknown = sorted(set(sim) - {"name", "start_time", "stop_time", "step"})
    if unknown:
        raise ScenarioError(f"{_where(path)}unknown key(s) in [simulation]: {', '.join(unknown)}"
                            "; expected name, start_time, stop_time, step")
    base = Path(fmu_dir) if fmu_dir else (path.parent if path else Path.cwd())
    instances_data = data.get("instances")
    if not isinstance(instances_data, dict) or not instances_data:
        raise ScenarioError(f"{_where(path)}no [instances.NAME] table: a scenario needs at least "
                            "one FMU instance")
    instances = []
    for name, spec in instances_data.items():
        if not NAME.match(name):
            raise ScenarioError(f"{_where(path)}instance name {name!r} must be an identifier "
                                "(letters, digits, underscore)")
        if not isinstance(spec, dict) or "fmu" not in spec:
            raise ScenarioError(f"{_where(path)}[instances.{name}] needs fmu = \"PATH.fmu\"")
        unknown = sorted(set(spec) - {"fmu", "parameters"})
        if unknown:
            raise ScenarioError(f"{_where(path)}unknown key(s) in [instances.{name}]: "
                                f"{', '.join(unknown)}; expected fmu, parameters")
        params = spec.get("parameters", {})
        if not isinstance(params, dict):
            raise ScenarioError(f"{_where(path)}[instances.{name}.parameters] must be a table")
        for key, value in params.items():
            if not isinstance(value, bool | int | float | str):
                raise ScenarioError(f"{_where(path)}{name}.{key} = {value!r}: a parameter value "
                                    "must be a number, a boolean or a string")
        fmu = Path(spec["fmu"]).expanduser()
        instances.append(InstanceSpec(name, fmu if fmu.is_absolute() else base / fmu,
                                      dict(params)))
    if "reference" in data:
        instances = apply_reference(data["reference"], instances, path)
    raw = data.get("connections", [])
    if not isinstance(raw, list):
        raise ScenarioError(f"{_where(path)}connections must be a list of "
                            "'instance.output -> instance.input' strings")
    connections = tuple(parse_connection(c, path) for c in raw)
    start = _number(sim.get("start_time", 0.0), "start_time", path)
    stop = _number(sim.get("stop_time", 1.0), "stop_time", path)
    step = _number(sim.get("step", 1e-3), "step", path)
    for section in ("scene", "summary"):
        if section in data and not isinstance(data[section], dict):
            raise ScenarioError(f"{_where(path)}[{section}] must be a table")
    scene = data.get("scene")
    if scene is not None and "robot" in scene:  # the robot file drawn: relative to this file
        robot = scene["robot"]
        if not isinstance(robot, str) or not robot:
            raise ScenarioError(f"{_where(path)}[scene] robot = {robot!r} must be the robot "
                                "file's path (MJCF)")
        file = Path(robot).expanduser()
        scene = {**scene, "robot": str(file if file.is_absolute() else
                                       (path.parent if path else Path.cwd()) / file)}
    scenario = Scenario(
        name=str(sim.get("name", path.stem if path else "scenario")),
        instances=tuple(instances), connections=connections,
        start_time=start, stop_time=stop, step=step,
        scene=scene, summary=data.get("summary"), source=path, text=text,
    )
    check_time_grid(scenario, where=_where(path))
    return scenario


REFERENCE_KEYS = {"kind", "instances", "file", "waypoints", "center_x", "center_y", "radius",
                  "angular_rate", "phase"}
CIRCLE_KEYS = ("center_x", "center_y", "radius", "angular_rate", "phase")


def reference_values(table: Any, path: Path | None = None) -> dict[str, Value]:
    """The controller parameters (reference_kind, the circle's or the waypoints') that a
    [reference] table stands for; a waypoint file is read relative to the scenario file."""
    from fmu_src.model.errors import InvalidParameter
    from fmu_src.model.reference import KINDS
    from fmu_src.model.reference_parameters import path_parameters
    from fmu_src.model.trajectory import load_waypoints, waypoints_from_table

    where = f"{_where(path)}[reference]"
    if not isinstance(table, dict):
        raise ScenarioError(f"{where} must be a table")
    unknown = sorted(set(table) - REFERENCE_KEYS)
    if unknown:
        raise ScenarioError(f"{where}: unknown key(s) {', '.join(unknown)}; expected "
                            f"{', '.join(sorted(REFERENCE_KEYS))}")
    kind = table.get("kind")
    if kind not in KINDS:
        raise ScenarioError(f"{where}: kind = {kind!r} must be one of {', '.join(KINDS)}")
    given = {k for k in ("file", "waypoints", *CIRCLE_KEYS) if k in table}
    allowed = {"circle": set(CIRCLE_KEYS), "waypoints": {"file", "waypoints"},
               "joint": {"file", "waypoints"}, "external": set()}[kind]
    if given - allowed:
        raise ScenarioError(f"{where}: {', '.join(sorted(given - allowed))} do(es) not apply to "
                            f"kind = {kind!r}")
    values: dict[str, Value] = {"reference_kind": kind}
    if kind == "circle":
        for key in CIRCLE_KEYS:
            if key in table:
                values[key] = _number(table[key], f"[reference] {key}", path)
        return values
    if kind == "external":
        return values
    if ("file" in table) == ("waypoints" in table):
        raise ScenarioError(f"{where}: kind = {kind!r} needs either file = \"PATH\" or "
                            "waypoints = [[t, a, b], ...], not both")
    space = "task" if kind == "waypoints" else "joint"
    try:
        if "file" in table:
            file = Path(str(table["file"])).expanduser()
            if not file.is_absolute():
                file = (path.parent if path else Path.cwd()) / file
            waypoints = load_waypoints(file)
            if waypoints.space != space:
                raise InvalidParameter(f"{file} holds {waypoints.space}-space waypoints but "
                                       f"kind = {kind!r} needs {space}-space ones")
        else:
            waypoints = waypoints_from_table({"space": space, "waypoints": table["waypoints"]},
                                             where)
    except InvalidParameter as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    return path_parameters(waypoints)


def apply_reference(table: Any, instances: list[InstanceSpec],
                    path: Path | None = None) -> list[InstanceSpec]:
    """The instances with the [reference] table's parameters added to those it names."""
    values = reference_values(table, path)
    names = table.get("instances", ["controller"])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ScenarioError(f"{_where(path)}[reference] instances must be a list of instance "
                            "names")
    by_name = {spec.name: spec for spec in instances}
    for name in names:
        if name not in by_name:
            raise ScenarioError(f"{_where(path)}[reference] instances: no instance named "
                                f"{name!r}; the scenario has {', '.join(by_name)}")
        both = sorted(set(values) & set(by_name[name].parameters))
        if both:
            raise ScenarioError(f"{_where(path)}{name}.{both[0]} is given both by [reference] "
                                f"and in [instances.{name}.parameters]; give it once")
    return [replace(spec, parameters={**spec.parameters, **values})
            if spec.name in names else spec for spec in instances]


def check_time_grid(s: Scenario, given: dict[str, str] | None = None, where: str = "") -> None:
    """The one rule for the time grid, whether its values come from the file or from the
    command line (`given` names the option that set a value, for the message)."""
    def name(key: str) -> str:
        origin = f" (from {given[key]})" if given and key in given else ""
        return f"{where}{key} = {getattr(s, key)} s{origin}"

    for key in ("start_time", "stop_time", "step"):
        if not math.isfinite(getattr(s, key)):
            raise ScenarioError(f"{name(key)} must be a finite number")
    if not s.start_time >= 0.0:
        # MCAP log times are unsigned nanoseconds since t = 0
        raise ScenarioError(f"{name('start_time')} must not be negative")
    if not s.step > 0.0:
        raise ScenarioError(f"{name('step')} must be positive")
    if not s.stop_time > s.start_time:
        raise ScenarioError(f"{name('stop_time')} must be after start_time = "
                            f"{s.start_time} s")
    horizon = s.stop_time - s.start_time
    n = horizon / s.step
    if abs(n - round(n)) > 1e-6 * max(1.0, n):
        raise ScenarioError(
            f"{where}the horizon {horizon} s is not a whole number of steps of "
            f"{s.step} s; choose a step that divides it"
        )
    if round(n) < 1:
        raise ScenarioError(f"{name('step')} is longer than the horizon {horizon} s; choose a "
                            "step that divides it")


def load_scenario(path: Path, fmu_dir: Path | None = None) -> Scenario:
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"scenario file {path} does not exist")
    text, data = read_toml(path, "scenario file", "give a scenario TOML file")
    return parse_scenario(data, path=path, text=text, fmu_dir=fmu_dir)


# what a binary file given for a TOML file most likely is, by its first bytes
BINARY_KINDS = ((b"\x89MCAP", "an MCAP log (`fivebar info` and `fivebar plot` read it)"),
                (b"PK\x03\x04", "a zip archive (an FMU or an SSP file)"))


def read_toml(path: Path, what: str, fix: str) -> tuple[str, dict[str, Any]]:
    """(text, table) of the TOML file `path`, the `what` of the command (e.g. "scenario
    file"); a file that is not UTF-8 text (a log, an archive given by mistake) is refused
    in one line ending with `fix`."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{what} {path}: cannot read it ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        kind = next((k for magic, k in BINARY_KINDS if raw.startswith(magic)), None)
        found = (f"it is {kind}" if kind else
                 f"it is a binary file (byte {exc.start} is not UTF-8 text)")
        raise ScenarioError(f"{path} is not a {what} (TOML text): {found}; {fix}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return text, data


def parse_assignment(text: str) -> tuple[str, str, str]:
    """'instance.name=value' -> (instance, name, raw value)."""
    head, sep, value = text.partition("=")
    instance, dot, name = head.strip().partition(".")
    if not sep or not dot or not instance or not name:
        hint = ("; put the scenario file before --set, which takes every value after it"
                if text.endswith(".toml") else "")
        raise ScenarioError(f"--set {text!r} is not of the form instance.name=value "
                            f"(e.g. --set 'controller.Kp[1,1]=1.5'){hint}")
    return instance, name.strip(), value.strip()


def with_overrides(s: Scenario, assignments: list[str] | None = None,
                   stop_time: float | str | None = None,
                   step: float | str | None = None) -> Scenario:
    """Apply command-line overrides (checked by the same rules as the file); --set values
    stay strings until typed against the FMU, --stop-time and --step may be given as text."""
    instances = {spec.name: dict(spec.parameters) for spec in s.instances}
    given: dict[tuple[str, str], str] = {}
    for text in assignments or []:
        instance, name, value = parse_assignment(text)
        if instance not in instances:
            raise ScenarioError(
                f"--set {text!r}: no instance named {instance!r}; the scenario has "
                f"{', '.join(instances)}"
            )
        if (instance, name) in given:
            raise ScenarioError(
                f"--set {instance}.{name} is given twice ({given[instance, name]!r}, then "
                f"{value!r}); give each parameter once")
        given[instance, name] = value
        instances[instance][name] = RawValue(value)
    times = {"stop_time": (stop_time, "--stop-time"), "step": (step, "--step")}
    values = {key: getattr(s, key) if value is None else
              parse_decimal(value, option) if isinstance(value, str) else float(value)
              for key, (value, option) in times.items()}
    new = replace(
        s,
        instances=tuple(replace(spec, parameters=instances[spec.name]) for spec in s.instances),
        **values,
    )
    check_time_grid(new, given={k: option for k, (v, option) in times.items() if v is not None})
    return new


class RawValue(str):
    """A value given on the command line: typed later, from the FMU's declared type."""


# ------------------------------------------------------------------ any robot's default scenario
ROBOT_CIRCLE = ("center_x", "center_y", "radius", "rate", "phase")


def robot_scenario_text(model_name: str, plant: Path, controller: Path, robot_file: str,
                        source: Path | None = None, stop_time: float = 20.0,
                        step: float = 1e-3, settle_time: float = 10.0) -> str:
    """The default scenario of a robot's generic FMUs (issue 17) as scenario TOML: plant and
    controller connected by name, read from the two model descriptions (every controller
    input that the plant outputs under the same name, every plant input that the controller
    outputs), the controller's circle written out, 20 s at 1 ms, the summary of every
    `error_<joint>` (max from 10 s), every actuator and every closure residual, and the
    scene drawn from `robot_file` (relative to the scenario file)."""
    from fmpy import read_model_description

    def variables(path: Path) -> dict[str, Any]:
        return {v.name: v for v in read_model_description(str(path)).modelVariables}

    pv, cv = variables(plant), variables(controller)
    outputs = {name for name, v in pv.items() if v.causality == "output"}
    c_outputs = [name for name, v in cv.items() if v.causality == "output"]
    measured = [n for n, v in cv.items() if v.causality == "input" and n in outputs]
    driven = [n for n, v in pv.items() if v.causality == "input" and n in c_outputs]
    connections = ([f"plant.{n} -> controller.{n}" for n in measured]
                   + [f"controller.{n} -> plant.{n}" for n in driven])
    errors = [n for n in c_outputs if n.startswith("error_") and not n.startswith("error_rate_")]
    residuals = [n for n in pv if n.startswith("closure_residual[") and n in outputs]
    circle = {n: float(cv[n].start) for n in ROBOT_CIRCLE if n in cv and cv[n].start is not None}

    def q(text: str) -> str:  # a TOML basic string (JSON's escapes are TOML's)
        return json.dumps(text)

    def names(instance: str, items: list[str]) -> str:
        return "[" + ", ".join(q(f"{instance}.{n}") for n in items) + "]"

    lines = [f"# The default scenario of robot {model_name}"
             + (f" ({source})" if source else "") + ", written by `fivebar run --robot`:",
             "# its generic plant and controller FMUs connected by name (issue 17).", "",
             "connections = ["] + [f"    {q(c)}," for c in connections] + [
        "]", "", "[simulation]", f"name = {q(model_name)}", "start_time = 0.0",
        f"stop_time = {stop_time!r}", f"step = {step!r}", "",
        "[instances.plant]", f"fmu = {q(plant.name)}", "",
        "[instances.controller]", f"fmu = {q(controller.name)}", "",
        "[instances.controller.parameters]",
        "# the reference circle of the end effector (the FMU's defaults, written out)"]
    lines += [f"{n} = {v!r}" for n, v in circle.items()]
    lines += ["", "[scene]", 'plant = "plant"', 'reference = "controller"',
              f"robot = {q(robot_file)}   # drawn from this file, relative to this one",
              "rate = 25.0", "trace_seconds = 6.5", "",
              "[summary]", f"tracking_error = {names('controller', errors)}",
              f"torque = {names('controller', driven)}",
              f"residuals = {names('plant', residuals)}",
              f"settle_time = {settle_time!r}", ""]
    return "\n".join(lines)

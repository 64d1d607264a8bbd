"""`fivebar run system.ssp`: an SSP 1.0 archive as a scenario for our master.

The subset our master runs: one system of FMU components (co-simulation FMUs inside the
archive), connections between component connectors, ParameterBindings of `.ssv` parameter
sets (files in the archive or inline, on the system or on a component) and the default
experiment. Anything else is refused with a message naming it: nested systems, system-level
connectors, signal dictionaries, parameter mappings, binding prefixes, transformations on
connections, other component types, Enumeration and Binary parameter values.

The SSP is turned into the same plain data a scenario file gives (`scenario.parse_scenario`),
so every check of a scenario applies to it too, before any FMU is loaded. A value in a
parameter set for a *connected* input is a start value (SSP 1.0 has no other place for one);
our master sets every connected input from its source in initialisation mode, before any
output of that instance that depends on it is read, so it supersedes that start value.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import unquote

from lxml import etree

from .errors import FmuArchiveError, ScenarioError
from .fmu import check_zip_data, check_zip_entries
from .scenario import Scenario, Value, parse_decimal, parse_scenario
from .ssp import ANNOTATION_TYPE, FIVEBAR_NS, FMU_TYPE, NS, SSD_NAME, SSV_TYPE, schema_errors

SUPPORTED = ("one system of co-simulation FMU components with connections, .ssv parameter "
             "sets and a default experiment")


def is_ssp(path: Path) -> bool:
    return Path(path).suffix.lower() == ".ssp"


def _refuse(path: Path, what: str) -> ScenarioError:
    return ScenarioError(f"{path}: {what} is not supported by this master; it runs {SUPPORTED}")


def _parse(path: Path, xml: bytes, name: str, schema: str) -> Any:
    try:
        errors = schema_errors(xml, schema)
    except etree.XMLSyntaxError as exc:  # a cut or damaged file inside the archive
        line = f"line {exc.lineno}: " if exc.lineno else ""
        raise ScenarioError(f"{path}: {name} inside the archive is not well-formed XML "
                            f"({line}{exc.msg}); the SSP is damaged: export it again "
                            "(`fivebar export-ssp`) or copy it again") from None
    if errors:
        raise ScenarioError(f"{path}: {name} is not valid SSP 1.0 ({schema}): "
                            + "; ".join(errors[:3]))
    return etree.fromstring(xml)


def _member(zf: zipfile.ZipFile, path: Path, name: str, what: str) -> bytes:
    try:
        return zf.read(name)
    except KeyError:
        raise ScenarioError(f"{path}: {what} {name!r} is not in the archive") from None


def _resolve(base: str, source: str, path: Path, what: str) -> str:
    """A relative URI of the SSD, as a name in the archive (no scheme, no '..' out of it)."""
    source = unquote(source)  # an xs:anyURI: "My%20Model.fmu"
    if ":" in source.split("/")[0] or source.startswith("/"):
        raise _refuse(path, f"{what} {source!r} outside the archive")
    parts: list[str] = []
    for part in PurePosixPath(base, source).parts:
        if part == "..":
            if not parts:
                raise ScenarioError(f"{path}: {what} {source!r} climbs out of the archive")
            parts.pop()
        elif part != ".":
            parts.append(part)
    return "/".join(parts)


def _value(path: Path, parameter: Any) -> tuple[Value, str | None]:
    """The parameter's value, typed as the parameter set types it, and its unit if any."""
    name = parameter.get("name")
    for kind in ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary"):
        element = parameter.find(f"ssv:{kind}", NS)
        if element is None:
            continue
        text = element.get("value")
        if kind == "Real":  # xs:double spells INF, -INF, NaN
            return float(text.replace("INF", "inf")), element.get("unit")
        if kind == "Integer":
            return int(text), None
        if kind == "Boolean":
            return text.strip() in ("true", "1"), None
        if kind == "String":
            return text, None
        raise _refuse(path, f"parameter {name}: a value of type {kind}")
    raise ScenarioError(f"{path}: parameter {name} has no value")


def _parameter_sets(zf: zipfile.ZipFile, path: Path, element: Any, where: str) -> list[Any]:
    """The ssv:ParameterSet elements bound to a system or component, in binding order."""
    sets = []
    for binding in element.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        if binding.get("type", SSV_TYPE) != SSV_TYPE:
            raise _refuse(path, f"{where}: a parameter binding of type {binding.get('type')!r}")
        if binding.get("prefix"):
            raise _refuse(path, f"{where}: a parameter binding with a prefix")
        if binding.find("ssd:ParameterMapping", NS) is not None:
            raise _refuse(path, f"{where}: a parameter mapping (ssm)")
        source = binding.get("source")
        if source:
            name = _resolve("", source, path, "parameter set")
            xml = _member(zf, path, name, "parameter set")
            sets.append(_parse(path, xml, name, "SystemStructureParameterValues.xsd"))
        else:
            sets.extend(binding.findall("ssd:ParameterValues/ssv:ParameterSet", NS))
    return sets


def _annotation(system: Any) -> Any:
    for note in system.findall("ssd:Annotations/ssc:Annotation", NS):
        if note.get("type") == ANNOTATION_TYPE:
            return note.find(f"{{{FIVEBAR_NS}}}Scenario")
    return None


def _step(system: Any) -> float | None:
    """The communication step: ours, else any annotation's FixedStepMaster stepSize (the
    form OMSimulator writes)."""
    for element in system.iter("{*}FixedStepMaster"):
        if element.get("stepSize"):
            return float(element.get("stepSize"))
    return None


def read_ssp(path: Path, into: Path, stop_time: str | None = None,
             step: str | None = None) -> Scenario:
    """The SSP as a scenario; its FMUs are extracted into the directory `into`, which must
    outlive the run. stop_time/step: the command line's, which the SSP may then omit."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"SSP file {path} does not exist")
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ScenarioError(f"{path}: not an SSP archive (a zip file): {exc}") from None
    with zf:
        try:
            check_zip_entries(path, zf)
            check_zip_data(path, zf, "the SSP", "export it again (`fivebar export-ssp`)")
        except FmuArchiveError as exc:  # its wording names an FMU: say it is the SSP
            raise ScenarioError(str(exc).replace("the FMU", "the SSP")) from None
        root = _parse(path, _member(zf, path, SSD_NAME, "the system structure"), SSD_NAME,
                      "SystemStructureDescription.xsd")
        system = root.find("ssd:System", NS)
        for tag, what in (("ssd:Elements/ssd:System", "a nested system"),
                          ("ssd:Elements/ssd:SignalDictionaryReference",
                           "a signal dictionary reference"),
                          ("ssd:SignalDictionaries", "a signal dictionary"),
                          ("ssd:Connectors/ssd:Connector", "a system-level connector")):
            if system.find(tag, NS) is not None:
                raise _refuse(path, what)
        instances: dict[str, dict[str, Any]] = {}
        component_sets: list[tuple[str, Any]] = []
        declared: dict[str, list[str]] = {}  # component: its connectors
        for component in system.findall("ssd:Elements/ssd:Component", NS):
            name = component.get("name")
            if component.get("type", FMU_TYPE) != FMU_TYPE:
                raise _refuse(path, f"component {name} of type {component.get('type')!r}")
            if component.get("implementation", "any") not in ("any", "CoSimulation"):
                raise _refuse(path, f"component {name} as {component.get('implementation')}")
            source = _resolve("", component.get("source"), path, f"component {name}'s FMU")
            fmu = into / name / PurePosixPath(source).name
            fmu.parent.mkdir(parents=True, exist_ok=True)
            fmu.write_bytes(_member(zf, path, source, f"component {name}'s FMU"))
            instances[name] = {"fmu": str(fmu), "parameters": {}}
            declared[name] = [c.get("name") for c in
                              component.findall("ssd:Connectors/ssd:Connector", NS)]
            component_sets += [(name, s) for s in _parameter_sets(zf, path, component,
                                                                   f"component {name}")]
        system_sets = _parameter_sets(zf, path, system, "the system")
        connections = []
        connected = set()
        for c in system.findall("ssd:Connections/ssd:Connection", NS):
            text = (f"{c.get('startElement')}.{c.get('startConnector')} -> "
                    f"{c.get('endElement')}.{c.get('endConnector')}")
            if c.get("startElement") is None or c.get("endElement") is None:
                raise _refuse(path, f"connection {text}: a connection to a system connector")
            if len(c):  # a transformation (the only child elements besides geometry)
                kinds = {etree.QName(e).localname for e in c} - {"ConnectionGeometry",
                                                                  "Annotations"}
                if kinds:
                    raise _refuse(path, f"connection {text}: a {', '.join(sorted(kinds))}")
            for end in ("start", "end"):
                _check_connector(path, text, declared, c.get(f"{end}Element"),
                                 c.get(f"{end}Connector"))
            connections.append(text)
            connected.add((c.get("endElement"), c.get("endConnector")))

    # component bindings first, then the system's: a higher level takes precedence, and a
    # later binding at one level over an earlier one (SSP 1.0, ParameterBinding)
    for component, pset in component_sets:
        _apply(path, instances, pset, component, connected)
    for pset in system_sets:
        _apply(path, instances, pset, None, connected)

    experiment = root.find("ssd:DefaultExperiment", NS)
    note = _annotation(system)
    sim: dict[str, Any] = {"name": root.get("name") or path.stem}
    for key, attribute in (("start_time", "startTime"), ("stop_time", "stopTime")):
        if experiment is not None and experiment.get(attribute) is not None:
            sim[key] = float(experiment.get(attribute))
    if _step(system) is not None:
        sim["step"] = _step(system)
    for key, option, given in (("stop_time", "--stop-time", stop_time),
                               ("step", "--step", step)):
        if given is not None:  # checked with the file's other values (with_overrides again)
            sim[key] = parse_decimal(given, option)
        elif key not in sim:
            what = "stop time (DefaultExperiment stopTime)" if key == "stop_time" else (
                "communication step (SSP 1.0 has none; this master reads a FixedStepMaster "
                "stepSize annotation)")
            raise ScenarioError(f"{path} gives no {what}; give {option}")
    data: dict[str, Any] = {"simulation": sim, "instances": instances,
                            "connections": connections}
    if note is not None:
        for section in ("scene", "summary"):
            element = note.find(f"{{{FIVEBAR_NS}}}{section.capitalize()}")
            if element is not None:
                data[section] = json.loads(element.text)
    scene = data.get("scene")
    if isinstance(scene, dict) and "robot" in scene:
        scene["robot"] = _scene_robot(path, scene["robot"], into)
    return parse_scenario(data, path=path)


def _scene_robot(path: Path, robot: Any, into: Path) -> Any:
    """The [scene] robot file: a name in the archive (ssp_export.SCENE_ROBOT) is extracted
    into `into`, beside the FMUs; an absolute path (an archive of an older export) is left as
    it is, for parse_scenario's checks."""
    if not isinstance(robot, str) or not robot or Path(robot).is_absolute():
        return robot
    name = _resolve("", robot, path, "the scene's robot file")
    file = into / ".scene" / PurePosixPath(name).name
    file.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path) as zf:
        file.write_bytes(_member(zf, path, name, "the scene's robot file"))
    return str(file)


def _check_connector(path: Path, text: str, declared: dict[str, list[str]], element: str,
                     connector: str | None) -> None:
    """A connection joins connectors its components declare (SSP 1.0: a connection's
    endpoints are connectors of the elements; the FMU's variable is checked later)."""
    if element not in declared:
        raise ScenarioError(f"{path}: connection {text}: {element!r} is not a component of "
                            f"the system (components: {', '.join(declared)})")
    if connector not in declared[element]:
        known = ", ".join(declared[element]) or "none"
        raise ScenarioError(f"{path}: connection {text}: component {element} declares no "
                            f"connector {connector!r} (its connectors: {known}); declare it "
                            "in the component's Connectors or fix the connection")


def _apply(path: Path, instances: dict[str, dict[str, Any]], pset: Any,
           component: str | None, connected: set[tuple[str, str]]) -> None:
    for parameter in pset.findall("ssv:Parameters/ssv:Parameter", NS):
        full = parameter.get("name")
        if component is None:
            instance, dot, name = full.partition(".")
            if not dot or instance not in instances:
                raise ScenarioError(
                    f"{path}: parameter {full!r} of the system's parameter set names no "
                    f"component (expected COMPONENT.VARIABLE, components: "
                    f"{', '.join(instances)})")
        else:
            instance, name = component, full
        value, unit = _value(path, parameter)
        if unit:
            _check_unit(path, instances[instance]["fmu"], instance, name, unit)
        if (instance, name) in connected:
            continue  # a start value, superseded at t_0 by the connection (module docstring)
        instances[instance]["parameters"][name] = value


def _check_unit(path: Path, fmu: str, instance: str, name: str, unit: str) -> None:
    """A unit on a value is taken when it is the variable's own (this master converts no
    units); the variable's existence is checked later, with the scenario's checks."""
    from .fmu import FmuArchive

    var = FmuArchive.open(Path(fmu)).variables.get(name)
    if var is None:
        return
    own = var.unit or (var.declaredType.unit if var.declaredType else None)
    if unit != own:
        raise _refuse(path, f"parameter {instance}.{name} in {unit!r} (the FMU's unit is "
                            f"{own!r}): unit conversion")

"""`fivebar export-ssp`: a scenario as an SSP 1.0 archive that other masters run as it is.

The archive holds

- `SystemStructure.ssd`: one system, one component per instance (source `resources/X.fmu`),
  a connector for every input and output of each FMU and a ParameterBinding of
  `resources/<instance>.ssv`, the scenario's connections, the default experiment (start,
  stop) and, in an annotation, the communication step (SSP 1.0's DefaultExperiment has no
  step) and the scenario's [scene] and [summary] tables, for `fivebar run system.ssp`;
- `resources/*.fmu`: the FMUs, byte for byte;
- `resources/robot.xml`: a robot scenario's drawn robot file ([scene] robot), byte for byte,
  its [scene] entry rewritten to that name in the archive: the archive is self-contained, a
  copy runs where the file it was exported from is gone (ssp_import extracts it);
- `resources/<instance>.ssv`: every parameter the scenario sets on that instance, typed
  (ssv:Real, ssv:Integer, ssv:Boolean, ssv:String), then the start value of each of its
  connected inputs, as our master hands it over at t_0 after initialising the system. Every
  set is named after the scenario (ecos applies the sets of the name passed to its init).

Bindings sit on the components, not the system: ecos (libcosim's SSP reading) applies only
component-level bindings; FMPy's simulate_ssp applies none (docs/ssp.md).

SSP 1.0 has no start value on a connector (ssc:Real carries a unit only); an input's start
value is set through a parameter binding, which SSP 1.0 applies "before entering
initialization mode" to any variable with initial = exact or approx, inputs included. A master
that starts its connections from those values hands the controller the plant's consistent
initial angles, not 0.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any

from lxml import etree

from .errors import ScenarioError
from .execution import Execution
from .run_setup import print_fmu_log
from .scenario import Scenario, Value
from .ssp import ANNOTATION_TYPE, FIVEBAR_NS, FMU_TYPE, NS, SSD_NAME, SSP_TYPES, SSV_TYPE
from .system import SystemPlan, build_system, open_archives, unused_inputs

SSD, SSC, SSV = (f"{{{NS[prefix]}}}" for prefix in ("ssd", "ssc", "ssv"))  # lxml's {ns}tag
FB = f"{{{FIVEBAR_NS}}}"


def consistent_start(scenario: Scenario, plan: SystemPlan,
                     verbose: bool = False) -> dict[tuple[str, str], float]:
    """(instance, input) -> the value our master sets on each connected input at t_0: the
    source's output after the system's initialisation (the plant's consistent angles, the
    controller's first torque). The FMUs are loaded, initialised and freed; `verbose`
    prints every line they log (what a failure's message points to), else only warnings."""
    execution = Execution(scenario, plan,
                          log_printer=lambda i, s, m: print_fmu_log(i, s, m, verbose))
    try:
        execution.initialize()
        values = execution.algorithm.values
        index = execution.algorithm.index
        return {(name, inp): float(values[name][index[name][inp]])
                for name, inst in plan.instances.items() for inp in inst.connected_inputs}
    finally:
        for slave in execution.slaves.values():
            slave.close()


def _xsd_double(x: float) -> str:
    """xs:double spells the non-finite values INF, -INF, NaN; repr round-trips the rest."""
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "INF" if x > 0 else "-INF"
    return repr(x)


def _ssv_value(kind: str, value: Value) -> str:
    if kind == "Real":
        return _xsd_double(float(value))
    if kind == "Boolean":
        return "true" if value else "false"
    return str(int(value)) if kind == "Integer" else str(value)


def _ssp_kind(instance: str, variable: Any) -> str:
    kind = "Integer" if variable.type == "Enumeration" else variable.type
    if kind not in SSP_TYPES:
        raise ScenarioError(f"{instance}.{variable.name}: variables of type {variable.type} "
                            "cannot be exported to SSP")
    return kind


def parameter_set(scenario: Scenario, plan: SystemPlan, instance: str,
                  starts: dict[tuple[str, str], float]) -> bytes:
    """One instance's .ssv: its scenario parameters, then its connected inputs' start values,
    named as its FMU names them (a component-level binding)."""
    root = etree.Element(SSV + "ParameterSet", nsmap={"ssv": NS["ssv"]},
                         version="1.0", name=scenario.name)
    params = etree.SubElement(root, SSV + "Parameters")
    inst = plan.instances[instance]
    values = list(inst.parameters.items()) + [(inp, value) for (name, inp), value
                                               in starts.items() if name == instance]
    for name, value in values:
        kind = _ssp_kind(instance, inst.variable(name))
        p = etree.SubElement(params, SSV + "Parameter", name=name)
        etree.SubElement(p, SSV + kind, value=_ssv_value(kind, value))
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def ssv_name(instance: str) -> str:
    return f"resources/{instance}.ssv"


def resource_names(scenario: Scenario) -> dict[str, str]:
    """instance -> its FMU's path in the archive; instances of one file share it."""
    by_file: dict[Path, str] = {}
    names: dict[str, str] = {}
    for spec in scenario.instances:
        path = spec.fmu.resolve()
        if path not in by_file:
            taken = set(by_file.values())
            name = f"resources/{spec.fmu.name}"
            if name in taken:  # another file of the same name
                name = f"resources/{spec.name}_{spec.fmu.name}"
            by_file[path] = name
        names[spec.name] = by_file[path]
    return names


SCENE_ROBOT = "resources/robot.xml"  # the [scene] robot file inside the archive


def scene_robot(scenario: Scenario) -> bytes | None:
    """The bytes of the scenario's [scene] robot file (None without one), read now, before
    anything is written: a file gone since the scenario was loaded is one clear line."""
    robot = (scenario.scene or {}).get("robot")
    if robot is None:
        return None
    try:
        return Path(robot).read_bytes()
    except OSError as exc:
        raise ScenarioError(f"[scene] robot = {robot}: cannot read the robot file to put into "
                            f"the SSP ({exc.strerror}); give the path of its MJCF file") from None


def system_description(scenario: Scenario, plan: SystemPlan,
                       resources: dict[str, str]) -> bytes:
    root = etree.Element(SSD + "SystemStructureDescription",
                         nsmap={"ssd": NS["ssd"], "ssc": NS["ssc"]},
                         version="1.0", name=scenario.name, generationTool="fivebar-cosim")
    system = etree.SubElement(root, SSD + "System", name=scenario.name)
    elements = etree.SubElement(system, SSD + "Elements")
    for name, inst in plan.instances.items():
        component = etree.SubElement(elements, SSD + "Component", name=name, type=FMU_TYPE,
                                     source=resources[name], implementation="CoSimulation")
        connectors = etree.SubElement(component, SSD + "Connectors")
        unused = unused_inputs(inst)  # e.g. the external reference's, kind != 'external'
        for var in inst.archive.model_description.modelVariables:
            if var.causality in ("input", "output") and var.name not in unused:
                c = etree.SubElement(connectors, SSD + "Connector", name=var.name,
                                     kind=var.causality)
                etree.SubElement(c, SSC + _ssp_kind(name, var))
        bindings = etree.SubElement(component, SSD + "ParameterBindings")
        etree.SubElement(bindings, SSD + "ParameterBinding", type=SSV_TYPE,
                         source=ssv_name(name))
    connections = etree.SubElement(system, SSD + "Connections")
    for c in scenario.connections:
        etree.SubElement(connections, SSD + "Connection", startElement=c.source,
                         startConnector=c.output, endElement=c.target, endConnector=c.input)
    notes = etree.SubElement(system, SSD + "Annotations")
    note = etree.SubElement(notes, SSC + "Annotation", type=ANNOTATION_TYPE)
    fb = etree.SubElement(note, FB + "Scenario", nsmap={"fivebar": FIVEBAR_NS})
    etree.SubElement(fb, FB + "FixedStepMaster", stepSize=_xsd_double(scenario.step))
    for section in ("scene", "summary"):
        table = getattr(scenario, section)
        if section == "scene" and table is not None and "robot" in table:
            table = {**table, "robot": SCENE_ROBOT}  # the copy in the archive, not this path
        if table is not None:
            etree.SubElement(fb, FB + section.capitalize()).text = json.dumps(table)
    etree.SubElement(root, SSD + "DefaultExperiment", startTime=_xsd_double(scenario.start_time),
                     stopTime=_xsd_double(scenario.stop_time))
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def export_ssp(scenario: Scenario, out: Path, verbose: bool = False) -> Path:
    """Write the scenario as an SSP 1.0 archive; returns its path. Everything is checked
    (and the system initialised once, for the start values) before the file is written."""
    out = Path(out)
    if out.is_dir():
        raise ScenarioError(f"--out {out} is a directory; give the archive's file name, e.g. "
                            f"--out {out / 'system.ssp'}")
    robot = scene_robot(scenario)
    plan = build_system(scenario, open_archives(scenario), observe_all=False)
    starts = consistent_start(scenario, plan, verbose)
    resources = resource_names(scenario)
    ssd = system_description(scenario, plan, resources)
    out.parent.mkdir(parents=True, exist_ok=True)
    # a name of this process's own: two exports to one --out never write into one file
    partial = out.with_name(f".{out.name}.{os.getpid()}.partial")
    try:
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(SSD_NAME, ssd)
            if robot is not None:
                zf.writestr(SCENE_ROBOT, robot)
            for name in plan.instances:
                zf.writestr(ssv_name(name), parameter_set(scenario, plan, name, starts))
            written = set()
            for spec in scenario.instances:
                if resources[spec.name] not in written:
                    zf.write(spec.fmu, resources[spec.name])
                    written.add(resources[spec.name])
        partial.replace(out)  # never a half-written archive under the name asked for
    finally:
        partial.unlink(missing_ok=True)
    return out

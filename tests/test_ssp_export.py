"""`fivebar export-ssp`: the archive is valid SSP 1.0 and says everything the scenario says;
`fivebar run system.ssp` reads it back and refuses what our master does not support."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest
from lxml import etree
from test_cosim_master import PAPER_GAINS

from cosim.cli import main
from cosim.errors import ScenarioError
from cosim.execution import Execution
from cosim.observers.memory import MemoryRecorder
from cosim.scenario import load_scenario, with_overrides
from cosim.ssp import NS, SSD_NAME, schema_errors
from cosim.ssp_export import export_ssp
from cosim.ssp_import import read_ssp
from cosim.system import build_system, open_archives

SCENARIO = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
STRINGS = ["controller.assembly_mode=up", "controller.working_mode1=left",
           "controller.working_mode2=right"]
PHASE = "controller.phase=0.12345678901234568"  # 17 significant digits must survive


def paper(fmu_dir: Path, overrides: list[str] = (), stop_time: float | None = None):
    return with_overrides(load_scenario(SCENARIO, fmu_dir=fmu_dir), list(overrides), stop_time)


@pytest.fixture(scope="module")
def exported(fmu_dir: Path, controller_fmu: Path, tmp_path_factory: pytest.TempPathFactory):
    """The paper scenario with the paper's LMI gains and the string parameters set."""
    scenario = paper(fmu_dir, PAPER_GAINS + STRINGS + [PHASE])
    return scenario, export_ssp(scenario, tmp_path_factory.mktemp("ssp") / "system.ssp")


def members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as zf:
        return {name: zf.read(name) for name in zf.namelist()}


def ssv_values(xml: bytes) -> dict[str, tuple[str, str]]:
    """name -> (SSP type, value text) of a parameter set."""
    root = etree.fromstring(xml)
    out = {}
    for p in root.findall("ssv:Parameters/ssv:Parameter", NS):
        (typed,) = list(p)
        out[p.get("name")] = (etree.QName(typed).localname, typed.get("value"))
    return out


def test_archive_is_valid_ssp_1_0(exported) -> None:
    """Every XML file passes the SSP 1.0 XSDs (FMPy's copies), and FMPy's own reader, which
    validates too, reads the system, its components and connections."""
    from fmpy.ssp.ssd import read_ssd

    _, path = exported
    files = members(path)
    assert schema_errors(files[SSD_NAME], "SystemStructureDescription.xsd") == []
    ssvs = [n for n in files if n.endswith(".ssv")]
    assert sorted(ssvs) == ["resources/controller.ssv", "resources/plant.ssv"]
    for name in ssvs:
        assert schema_errors(files[name], "SystemStructureParameterValues.xsd") == [], name
    ssd = read_ssd(str(path))
    assert [c.name for c in ssd.system.elements] == ["plant", "controller"]
    assert len(ssd.system.connections) == 6


def test_archive_says_what_the_scenario_says(exported, fmu_dir: Path) -> None:
    """FMUs byte for byte, the connections, the time grid, and every parameter with its
    exact value (repr round-trips a double) and its SSP type, strings as ssv:String."""
    scenario, path = exported
    files = members(path)
    for spec in scenario.instances:
        assert files[f"resources/{spec.fmu.name}"] == spec.fmu.read_bytes()
    root = etree.fromstring(files[SSD_NAME])
    got = {f"{c.get('startElement')}.{c.get('startConnector')} -> "
           f"{c.get('endElement')}.{c.get('endConnector')}"
           for c in root.iterfind("ssd:System/ssd:Connections/ssd:Connection", NS)}
    assert got == {str(c) for c in scenario.connections}
    experiment = root.find("ssd:DefaultExperiment", NS)
    assert (float(experiment.get("startTime")), float(experiment.get("stopTime"))) == (0.0, 20.0)
    step = next(root.iter("{*}FixedStepMaster")).get("stepSize")
    assert float(step) == scenario.step
    for spec in scenario.instances:
        values = ssv_values(files[f"resources/{spec.name}.ssv"])
        for name, value in spec.parameters.items():
            kind, text = values[name]
            if name in ("assembly_mode", "working_mode1", "working_mode2"):
                assert (kind, text) == ("String", value)
            else:
                assert kind == "Real" and float(text) == float(value), name
    assert ssv_values(files["resources/controller.ssv"])["phase"] == (
        "Real", "0.12345678901234568")


def test_connected_inputs_start_at_the_consistent_initial_state(exported) -> None:
    """Each connected input's start value is what our master hands it at t_0: the plant's
    angles and rates after its initialisation, the controller's first torque (not 0)."""
    scenario, path = exported
    files = members(path)
    plan = build_system(scenario, open_archives(scenario))
    names = ["plant.theta11", "plant.theta21", "plant.omega11", "plant.omega21",
             "controller.tau1", "controller.tau2"]
    recorder = MemoryRecorder(names)
    result = Execution(with_overrides(scenario, stop_time=0.001), plan, [recorder],
                       log_printer=None).run()
    assert result.error is None
    first = {n: recorder[n][0] for n in names}
    controller = ssv_values(files["resources/controller.ssv"])
    plant = ssv_values(files["resources/plant.ssv"])
    for var in ("theta11", "theta21", "omega11", "omega21"):
        assert float(controller[var][1]) == first[f"plant.{var}"]
    for var in ("tau1", "tau2"):
        assert float(plant[var][1]) == first[f"controller.{var}"]
    assert abs(float(plant["tau2"][1])) > 1e-3  # a real torque, not a placeholder 0
    assert float(controller["theta11"][1]) == 2.3


def test_read_back_gives_the_same_scenario(exported, tmp_path: Path) -> None:
    """The importer gives back the instances' parameters (typed, strings included), the
    connections, the time grid and the [scene] and [summary] tables; the start values of
    connected inputs are not parameters (the connections set them at t_0)."""
    scenario, path = exported
    back = read_ssp(path, tmp_path)
    assert [s.name for s in back.instances] == ["plant", "controller"]
    for spec, got in zip(scenario.instances, back.instances, strict=True):
        plan = build_system(scenario, open_archives(scenario)).instances[spec.name]
        assert got.parameters == plan.parameters
        assert got.fmu.read_bytes() == spec.fmu.read_bytes()
    assert back.instance("controller").parameters["assembly_mode"] == "up"
    assert set(back.connections) == set(scenario.connections)
    assert (back.start_time, back.stop_time, back.step) == (0.0, 20.0, 1e-3)
    assert (back.scene, back.summary) == (scenario.scene, scenario.summary)
    assert back.name == "paper"


def _rewrite(path: Path, out: Path, edit, member: str = SSD_NAME) -> Path:
    """A copy of the archive with one XML member (the SSD) edited by edit(root)."""
    files = members(path)
    root = etree.fromstring(files[member])
    edit(root)
    files[member] = etree.tostring(root)
    with zipfile.ZipFile(out, "w") as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    return out


def _sub(parent, tag: str, **attributes):
    prefix, _, name = tag.partition(":")
    return etree.SubElement(parent, f"{{{NS[prefix]}}}{name}", **attributes)


def _system(root):
    return root.find("ssd:System", NS)


def _nested(root):
    _sub(_system(root).find("ssd:Elements", NS), "ssd:System", name="inner")


def _dictionary(root):
    system = _system(root)
    d = etree.Element(f"{{{NS['ssd']}}}SignalDictionaries")
    system.find("ssd:Connections", NS).addnext(d)
    _sub(d, "ssd:SignalDictionary", name="signals", source="resources/signals.ssb")


def _transformation(root):
    connection = _system(root).find("ssd:Connections/ssd:Connection", NS)
    _sub(connection, "ssc:LinearTransformation", factor="2.0")


def _system_connector(root):
    system = _system(root)
    connectors = etree.Element(f"{{{NS['ssd']}}}Connectors")
    system.insert(0, connectors)
    _sub(connectors, "ssd:Connector", name="u", kind="input")


def _no_step(root):
    for note in root.iter(f"{{{NS['ssd']}}}Annotations"):
        note.getparent().remove(note)


def _model_exchange(root):
    _system(root).find("ssd:Elements/ssd:Component", NS).set("implementation",
                                                             "ModelExchange")


@pytest.mark.parametrize(("edit", "message"), [
    (_nested, "a nested system is not supported"),
    (_dictionary, "a signal dictionary is not supported"),
    (_transformation, "a LinearTransformation is not supported"),
    (_system_connector, "a system-level connector is not supported"),
    (_model_exchange, "component plant as ModelExchange is not supported"),
    (_no_step, "gives no communication step"),
])
def test_unsupported_ssp_is_refused_by_name(exported, tmp_path: Path, edit, message) -> None:
    _, path = exported
    ssp = _rewrite(path, tmp_path / "edited.ssp", edit)
    with pytest.raises(ScenarioError, match=message):
        read_ssp(ssp, tmp_path / "x")


def test_missing_step_can_come_from_the_command_line(exported, tmp_path: Path) -> None:
    _, path = exported
    ssp = _rewrite(path, tmp_path / "no-step.ssp", _no_step)
    assert read_ssp(ssp, tmp_path / "x", step="2e-3").step == 2e-3


def test_system_binding_overrides_a_component_binding(exported, tmp_path: Path) -> None:
    """SSP 1.0: a binding on the system takes precedence over one on a component; names in
    a system-level set are COMPONENT.VARIABLE."""
    _, path = exported

    def bind(root):
        system = _system(root)
        bindings = etree.Element(f"{{{NS['ssd']}}}ParameterBindings")
        system.insert(0, bindings)
        binding = _sub(bindings, "ssd:ParameterBinding")
        values = _sub(binding, "ssd:ParameterValues")
        pset = etree.SubElement(values, f"{{{NS['ssv']}}}ParameterSet", version="1.0",
                                name="override", nsmap={"ssv": NS["ssv"]})
        params = etree.SubElement(pset, f"{{{NS['ssv']}}}Parameters")
        p = etree.SubElement(params, f"{{{NS['ssv']}}}Parameter", name="controller.radius")
        etree.SubElement(p, f"{{{NS['ssv']}}}Real", value="0.02")

    ssp = _rewrite(path, tmp_path / "bound.ssp", bind)
    back = read_ssp(ssp, tmp_path / "x")
    assert back.instance("controller").parameters["radius"] == 0.02
    assert back.instance("plant").parameters["theta11_start"] == 2.3


def test_cli_export_and_run_an_ssp(fmu_dir: Path, controller_fmu: Path, tmp_path: Path,
                                   capsys: pytest.CaptureFixture) -> None:
    """`fivebar export-ssp SCENARIO --out F.ssp`, then `fivebar run F.ssp` (overrides apply)
    and its log; the extracted FMUs are removed after the run."""
    import tempfile

    ssp = tmp_path / "system.ssp"
    assert main(["export-ssp", str(SCENARIO), "--fmu-dir", str(fmu_dir), "--out", str(ssp),
                 "--stop-time", "0.2"]) == 0
    assert f"wrote {ssp}" in capsys.readouterr().out
    before = set(Path(tempfile.gettempdir()).glob("fivebar-ssp-*"))
    log = tmp_path / "run.mcap"
    assert main(["run", str(ssp), "--out", str(log), "--quiet",
                 "--set", "controller.radius=0.02"]) == 0
    assert log.is_file()
    assert set(Path(tempfile.gettempdir()).glob("fivebar-ssp-*")) == before
    import json

    from cosim.runlog import read_run

    resolved = json.loads(read_run(log).metadata["fivebar.run"]["scenario"])
    assert float(resolved["instances"]["controller"]["parameters"]["radius"]) == 0.02
    assert resolved["stop_time"] == 0.2 and resolved["steps"] == 200


@pytest.mark.parametrize(("argv", "message"), [
    (["export-ssp", "scenario.toml", "--native"], "--native runs the shipped paper scenario"),
    (["export-ssp", "x.ssp"], "is an SSP file already"),
    (["run", "x.ssp", "--fmu-dir", "d"], "--fmu-dir does not apply"),
    (["run", "missing.ssp"], "SSP file missing.ssp does not exist"),
])
def test_cli_refusals(argv: list[str], message: str, capsys: pytest.CaptureFixture,
                      monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_string_parameters_reach_the_fmu(exported, tmp_path: Path,
                                         capsys: pytest.CaptureFixture) -> None:
    """An ssv:String is applied, not dropped: assembly_mode = 'down' edited into the
    controller's set (the working modes put the reference in 'up') makes the controller
    refuse its set-up: the master's check of the reference before the run reads the value
    from the parameter set and refuses it (exit 2) with the same explanation."""
    _, path = exported

    def down(root):
        for p in root.iterfind("ssv:Parameters/ssv:Parameter", NS):
            if p.get("name") == "assembly_mode":
                p.find("ssv:String", NS).set("value", "down")

    ssp = _rewrite(path, tmp_path / "down.ssp", down, member="resources/controller.ssv")
    assert read_ssp(ssp, tmp_path / "x").instance("controller").parameters[
        "assembly_mode"] == "down"
    assert main(["run", str(ssp), "--no-log", "--quiet", "--stop-time", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "assembly_mode = 'down'" in err and "make them agree" in err


def test_a_set_up_the_fmus_refuse_is_not_exported(fmu_dir: Path, controller_fmu: Path,
                                                  tmp_path: Path,
                                                  capsys: pytest.CaptureFixture) -> None:
    """The export initialises the system (for the start values): a set-up the controller
    refuses stops it with the controller's explanation, and no file is written."""
    out = tmp_path / "bad.ssp"
    assert main(["export-ssp", str(SCENARIO), "--fmu-dir", str(fmu_dir), "--out", str(out),
                 "--set", "controller.assembly_mode=down"]) == 1
    assert "assembly_mode = 'down'" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []

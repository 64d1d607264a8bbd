"""Scenario files and system checks: every mistake is a clear error before any FMU is loaded."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from cosim import fmu as fmu_module
from cosim.errors import FmuArchiveError, ScenarioError
from cosim.runner import prepare
from cosim.scenario import load_scenario, parse_connection, with_overrides
from cosim.system import build_system, open_archives

GAIN_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class CosimTestGain(Fmi2Slave):
    """y = k u, with pythonfmu's default model structure (y depends on every input)."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.k = 2.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("k", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        self.register_variable(Real("y", causality=Fmi2Causality.output,
                                    getter=lambda: self.k * self.u))

    def do_step(self, current_time, step_size):
        return True
'''


@pytest.fixture(scope="module")
def gain_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny pythonfmu FMU with direct feedthrough, to build algebraic loops."""
    from pythonfmu.builder import FmuBuilder

    work = tmp_path_factory.mktemp("gain")
    script = work / "cosim_test_gain.py"
    script.write_text(GAIN_SLAVE)
    saved_path, saved_modules = list(sys.path), set(sys.modules)
    try:
        FmuBuilder.build_FMU(script, dest=work)
    finally:
        sys.path[:] = saved_path
        for name in set(sys.modules) - saved_modules:
            if name.startswith("cosim_test_gain"):
                del sys.modules[name]
    return work / "CosimTestGain.fmu"


@pytest.fixture(autouse=True)
def no_loading(monkeypatch: pytest.MonkeyPatch) -> None:
    """Nothing in this module may load an FMU: the checks run on the archives alone."""
    def refuse(self) -> None:
        raise AssertionError(f"{self.name}: an FMU was loaded although the scenario is bad")

    monkeypatch.setattr(fmu_module.Slave, "load", refuse)


def write_scenario(tmp_path: Path, fmu_dir: Path, body: str, connections: list[str]) -> Path:
    text = "connections = [\n" + "".join(f'  "{c}",\n' for c in connections) + "]\n"
    text += textwrap.dedent(body).replace("FMUDIR", str(fmu_dir))
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


PAPER = """
[simulation]
stop_time = 1.0
step = 1e-3
[instances.plant]
fmu = "FMUDIR/FiveBarPlant.fmu"
[instances.controller]
fmu = "FMUDIR/FiveBarController.fmu"
"""
GOOD = ["plant.theta11 -> controller.theta11", "plant.theta21 -> controller.theta21",
        "plant.omega11 -> controller.omega11", "plant.omega21 -> controller.omega21",
        "controller.tau1 -> plant.tau1", "controller.tau2 -> plant.tau2"]


def check(tmp_path: Path, fmu_dir: Path, connections: list[str], body: str = PAPER,
          overrides: list[str] | None = None):
    scenario = load_scenario(write_scenario(tmp_path, fmu_dir, body, connections))
    return prepare(with_overrides(scenario, overrides))


def test_good_scenario_passes_the_checks(tmp_path, fmu_dir, controller_fmu) -> None:
    """The checked plan carries the overrides typed against the FMUs, the connections, and
    the feedthrough order (plant outputs, controller, plant inputs)."""
    plan, _ = check(tmp_path, fmu_dir, GOOD, overrides=[
        "controller.Kp[1,1]=2", "plant.l11=0.11", "controller.assembly_mode=up"])
    controller, plant = plan.instances["controller"], plan.instances["plant"]
    assert controller.parameters == {"Kp[1,1]": 2.0, "assembly_mode": "up"}
    assert type(controller.parameters["Kp[1,1]"]) is float
    assert type(controller.parameters["assembly_mode"]) is str
    assert plant.parameters == {"l11": 0.11} and type(plant.parameters["l11"]) is float
    assert controller.connected_inputs == {n: ("plant", n) for n in (
        "theta11", "theta21", "omega11", "omega21")}
    assert plant.connected_inputs == {"tau1": ("controller", "tau1"),
                                      "tau2": ("controller", "tau2")}
    assert [(type(op).__name__, op.instance) for op in plan.operations] == [
        ("Get", "plant"), ("Set", "controller"), ("Get", "controller"), ("Set", "plant")]


@pytest.mark.parametrize("connections, overrides, message", [
    (GOOD[:-1] + ["controler.tau2 -> plant.tau2"], None, "no instance named 'controler'"),
    (GOOD[:-1] + ["controller.tau3 -> plant.tau2"], None, "no variable 'tau3'"),
    (GOOD[:-1] + ["controller.tau2 -> plant.theta11"], None, "plant.theta11 is an output"),
    (GOOD[:-1] + ["plant.tau1 -> plant.tau2"], None, "plant.tau1 is an input, not an output"),
    (GOOD + ["controller.tau1 -> plant.tau2"], None, "already connected"),
    (GOOD, ["plant.l11=abc"], "type mismatch, plant.l11 is a Real"),
    (GOOD, ["plant.x_E=0.1"], "plant.x_E is an output"),
    (GOOD, ["plant.tau1=0.1"], "also set as a parameter"),
    (GOOD, ["plant.l13=0.1"], "no variable 'l13'"),
    (GOOD, ["plant.l11"], "instance.name=value"),
    (GOOD, ["robot.l11=1"], "no instance named 'robot'"),
])
def test_bad_system_is_rejected(tmp_path, fmu_dir, controller_fmu, connections, overrides,
                                message) -> None:
    with pytest.raises(ScenarioError, match=message.replace("[", r"\[").replace(".", r"\.")):
        check(tmp_path, fmu_dir, connections, overrides=overrides)


def test_type_mismatch_in_the_file(tmp_path, fmu_dir, controller_fmu) -> None:
    body = PAPER + '[instances.controller.parameters]\nassembly_mode = 1.0\n"Kp[1,1]" = "x"\n'
    with pytest.raises(ScenarioError, match="assembly_mode = 1.0: type mismatch"):
        check(tmp_path, fmu_dir, GOOD, body=body)


def test_missing_fmu(tmp_path, fmu_dir) -> None:
    body = PAPER.replace("FiveBarController.fmu", "NoSuch.fmu")
    with pytest.raises(FmuArchiveError, match=r"NoSuch\.fmu does not exist; build it"):
        check(tmp_path, fmu_dir, GOOD, body=body)


@pytest.mark.parametrize("text, message", [
    ("[simulation\n", "not valid TOML"),
    ("[simulaton]\nstep = 1\n[instances.a]\nfmu='a.fmu'\n", "unknown top-level key"),
    ("[simulation]\nstop_time = 1.0\nstep = 0.3\n[instances.a]\nfmu='a.fmu'\n",
     "not a whole number of steps"),
    ("[simulation]\nstep = -1.0\n[instances.a]\nfmu='a.fmu'\n", "must be positive"),
    ("[simulation]\nstart_time = -0.5\nstop_time = 1.0\nstep = 0.5\n[instances.a]\nfmu='a.fmu'\n",
     "start_time = -0.5 s must not be negative"),
    ("[simulation]\nstop_time = 1.0\n", "no \\[instances.NAME\\]"),
    ("[instances.a]\npath = 'a.fmu'\n", "needs fmu ="),
    ("connections = ['a.y => b.u']\n[instances.a]\nfmu='a.fmu'\n", "is not of the form"),
])
def test_bad_file_is_rejected(tmp_path, text, message) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=message):
        load_scenario(path)


def test_algebraic_loop_names_the_variables(tmp_path, gain_fmu) -> None:
    body = f"""
    [instances.a]
    fmu = "{gain_fmu}"
    [instances.b]
    fmu = "{gain_fmu}"
    """
    path = write_scenario(tmp_path, gain_fmu.parent, body, ["a.y -> b.u", "b.y -> a.u"])
    scenario = load_scenario(path)
    with pytest.raises(ScenarioError, match="algebraic loop: ") as info:
        build_system(scenario, open_archives(scenario))
    text = str(info.value)
    for name in ("a.y", "b.u", "b.y", "a.u"):
        assert name in text
    # a chain without the loop is fine, and orders a before b
    path = write_scenario(tmp_path, gain_fmu.parent, body, ["a.y -> b.u"])
    scenario = load_scenario(path)
    plan = build_system(scenario, open_archives(scenario))
    assert [(type(op).__name__, op.instance) for op in plan.operations][:3] == [
        ("Get", "a"), ("Set", "b"), ("Get", "b")]


def test_connection_syntax() -> None:
    c = parse_connection("plant.theta11 -> controller.theta11")
    assert (c.source, c.output, c.target, c.input) == ("plant", "theta11", "controller",
                                                      "theta11")
    assert parse_connection("a.Kp[1,1]->b.u").output == "Kp[1,1]"


@pytest.mark.parametrize("entry", ["../evil.txt", "/etc/evil", "resources/../../evil",
                                   "C:/evil", "res\\evil"])
def test_unsafe_archive_is_refused(tmp_path, plant_fmu, entry) -> None:
    bad = tmp_path / "Bad.fmu"
    with zipfile.ZipFile(plant_fmu) as src, zipfile.ZipFile(bad, "w") as dst:
        for info in src.infolist():
            dst.writestr(info, src.read(info))
        dst.writestr(entry, b"x")
    with pytest.raises(FmuArchiveError, match="refusing to extract"):
        fmu_module.FmuArchive.open(bad)


def test_not_an_fmu(tmp_path) -> None:
    path = tmp_path / "x.fmu"
    path.write_text("hello")
    with pytest.raises(FmuArchiveError, match="not a zip archive"):
        fmu_module.FmuArchive.open(path)


def test_cli_reports_bad_scenario_without_traceback(tmp_path, fmu_dir, controller_fmu) -> None:
    path = write_scenario(tmp_path, fmu_dir, PAPER, GOOD[:-1] + ["controller.tau2 -> plant.x_E"])
    out = tmp_path / "run.mcap"
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(path), "--out",
                           str(out)], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 2
    assert "error: connection controller.tau2 -> plant.x_E" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists()

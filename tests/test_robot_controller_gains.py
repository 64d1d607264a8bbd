"""The generic robot controller runs its designed gains by default (issue 17).

`fivebar design --robot R.xml --controller FMU` writes the gains into the FMU's start values
and into resources/gains.json. An importer that sets no gain (fmpy, OMSimulator, our master:
FMI says the FMU starts from its start values) must run those gains, not the interface's
baseline: both back-ends read resources/gains.json at instantiation, fmi2Reset restores it,
and a malformed file fails the instantiation with the reason. Checked on the vertical
five-bar (gravity, friction, torque limits) for the pythonfmu and the native controller,
against fmu_src/robot/control.py's law with the designed gains.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmu_helpers
import numpy as np
import pytest
from fmu_helpers import Instance

from design.robot_design import RobotDesignOptions, design_robot
from design.robot_fmu_writer import write_robot_gains
from design.robot_reference import default_circle
from fmu_src.native.build import find_compiler
from fmu_src.robot import control as C
from fmu_src.robot import interface
from fmu_src.robot.control import Circle
from fmu_src.robot.model import load_model
from fmu_src.robot_build import build_robot_fmus

ROBOTS = Path(__file__).resolve().parent.parent / "fmu_src" / "robots"
ROBOT = ROBOTS / "fivebar_vertical.xml"
RADIUS = 0.02  # inside the hanging five-bar's workspace (the default radius leaves it)
BACKENDS = ("python", "native")


def _circle(model) -> Circle:
    c = default_circle(model)
    return Circle(c.center_x, c.center_y, RADIUS, c.rate, c.phase)


@pytest.fixture(scope="module")
def designed(tmp_path_factory) -> dict:
    """Both back-ends' controllers as built (`built`) and with the Lyapunov design written in
    (`designed`): into the pythonfmu one by design_robot, into the native one by the writer."""
    if find_compiler() is None:
        pytest.fail("a C compiler is required to build the native FMUs (apt-get install gcc)")
    out = tmp_path_factory.mktemp("robot_gains")
    built, fmus = {}, {}
    for backend in BACKENDS:
        (out / backend).mkdir()
        [fmu] = build_robot_fmus(ROBOT, out / backend / "built", native=backend == "native",
                                 kinds=("controller",))
        built[backend] = fmu
        fmus[backend] = out / backend / fmu.name
        shutil.copy2(fmu, fmus[backend])
    model = load_model(ROBOT)
    result = design_robot(ROBOT, "lyapunov", RobotDesignOptions(circle=_circle(model)),
                          controller=fmus["python"])
    write_robot_gains(fmus["native"], result.Kp, result.Kv, result.Ki, result.record())
    gains = {"Kp": result.Kp.tolist(), "Kv": result.Kv.tolist(), "Ki": result.Ki.tolist()}
    return {"model": model, "built": built, "fmus": fmus, "gains": gains}


def _names(n: int) -> list[str]:
    return [f"{g}[{i},{j}]" for g in ("Kp", "Kv", "Ki") for i in range(1, n + 1)
            for j in range(1, n + 1)]


def _flat(gains: dict) -> list[float]:
    return [x for g in ("Kp", "Kv", "Ki") for row in gains[g] for x in row]


def _measurement(model) -> tuple[list[float], list[float]]:
    """Off the reference, moving: every gain matters in the torque."""
    q_a = [model.qpos0[k] + d for k, d in zip(model.actuated, (0.02, -0.015), strict=True)]
    return q_a, [0.3, -0.2]


def _law(model, gains: dict) -> list[float]:
    """control.py's controls at t = 0 for _measurement, as the FMU composes them: the start
    posture and its labels from the interface's start values, the circle of radius RADIUS."""
    start = {v.name: v.start for v in interface.controller_variables(model)}
    circle = Circle(start["center_x"], start["center_y"], RADIUS, start["rate"], start["phase"])
    guess = [start[f"{model.joints[k].name}_start"] for k in model.passive]
    q_start = C.start_posture(model, guess)
    ref = C.reference_at(model, circle, 0.0, C.reference_start(model, q_start))
    _, label = C.assembly_label(model, [model.qpos0[k] for k in model.actuated], guess)
    ra, rr, racc = ref.actuated(model)
    lo, hi = C.ctrl_limits(model)
    law = C.control_law(model, gains["Kp"], gains["Kv"], gains["Ki"], *_measurement(model),
                        [q_start[k] for k in model.passive], label, ra, rr, racc,
                        [0.0] * len(model.actuated), lo, hi)
    return list(law.ctrl)


def _gains_and_controls(inst: Instance, model) -> tuple[list[float], list[float]]:
    """Initialise with no gain set (only the circle's radius), then read the gains back and
    the controls at _measurement."""
    inst.initialise(radius=RADIUS)
    gains = inst.get(*_names(len(model.actuated)))
    q_a, qd_a = _measurement(model)
    act = [model.joints[k].name for k in model.actuated]
    inst.set(**dict(zip(act + [f"{j}_rate" for j in act], q_a + qd_a, strict=True)))
    return gains, inst.get(*interface.actuator_names(model))


@pytest.mark.parametrize("backend", BACKENDS)
def test_designed_gains_are_the_defaults_and_reset_restores_them(designed, backend):
    model, gains = designed["model"], designed["gains"]
    expected = _law(model, gains)
    baseline = _law(model, {g: np.diag([s] * 2).tolist() for g, s in
                            (("Kp", 1.5), ("Kv", 2.5), ("Ki", 0.0))})
    assert max(abs(a - b) for a, b in zip(expected, baseline, strict=True)) > 1e-3
    inst = Instance(designed["fmus"][backend], "designed")
    read, controls = _gains_and_controls(inst, model)
    assert read == _flat(gains)  # exactly: the doubles of the design
    assert controls == pytest.approx(expected, abs=1e-12)
    # another gain set by the master, then fmi2Reset: the designed defaults again
    inst.fmu.setReal([inst.vr["Kp[1,1]"], inst.vr["Kv[2,1]"]], [7.0, 3.0])
    assert inst.get("Kp[1,1]") == [7.0]
    inst.fmu.reset()
    inst.fmu.setupExperiment(startTime=0.0)
    read, controls = _gains_and_controls(inst, model)
    assert read == _flat(gains)
    assert controls == pytest.approx(expected, abs=1e-12)
    inst.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_built_controller_carries_and_runs_the_baseline(designed, backend):
    """Without a design: resources/gains.json is the interface's baseline, which it runs."""
    model = designed["model"]
    fmu = designed["built"][backend]
    with zipfile.ZipFile(fmu) as z:
        carried = json.loads(z.read("resources/gains.json"))
    start = {v.name: v.start for v in interface.controller_variables(model)}
    assert _flat(carried) == [start[n] for n in _names(2)]
    assert carried["Kp"] == [[1.5, 0.0], [0.0, 1.5]]
    read, controls = _gains_and_controls(Instance(fmu, "built"), model)
    assert read == _flat(carried)
    assert controls == pytest.approx(_law(model, carried), abs=1e-12)


BAD_FILES = [
    ('{"Kp": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "Kv": [[1, 0], [0, 1]]}',
     '"Kp" must be a 2 x 2 list of numbers (actuator order)'),
    ('{"Kp": [[1, 0], [0, 1]], "Kv": [[1, 0], [0, NaN]]}', "Kv[2,2] = nan is not finite"),
    ('{"Kp": [[1, 0], [0, 1]], "Kv": [[1, 0], [0, 1]], "Ki": [[0, 0]]}',
     '"Ki" must be a 2 x 2 list of numbers'),
    ('{"Kp": [[1, 0], [0, 1]]}', 'no "Kv" (expected 2 x 2 lists'),
    ('{"Kp": [[1, 0], [0, 1]], "Kv": [[1, 0], [0, 1]], "circle": [0, 0.1, 0.01, 1]}',
     '"circle" must be a list of 5 numbers (center_x, center_y, radius, rate, phase)'),
    ('{"Kp": [[1, 0], [0, 1]], "Kv": [[1, 0], [0, 1]], "circle": [0, 0.1, NaN, 1, 0]}',
     "circle[3] = nan is not finite"),
]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("text", "reason"), BAD_FILES)
def test_a_malformed_gains_file_fails_the_instantiation(designed, backend, text, reason,
                                                        tmp_path):
    fmu = tmp_path / designed["fmus"][backend].name
    with zipfile.ZipFile(designed["fmus"][backend]) as src, \
            zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            data = text.encode() if info.filename == "resources/gains.json" else \
                src.read(info)
            dst.writestr(info, data)
    name = f"bad#{len(fmu_helpers._LOGS)}"  # the name Instance gives the instance
    with pytest.raises(Exception, match="instantiate"):
        Instance(fmu, "bad")
    log = "\n".join(m for _, m in fmu_helpers._LOGS[name])
    assert "cannot read the default gains from" in log and "gains.json" in log, log
    assert reason in log, log


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_written_circle_is_the_instance_start_without_any_start_value_set(
        designed, backend, tmp_path):
    """write_robot_gains(circle=) changes the circle's start values in modelDescription.xml;
    an importer that sets none must still run that circle (FMI: the FMU starts from its
    declared starts), so the slaves read it from gains.json as they read the gains."""
    model = designed["model"]
    fmu = tmp_path / designed["built"][backend].name
    shutil.copy2(designed["built"][backend], fmu)
    declared = {v.name: v.start for v in interface.controller_variables(model)}
    circle = (declared["center_x"] + 0.003, declared["center_y"] - 0.002, 0.011, 1.7, 0.6)
    gains = designed["gains"]
    write_robot_gains(fmu, gains["Kp"], gains["Kv"], gains["Ki"], circle=circle)
    inst = Instance(fmu, "circle")
    inst.initialise()
    assert tuple(inst.get(*interface.CIRCLE_NAMES)) == circle
    x_ref, y_ref = inst.get("x_ref", "y_ref")
    assert x_ref == pytest.approx(circle[0] + circle[2] * np.cos(circle[4]), abs=1e-12)
    assert y_ref == pytest.approx(circle[1] + circle[2] * np.sin(circle[4]), abs=1e-12)
    assert inst.get(*_names(2)) == _flat(gains)
    inst.close()


# ---------------------------------------------------------------------- through the CLI
def _fivebar(*args: str, cwd: Path, cache: Path) -> str:
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=900,
                          env={**os.environ, "FIVEBAR_CACHE_DIR": str(cache)})
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_run_robot_runs_the_gains_design_wrote_into_its_controller(tmp_path):
    """`fivebar design --robot R.xml --controller <the run's cached controller>`, then `fivebar
    run --robot R.xml`: the master sets no gain, so the run is the designed gains' run, the
    same summary as freshly built FMUs given those gains by --set (and not the baseline's).
    The robot file carries a 2 cm circle: the default radius leaves the workspace."""
    model = load_model(ROBOT)
    c = _circle(model)
    robot = tmp_path / "hanging.xml"
    robot.write_text(ROBOT.read_text().replace(
        "</mujoco>", f'  <custom><numeric name="reference_circle" data="{c.center_x!r} '
                     f'{c.center_y!r} {RADIUS!r} {c.rate!r} {c.phase!r}"/></custom>\n</mujoco>'))
    run = ("run", "--robot", str(robot), "--native", "--no-log", "--stop-time", "0.3")
    baseline = _fivebar(*run, cwd=tmp_path, cache=tmp_path / "a")
    [controller] = (tmp_path / "a").glob("native-robot-*/*Controller.fmu")
    _fivebar("design", "--robot", str(robot), "--method", "lyapunov", "--controller",
             str(controller), "--out", "design.json", cwd=tmp_path, cache=tmp_path / "a")
    designed = _fivebar(*run, cwd=tmp_path, cache=tmp_path / "a")
    gains = dict(zip(_names(2), _flat(json.loads(
        zipfile.ZipFile(controller).read("resources/gains.json"))), strict=True))
    assert gains["Kp[1,1]"] != 1.5
    settings = [x for n, v in gains.items() for x in ("--set", f"controller.{n}={v!r}")]
    explicit = _fivebar(*run, *settings, cwd=tmp_path, cache=tmp_path / "b")

    def summary(text: str) -> list[str]:
        return [line for line in text.splitlines() if "error_" in line]

    assert summary(designed) and summary(designed) == summary(explicit)
    assert summary(designed) != summary(baseline)

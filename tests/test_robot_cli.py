"""`fivebar ... --robot R.xml` (issue 17): a bad robot file is one line naming file:line,
exit 2, nothing written, from every subcommand; `info --robot`; the robot's Foxglove scene;
the summary of its residuals; and, where the generic FMUs can be built, `build --robot` and
the default scenario's summary against a direct fmpy run of the same FMUs."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main
from cosim.scene import RobotScene, body_shapes
from cosim.summary import SummarySpec, metric_values, summarize
from fmu_src.robot import kinematics as kin
from fmu_src.robot import load_model

ROOT = Path(__file__).resolve().parents[1]
ROBOTS = ROOT / "fmu_src" / "robots"
THREERRR = ROBOTS / "threerrr.xml"
FIVEBAR = (ROBOTS / "fivebar.xml").read_text()
STUDY = ROOT / "cosim" / "studies" / "mass_mismatch.toml"


def edited(old: str, new: str) -> str:
    assert old in FIVEBAR, old
    return FIVEBAR.replace(old, new, 1)


# (kind, file text, text on the offending line, a word of the fix)
BAD = [
    ("non-planar axis",
     edited('<joint name="theta12" type="hinge" axis="0 0 1"/>',
            '<joint name="theta12" type="hinge" axis="1 0 0"/>'), 'name="theta12"', "axis"),
    ("connect to a missing site",
     edited('<connect site1="tip1" site2="tip2"/>', '<connect site1="tip1" site2="tip9"/>'),
     "<connect", "tip9"),
    ("keyframe that cannot be assembled",
     edited('<body name="link21">', '<body name="link21" pos="1.0 0 0">'), "<key ",
     "cannot be assembled"),
    ("more actuators than DOF",
     edited('<motor name="tau2" joint="theta21" gear="1"/>',
            '<motor name="tau2" joint="theta21" gear="1"/>\n    '
            '<motor name="tau3" joint="theta12" gear="1"/>'), 'name="tau3"', "degrees of freedom"),
    ("body without mass",
     edited('<inertial mass="0.8" pos="0.05 0 0"', '<inertial mass="0" pos="0.05 0 0"'),
     '<inertial mass="0"', "positive"),
]
IDS = [b[0] for b in BAD]


def bad_file(tmp_path: Path, text: str, marker: str) -> tuple[Path, int]:
    path = tmp_path / "robot.xml"
    path.write_text(text)
    line = next(i for i, s in enumerate(text.splitlines(), start=1) if marker in s)
    return path, line


def fivebar(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=900,
                          env={**os.environ, **(env or {})})


def assert_gains_are_start_values(controller: Path, record: dict) -> None:
    """The design record's Kp and Kv are the controller FMU's start values, entry by entry."""
    from fmpy import read_model_description

    starts = {v.name: float(v.start) for v in read_model_description(str(controller))
              .modelVariables if v.name.startswith(("Kp[", "Kv["))}
    for gain in ("Kp", "Kv"):
        for i, row in enumerate(record[gain]):
            for j, value in enumerate(row):
                assert starts[f"{gain}[{i + 1},{j + 1}]"] == value


# ---------------------------------------------------------------------------- bad files
@pytest.mark.parametrize("kind, text, marker, fix", BAD, ids=IDS)
def test_a_bad_robot_file_is_one_line_exit_2_and_nothing_built(tmp_path, kind, text, marker,
                                                               fix) -> None:
    """Through the installed command line, in a subprocess: no traceback, no --out folder."""
    path, line = bad_file(tmp_path, text, marker)
    proc = fivebar("build", "--robot", str(path), "--out", "out", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"error: {path}:{line}:"), lines[0]
    assert fix in lines[0] and "Traceback" not in proc.stderr
    assert proc.stdout == "" and not (tmp_path / "out").exists()


def _commands(path: Path, tmp: Path) -> dict[str, list[str]]:
    return {
        "build --native": ["build", "--robot", str(path), "--native", "--out", str(tmp / "o")],
        "info": ["info", "--robot", str(path)],
        "run": ["run", "--robot", str(path), "--out", str(tmp / "run.mcap")],
        "run --native": ["run", "--robot", str(path), "--native", "--no-log"],
        "export-ssp": ["export-ssp", "--robot", str(path), "--out", str(tmp / "s.ssp")],
        "plot": ["plot", str(tmp / "run.mcap"), "--robot", str(path), "--out",
                 str(tmp / "figures")],
        "sweep": ["sweep", str(STUDY), "--robot", str(path), "--out", str(tmp / "r.parquet")],
        "design": ["design", "--robot", str(path), "--method", "lyapunov", "--out",
                   str(tmp / "design.json")],
    }


@pytest.mark.parametrize("kind, text, marker, fix", BAD, ids=IDS)
def test_every_subcommand_reports_a_bad_robot_file_the_same_way(tmp_path, capsys, kind, text,
                                                                marker, fix) -> None:
    path, line = bad_file(tmp_path, text, marker)
    cache = tmp_path / "cache"
    os.environ["FIVEBAR_CACHE_DIR"] = str(cache)
    try:
        for name, argv in _commands(path, tmp_path).items():
            capsys.readouterr()
            assert main(argv) == 2, name
            captured = capsys.readouterr()
            lines = captured.err.strip().splitlines()
            assert len(lines) == 1, (name, captured.err)
            assert re.match(rf"^(fivebar design: )?error: {re.escape(str(path))}:{line}:",
                            lines[0]), (name, lines[0])
            assert captured.out == "", name
            assert sorted(p.name for p in tmp_path.iterdir()) == ["cache", "robot.xml"] \
                or sorted(p.name for p in tmp_path.iterdir()) == ["robot.xml"], name
    finally:
        del os.environ["FIVEBAR_CACHE_DIR"]
    assert not cache.exists()  # nothing built into the cache either


# ---------------------------------------------------------------------------- info
def test_info_describes_the_robot_and_its_fmus_variables(capsys) -> None:
    from fmu_src.robot.interface import controller_variables, plant_variables

    assert main(["info", "--robot", str(THREERRR)]) == 0
    out = capsys.readouterr().out
    assert "7 coordinates, 4 restrictions, 3 degrees of freedom, 3 actuated" in out
    for joint, role in (("a1", "actuated by tau1"), ("e1", "passive"), ("p1", "passive"),
                        ("a3", "actuated by tau3")):
        assert re.search(rf"^  {joint}\s+hinge .*{role}", out, re.M), joint
    assert "tip2 = platform2 (x, y), tip3 = platform3 (x, y)" in out
    assert "platform: mass=0.8 Izz=0.00144" in out
    model = load_model(THREERRR)
    for table, name in ((plant_variables, "ThreeRRRPlant"),
                        (controller_variables, "ThreeRRRController")):
        variables = table(model)
        assert f"{name}.fmu ({len(variables)} variables" in out
        listed = re.findall(rf"^  (\S+)  ({'|'.join(('input', 'output', 'parameter'))}) ",
                            out.split(f"{name}.fmu")[1], re.M)
        assert [n for n, _ in listed[:len(variables)]] == [v.name for v in variables]


def test_info_takes_a_run_or_a_robot(capsys) -> None:
    assert main(["info"]) == 2
    assert "one of the two" in capsys.readouterr().err


# ---------------------------------------------------------------------------- scene
def test_the_3rrr_scene_has_one_entity_per_body_that_moves_rigidly_with_q() -> None:
    model = load_model(THREERRR)
    scene = RobotScene(model, encoding="json", circle=(0.01, 0.005, 0.02))
    rng = np.random.default_rng(1)
    q = np.array(model.qpos0) + 0.3 * rng.standard_normal(model.nq)  # any q: rigid bodies
    message = json.loads(scene.update(2_500_000_000, q, (0.02, 0.01)))
    entities = {e["id"]: e for e in message["entities"]}
    bodies = [e for e in entities if e.startswith("body/")]
    assert bodies == [f"body/{b.name}" for b in model.bodies]
    assert set(entities) - set(bodies) == {"sites", "trace", "reference"}
    poses = kin.body_poses(model, q)
    sites = kin.site_positions(model, q)
    platform = entities["body/platform"]["lines"][0]
    assert platform["type"] == 1 and len(platform["points"]) == 3  # a polygon (line loop)
    # its corners: the leg 1 platform joint's anchor and the two connect sites, where the
    # kinematics puts them
    corners = {(round(p["x"], 12), round(p["y"], 12)) for p in platform["points"]}
    for name in ("platform2", "platform3"):
        x, y = sites[model.site_index(name)]
        assert (round(x, 12), round(y, 12)) in corners
    for b, body in enumerate(model.bodies):
        line = entities[f"body/{body.name}"]["lines"][0]
        if body.name.endswith(("proximal", "distal")):  # a link: its anchor to the next
            assert line["type"] == 0 and len(line["points"]) == 2
            (p0, p1) = ((p["x"], p["y"]) for p in line["points"])
            assert math.dist(p0, p1) == pytest.approx(0.15, abs=1e-12)
            sphere = entities[f"body/{body.name}"]["spheres"][0]["pose"]["position"]
            # the proximal link's joint sphere sits on its base; the origin of every link is
            # its joint (the files put the hinges at the body origins)
            assert (sphere["x"], sphere["y"]) == pytest.approx(poses[b][:2], abs=1e-12)
    assert len(entities["sites"]["spheres"]) == len(model.sites) + 1  # + the end effector
    tip = entities["sites"]["spheres"][-1]["pose"]["position"]
    assert (tip["x"], tip["y"]) == pytest.approx(sites[model.end_effector], abs=1e-15)
    assert len(entities["reference"]["lines"][0]["points"]) == 96


def test_the_protobuf_scene_draws_what_the_json_scene_draws() -> None:
    """Decoded from the SDK's schema (as Foxglove decodes it): the same entities, primitives
    and points as the JSON encoding, scene for scene."""
    from foxglove.messages import SceneUpdate
    from google.protobuf.json_format import MessageToDict
    from mcap.records import Schema
    from mcap_protobuf.decoder import DecoderFactory

    model = load_model(THREERRR)
    sdk = SceneUpdate.get_schema()
    decode = DecoderFactory().decoder_for("protobuf", Schema(
        id=1, name=sdk.name, encoding=sdk.encoding, data=bytes(sdk.data)))
    scenes = [RobotScene(model, encoding=e, circle=(0.01, 0.0, 0.01)) for e in ("json",
                                                                               "protobuf")]
    q = list(model.qpos0)
    for k in range(3):
        q[0] += 0.01  # the trace grows
        as_json = json.loads(scenes[0].update(k * 40_000_000, q, (0.02, 0.0)))
        as_pb = MessageToDict(decode(scenes[1].update(k * 40_000_000, q, (0.02, 0.0))),
                              preserving_proto_field_name=True)

        def drawn(message):
            return [(e["id"], [[(p.get("x", 0.0), p.get("y", 0.0)) for p in line["points"]]
                               for line in e.get("lines", [])],
                     [(s["pose"]["position"].get("x", 0.0), s["pose"]["position"].get("y", 0.0))
                      for s in e.get("spheres", [])]) for e in message["entities"]]

        assert drawn(as_pb) == drawn(as_json)


def test_body_shapes_of_a_welded_payload_is_its_point() -> None:
    model = load_model(ROBOTS / "fivebar_vertical.xml")
    shapes, anchors = body_shapes(model)
    payload = [b.name for b in model.bodies].index("payload")
    assert shapes[payload] == [(0.0, 0.0)] and anchors[payload] == (0.0, 0.0)


# ---------------------------------------------------------------------------- summary
def test_the_residuals_summary_is_the_largest_component() -> None:
    t = np.linspace(0.0, 1.0, 11)
    data = {"plant.closure_residual[1]": 1e-13 * np.sin(7 * t),
            "plant.closure_residual[2]": -3e-13 * t}

    def column(name: str):
        return t, data[name], "m"

    spec = SummarySpec.from_dict({"residuals": list(data)})
    figures = summarize(spec, column)
    assert figures == {"largest |closure_residual[k]|": "3e-13 m"}
    assert metric_values(spec, column)["max_closure"] == pytest.approx(3e-13, rel=1e-15)


# ---------------------------------------------------------------------------- design
def test_design_robot_refuses_to_claim_a_design_it_cannot_do(tmp_path, capsys,
                                                             monkeypatch) -> None:
    """A method whose design for n joints is not in the checkout (a module that is not
    there) says which part is missing, exit 2, and writes nothing."""
    from design import command

    monkeypatch.setitem(command.ROBOT_METHODS, "lyapunov",
                        ("design.robot_not_here", "design_robot"))
    code = main(["design", "--robot", str(THREERRR), "--method", "lyapunov",
                 "--out", str(tmp_path / "design.json")])
    err = capsys.readouterr().err
    assert code == 2 and "design/robot_not_here.py" in err and "nothing was designed" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "design.json").exists()


# ---------------------------------------------------------------------------- with the FMUs
def _builder():
    return pytest.importorskip("fmu_src.robot_build", reason="the generic robot FMUs' builder "
                               "(fmu_src/robot_build.py) is not in this checkout yet")


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("robot-cache")


def test_build_robot_writes_the_contract_fmus(tmp_path) -> None:
    from fmpy import read_model_description

    from fmu_src.robot.interface import controller_variables, plant_variables

    _builder()
    proc = fivebar("build", "--robot", str(THREERRR), "--out", "out", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    model = load_model(THREERRR)
    for name, table in (("ThreeRRRPlant", plant_variables),
                        ("ThreeRRRController", controller_variables)):
        path = tmp_path / "out" / f"{name}.fmu"
        assert f"wrote {path.relative_to(tmp_path)}" in proc.stdout or f"wrote {path}" in \
            proc.stdout, proc.stdout
        md = read_model_description(str(path))
        assert md.coSimulation.modelIdentifier == name
        assert [(v.name, v.valueReference, v.causality) for v in md.modelVariables] == [
            (v.name, vr, v.causality) for vr, v in enumerate(table(model))]


def _summary_value(stdout: str, label: str) -> str:
    match = re.search(rf"^{re.escape(label)}\s+(\S+ \S+)\s*$", stdout, re.M)
    assert match, f"{label!r} not in the summary:\n{stdout}"
    return match.group(1)


def direct_run(fmu_dir: Path, stop: float, step: float,
               controller: dict[str, float] | None = None) -> dict[str, np.ndarray]:
    """The default scenario stepped by hand with fmpy (no master): the connections by name
    from the two model descriptions, the master's order (plant outputs, controller inputs,
    controller outputs, plant inputs) and its set-up; every output at every point."""
    import tempfile
    import tomllib

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    scenario = tomllib.loads((fmu_dir / "scenario.toml").read_text())
    slaves, names = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for instance in ("plant", "controller"):
            path = fmu_dir / scenario["instances"][instance]["fmu"]
            md = read_model_description(str(path))
            slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path), f"{tmp}/{instance}"),
                              modelIdentifier=md.coSimulation.modelIdentifier,
                              instanceName=instance)
            slave.instantiate()
            names[instance] = {v.name: (v.valueReference, v.causality) for v in md.modelVariables}
            slaves[instance] = slave
        plant, ctrl = slaves["plant"], slaves["controller"]
        given = {**scenario["instances"]["controller"].get("parameters", {}),
                 **(controller or {})}
        for key, value in given.items():
            ctrl.setReal([names["controller"][key][0]], [value])
        pn, cn = names["plant"], names["controller"]
        measured = [n for n, (_, c) in cn.items() if c == "input" and pn.get(n, (0, ""))[1]
                    == "output"]
        driven = [n for n, (_, c) in pn.items() if c == "input" and cn.get(n, (0, ""))[1]
                  == "output"]
        p_out = [n for n, (_, c) in pn.items() if c == "output"]
        c_out = [n for n, (_, c) in cn.items() if c == "output"]

        def transfer() -> None:
            ctrl.setReal([cn[n][0] for n in measured], plant.getReal([pn[n][0] for n in measured]))
            plant.setReal([pn[n][0] for n in driven], ctrl.getReal([cn[n][0] for n in driven]))

        rows: dict[str, list[float]] = {n: [] for n in p_out + c_out}

        def record() -> None:
            for slave, vn, outs in ((plant, pn, p_out), (ctrl, cn, c_out)):
                for n, v in zip(outs, slave.getReal([vn[n][0] for n in outs]), strict=True):
                    rows[n].append(v)

        for slave in (plant, ctrl):
            slave.setupExperiment(startTime=0.0, stopTime=stop)
            slave.enterInitializationMode()
        transfer()
        for slave in (plant, ctrl):
            slave.exitInitializationMode()
        transfer()
        record()
        for k in range(round(stop / step)):
            for slave in (plant, ctrl):
                slave.doStep(currentCommunicationPoint=k * step, communicationStepSize=step)
            transfer()
            record()
        for slave in (plant, ctrl):
            slave.terminate()
            slave.freeInstance()
    return {n: np.array(v) for n, v in rows.items()}


def test_run_robot_prints_the_contract_summary_of_a_direct_fmpy_run(tmp_path, cache) -> None:
    """`fivebar run --robot threerrr.xml --native`, 20 s at 1 ms: per actuated joint `max
    |error_<joint>| from 10 s` and the largest closure residual, equal (as printed) to the
    same FMUs stepped by hand; the log's scene has one entity per body."""
    from mcap.reader import make_reader

    _builder()
    env = {"FIVEBAR_CACHE_DIR": str(cache)}
    # a 1 cm circle: the interface's default radius (0.1 x the sum of every offset, 0.21 m
    # for this file) leaves the 3-RRR's workspace at t = 0
    proc = fivebar("run", "--robot", str(THREERRR), "--native", "--out", "run.mcap",
                   "--log-encoding", "json", "--set", "controller.radius=0.01", cwd=tmp_path,
                   env=env)
    assert proc.returncode == 0, proc.stderr
    model = load_model(THREERRR)
    fmu_dir = next(cache.glob("native-robot-ThreeRRR-*"))
    values = direct_run(fmu_dir, 20.0, 1e-3, {"radius": 0.01})
    t = np.arange(20001) * 1e-3
    for k in model.actuated:
        joint = model.joints[k].name
        late = np.abs(values[f"error_{joint}"][t >= 10.0 - 1e-9])
        assert _summary_value(proc.stdout, f"max |error_{joint}| from 10 s") == \
            f"{late.max():.3g} rad"
    residual = max(np.abs(values[f"closure_residual[{i}]"]).max() for i in range(1, 5))
    assert _summary_value(proc.stdout, "largest |closure_residual[k]|") == f"{residual:.3g} m"
    with open(tmp_path / "run.mcap", "rb") as f:
        scenes = [json.loads(m.data) for _, channel, m in make_reader(f).iter_messages()
                  if channel.topic == "/scene"]
    assert len(scenes) == 501  # 25 per simulated second, t = 0 .. 20 s
    ids = [e["id"] for e in scenes[-1]["entities"]]
    assert [i for i in ids if i.startswith("body/")] == [f"body/{b.name}" for b in model.bodies]
    sites = {e["id"]: e for e in scenes[-1]["entities"]}["sites"]["spheres"]
    tip = sites[-1]["pose"]["position"]  # the end effector, where the plant put it at 20 s
    assert (tip["x"], tip["y"]) == pytest.approx((values["x_E"][-1], values["y_E"][-1]),
                                                 abs=1e-12)
    # the figures of this robot, from the log alone
    proc = fivebar("plot", "run.mcap", "--robot", str(THREERRR), "--out", "figures",
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == [
        "closure_residual.png", "end_effector.png", "joint_errors.png", "torques.png"]
    assert proc.stderr == ""  # nothing skipped: every variable named from the file is there


def test_export_ssp_robot_runs_again_as_the_same_system(tmp_path, cache) -> None:
    _builder()
    env = {"FIVEBAR_CACHE_DIR": str(cache)}
    proc = fivebar("export-ssp", "--robot", str(THREERRR), "--native", "--out", "s.ssp",
                   "--set", "controller.radius=0.01", "--stop-time", "0.5", cwd=tmp_path,
                   env=env)
    assert proc.returncode == 0, proc.stderr
    from_ssp = fivebar("run", "s.ssp", "--no-log", cwd=tmp_path, env=env)
    direct = fivebar("run", "--robot", str(THREERRR), "--native", "--no-log", "--stop-time",
                     "0.5", "--set", "controller.radius=0.01", cwd=tmp_path, env=env)
    assert from_ssp.returncode == 0 and direct.returncode == 0, from_ssp.stderr + direct.stderr
    for joint in ("a1", "a2", "a3"):
        label = f"RMS error_{joint}"
        assert _summary_value(from_ssp.stdout, label) == _summary_value(direct.stdout, label)


def test_sweep_robot_runs_the_study_on_the_robots_scenario(tmp_path, cache) -> None:
    _builder()
    (tmp_path / "study.toml").write_text(
        'scenario = "paper"\nstop_time = 0.05\nsettle_time = 0.02\nsamples = 2\nseed = 1\n'
        'relative_to = "controller"\n[vary]\n"plant.platform.mass" = "±10%"\n'
        '"controller.radius" = [0.01]\n')
    proc = fivebar("sweep", "study.toml", "--robot", str(THREERRR), "--native", "--workers",
                   "1", "--out", "r.parquet", "--quiet", cwd=tmp_path,
                   env={"FIVEBAR_CACHE_DIR": str(cache)})
    assert proc.returncode == 0, proc.stderr
    assert "the study runs the default scenario of" in proc.stderr
    import pyarrow.parquet as pq

    rows = pq.read_table(tmp_path / "r.parquet").to_pylist()
    assert len(rows) == 2
    masses = sorted(r["plant.platform.mass"] for r in rows)
    assert masses[0] != masses[1] and all(0.72 <= m <= 0.88 for m in masses)
    # the robot's closure residuals are the study's max_closure (the summary's residuals)
    assert all(0 < r["max_closure"] < 1e-12 for r in rows)


def test_sweep_robots_run_it_alone_line_runs_and_gives_the_row(tmp_path, cache,
                                                              monkeypatch) -> None:
    """The "run it alone with" line of `sweep --robot --native` ran the robot's cached
    scenario file with --native, which `fivebar run FILE --native` refuses (exit 2): the
    file names its native FMUs itself. The printed line must run and give the row again."""
    from test_hardening_studies import printed_runs, rerun_metrics

    _builder()
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(cache))
    (tmp_path / "study.toml").write_text(  # no settle_time of its own: the options say it all
        'scenario = "paper"\nstop_time = 0.05\nsamples = 2\nseed = 2\n[vary]\n'
        '"plant.platform.mass" = "±10%"\n')
    proc = fivebar("sweep", "study.toml", "--robot", str(THREERRR), "--native", "--workers",
                   "1", "--out", "r.parquet", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    import pyarrow.parquet as pq

    rows = {r["sample"]: r for r in pq.read_table(tmp_path / "r.parquet").to_pylist()}
    ((sample, _, words),) = printed_runs(proc.stdout)
    assert "--native" not in words and "scenario.toml" in " ".join(words), words
    again = rerun_metrics(words, tmp_path / "alone.mcap")
    assert again["final_error"] == pytest.approx(rows[sample]["final_error"], rel=1e-12)
    assert again["max_closure"] == pytest.approx(rows[sample]["max_closure"], rel=1e-9)


def test_run_robot_with_pythonfmu_fmus_a_short_horizon(tmp_path, cache) -> None:
    _builder()
    proc = fivebar("run", "--robot", str(THREERRR), "--stop-time", "0.02", "--no-log",
                   "--set", "controller.radius=0.01", cwd=tmp_path,
                   env={"FIVEBAR_CACHE_DIR": str(cache)})
    assert proc.returncode == 0, proc.stderr
    assert "the default scenario of" in proc.stderr
    for joint in ("a1", "a2", "a3"):
        assert f"max |error_{joint}| from 10 s" in proc.stdout  # the run ends before 10 s
    assert re.search(r"^largest \|closure_residual\[k\]\|\s+\S+ m", proc.stdout, re.M)


@pytest.mark.parametrize("method, extra, options", [
    ("lyapunov", [], {}),
    ("robust", ["--uncertainty", "link12.mass=±20%"], {"uncertainty": (("link12.mass", 0.2),)}),
])
def test_design_robot_writes_the_design_functions_record(tmp_path, capsys, method, extra,
                                                         options) -> None:
    """--robot --method lyapunov|robust is design.robot_design.design_robot with the command
    line's options: the same gains, written atomically as the record; or, where the function
    refuses, the same refusal in one line, exit 2, nothing written."""
    module = pytest.importorskip("design.robot_design", reason="design/robot_design.py is "
                                 "not in this checkout yet")
    from design.errors import DesignError

    fivebar_xml = ROBOTS / "fivebar.xml"
    out = tmp_path / "design.json"
    try:
        direct = module.design_robot(fivebar_xml, method,
                                     module.RobotDesignOptions(decay_rate=1.2, **options))
        refusal = None
    except DesignError as exc:
        direct, refusal = None, str(exc)
    code = main(["design", "--robot", str(fivebar_xml), "--method", method,
                 "--decay-rate", "1.2", *extra, "--out", str(out)])
    captured = capsys.readouterr()
    if refusal is not None:
        assert code == 2 and captured.err == f"fivebar design: error: {refusal}\n"
        assert not out.exists()
        return
    assert code == 0, captured.err
    record = json.loads(out.read_text())
    assert record["method"] == method and record["decay_rate"] == 1.2
    assert np.array(record["Kp"]) == pytest.approx(direct.Kp, rel=1e-9, abs=1e-12)
    assert np.array(record["Kv"]) == pytest.approx(direct.Kv, rel=1e-9, abs=1e-12)
    assert "independent verification: passed" in captured.out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["design.json"]  # no partial file


def test_design_robot_refuses_the_five_bars_options(capsys) -> None:
    assert main(["design", "--robot", str(THREERRR), "--box", "0", "1", "0", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--box" in err[0] and "not for --robot" in err[0]


def test_design_robot_theorem1_writes_its_gains_into_the_robots_controller(tmp_path,
                                                                         capsys) -> None:
    """--method theorem1 on the reduced error system: the count said once, before solving;
    the verified gains in the controller FMU's start values and in the record."""
    pytest.importorskip("design.robot_theorem1", reason="design/robot_theorem1.py is not in "
                        "this checkout yet")
    _builder()
    fivebar_xml = ROBOTS / "fivebar.xml"
    assert main(["build", "--robot", str(fivebar_xml), "--out", str(tmp_path)]) == 0
    controller = tmp_path / "FiveBarController.fmu"
    out = tmp_path / "t1.json"
    capsys.readouterr()
    assert main(["design", "--robot", str(fivebar_xml), "--method", "theorem1",
                 "--controller", str(controller), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.count("grouped LMIs of size") == 1 and "passes the verification" in printed
    record = json.loads(out.read_text())
    assert record["method"] == "theorem1" and record["verification"]["passed"]
    assert_gains_are_start_values(controller, record)


def test_a_missing_part_of_the_build_is_one_line_exit_2(tmp_path, capsys, monkeypatch) -> None:
    """build_robot_fmus refuses a back-end that is not in the checkout before writing
    anything (RobotBuildError): the command line says it in one line, exit 2."""
    build = _builder()

    def missing():
        raise build.RobotBuildError("the native robot FMUs are not present yet; build without "
                                    "--native")

    monkeypatch.setitem(build.BACKENDS, ("plant", True), missing)
    out = tmp_path / "out"
    assert main(["build", "--robot", str(THREERRR), "--native", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: the native robot FMUs are not present yet; build without --native; "
                   "nothing was built"]
    assert not out.exists() or not any(out.iterdir())

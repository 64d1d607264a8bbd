"""The generic robot FMUs outside this project's environment (issue 17): the pythonfmu plant
and controller run in an importer's Python that has pythonfmu but not lxml; and an SSP of a
robot's default scenario carries its robot file, so that a copy runs on another machine."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from fmu_src.robot_build import build_robot_fmus

ROOT = Path(__file__).resolve().parents[1]
ROBOT = ROOT / "fmu_src" / "robots" / "fivebar.xml"

# The closed loop of the two FMUs through fmpy, in a fresh interpreter. fmpy itself reads the
# model descriptions with lxml, so they are read first; then lxml is taken out of the
# interpreter and its import refused, as in a host without it, before the FMUs' own Python
# (pythonfmu runs the slaves in the importer's interpreter) parses the bundled robot file.
HOST = textwrap.dedent("""
    import json, sys
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    plant_fmu, controller_fmu, block = sys.argv[1], sys.argv[2], sys.argv[3] == "block"
    fmus = {"plant": plant_fmu, "controller": controller_fmu}
    mds = {k: read_model_description(p) for k, p in fmus.items()}
    if block:
        class NoLxml:
            def find_spec(self, name, path=None, target=None):
                if name == "lxml" or name.startswith("lxml."):
                    raise ImportError(f"No module named {name!r} (blocked: a host without lxml)")
                return None
        for name in [m for m in sys.modules if m == "lxml" or m.startswith("lxml.")]:
            del sys.modules[name]
        sys.meta_path.insert(0, NoLxml())
        try:
            import lxml  # noqa: F401
            raise SystemExit("lxml is still importable")
        except ImportError:
            pass
    vr = {k: {v.name: v.valueReference for v in md.modelVariables} for k, md in mds.items()}
    causal = {k: {v.name: v.causality for v in md.modelVariables} for k, md in mds.items()}
    slaves = {}
    for k, md in mds.items():
        s = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmus[k]),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=k)
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        slaves[k] = s
    p, c = slaves["plant"], slaves["controller"]
    measured = [n for n, cz in causal["controller"].items()
                if cz == "input" and causal["plant"].get(n) == "output"]
    driven = [n for n, cz in causal["plant"].items()
              if cz == "input" and causal["controller"].get(n) == "output"]
    residuals = [n for n in vr["plant"] if n.startswith("closure_residual[")]
    h, trace = 1e-3, []
    for k in range(50):
        y = p.getReal([vr["plant"][n] for n in measured])
        c.setReal([vr["controller"][n] for n in measured], y)
        u = c.getReal([vr["controller"][n] for n in driven])
        p.setReal([vr["plant"][n] for n in driven], u)
        res = p.getReal([vr["plant"][n] for n in residuals])
        trace.append({"y": y, "u": u, "residual": max(abs(r) for r in res)})
        p.doStep(k * h, h)
        c.doStep(k * h, h)
    for s in slaves.values():
        s.terminate()
        s.freeInstance()
    print(json.dumps({"lxml_loaded": "lxml" in sys.modules, "measured": measured,
                      "driven": driven, "trace": trace}))
""")


@pytest.fixture(scope="module")
def python_fmus(tmp_path_factory) -> tuple[Path, Path]:
    out = tmp_path_factory.mktemp("robot_fmus")
    plant, controller = build_robot_fmus(ROBOT, out)
    return plant, controller


def host_run(plant: Path, controller: Path, block: bool, cwd: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", HOST, str(plant), str(controller),
                           "block" if block else "keep"], cwd=cwd, capture_output=True,
                          text=True, timeout=600, env={**os.environ, "PYTHONPATH": ""})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_the_pythonfmu_robot_fmus_run_in_a_host_without_lxml(python_fmus, tmp_path) -> None:
    """Instantiated and stepped in closed loop with lxml refused: the same trajectory as with
    lxml present, the closure held, the controller driving the plant."""
    plant, controller = python_fmus
    without = host_run(plant, controller, block=True, cwd=tmp_path)
    assert not without["lxml_loaded"]
    assert without["measured"] == ["theta11", "theta21", "theta11_rate", "theta21_rate"]
    assert without["driven"] == ["tau1", "tau2"]
    assert max(s["residual"] for s in without["trace"]) <= 1e-12
    assert any(abs(x) > 1e-6 for s in without["trace"] for x in s["u"])  # torques applied
    with_lxml = host_run(plant, controller, block=False, cwd=tmp_path)
    assert without["trace"] == with_lxml["trace"]


# ---------------------------------------------------------------------------- SSP
def fivebar(*args: str, cwd: Path, cache: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=900,
                          env={**os.environ, "FIVEBAR_CACHE_DIR": str(cache)})


def test_a_robot_ssp_carries_its_robot_file_and_runs_after_a_move(tmp_path) -> None:
    """Exported from a robot file in one folder, moved to another with that folder and the
    FMU cache gone: the archive's own robot.xml draws the run's scene, body for body."""
    import zipfile

    from mcap.reader import make_reader

    from fmu_src.robot import load_model

    home, elsewhere = tmp_path / "home", tmp_path / "elsewhere"
    home.mkdir()
    elsewhere.mkdir()
    robot = home / "my_robot.xml"
    robot.write_bytes(ROBOT.read_bytes())
    proc = fivebar("export-ssp", "--robot", str(robot), "--out", "s.ssp", cwd=home,
                   cache=home / "cache")
    assert proc.returncode == 0, proc.stderr
    with zipfile.ZipFile(home / "s.ssp") as zf:
        assert zf.read("resources/robot.xml") == ROBOT.read_bytes()
        assert str(home) not in zf.read("SystemStructure.ssd").decode()  # no path of here
    (home / "s.ssp").rename(elsewhere / "s.ssp")
    for path in sorted(home.rglob("*"), reverse=True):  # the robot file and the cache gone
        path.rmdir() if path.is_dir() else path.unlink()
    home.rmdir()
    proc = fivebar("run", "s.ssp", "--stop-time", "0.05", "--log-encoding", "json", "--out",
                   "run.mcap", cwd=elsewhere, cache=tmp_path / "other_cache")
    assert proc.returncode == 0, proc.stderr
    assert "largest |closure_residual[k]|" in proc.stdout
    with open(elsewhere / "run.mcap", "rb") as f:
        scenes = [json.loads(m.data) for _, c, m in make_reader(f).iter_messages()
                  if c.topic == "/scene"]
    assert scenes
    drawn = [e["id"] for e in scenes[0]["entities"] if e["id"].startswith("body/")]
    assert drawn == [f"body/{b.name}" for b in load_model(ROBOT).bodies]


def _rewrite(ssp: Path, out: Path, scene_robot: str | None, drop: str | None) -> None:
    """A copy of the archive whose [scene] robot names `scene_robot`, without member `drop`."""
    import zipfile

    with zipfile.ZipFile(ssp) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            if item.filename == drop:
                continue
            data = src.read(item.filename)
            if item.filename == "SystemStructure.ssd" and scene_robot is not None:
                data = data.replace(b'"robot": "resources/robot.xml"',
                                    f'"robot": "{scene_robot}"'.encode())
            dst.writestr(item, data)


def test_a_robot_ssp_whose_robot_file_is_gone_or_outside_is_one_line(tmp_path) -> None:
    """An archive damaged by hand: its robot file missing, or named outside the archive, is
    one line naming it, exit 2, before any FMU runs."""
    proc = fivebar("export-ssp", "--robot", str(ROBOT), "--out", "s.ssp", cwd=tmp_path,
                   cache=tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr
    for name, scene_robot, drop, words in (
            ("missing.ssp", None, "resources/robot.xml",
             ["the scene's robot file 'resources/robot.xml' is not in the archive"]),
            ("outside.ssp", "../robot.xml", None,
             ["the scene's robot file '../robot.xml' climbs out of the archive"])):
        _rewrite(tmp_path / "s.ssp", tmp_path / name, scene_robot, drop)
        proc = fivebar("run", name, "--out", "run.mcap", cwd=tmp_path, cache=tmp_path / "cache")
        assert proc.returncode == 2, proc.stderr
        (line,) = proc.stderr.strip().splitlines()
        assert line.startswith(f"error: {name}: ") and all(w in line for w in words), line
        assert not (tmp_path / "run.mcap").exists()

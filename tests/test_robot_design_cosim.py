"""The robot robust design's certified bound checked by co-simulation (design/robot_runs.py,
cosim/pipeline/robust_vertices.py), as the five-bar's robust design checks its own: the
designed gains in closed loop with the robot's native FMUs at the nominal plant and the
vertices of the parameter box (the plant perturbed, the controller nominal, both read back
from the instances), max |e|_2 on the settle window within the certified bound; a run above
it fails the design loudly (exit 3, one line naming the plant, the controller unchanged)."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from design.robot_mismatch import RobotMismatch, RobotParameterBox
from design.robot_runs import N_RUNS, RUN_SEED, run_points

ROOT = Path(__file__).resolve().parents[1]
THREERRR = ROOT / "fmu_src" / "robots" / "threerrr.xml"
ROBUST = ["--method", "robust", "--uncertainty", "platform.mass=±10%"]


def _compiler() -> None:
    from fmu_src.native.build import NoCompilerError, compiler_command

    try:
        compiler_command()
    except NoCompilerError:
        pytest.skip("no C compiler: the robot co-simulations would run the pythonfmu FMUs "
                    "(minutes per run)")


@pytest.fixture(scope="module")
def runner_dir():
    """The robot's cached native FMUs (built once per source version)."""
    _compiler()
    from cosim.pipeline.robust_vertices import robot_vertex_runner

    return robot_vertex_runner(THREERRR).fmu_dir


def _controller(runner_dir: Path, tmp: Path) -> Path:
    fmu = tmp / "ThreeRRRController.fmu"
    shutil.copyfile(runner_dir / "ThreeRRRController.fmu", fmu)
    return fmu


def test_the_3rrr_robust_bound_holds_at_every_co_simulated_plant(tmp_path, capsys,
                                                                runner_dir) -> None:
    from cosim.cli import main

    fmu, out = _controller(runner_dir, tmp_path), tmp_path / "design.json"
    code = main(["design", "--robot", str(THREERRR), *ROBUST, "--controller", str(fmu),
                 "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    record = json.loads(out.read_text())
    measured, bound = record["measured"], record["certified_bound"]
    assert measured is not None and measured["fmus"] == "native"
    assert measured["certified_bound_rad"] == bound
    runs = measured["runs"]
    # the nominal plant and the box's two vertices, each held by the plant instance, the
    # controller keeping the file's model (0.8 kg)
    assert [r["d"] for r in runs] == [[0.0], [-0.1], [0.1]]
    for r in runs:
        mass = 0.8 * (1.0 + r["d"][0])
        assert r["failure"] is None
        assert r["plant_received"] == {"plant.platform.mass": mass,
                                       "controller.platform.mass": 0.8}
        assert 0.0 < r["max_error_rad"] <= bound
        assert r["max_error_component_rad"] < 0.05  # the error box held on the window
    # the mismatch shows: the perturbed plants settle with a larger error than the nominal
    # one (whose floor is the 1 ms hold alone)
    assert min(runs[1]["max_error_rad"], runs[2]["max_error_rad"]) > 10 * runs[0]["max_error_rad"]
    assert measured["window_s"] == [10.0, 20.0]
    # the report gives every run's measured error against the certified bound
    assert f"against the certified {bound:.4g} rad" in captured.out
    for name in ("nominal", "platform.mass -10%", "platform.mass +10%"):
        assert f"    {name}: " in captured.out and "within" in captured.out
    assert "wrote the gains into" in captured.out


def test_a_run_above_the_certified_bound_fails_the_design_loudly(tmp_path, capsys,
                                                                 runner_dir) -> None:
    """The runner co-simulates weaker gains than the designed ones (Kp / 100, Kv / 10): the
    measured error on the window is far above the certificate, which the design must say
    (exit 3, the plant and both figures) and then write nothing."""
    import argparse

    from cosim.pipeline.robust_vertices import robot_vertex_runner
    from design.command import add_design_arguments, run_design

    def weakened(robot):
        real = robot_vertex_runner(robot)

        def run(kp, kv, names, vertices, nominal, *, ki=None, extra=()):
            return real(np.asarray(kp) / 100.0, np.asarray(kv) / 10.0, names, vertices,
                        nominal, ki=ki, extra=extra)
        return run

    fmu, out = _controller(runner_dir, tmp_path), tmp_path / "design.json"
    before = hashlib.sha256(fmu.read_bytes()).hexdigest()
    parser = argparse.ArgumentParser()
    add_design_arguments(parser)
    args = parser.parse_args(["--robot", str(THREERRR), *ROBUST, "--controller", str(fmu),
                              "--out", str(out)])
    code = run_design(args, None, weakened)
    err = capsys.readouterr().err
    assert code == 3, err
    line = next(x for x in err.splitlines() if "certified bound" in x)
    assert "co-simulation of its certified bound" in line
    assert "vertex 0 (platform.mass=0.8): measured max |e|_2 = " in line
    measured = float(line.split("measured max |e|_2 = ")[1].split()[0])
    bound = float(line.split("exceeds the certified bound ")[1].split()[0])
    assert measured > bound
    assert f"{fmu} was not changed" in err
    assert hashlib.sha256(fmu.read_bytes()).hexdigest() == before and not out.exists()


def _box(p: int) -> RobotParameterBox:
    return RobotParameterBox(tuple((f"b{k}.mass", 0.1 * (k + 1)) for k in range(p)))


def _mismatch(box: RobotParameterBox, extremes: np.ndarray | None) -> RobotMismatch:
    zero = np.zeros((4, 2))
    return RobotMismatch(box, zero, 0.0, (0.05, 0.2), 0, zero, 0.0, extreme_points=extremes)


def test_few_vertices_are_all_run_and_many_are_sampled_with_the_extremes_first() -> None:
    # 2^3 = 8 <= N_RUNS: the nominal plant and every vertex
    box = _box(3)
    points, which = run_points(_mismatch(box, None))
    assert len(points) == 9 and not points[0].any()
    assert {tuple(r) for r in points[1:]} == {tuple(r) for r in box.vertices()}
    assert "the 8 vertices" in which
    # 2^6 = 64 > N_RUNS: the grid's extremes (here an interior point and a vertex) first,
    # then distinct random vertices, seeded: N_RUNS perturbed plants, the same each time
    box = _box(6)
    extremes = np.array([0.5 * box.bounds, -box.bounds])
    points, which = run_points(_mismatch(box, extremes))
    assert len(points) == 1 + N_RUNS and not points[0].any()
    assert np.array_equal(points[1:3], extremes)
    vertices = {tuple(r) for r in box.vertices()}
    rest = [tuple(r) for r in points[3:]]
    assert len(set(rest)) == len(rest) and set(rest) <= vertices
    assert tuple(-box.bounds) not in rest  # already run as an extreme
    assert np.array_equal(points, run_points(_mismatch(box, extremes))[0])
    assert f"seed {RUN_SEED}" in which and "it has 64" in which


def test_the_grid_records_where_delta_and_w_are_extreme() -> None:
    """mismatch_bounds' extreme_points are parameter points of the box at which the grid's
    Delta entries reach their sampled bounds (the five-bar file, two masses)."""
    from design.robot_mismatch import mismatch_at, mismatch_bounds
    from design.robot_reference import JointReference
    from fmu_src.robot.model import load_model

    model = load_model(ROOT / "fmu_src" / "robots" / "fivebar.xml")
    box = RobotParameterBox((("link12.mass", 0.2), ("link22.mass", 0.2)))
    mm = mismatch_bounds(model, box)
    pts = mm.extreme_points
    assert pts is not None and 1 <= len(pts) <= 2 * 4 + 2
    assert np.all(np.abs(pts) <= box.bounds + 1e-15)
    assert len({tuple(r) for r in pts}) == len(pts)
    # at the reference (zero error), the first extreme's plant has a Delta within the
    # grid's bounds: a point of the box, not of some other set
    q, qd, qdd = JointReference(model)(0.0)
    act, pas = list(model.actuated), list(model.passive)
    delta, _ = mismatch_at(model, box.plant(model, pts[0]), q[act], qd[act], qdd[act], q[pas])
    lo, hi = mm.grid_delta_bounds[:, 0], mm.grid_delta_bounds[:, 1]
    assert np.all(delta.ravel() >= lo - 1e-9) and np.all(delta.ravel() <= hi + 1e-9)


def test_without_a_compiler_the_runs_take_the_pythonfmu_fmus_and_say_so(tmp_path,
                                                                        monkeypatch) -> None:
    """No native FMUs (MissingToolError from the native build): the runner is the pythonfmu
    FMUs' (their cache entry), and a line says so; a build that fails otherwise is one
    SpecificationError line."""
    import cosim.pipeline.designed_fmus as designed
    from cosim.errors import CosimError, MissingToolError
    from cosim.pipeline.robust_vertices import robot_fmu_dir
    from design.errors import SpecificationError

    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path / "cache"))
    real = designed.ensure_robot_fmus

    def no_native(robot, say=print, native=False):
        if native:
            raise MissingToolError("no C compiler (cc, gcc or clang) on PATH")
        return real(robot, say, native=False)

    monkeypatch.setattr(designed, "ensure_robot_fmus", no_native)
    said: list[str] = []
    fmu_dir, backend = robot_fmu_dir(THREERRR, said.append)
    assert backend == "pythonfmu"
    assert (fmu_dir / "ThreeRRRPlant.fmu").is_file() and (fmu_dir / "scenario.toml").is_file()
    assert not fmu_dir.name.startswith("native-")
    assert any("no C compiler" in s and "pythonfmu FMUs" in s for s in said)

    def broken(robot, say=print, native=False):
        raise CosimError("the build of robot ThreeRRR made nothing")

    monkeypatch.setattr(designed, "ensure_robot_fmus", broken)
    with pytest.raises(SpecificationError, match="could not be built: the build of robot"):
        robot_fmu_dir(THREERRR, said.append)

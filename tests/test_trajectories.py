"""Reference kinds (circle, waypoints, joint, external), the trajectory FMU and the feasibility
check before a run: derivatives against finite differences, the closure of the desired
posture, the two back-ends to the bit, the pick-and-place path tracked and run through the
trajectory FMU, infeasible paths refused with the place named."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmu_helpers import Instance
from independent_model import P_ASYM, REF_ASYM, REFERENCE_PARAMETERS_ASYM, tips
from native_helpers import native_dir  # noqa: F401  (fixture)

from cosim.execution import Execution
from cosim.observers.memory import MemoryRecorder
from cosim.scenario import load_scenario, with_overrides
from cosim.system import build_system, open_archives
from fmu_src.model import kinematics as k
from fmu_src.model import reference
from fmu_src.model.errors import SingularConfiguration, UnreachablePose
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference_parameters import path_parameters
from fmu_src.model.trajectory import WaypointPath, load_waypoints, quintic_blend

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "cosim" / "scenarios"
PICK = SCENARIOS / "pick_and_place.toml"
PICK_EXTERNAL = SCENARIOS / "pick_and_place_external.toml"
# P_ASYM's workspace around REF_ASYM's centre: task-space waypoints, and the same points'
# inverse kinematics as joint-space ones (chain 1 elbow-left, chain 2 elbow-right)
TASK_ASYM = WaypointPath((0.3, 1.1, 2.0, 3.2), ((0.005, 0.2), (0.03, 0.185), (0.02, 0.225),
                                               (-0.02, 0.205)))
JOINT_ASYM = WaypointPath(
    TASK_ASYM.times,
    tuple((k.chain_inverse_kinematics(P_ASYM, 1, x, y, "left")[0],
           k.chain_inverse_kinematics(P_ASYM, 2, x, y, "right")[0]) for x, y in TASK_ASYM.points),
    "joint")
PATHS = {"circle": REF_ASYM, "waypoints": TASK_ASYM, "joint": JOINT_ASYM}
TASK = ("x_d", "y_d", "vx_d", "vy_d", "ax_d", "ay_d")
JOINT = ("theta11_d", "theta21_d", "omega11_d", "omega21_d", "alpha11_d", "alpha21_d")


def derivative(f, t: float, h: float = 1e-4) -> np.ndarray:
    """Fourth-order central difference of the vector function f at t."""
    return (-np.asarray(f(t + 2 * h)) + 8 * np.asarray(f(t + h)) - 8 * np.asarray(f(t - h))
            + np.asarray(f(t - 2 * h))) / (12 * h)


def interior_times(path, n: int = 23) -> np.ndarray:
    """Times away from the waypoints (where the third derivative jumps) and inside the path."""
    if isinstance(path, WaypointPath):
        out = []
        for t0, t1 in zip(path.times, path.times[1:], strict=False):
            out += list(np.linspace(t0, t1, n + 2)[1:-1])
        return np.array(out)
    return np.linspace(0.0, 2 * math.pi / path.angular_rate, n)


# ------------------------------------------------------------------ the paths themselves
def test_the_quintic_rests_at_every_waypoint_and_reaches_it_exactly() -> None:
    assert quintic_blend(0.0) == (0.0, 0.0, 0.0) and quintic_blend(1.0) == (1.0, 0.0, 0.0)
    for t, point in zip(TASK_ASYM.times, TASK_ASYM.points, strict=True):
        pos, vel, acc = TASK_ASYM.evaluate(t)
        assert pos == point and vel == (0.0, 0.0) and acc == (0.0, 0.0)
        for eps in (-1e-9, 1e-9):  # continuous through it, to first order in eps
            near = TASK_ASYM.evaluate(t + eps)
            assert max(abs(a - b) for a, b in zip(near[0], point, strict=True)) < 1e-12
            assert max(map(abs, near[1] + near[2])) < 1e-6
    # at rest before the first and after the last arrival
    assert TASK_ASYM.evaluate(0.0) == (TASK_ASYM.points[0], (0.0, 0.0), (0.0, 0.0))
    assert TASK_ASYM.evaluate(9.0) == (TASK_ASYM.points[-1], (0.0, 0.0), (0.0, 0.0))


@pytest.mark.parametrize("kind", sorted(PATHS))
def test_each_kind_rates_and_accelerations_match_finite_differences(kind: str) -> None:
    """Joint and task space, both derivatives, on the asymmetric robot (REF_ASYM has rate 1.7
    rad/s and phase 0.4 rad): the analytic values against fourth-order differences of the
    positions (then of the rates), to 1e-7 of each quantity's size along the path."""
    ref = PATHS[kind]

    def both(t: float) -> np.ndarray:
        task, joint = reference.task_and_joint(P_ASYM, ref, t)
        return np.array(task + joint)

    times = interior_times(ref)
    values = np.array([both(t) for t in times])
    fd = np.array([derivative(both, t) for t in times])
    scale = np.abs(values).max(axis=0)
    for pos, rate in ((0, 2), (1, 3), (6, 8), (7, 9)):  # x, y, th11, th21 -> their rates
        assert np.abs(fd[:, pos] - values[:, rate]).max() <= 1e-7 * scale[rate], (kind, pos)
    for rate, acc in ((2, 4), (3, 5), (8, 10), (9, 11)):
        assert np.abs(fd[:, rate] - values[:, acc]).max() <= 1e-7 * scale[acc], (kind, rate)
    assert scale[[2, 3, 8, 9, 4, 5, 10, 11]].min() > 1e-3  # the path does move
    # the desired posture closes at round-off, and its end effector is the task-space point
    for t, row in zip(times, values, strict=True):
        th12, th22 = k.passive_angles(P_ASYM, row[6], row[7], "up")
        e = tips(P_ASYM, (row[6], row[7], th12, th22))
        assert np.abs(e[:2] - e[2:]).max() < 2e-16 * 4, (kind, t)
        assert np.abs(e[:2] - row[:2]).max() < 1e-15, (kind, t)


def test_waypoint_files_csv_and_toml_give_the_same_path(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_text("t,x,y\n0.3,0.005,0.2\n1.1,0.03,0.185\n")
    (tmp_path / "a.toml").write_text('space = "task"\nwaypoints = [[0.3, 0.005, 0.2], '
                                     "[1.1, 0.03, 0.185]]\n")
    assert load_waypoints(tmp_path / "a.csv") == load_waypoints(tmp_path / "a.toml")
    (tmp_path / "b.csv").write_text("t,x,y\n1.0,0.0,0.2\n0.5,0.0,0.19\n")
    with pytest.raises(Exception, match="waypoint 2 arrives at t = 0.5 s, not after waypoint 1"):
        load_waypoints(tmp_path / "b.csv")


# ------------------------------------------------------------------ the FMUs
def _controller(fmu: Path, kind: str, values: dict) -> Instance:
    inst = Instance(fmu)
    inst.fmu.setString([inst.vr["reference_kind"]], [kind])
    inst.initialise(**values)
    return inst


def _kind_values(kind: str) -> dict:
    if kind == "circle":
        return dict(REFERENCE_PARAMETERS_ASYM)
    return {k: v for k, v in path_parameters(PATHS[kind]).items() if k != "reference_kind"}


@pytest.mark.parametrize("kind", sorted(PATHS))
def test_trajectory_fmus_output_the_model_reference_in_both_back_ends(
        kind: str, fmu_dir: Path, native_dir: Path) -> None:  # noqa: F811
    values = {**P_ASYM.as_dict(), **_kind_values(kind)}
    for directory in (fmu_dir, native_dir):
        inst = _controller(directory / "FiveBarTrajectory.fmu", kind, values)
        t = 0.0
        for h in (0.25, 0.5, 0.35, 0.9, 1.3):
            task, joint = reference.task_and_joint(P_ASYM, PATHS[kind], t)
            assert inst.get(*TASK, *JOINT) == [*task, *joint], (directory, kind, t)
            inst.step(h)
            t += h
        inst.close()


@pytest.mark.parametrize("kind", ["waypoints", "joint", "external"])
def test_controller_kinds_equal_in_both_back_ends_and_external_equals_internal(
        kind: str, fmu_dir: Path, native_dir: Path) -> None:  # noqa: F811
    """The same measured states and times give the same torques, pythonfmu and native (to
    round-off: the native M~, V~ are generated from fivebar.xml); the
    external kind fed with the trajectory's joint outputs gives the internal kind's torque."""
    path = JOINT_ASYM if kind == "joint" else TASK_ASYM
    internal = "joint" if kind == "joint" else "waypoints"
    names = ("tau1", "tau2", "theta11_ref", "omega21_ref", "error1", "u2", "x_ref", "y_ref")
    runs = {}
    for directory in (fmu_dir, native_dir):
        rng = np.random.default_rng(5)  # the same measurements for both back-ends
        values = {**P_ASYM.as_dict(), **_kind_values(internal)} if kind != "external" else \
            dict(P_ASYM.as_dict())
        inst = _controller(directory / "FiveBarController.fmu", kind, values)
        rows, t = [], 0.0
        for h in (0.3, 0.45, 0.6, 0.8, 1.1):
            qd, qd_dot, qd_ddot = reference.desired_active(P_ASYM, path, t)
            measured = {"theta11": qd[0] + rng.normal(scale=0.02),
                        "theta21": qd[1] + rng.normal(scale=0.02),
                        "omega11": rng.normal(scale=0.1), "omega21": rng.normal(scale=0.1)}
            if kind == "external":
                measured.update(dict(zip(JOINT, (*qd, *qd_dot, *qd_ddot), strict=True)))
            inst.set(**measured)
            rows.append(inst.get(*names))
            inst.step(h)
            t += h
        inst.close()
        runs[directory] = np.array(rows)
    # the native controller's M~, V~ are generated from fivebar.xml: equal to round-off
    assert np.allclose(runs[native_dir], runs[fmu_dir], rtol=1e-12, atol=1e-15)
    if kind == "external":  # against the internal kind on the same inputs (torques bitwise)
        rng = np.random.default_rng(5)
        inst = _controller(fmu_dir / "FiveBarController.fmu", "waypoints",
                           {**P_ASYM.as_dict(), **_kind_values("waypoints")})
        t = 0.0
        for row, h in zip(runs[fmu_dir], (0.3, 0.45, 0.6, 0.8, 1.1), strict=True):
            qd = reference.desired_active(P_ASYM, path, t)[0]
            inst.set(theta11=qd[0] + rng.normal(scale=0.02), theta21=qd[1] + rng.normal(
                scale=0.02), omega11=rng.normal(scale=0.1), omega21=rng.normal(scale=0.1))
            got = np.array(inst.get(*names))
            assert np.array_equal(got[:6], row[:6])
            assert np.abs(got[6:] - row[6:]).max() < 1e-15  # E: path point vs FK of q~d
            inst.step(h)
            t += h
        inst.close()


def test_external_inputs_that_are_not_finite_are_refused_by_name(
        fmu_dir: Path, native_dir: Path) -> None:  # noqa: F811
    for directory in (fmu_dir, native_dir):
        inst = _controller(directory / "FiveBarController.fmu", "external", {})
        inst.set(omega21_d=math.nan)
        with pytest.raises(Exception):  # noqa: B017 - fmpy's error type differs per back-end
            inst.get("tau1")
        assert "external reference input omega21_d = nan is not finite" in inst.messages()
        # not closed: freeing a pythonfmu instance whose slave raised can crash a later
        # garbage collection (pythonfmu 0.7.0; see fmu_helpers.Instance.discard)


# ------------------------------------------------------------------ runs
def record(scenario_file: Path, fmu_dir: Path, overrides: list[str], names: list[str]):
    scenario = with_overrides(load_scenario(scenario_file, fmu_dir=fmu_dir), overrides)
    plan = build_system(scenario, open_archives(scenario), observe_all=True)
    recorder = MemoryRecorder(names)
    result = Execution(scenario, plan, [recorder], log_printer=None).run()
    assert result.error is None, result.error
    return recorder


def gain_overrides(kp, kv) -> list[str]:
    return [f"controller.{m}[{i},{j}]={K[i - 1][j - 1]!r}" for m, K in (("Kp", kp), ("Kv", kv))
            for i in (1, 2) for j in (1, 2)]


@pytest.fixture(scope="module")
def design_record(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """`fivebar design` for the pick-and-place path (its box, its feasibility check)."""
    import json

    out = tmp_path_factory.mktemp("design") / "design.json"
    result = fivebar("design", "--reference", str(SCENARIOS / "pick_and_place.csv"),
                     "--restrictions", "exact", "--out", str(out), cwd=ROOT)
    assert result.returncode == 0, result.stderr
    return json.loads(out.read_text())


@pytest.fixture(scope="module")
def designed_gains(design_record: dict) -> list[str]:
    return gain_overrides(design_record["gains"]["Kp"], design_record["gains"]["Kv"])
RUN_NAMES = ["plant.x_E", "plant.y_E", "plant.theta11", "plant.theta21", "controller.x_ref",
             "controller.y_ref", "controller.tau1", "controller.tau2", "controller.error1"]


@pytest.mark.parametrize("back_end", ["pythonfmu", "native"])
def test_pick_and_place_is_tracked_and_the_trajectory_fmu_run_equals_the_internal_one(
        back_end: str, fmu_dir: Path, native_dir: Path,  # noqa: F811
        designed_gains: list[str]) -> None:
    """Four waypoints, rest at each, gains designed by `fivebar design` for this path: after
    the first second the end effector stays within 1e-4 m of the path; the same path from
    FiveBarTrajectory through the controller's external inputs gives the same run to 1e-12."""
    directory = fmu_dir if back_end == "pythonfmu" else native_dir
    GAINS = designed_gains  # noqa: N806
    internal = record(PICK, directory, GAINS, RUN_NAMES)
    path = load_waypoints(SCENARIOS / "pick_and_place.csv")
    assert len(path.times) == 4
    t = internal.t
    ex = np.array([reference.desired_point(FiveBarParameters(), path, s) for s in t])
    assert np.abs(ex[:, 0] - internal["controller.x_ref"]).max() < 1e-12  # the path itself
    err = np.hypot(internal["plant.x_E"] - ex[:, 0], internal["plant.y_E"] - ex[:, 1])
    assert err[t >= 1.0].max() < 1e-4
    assert np.ptp(internal["plant.x_E"]) > 0.05  # it did move from point to point
    external = record(PICK_EXTERNAL, directory, GAINS, RUN_NAMES)
    for name in RUN_NAMES:
        assert np.abs(internal[name] - external[name]).max() <= 1e-12, name


# ------------------------------------------------------------------ infeasible paths
def fivebar(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd,
                          capture_output=True, text=True)


INFEASIBLE = {
    "unreachable waypoint": (
        PICK, "t,x,y\n0.0,-0.03,0.17\n1.5,0.03,0.17\n2.5,0.31,0.05\n4.5,-0.03,0.22\n", [],
        "waypoint 3 (t = 2.5 s, x = 0.31 m, y = 0.05 m) is outside the workspace of chain 1"),
    "waypoint at a singularity": (
        PICK, "t,x,y\n0.0,-0.03,0.17\n1.5,0.12,0.255\n3.0,-0.03,0.22\n", [
            "controller.singularity_threshold=0.01"],
        "waypoint 2 (t = 1.5 s, x = 0.12 m, y = 0.255 m) is at a parallel singularity "
        "(|sin(theta12 - theta22)| = 0.0531, below 0.06)"),
    "waypoints above the torque limit": (
        PICK, None, ["controller.tau_max=0.01"],
        "the torque on tau1 would be 0.0245 N.m, above its limit 0.01 N.m"),
    "joint path through a singularity": (
        PICK, "t,theta11,theta21\n0.0,3.092805076372156,0.39813197523411653\n"
              "2.0,1.3,1.9\n", [],  # th11 = th21 on the way: the elbows meet
        "the path at t = 1.344 s (theta11 = 1.663 rad, theta21 = 1.596 rad) is at a parallel "
        "singularity"),
    "circle out of the workspace": (
        PICK, None, ["controller.reference_kind=circle", "controller.radius=0.2"],
        "the reference circle (centre (0.0, 0.19) m, radius 0.2 m) leaves the workspace"),
    "circle above the torque limit": (
        PICK, None, ["controller.reference_kind=circle", "controller.angular_rate=30",
                     "controller.tau_max=0.2"],
        "the torque on tau1 would be"),
    "trajectory instance unreachable": (
        PICK_EXTERNAL, "t,x,y\n0.0,0.0,0.3\n1.0,-0.03,0.17\n", [],
        "trajectory: the reference is not feasible, nothing was run: waypoint 1 (t = 0 s, "
        "x = 0 m, y = 0.3 m) is outside the workspace of chain 1"),
}


@pytest.mark.parametrize("case", sorted(INFEASIBLE))
def test_infeasible_paths_are_refused_before_the_run_with_the_place_named(
        case: str, tmp_path: Path, fmu_dir: Path) -> None:
    scenario, csv, overrides, expected = INFEASIBLE[case]
    shutil.copy2(scenario, tmp_path / scenario.name)
    (tmp_path / "pick_and_place.csv").write_text(
        csv if csv else (SCENARIOS / "pick_and_place.csv").read_text())
    if csv and csv.startswith("t,theta11"):
        text = (tmp_path / scenario.name).read_text().replace('kind = "waypoints"',
                                                              'kind = "joint"')
        (tmp_path / scenario.name).write_text(text)
    sets = [a for o in overrides for a in ("--set", o)]
    out = tmp_path / "run.mcap"
    result = fivebar("run", str(tmp_path / scenario.name), "--fmu-dir", str(fmu_dir), "--out",
                     str(out), *sets, cwd=ROOT)
    assert result.returncode == 2, result.stderr
    assert expected in result.stderr, result.stderr
    assert "Traceback" not in result.stderr and not out.exists()
    assert len(result.stderr.strip().splitlines()) == 1


def test_the_controller_itself_refuses_a_path_it_cannot_follow_in_both_back_ends(
        fmu_dir: Path, native_dir: Path) -> None:  # noqa: F811
    """Without the master's check (another host): exitInitializationMode fails, naming the
    place, with the same message from both back-ends."""
    bad = WaypointPath((0.0, 1.0, 2.0), ((0.005, 0.2), (0.03, 0.185), (0.3, 0.2)))
    messages = []
    for directory in (fmu_dir, native_dir):
        inst = Instance(directory / "FiveBarController.fmu")
        inst.fmu.setString([inst.vr["reference_kind"]], ["waypoints"])
        inst.enter()
        inst.set(**{**P_ASYM.as_dict(), **{k: v for k, v in path_parameters(bad).items()
                                           if k != "reference_kind"}})
        with pytest.raises(Exception):  # noqa: B017
            inst.exit()
        messages.append(inst.messages())  # not closed, as above
    assert "waypoint 3 (t = 2 s, x = 0.3 m, y = 0.2 m) is outside the workspace of chain" \
        in messages[0]
    line = [m for m in messages[0].splitlines() if "outside the workspace" in m][0]
    assert line.split(": ", 1)[1] in messages[1]


def test_model_checks_name_the_place() -> None:
    with pytest.raises(UnreachablePose, match=r"waypoint 2 \(t = 1.1 s, x = 0.4 m"):
        reference.check_path_reachable(P_ASYM, WaypointPath((0.3, 1.1), ((0.005, 0.2),
                                                                         (0.4, 0.2))))
    through = WaypointPath((0.0, 2.0), ((2.2, 0.9), (1.5, 1.5)), "joint")
    with pytest.raises(SingularConfiguration, match=r"waypoint 2 \(t = 2 s, theta11 = 1.5 rad, "
                       r"theta21 = 1.5 rad\) cannot be assembled: .* coincide"):
        reference.check_path_reachable(FiveBarParameters(), through)


# ------------------------------------------------------------------ the design follows it
def test_design_boxes_follow_the_reference(design_record: dict) -> None:
    """A waypoint reference gets the box of its own range (and the initial state), and the
    robust polytope samples its whole span; the circle keeps the paper's box and period."""
    from design.config import PAPER_INITIAL_ACTIVE, Box
    from design.reference import BOX_PAD, reference_box
    from design.uncertainty import reference_times

    path = load_waypoints(SCENARIOS / "pick_and_place.csv")
    p = FiveBarParameters()
    box = reference_box(path, p, PAPER_INITIAL_ACTIVE)
    qd = np.array([reference.desired_active(p, path, t)[0]
                   for t in np.linspace(path.start_time, path.end_time, 2001)])
    for j, name in enumerate(("th11", "th21")):
        lo, hi = getattr(box, name)
        want_lo = min(qd[:, j].min(), PAPER_INITIAL_ACTIVE[j]) - BOX_PAD
        want_hi = max(qd[:, j].max(), PAPER_INITIAL_ACTIVE[j]) + BOX_PAD
        assert abs(lo - want_lo) < 1e-6 and abs(hi - want_hi) < 1e-6, name
    assert box != Box() and reference_box(reference.CircleReference(), p,
                                          PAPER_INITIAL_ACTIVE) == Box()
    # and `fivebar design --reference` designed on that box
    assert design_record["restrictions"]["box"]["th11"] == list(box.th11)
    assert design_record["restrictions"]["box"]["th21"] == list(box.th21)
    times = reference_times(path, 50)
    assert times[0] == path.start_time and times[-1] == path.end_time
    assert reference_times(reference.CircleReference(angular_rate=2.0), 4)[-1] == \
        pytest.approx(0.75 * math.pi)


def test_design_refuses_an_infeasible_reference_naming_the_place(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y\n0,0,0.19\n1,0.4,0.1\n")
    result = fivebar("design", "--reference", str(bad), "--out", str(tmp_path / "d.json"),
                     cwd=ROOT)
    assert result.returncode == 2
    assert "waypoint 2 (t = 1 s, x = 0.4 m, y = 0.1 m) is outside the workspace of chain 1" \
        in result.stderr
    assert not (tmp_path / "d.json").exists() and "Traceback" not in result.stderr


# ------------------------------------------------------------------ plot
def test_plot_draws_the_reference_path_and_the_task_and_joint_errors(
        tmp_path: Path, fmu_dir: Path) -> None:
    from cosim import runner
    from cosim.plot import plot_file, task_space_error
    from cosim.runlog import read_run

    scenario = with_overrides(load_scenario(PICK, fmu_dir=fmu_dir), stop_time=2.0)
    assert runner.run(scenario, tmp_path / "pick.mcap", progress=False).result.ok
    written, skipped, _ = plot_file(tmp_path / "pick.mcap", tmp_path / "figures")
    assert {p.name for p in written} >= {"end_effector.png", "task_and_joint_errors.png"}
    assert not skipped
    t, err, unit = task_space_error(read_run(tmp_path / "pick.mcap"))
    rec = record(PICK, fmu_dir, ["controller.tau_max=0.5"], RUN_NAMES)  # the same run
    n = len(t)
    want = np.hypot(rec["plant.x_E"] - rec["controller.x_ref"],
                    rec["plant.y_E"] - rec["controller.y_ref"])[:n]
    assert unit == "m" and n == 2001 and np.abs(err - want).max() < 1e-15
    assert 1e-7 < err.max() < 1e-4  # what the figure shows: the path is tracked, not exactly


# ------------------------------------------------------------------ carrying the reference
@pytest.mark.parametrize("native", [False, True])
def test_build_reference_carries_the_waypoints_as_the_default_reference(
        tmp_path: Path, native: bool) -> None:
    import zipfile

    from fmpy import read_model_description

    csv = SCENARIOS / "pick_and_place.csv"
    result = fivebar("build", "--out", str(tmp_path), "--reference", str(csv),
                     *(["--native"] if native else []), cwd=ROOT)
    assert result.returncode == 0, result.stderr
    path = load_waypoints(csv)
    for name in ("FiveBarController.fmu", "FiveBarTrajectory.fmu"):
        fmu = tmp_path / name
        with zipfile.ZipFile(fmu) as z:
            assert load_waypoints_text(z.read("resources/reference.csv").decode()) == path
        starts = {v.name: v.start for v in read_model_description(str(fmu)).modelVariables}
        assert starts["reference_kind"] == "waypoints" and starts["waypoint_count"] == "4"
        assert float(starts["waypoint_x[3]"]) == path.points[2][0]
        inst = Instance(fmu)  # nothing set: the carried path is the reference
        inst.initialise()
        inst.step(2.25)
        out = "x_ref" if name == "FiveBarController.fmu" else "x_d"
        assert inst.get(out)[0] == path.point(2.25)[0]
        inst.close()
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x\n0,1\n")
    refused = fivebar("build", "--out", str(tmp_path / "none"), "--reference", str(bad),
                      cwd=ROOT)
    assert refused.returncode == 2 and "header t,x must be t,x,y" in refused.stderr
    assert not (tmp_path / "none").exists()


def load_waypoints_text(text: str) -> WaypointPath:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "r.csv").write_text(text)
        return load_waypoints(Path(tmp) / "r.csv")


def test_the_reference_table_of_a_scenario_is_checked(tmp_path: Path) -> None:
    from cosim.errors import ScenarioError
    from cosim.scenario import parse_scenario

    base = {"instances": {"controller": {"fmu": "C.fmu"}, "other": {"fmu": "O.fmu"}}}

    def parse(table: dict, params: dict | None = None):
        data = {**base, "reference": table}
        if params:
            data["instances"] = {**base["instances"], "controller": {"fmu": "C.fmu",
                                                                     "parameters": params}}
        return parse_scenario(data, path=tmp_path / "s.toml")

    spec = parse({"kind": "waypoints", "waypoints": [[0.0, 0.0, 0.19], [1.0, 0.01, 0.2]]})
    assert spec.instance("controller").parameters["waypoint_y[2]"] == 0.2
    assert spec.instance("controller").parameters["reference_kind"] == "waypoints"
    assert "reference_kind" not in spec.instance("other").parameters
    circle = parse({"kind": "circle", "radius": 0.02, "instances": ["controller", "other"]})
    assert circle.instance("other").parameters == {"reference_kind": "circle", "radius": 0.02}
    for table, params, message in (
            ({"kind": "spiral"}, None, "kind = 'spiral' must be one of circle, waypoints"),
            ({"kind": "waypoints"}, None, "needs either file"),
            ({"kind": "joint", "radius": 0.1}, None, "radius do(es) not apply to kind"),
            ({"kind": "external", "instances": ["nobody"]}, None, "no instance named 'nobody'"),
            ({"kind": "waypoints", "file": "missing.csv"}, None, "missing.csv does not exist"),
            ({"kind": "waypoints", "waypoints": [[1.0, 0.0, 0.19], [0.5, 0.0, 0.2]]}, None,
             "waypoint 2 arrives at t = 0.5 s, not after waypoint 1"),
            ({"kind": "circle"}, {"reference_kind": "joint"},
             "controller.reference_kind is given both by [reference] and in")):
        with pytest.raises(ScenarioError, match=re_escape(message)):
            parse(table, params)


def re_escape(text: str) -> str:
    import re

    return re.escape(text)

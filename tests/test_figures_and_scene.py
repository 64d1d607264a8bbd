"""The run's log, its /scene drawing and `fivebar plot`'s figures, checked for their content
on the asymmetric robot (where chain 1 and chain 2 differ in every length): the logged values
against the mechanics, the scene's points against the plant's outputs, and the data each
figure plots (matplotlib Figure objects captured at savefig) against the log."""

from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib.figure
import numpy as np
import pytest
from independent_model import ASYMMETRIC_OVERRIDES, P_ASYM, REF_ASYM, passive_rates, tips
from mcap.reader import make_reader

from cosim.cli import main as fivebar
from cosim.runlog import read_run
from cosim.runner import run
from cosim.scenario import load_scenario, with_overrides

SCENARIO = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
STOP, STEP, SCENE_RATE = 2.0, 1e-3, 25.0  # the shipped scenario draws 25 scenes per second
ANGLES = ("theta11", "theta21", "theta12", "theta22")


@pytest.fixture(scope="module")
def asymmetric_run(tmp_path_factory, fmu_dir: Path, controller_fmu: Path) -> Path:
    scenario = with_overrides(load_scenario(SCENARIO, fmu_dir=fmu_dir), ASYMMETRIC_OVERRIDES,
                              stop_time=STOP)
    out = tmp_path_factory.mktemp("asym") / "run.mcap"
    # JSON: the scene is read as text below; tests/test_cosim_binlog.py shows that the
    # protobuf log (the default) draws the same scene
    outcome = run(scenario, out, background_log=False, progress=False, log_encoding="json")
    assert outcome.result.error is None, outcome.result.error
    return out


@pytest.fixture(scope="module")
def log(asymmetric_run: Path):
    return read_run(asymmetric_run)


def at(topic, t_ns: int) -> dict:
    return topic.rows[topic.log_times.index(t_ns)]


# ------------------------------------------------------------------ logged values
def test_logged_values_obey_the_mechanics_and_the_control_law(log) -> None:
    plant, ctrl = log.topics["/plant"], log.topics["/controller"]
    n = round(STOP / STEP) + 1
    assert plant.count == ctrl.count == n
    for k in range(0, n, 97):
        p, c = plant.rows[k], ctrl.rows[k]
        t = plant.log_times[k] / 1e9
        q = tuple(p[a] for a in ANGLES)
        e = tips(P_ASYM, q)
        assert (p["x_E"], p["y_E"]) == pytest.approx(tuple(e[:2]), abs=1e-15)
        assert math.hypot(*(e[:2] - e[2:])) < 1e-15  # closed with the asymmetric lengths
        assert (p["omega12"], p["omega22"]) == pytest.approx(
            tuple(passive_rates(P_ASYM, q, p["omega11"], p["omega21"])), rel=1e-11, abs=1e-14)
        # the controller measured this point's state and the plant holds its torque
        assert [c[a] for a in ("theta11", "theta21", "omega11", "omega21")] == [
            p[a] for a in ("theta11", "theta21", "omega11", "omega21")]
        assert (p["tau1"], p["tau2"]) == (c["tau1"], c["tau2"])
        assert c["error1"] == pytest.approx(
            math.remainder(c["theta11_ref"] - p["theta11"], 2 * math.pi), abs=1e-15)
        a = REF_ASYM.angular_rate * t + REF_ASYM.phase
        assert (c["x_ref"], c["y_ref"]) == pytest.approx(
            (REF_ASYM.center_x + REF_ASYM.radius * math.cos(a),
             REF_ASYM.center_y + REF_ASYM.radius * math.sin(a)), abs=1e-15)


# ------------------------------------------------------------------ the scene
def scenes(path: Path) -> list[tuple[int, dict]]:
    with open(path, "rb") as f:
        return [(m.log_time, json.loads(m.data)) for _, channel, m in
                make_reader(f).iter_messages(topics=["/scene"])]


def xy(point: dict) -> tuple[float, float]:
    assert point["z"] == 0.0
    return point["x"], point["y"]


def test_scene_draws_the_plants_configuration(asymmetric_run: Path, log) -> None:
    """Bases, elbows and tips of both chains at the plant's angles with the plant's own
    lengths: each chain's elbow is l_i1 from its base and l_i2 from the end effector."""
    plant, ctrl = log.topics["/plant"], log.topics["/controller"]
    drawn = scenes(asymmetric_run)
    assert [t for t, _ in drawn] == [round(i / SCENE_RATE * 1e9) for i in
                                     range(round(STOP * SCENE_RATE) + 1)]
    p_ = P_ASYM
    half = 0.5 * p_.base_distance
    history: list[tuple[float, float]] = []
    for t_ns, scene in drawn:
        entities = {e["id"]: e for e in scene["entities"]}
        assert set(entities) == {"mechanism", "trace", "reference"}
        o = at(plant, t_ns)
        ex, ey = o["x_E"], o["y_E"]
        bases = ((-half, 0.0), (half, 0.0))
        elbows = ((-half + p_.l11 * math.cos(o["theta11"]), p_.l11 * math.sin(o["theta11"])),
                  (half + p_.l21 * math.cos(o["theta21"]), p_.l21 * math.sin(o["theta21"])))
        # the same elbows reached from the end effector down the distal links
        from_tip = ((ex - p_.l12 * math.cos(o["theta12"]), ey - p_.l12 * math.sin(o["theta12"])),
                    (ex - p_.l22 * math.cos(o["theta22"]), ey - p_.l22 * math.sin(o["theta22"])))
        chains = entities["mechanism"]["lines"]
        assert len(chains) == 2
        for i, chain in enumerate(chains):
            assert chain["type"] == 0  # LINE_STRIP base -> elbow -> end effector
            b, a, e = (xy(pt) for pt in chain["points"])
            assert b == pytest.approx(bases[i], abs=1e-15)
            assert a == pytest.approx(elbows[i], abs=1e-12)
            assert a == pytest.approx(from_tip[i], abs=1e-12)
            assert e == pytest.approx((ex, ey), abs=1e-12)
        spheres = [xy(s["pose"]["position"]) for s in entities["mechanism"]["spheres"]]
        np.testing.assert_allclose(spheres, [*bases, *elbows, (ex, ey)], rtol=0, atol=1e-12)
        history.append((ex, ey))
        # the trace is the end effector's path (drawn to 0.1 um)
        trace = [xy(pt) for pt in entities["trace"]["lines"][0]["points"]]
        assert trace[-1] == pytest.approx((ex, ey), abs=1e-7)
        np.testing.assert_allclose(trace, history[-len(trace):], rtol=0, atol=1e-7)
        reference = entities["reference"]
        c = at(ctrl, t_ns)
        assert xy(reference["spheres"][0]["pose"]["position"]) == pytest.approx(
            (c["x_ref"], c["y_ref"]), abs=1e-15)
        circle = [xy(pt) for pt in reference["lines"][0]["points"]]
        radii = [math.hypot(x - REF_ASYM.center_x, y - REF_ASYM.center_y) for x, y in circle]
        assert max(abs(r - REF_ASYM.radius) for r in radii) < 1e-7
    assert len(history) > 10 and math.dist(history[0], history[-1]) > 1e-3  # it moved


# ------------------------------------------------------------------ the figures
@pytest.fixture(scope="module")
def figures(asymmetric_run: Path, tmp_path_factory) -> dict[str, matplotlib.figure.Figure]:
    """`fivebar plot` in process, each Figure captured as it is saved (and still saved)."""
    captured: dict[str, matplotlib.figure.Figure] = {}
    save = matplotlib.figure.Figure.savefig

    def capture(fig, fname, *args, **kwargs):
        captured[Path(fname).name] = fig
        return save(fig, fname, *args, **kwargs)

    out = tmp_path_factory.mktemp("figures")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(matplotlib.figure.Figure, "savefig", capture)
        assert fivebar(["plot", str(asymmetric_run), "--out", str(out)]) == 0
    for name in captured:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return captured


def lines(ax) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {line.get_label(): (np.asarray(line.get_xdata(), dtype=float),
                               np.asarray(line.get_ydata(), dtype=float))
            for line in ax.get_lines()}


def series(log, qualified: str) -> tuple[np.ndarray, np.ndarray]:
    t, v, _ = log.column(qualified)
    return t, v


def same(plotted: tuple[np.ndarray, np.ndarray], expected: tuple[np.ndarray, np.ndarray]):
    np.testing.assert_array_equal(plotted[0], expected[0])
    np.testing.assert_array_equal(plotted[1], expected[1])


def test_the_paper_figures_are_drawn(figures) -> None:
    # the paper's four, and the task-space and joint errors (docs/trajectories.md)
    assert set(figures) == {"fig2_tracking.png", "fig3_torques_closure.png",
                            "tracking_error.png", "end_effector.png",
                            "task_and_joint_errors.png"}


def test_fig2_plots_each_joint_against_its_own_reference(figures, log) -> None:
    axes = figures["fig2_tracking.png"].axes
    assert len(axes) == 2
    for ax, joint in zip(axes, ("11", "21"), strict=True):
        drawn = lines(ax)
        assert set(drawn) == {f"reference theta{joint}_d", f"theta{joint}"}
        same(drawn[f"reference theta{joint}_d"], series(log, f"controller.theta{joint}_ref"))
        same(drawn[f"theta{joint}"], series(log, f"plant.theta{joint}"))
        assert ax.get_ylabel() == f"theta{joint} [rad]"
    # on this robot the references differ: a swapped one would not pass the checks above
    assert np.max(np.abs(series(log, "controller.theta11_ref")[1]
                         - series(log, "controller.theta21_ref")[1])) > 0.5


def test_fig3_plots_the_torques_and_the_closure_residual(figures, log) -> None:
    torques, closure = figures["fig3_torques_closure.png"].axes
    drawn = lines(torques)
    same(drawn["tau1"], series(log, "controller.tau1"))
    same(drawn["tau2"], series(log, "controller.tau2"))
    assert torques.get_ylabel() == "torque [N.m]"
    t, cx = series(log, "plant.constraint_x")
    norm = np.hypot(cx, series(log, "plant.constraint_y")[1])
    per = 100  # 0.1 s windows of 1 ms samples
    n = len(norm) // per
    peaks = norm[: n * per].reshape(n, per).max(axis=1)
    tw, peak = lines(closure)["max |Phi| per 0.1 s"]
    np.testing.assert_allclose(tw, t[: n * per: per] + 0.05, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(peak, np.where(peaks > 0, peaks, np.nan))
    assert closure.get_yscale() == "log" and closure.get_ylabel() == "closure residual |Phi| [m]"
    assert f"{np.max(norm):.3g} m" in closure.get_title()


def test_tracking_error_and_path_figures_plot_the_logged_data(figures, log) -> None:
    (ax,) = figures["tracking_error.png"].axes
    drawn = lines(ax)
    for i in (1, 2):
        t, e = series(log, f"controller.error{i}")
        same(drawn[f"|e{i}|"], (t, np.where(e != 0, np.abs(e), np.nan)))
    assert ax.get_yscale() == "log"
    (ax,) = figures["end_effector.png"].axes
    drawn = lines(ax)
    x, y = series(log, "plant.x_E")[1], series(log, "plant.y_E")[1]
    same(drawn["end effector E"], (x, y))
    same(drawn["reference circle"], (series(log, "controller.x_ref")[1],
                                     series(log, "controller.y_ref")[1]))
    same(drawn["start"], (x[:1], y[:1]))
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [m]", "y [m]")

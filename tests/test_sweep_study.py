"""Study files (cosim/study.py) and the plan made from them: the samples, "±20%" around the
controller's model, the runs' keys, the metrics; bad study files refused with exit 2 before
any cluster is started or task submitted."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cosim import sweep
from cosim.cli import main
from cosim.study import draw, load_study, resolve
from cosim.summary import SummarySpec, metric_values
from cosim.system import open_archives

PAPER = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"


def write(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def scenario_with(tmp_path: Path, fmu_dir: Path, controller_m12: float) -> Path:
    """The paper scenario with its FMUs named absolutely and the controller's model of m12
    set apart from the plant's (the plant keeps its 1.2 kg)."""
    text = PAPER.read_text()
    text = text.replace('fmu = "FiveBarPlant.fmu"', f'fmu = "{fmu_dir / "FiveBarPlant.fmu"}"')
    text = text.replace('fmu = "FiveBarController.fmu"',
                        f'fmu = "{fmu_dir / "FiveBarController.fmu"}"')
    text = text.replace("[instances.controller.parameters]",
                        f"[instances.controller.parameters]\nm12 = {controller_m12!r}")
    return write(tmp_path, text, "scenario.toml")


def test_relative_range_is_around_the_controllers_model_value(tmp_path, fmu_dir) -> None:
    scenario = scenario_with(tmp_path, fmu_dir, controller_m12=1.0)
    study = load_study(write(tmp_path, f'scenario = "{scenario}"\nsamples = 400\nseed = 3\n'
                                       '[vary]\n"plant.m12" = "±20%"\n'))
    study = resolve(study, open_archives(study.scenario))
    values = np.array([s["plant.m12"] for s in draw(study)])
    # uniform on [0.8, 1.2] (controller's 1.0 kg ± 20 %), not on [0.96, 1.44] (plant's 1.2)
    assert values.min() >= 0.8 and values.max() <= 1.2
    assert values.min() < 0.81 and values.max() > 1.19
    assert abs(values.mean() - 1.0) < 0.02


def test_grid_is_the_full_product_and_monte_carlo_is_seeded(tmp_path, fmu_dir) -> None:
    grid = load_study(write(tmp_path, '[vary]\n"plant.m22" = [1.0, 1.2, 1.4]\n'
                                      '"controller.Kp[1,1]" = { min = 1.0, max = 4.0, num = 4 }'
                                      '\n'), fmu_dir=fmu_dir)
    points = draw(grid)
    assert len(points) == 12
    assert {(p["plant.m22"], p["controller.Kp[1,1]"]) for p in points} == {
        (m, k) for m in (1.0, 1.2, 1.4) for k in (1.0, 2.0, 3.0, 4.0)}
    text = ('samples = 50\nseed = {}\n[vary]\n"plant.m22" = [1.0, 1.4]\n'
            '"plant.m11" = {{ mean = 0.8, std = 0.1, min = 0.7, max = 0.85 }}\n'
            '"controller.Kp[1,1]" = {{ min = 1.0, max = 4.0 }}\n')
    a = draw(load_study(write(tmp_path, text.format(1), "a.toml"), fmu_dir=fmu_dir))
    b = draw(load_study(write(tmp_path, text.format(1), "b.toml"), fmu_dir=fmu_dir))
    c = draw(load_study(write(tmp_path, text.format(2), "c.toml"), fmu_dir=fmu_dir))
    assert a == b and a != c and len(a) == 50
    assert {p["plant.m22"] for p in a} == {1.0, 1.4}
    m11 = np.array([p["plant.m11"] for p in a])
    assert m11.min() >= 0.7 and m11.max() <= 0.85 and len(set(m11)) == 50
    kp = np.array([p["controller.Kp[1,1]"] for p in a])
    assert kp.min() >= 1.0 and kp.max() <= 4.0


def test_a_runs_key_follows_its_values_and_its_fmus(tmp_path, fmu_dir) -> None:
    study = load_study(write(tmp_path, '[vary]\n"plant.m22" = [1.0, 1.2]\n'), fmu_dir=fmu_dir)
    plan = sweep.make_plan(study)
    keys = [t.key for t in plan.tasks]
    assert len(set(keys)) == 2
    assert keys == [t.key for t in sweep.make_plan(study).tasks]  # stable
    other = {**plan.tasks[0].fmus, "plant": "0" * 64}
    assert sweep.run_key(study.scenario, plan.tasks[0].assignments, other) != keys[0]


def test_metrics_are_the_worse_joint_from_the_settle_time_on() -> None:
    t = np.linspace(0.0, 2.0, 201)
    columns = {"c.e1": np.where(t < 1.0, 5.0, 0.1) * np.cos(3 * t),
               "c.e2": np.where(t < 1.0, 1.0, 0.3) * np.sin(2 * t),
               "c.tau1": -2.0 * t, "c.tau2": np.ones_like(t),
               "p.cx": 3e-9 * np.ones_like(t), "p.cy": 4e-9 * np.ones_like(t)}
    spec = SummarySpec(("c.e1", "c.e2"), ("c.tau1", "c.tau2"), ("p.cx", "p.cy"), 1.0)
    m = metric_values(spec, lambda n: (t, columns[n], ""))
    late = t >= 1.0
    assert m["max_error"] == pytest.approx(max(np.abs(columns["c.e1"][late]).max(),
                                               np.abs(columns["c.e2"][late]).max()))
    assert m["max_error"] == pytest.approx(0.3 * np.abs(np.sin(2 * t[late])).max())
    assert m["rms_error"] == pytest.approx(np.sqrt(np.mean(columns["c.e1"] ** 2)))
    assert m["final_error"] == pytest.approx(abs(0.3 * np.sin(4.0)))
    assert m["peak_torque"] == pytest.approx(4.0)
    assert m["max_closure"] == pytest.approx(5e-9)


BAD = {
    "unknown parameter": ('[vary]\n"plant.m13" = [1.0]\n', "plant.m13", "did you mean"),
    "unknown instance": ('[vary]\n"robot.m12" = [1.0]\n', "no instance 'robot'", None),
    "empty range": ('samples = 4\n[vary]\n"plant.m12" = { min = 1.2, max = 1.2 }\n',
                    "empty range", None),
    "empty list": ('[vary]\n"plant.m12" = []\n', "empty list", None),
    "relative without model": ('samples = 4\n[vary]\n"plant.theta11_start" = "±20%"\n',
                               "controller.theta11_start", "{ min, max }"),
    "bad string": ('samples = 4\n[vary]\n"plant.m12" = "heavy"\n', "±20%", None),
    "bad samples": ('samples = "8"\n[vary]\n"plant.m12" = [1.0]\n', "samples", None),
    "bad value type": ('[vary]\n"plant.m12" = ["1.0"]\n', "must be a finite number", None),
    "string parameter": ('[vary]\n"controller.assembly_mode" = [1.0]\n', "is a String", None),
    "grid range without num": ('[vary]\n"plant.m12" = { min = 1.0, max = 1.4 }\n', "num",
                               "samples"),
    "unknown key": ('sampels = 4\n[vary]\n"plant.m12" = [1.0]\n', "sampels", None),
    "no vary": ('samples = 4\n', "[vary]", None),
    "unknown gain set": ('[vary]\n"plant.m12" = [1.0]\n[gains]\nx = "best"\n', "best", None),
    "gain not a parameter": ('[vary]\n"plant.m12" = [1.0]\n[gains]\nx = { "Kq[1,1]" = 1.0 }\n',
                             "Kq[1,1]", None),
    "settle time outside": ('stop_time = 1.0\nsettle_time = 2.0\n[vary]\n"plant.m12" = [1.0]\n',
                            "settle_time", None),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_a_bad_study_is_refused_before_any_task(case, tmp_path, fmu_dir, monkeypatch,
                                                capsys) -> None:
    text, needle, hint = BAD[case]

    def no_cluster(*args, **kwargs):
        raise AssertionError("a cluster was started for a bad study")

    monkeypatch.setattr(sweep, "connect", no_cluster)
    out = tmp_path / "r.parquet"
    code = main(["sweep", str(write(tmp_path, text)), "--out", str(out), "--fmu-dir",
                 str(fmu_dir)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert needle in err and err.startswith("error: ")
    if hint:
        assert hint in err
    assert not out.exists()


def test_an_existing_results_file_is_kept_without_resume(tmp_path, fmu_dir, capsys) -> None:
    out = tmp_path / "r.parquet"
    out.write_bytes(b"earlier results")
    study = write(tmp_path, '[vary]\n"plant.m12" = [1.0]\n')
    assert main(["sweep", str(study), "--out", str(out), "--fmu-dir", str(fmu_dir)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert out.read_bytes() == b"earlier results"


def test_a_sample_is_set_exactly_by_its_assignments(tmp_path, fmu_dir) -> None:
    """repr() of each value reads back, through --set's rules, to the very same double."""
    from cosim.scenario import with_overrides
    from cosim.study import sample_assignments
    from cosim.system import build_system

    study = load_study(write(tmp_path, 'samples = 20\nseed = 5\n[vary]\n"plant.m12" = "±20%"\n'
                                       '"plant.Iz12" = "±20%"\n'), fmu_dir=fmu_dir)
    study = resolve(study, open_archives(study.scenario))
    archives = open_archives(study.scenario)
    for sample in draw(study):
        s = with_overrides(study.scenario, sample_assignments(study, sample))
        typed = build_system(s, archives, observe_all=False).instances["plant"].parameters
        assert typed["m12"] == sample["plant.m12"] and typed["Iz12"] == sample["plant.Iz12"]
        assert not math.isnan(typed["m12"])


def test_the_shipped_study_is_the_one_the_readme_describes(fmu_dir) -> None:
    from cosim.study import SHIPPED_STUDIES
    from fmu_src.model.parameters import FiveBarParameters

    study = load_study(SHIPPED_STUDIES / "mass_mismatch.toml", fmu_dir=fmu_dir)
    plan = sweep.make_plan(study)
    assert len(plan.samples) == 200 and len(plan.tasks) == 600
    assert [v.label for v in plan.variants] == ["baseline", "paper", "designed"]
    assert plan.study.scenario.stop_time == 20.0
    model = FiveBarParameters()
    for v in plan.study.vary:  # ±20 % around the controller's model (its FMU's defaults)
        name = v.parameter
        assert v.instance == "plant" and name in ("m11", "m12", "m21", "m22", "Iz12", "Iz22")
        assert (v.low, v.high) == pytest.approx((0.8 * getattr(model, name),
                                                 1.2 * getattr(model, name)))
    assert len({t.key for t in plan.tasks}) == 600


BAD_OPTIONS = {
    "scheduler not an address": (["--scheduler", "nonsense"], "tcp://host:port"),
    "no workers": (["--workers", "0"], "--workers 0 must be at least 1"),
    "workers with a scheduler": (["--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"],
                                 "give one of the two"),
    "out a directory": (["--out", "."], "is a directory"),
}


@pytest.mark.parametrize("case", list(BAD_OPTIONS), ids=list(BAD_OPTIONS))
def test_bad_options_are_refused_before_any_task(case, tmp_path, fmu_dir, monkeypatch,
                                                 capsys) -> None:
    options, needle = BAD_OPTIONS[case]

    def no_cluster(*args, **kwargs):
        raise AssertionError("a cluster was started despite a bad option")

    monkeypatch.setattr(sweep, "connect", no_cluster)
    study = write(tmp_path, '[vary]\n"plant.m12" = [1.0]\n')
    argv = ["sweep", str(study), "--fmu-dir", str(fmu_dir)]
    if "--out" not in options:
        argv += ["--out", str(tmp_path / "r.parquet")]
    assert main(argv + options) == 2
    err = capsys.readouterr().err
    assert needle in err and err.startswith("error: ")


@pytest.mark.slow
def test_an_unreachable_scheduler_is_one_line(tmp_path, fmu_dir, capsys) -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    study = write(tmp_path, '[vary]\n"plant.m12" = [1.0]\n')
    out = tmp_path / "r.parquet"
    code = main(["sweep", str(study), "--fmu-dir", str(fmu_dir), "--out", str(out),
                 "--scheduler", f"tcp://127.0.0.1:{port}"])
    err = capsys.readouterr().err
    assert code == 1
    assert f"--scheduler tcp://127.0.0.1:{port}: cannot reach a Dask scheduler there" in err
    assert not out.exists()

"""Pieces of the master on their own: a plant-only system, the JSON encoding, the summary,
the progress bar."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np

from cosim.observers.progress import ProgressBar
from cosim.observers.recorder import McapRecorder
from cosim.runlog import read_run
from cosim.runner import run
from cosim.scenario import parse_scenario, with_overrides
from cosim.summary import SummarySpec, format_summaries, summarize
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.simulation import FiveBarDAE

TAU = (0.001, -0.0015)


def plant_only(plant_fmu: Path, stop: float):
    data = {"simulation": {"name": "open-loop", "stop_time": stop, "step": 1e-3},
            "instances": {"plant": {"fmu": str(plant_fmu),
                                    "parameters": {"tau1": TAU[0], "tau2": TAU[1]}}},
            "summary": {"closure": ["plant.constraint_x", "plant.constraint_y"]}}
    return parse_scenario(data)


def test_plant_alone_with_held_inputs(tmp_path: Path, plant_fmu: Path) -> None:
    """A generic system: one instance, no connection, inputs set before initialisation."""
    scenario = plant_only(plant_fmu, 0.5)
    outcome = run(scenario, tmp_path / "open.mcap", background_log=False, progress=False)
    assert outcome.result.error is None and outcome.result.steps == 500
    log = read_run(tmp_path / "open.mcap")
    plant = log.topics["/plant"]
    assert plant.count == 501 and set(log.topics) == {"/plant", "/log"}
    assert np.all(plant.column("tau1") == TAU[0]) and np.all(plant.column("tau2") == TAU[1])
    dae = FiveBarDAE(FiveBarParameters())
    dae.initialise(2.3, 1.1, 0.0, 0.0, 0.7, 1.9)
    expected = [dae.state[0]]
    for _ in range(500):
        dae.step(*TAU, 1e-3)
        expected.append(dae.state[0])
    assert np.max(np.abs(plant.column("theta11") - expected)) < 1e-12
    assert abs(expected[-1] - expected[0]) > 1e-3  # it moved
    assert "largest closure residual" in outcome.summary


def test_overrides_change_the_horizon(plant_fmu: Path) -> None:
    scenario = with_overrides(plant_only(plant_fmu, 0.5), ["plant.tau1=0.002"], stop_time=0.25,
                              step=5e-3)
    assert scenario.steps == 50 and scenario.instance("plant").parameters["tau1"] == "0.002"


def test_non_finite_values_are_logged_as_null(tmp_path: Path) -> None:
    fields = [{"name": n, "unit": "rad", "description": "d", "causality": "output"}
              for n in ("a", "b")]
    setup = {"path": str(tmp_path / "x.mcap"), "start_time": 0.0, "step": 0.5, "steps": 2,
             "encoding": "json",
             "topics": [{"topic": "/x", "instance": "x", "schema_name": "X", "fields": fields,
                         "offset": 0}]}
    recorder = McapRecorder(setup)
    recorder.rows(0, 3, [1.0, 2.0, math.nan, 0.1, -math.inf, 3.0])
    recorder.finish({"status": "ok"})
    log = read_run(tmp_path / "x.mcap")
    assert log.complete
    x = log.topics["/x"]
    assert [json.loads(p) for p in x.payloads] == [{"a": 1.0, "b": 2.0}, {"a": None, "b": 0.1},
                                                    {"a": None, "b": 3.0}]
    assert np.isnan(x.column("a")[1]) and x.log_times == [0, 500_000_000, 1_000_000_000]
    assert x.sequences == [0, 1, 2]
    assert x.schema["properties"]["a"]["unit"] == "rad"


def test_summary_figures() -> None:
    t = np.linspace(0.0, 20.0, 2001)
    e = np.where(t < 10.0, 0.1, 1e-5) * np.cos(t)
    spec = SummarySpec.from_dict({"tracking_error": ["c.error1"], "torque": ["c.tau1"],
                                  "closure": ["p.cx", "p.cy"], "settle_time": 10.0})
    columns = {"c.error1": (t, e, "rad"), "c.tau1": (t, -3.0 * np.sin(t), "N.m"),
               "p.cx": (t, np.full_like(t, 3e-17), "m"), "p.cy": (t, np.full_like(t, 4e-17),
                                                               "m")}
    out = summarize(spec, columns.__getitem__)
    assert out["final |error1|"] == f"{abs(e[-1]):.3g} rad"
    assert out["RMS error1"] == f"{np.sqrt(np.mean(e * e)):.3g} rad"
    assert out["max |error1| from 10 s"] == f"{np.max(np.abs(e[t >= 10.0])):.3g} rad"
    assert out["peak |tau1|"] == f"{np.max(np.abs(3.0 * np.sin(t))):.3g} N.m"
    assert out["largest closure residual"] == "5e-17 m"
    table = format_summaries(["a", "b"], [out, {"RMS error1": "1 rad"}])
    rows = {line.split("  ")[0]: line.rstrip() for line in table.splitlines()[1:]}
    assert out["RMS error1"] in rows["RMS error1"] and rows["RMS error1"].endswith(" 1 rad")
    assert rows["peak |tau1|"].endswith(" -")  # missing in the second summary


def test_progress_bar_draws_and_clears() -> None:
    stream = io.StringIO()
    bar = ProgressBar(stream, force=True)

    class Scenario:
        start_time, stop_time = 0.0, 20.0

    class Execution:
        scenario = Scenario()

    bar.simulation_initialized(Execution())
    bar.draw(5.0, bar.started + 0.5)
    assert "25.0%" in stream.getvalue() and "10.0x real time" in stream.getvalue()
    bar.simulation_finished(Execution(), None)
    assert stream.getvalue().endswith("\r")
    quiet = ProgressBar(io.StringIO())  # not a terminal: never draws
    assert not quiet.enabled

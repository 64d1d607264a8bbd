"""The log's writer process and the master's side of the log (issue 10, performance work).

The master copies each communication point into a batch (a closure over a row index, see
McapLogger._hot_path) and sends whole batches; FMU log lines flush the batch early. The
writer process boots while the scenario loads and says READY once its file is set up; the
master waits for that before the first step. These tests hold the contracts that make the
fast path safe: every value at every t_k, in order, whatever the batch boundaries; a writer
that cannot set up fails the run before its first step and leaves no file; a writer started
early is closed, writing nothing, when the run never gets to use it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from cosim import cli
from cosim import runner as runner_module
from cosim.execution import Execution
from cosim.manipulators import Manipulator
from cosim.observers import mcap_logger
from cosim.observers.mcap_logger import McapLogger, ProcessSink
from cosim.observers.memory import MemoryRecorder
from cosim.observers.recorder import partial_path
from cosim.runlog import read_run
from cosim.runner import run
from cosim.scenario import load_scenario, with_overrides
from cosim.system import build_system, open_archives

pytestmark = pytest.mark.slow  # runs of the master with a writer process

SHIPPED = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
PLANT = ["theta11", "theta21", "theta12", "theta22", "x_E", "y_E"]
MARKS = (0, 57, 99, 100, 130, 301)  # mid-batch, last row of a batch, first row of the next


class LogLines(Manipulator):
    """Makes the plant 'log' a line before the step from t_k, for k in MARKS."""

    def simulation_initialized(self, execution: Execution) -> None:
        self.execution = execution

    def step_starting(self, k: int, t: float) -> None:
        if k in MARKS:
            self.execution._on_log("plant", 0, f"marker k = {k}")


def scenario(fmu_dir: Path, stop: float):
    return with_overrides(load_scenario(SHIPPED, fmu_dir=fmu_dir), stop_time=stop)


@pytest.mark.parametrize("background", [True, False], ids=["writer process", "inline"])
def test_every_value_at_every_point_whatever_the_batches(tmp_path, fmu_dir, controller_fmu,
                                                          background) -> None:
    """350 points = three full batches of 100 and a partial one, and log lines that cut
    batches short at the MARKS: the file has exactly the algorithm's values at every t_k,
    each point once and in order, and each log line at the t_k before its step."""
    sc = scenario(fmu_dir, 0.35)
    plan = build_system(sc, open_archives(sc), observe_all=True)
    memory = MemoryRecorder([f"plant.{n}" for n in PLANT] + ["controller.tau1"])
    out = tmp_path / "run.mcap"
    logger = McapLogger(out, background=background, batch_seconds=0.1)  # batches of 100
    result = Execution(sc, plan, [memory, logger], [LogLines()], log_printer=None).run()
    assert result.error is None, result.error
    log = read_run(out)
    assert log.complete
    plant = log.topics["/plant"]
    assert plant.count == sc.steps + 1 == 351
    expected_ns = [round((sc.start_time + k * sc.step) * 1e9) for k in range(sc.steps + 1)]
    assert plant.log_times == expected_ns
    assert [round(t * 1e9) for t in memory.t] == expected_ns  # the master's grid, too
    for name in PLANT:
        assert np.array_equal(plant.column(name), memory[f"plant.{name}"]), name
    assert np.array_equal(log.topics["/controller"].column("tau1"), memory["controller.tau1"])
    with open(out, "rb") as f:
        lines = [(m.log_time, d.message) for _, _, m, d in make_reader(
            f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/log"])
            if "marker" in d.message]
    assert [text for _, text in lines] == [f"marker k = {k}" for k in MARKS]
    assert [t_ns for t_ns, _ in lines] == [expected_ns[k] for k in MARKS]


def test_a_writer_that_cannot_set_up_fails_the_run_before_its_first_step(
        tmp_path, fmu_dir, controller_fmu, capfd) -> None:
    """The writer cannot create its file (a directory has the partial file's name): the
    master hears it at the handshake, so the run stops at set-up, with no step taken, says
    why, and leaves no file of the final name."""
    out = tmp_path / "run.mcap"
    partial_path(out).mkdir()
    outcome = run(scenario(fmu_dir, 1.0), out, progress=False, background_log=True)
    error = str(outcome.result.error)
    assert outcome.result.steps == 0, error
    assert "could not set up the log" in error
    assert str(partial_path(out)) in capfd.readouterr().err  # the writer names its file
    assert not out.exists()
    assert outcome.log is None and not outcome.log_started


def test_an_early_writer_is_closed_when_the_scenario_fails_to_load(tmp_path, monkeypatch,
                                                                    capsys) -> None:
    """`fivebar run` starts the writer before it loads the scenario; a scenario that does
    not load ends that process cleanly (exit 0, no file) with the scenario's own error."""
    started: list[ProcessSink] = []

    def spy(out, inline=False):
        sink = ProcessSink()
        started.append(sink)
        return sink

    monkeypatch.setattr(runner_module, "start_writer", spy)
    bad = tmp_path / "bad.toml"
    bad.write_text("[experiment]\nstop_time = 'soon'\n")
    out = tmp_path / "run.mcap"
    code = cli.main(["run", str(bad), "--out", str(out), "--quiet"])
    assert code == 2
    assert "bad.toml" in capsys.readouterr().err
    assert len(started) == 1
    assert started[0].proc.returncode == 0  # it was waited for: no stray process
    assert not out.exists() and not partial_path(out).exists()


def test_a_writer_given_to_a_run_that_does_not_log_is_refused_and_closed(fmu_dir) -> None:
    sink = ProcessSink()
    with pytest.raises(ValueError, match="without a background log"):
        run(scenario(fmu_dir, 0.01), None, progress=False, writer=sink)
    assert sink.proc.returncode == 0


def test_a_writer_that_hangs_at_set_up_is_stopped_with_a_clear_error(tmp_path, fmu_dir,
                                                                     monkeypatch) -> None:
    """A writer that reads its set-up and never answers (here a process that only sleeps)
    is stopped after READY_SECONDS: the run ends at set-up, no step taken, and says what to
    do, instead of waiting forever."""
    monkeypatch.setattr(mcap_logger, "READY_SECONDS", 0.5)
    sink = ProcessSink([sys.executable, "-c", "import time; time.sleep(60)"])
    out = tmp_path / "run.mcap"
    outcome = run(scenario(fmu_dir, 1.0), out, progress=False, writer=sink)
    error = str(outcome.result.error)
    assert outcome.result.steps == 0, error
    assert "was not ready 0.5 s after it got the log's set-up" in error
    assert "--inline-log" in error
    assert sink.proc.returncode is not None  # stopped and waited for
    assert not out.exists()

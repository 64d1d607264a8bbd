"""The compiled stepping core (cosim/core) and the Python loop give the same run, bit for bit.

Each case runs the same scenario twice, once through the core (many steps per call) and once
through the Python loop (FIVEBAR_STEPPING=python's path), and compares every value of every
communication point, the summary's figures, every message of the log (topic, log time,
bytes) and the run's outcome: the step and the message of a refusal, the lines the FMUs
logged. A core whose build fails leaves the run to the Python loop, said once.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from native_helpers import native_dir  # noqa: F401  (fixture)

from cosim import core
from cosim.execution import Execution
from cosim.manipulators import Manipulator
from cosim.observers.mcap_logger import McapLogger
from cosim.observers.memory import MemoryRecorder
from cosim.observers.summary import SummaryObserver
from cosim.runner import prepare
from cosim.scenario import load_scenario, with_overrides

SHIPPED = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
TIMING = ("wall time", "faster than real time")  # the only figures allowed to differ


class Kick(Manipulator):
    """A fault injected mid-run: before the step from t_k, k = `at`, the plant's torque
    input tau1 is overwritten (fmi2SetReal) with `torque` for that step."""

    def __init__(self, at: int, torque: float) -> None:
        self.at, self.torque = at, torque

    def simulation_initialized(self, execution: Execution) -> None:
        slave = execution.slaves["plant"]
        self.slave = slave
        self.vr = (ctypes.c_uint * 1)(slave.archive.variables["tau1"].valueReference)

    def next_step(self, k: int) -> int | None:
        return self.at if k <= self.at else None

    def step_starting(self, k: int, t: float) -> None:
        assert k == self.at, k  # called at its step only
        value = (ctypes.c_double * 1)(self.torque)
        self.slave.check(self.slave.fmi2SetReal(self.slave.component, self.vr, 1, value),
                         "fmi2SetReal", t)


def one_run(fmu_dir: Path, out: Path, stepping: str, stop: float, overrides=(),
            manipulators=()) -> dict:
    sc = with_overrides(load_scenario(SHIPPED, fmu_dir=fmu_dir), list(overrides), stop)
    plan, spec = prepare(sc, log=True)
    names = [f"{i}.{n}" for i, inst in plan.instances.items() for n in inst.log_names]
    memory = MemoryRecorder(names)
    summary = SummaryObserver(spec)
    logger = McapLogger(out, background=False, summary_source=lambda: summary.result)
    lines: list[tuple[str, int, str]] = []
    execution = Execution(sc, plan, [summary, memory, logger], list(manipulators),
                          log_printer=lambda i, s, m: lines.append((i, s, m)),
                          stepping=stepping)
    result = execution.run()
    with open(out, "rb") as f:
        messages = [(c.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                    for _, c, m in make_reader(f).iter_messages(log_time_order=False)]
    return {"compiled": execution.compiled, "steps": result.steps, "t_end": result.t_end,
            "error": None if result.error is None else str(result.error),
            "lines": lines, "t": memory.t, "values": np.array([memory[n] for n in names]),
            "summary": {k: v for k, v in summary.result.items() if k not in TIMING},
            "metrics": summary.metrics, "messages": messages}


def assert_same(a: dict, b: dict) -> None:
    assert a["compiled"] and not b["compiled"]
    for key in ("steps", "t_end", "error", "lines", "summary"):
        assert a[key] == b[key], key
    assert repr(a["metrics"]) == repr(b["metrics"])  # NaN where a run has no figure
    # bit for bit, NaN included (the faulty run's torques)
    assert a["t"].tobytes() == b["t"].tobytes()
    assert a["values"].tobytes() == b["values"].tobytes()
    assert len(a["messages"]) == len(b["messages"])
    for m, n in zip(a["messages"], b["messages"], strict=True):
        assert m == n, (m[:4], n[:4])


def both(fmu_dir: Path, tmp_path: Path, stop: float, overrides=(), manipulators=()):
    runs = [one_run(fmu_dir, tmp_path / f"{stepping}.mcap", stepping, stop, overrides,
                    manipulators) for stepping in ("auto", "python")]
    assert_same(*runs)
    return runs[0]


@pytest.mark.parametrize("back_end", ["native", "pythonfmu"])
def test_the_paper_scenario_is_the_same_run_through_the_core(native_dir, fmu_dir,  # noqa: F811
                                                             controller_fmu, tmp_path,
                                                             back_end) -> None:
    """The paper's 20 s (native; 1 s with pythonfmu, 75 us a step): every point, the
    summary and the whole log."""
    directory, stop = (native_dir, 20.0) if back_end == "native" else (fmu_dir, 1.0)
    run = both(directory, tmp_path, stop)
    assert run["error"] is None and run["steps"] == round(stop / 1e-3)
    assert run["t"].size == run["steps"] + 1
    if stop == 20.0:
        assert run["metrics"]["final_error"] < 1e-3  # it tracked the circle


@pytest.mark.parametrize("back_end", ["native", "pythonfmu"])
def test_a_refusal_is_reported_at_the_same_step_with_the_same_message(
        native_dir, fmu_dir, controller_fmu, tmp_path, back_end) -> None:  # noqa: F811
    """The controller's fault (NaN torques from t = 0.3 s, with a warning) makes the plant
    refuse the step from t = 0.3 s: the same step, message, log lines and partial log."""
    directory = native_dir if back_end == "native" else fmu_dir
    run = both(directory, tmp_path, 1.0, ["controller.fault_time=0.3"])
    assert run["steps"] == 300, run["error"]
    assert "plant: fmi2DoStep(t = 0.3 s, h = 0.001 s) returned fmi2Discard" in run["error"]
    assert any("injected fault" in m for _, _, m in run["lines"])
    log_times = [m[1] for m in run["messages"] if m[0] == "/plant"]
    assert log_times[-1] == 300_000_000  # every point up to the refusal, logged


def test_a_fault_injected_mid_run_is_the_same_run(native_dir, tmp_path) -> None:  # noqa: F811
    """A manipulator kicks the plant's torque before the step from t = 0.7 s: the core
    returns there for it (and only there), and the disturbed run is the same both ways."""
    run = both(native_dir, tmp_path, 2.0, manipulators=[Kick(700, 0.05)])
    undisturbed = one_run(native_dir, tmp_path / "plain.mcap", "auto", 2.0)
    assert run["error"] is None
    k = 701  # the kick shows in the plant's state from t = 0.701 s on
    assert run["values"][:, :k].tobytes() == undisturbed["values"][:, :k].tobytes()
    assert not np.array_equal(run["values"][:, k], undisturbed["values"][:, k])


def test_a_core_that_cannot_be_built_leaves_the_run_to_the_python_loop(
        native_dir, tmp_path, monkeypatch, capfd) -> None:  # noqa: F811
    """The compiler fails (CC=false, an empty cache): both runs in this process take the
    Python loop, give the core's results, and the reason is said once."""
    reference = one_run(native_dir, tmp_path / "core.mcap", "auto", 0.5)
    capfd.readouterr()
    monkeypatch.setattr(core, "_loaded", None)
    monkeypatch.setattr(core, "_failed", False)
    monkeypatch.setenv("CC", "false")
    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path / "cache"))
    runs = [one_run(native_dir, tmp_path / f"fallback{i}.mcap", "auto", 0.5) for i in (1, 2)]
    err = capfd.readouterr().err
    assert err.count("the master uses its Python loop") == 1, err
    assert "the stepping core could not be built" in err
    for run in runs:
        assert not run["compiled"] and run["error"] is None
        assert run["values"].tobytes() == reference["values"].tobytes()
        assert run["messages"] == reference["messages"]


def test_the_block_writer_writes_the_messages_the_sdk_writer_writes(native_dir, tmp_path,  # noqa: F811
                                                                     monkeypatch) -> None:
    """The protobuf log written a block of messages at a time (mcap_chunks.ChunkWriter), its
    scenes encoded by hand, and as before, one SDK call per message and the scenes built
    from the SDK's typed messages: the same messages in the same order (topics, times,
    sequences, bytes), the same chunks, the same statistics; and the seeking reader finds
    its summary."""
    from mcap.reader import make_reader

    from cosim.observers import recorder
    from cosim.scene import FiveBarScene

    files = {}
    for chunked in (True, False):
        monkeypatch.setattr(recorder, "CHUNKED", chunked)
        monkeypatch.setattr(FiveBarScene, "sdk", not chunked)
        files[chunked] = one_run(native_dir, tmp_path / f"{chunked}.mcap", "auto", 1.3,
                                 ["controller.fault_time=1.2"])
        assert files[chunked]["steps"] == 1200  # a failed run: its log lines, its end
    assert files[True]["messages"] == files[False]["messages"]
    assert sum(m[0] == "/scene" for m in files[True]["messages"]) == 1 + 1200 // 40
    summaries = {}
    for chunked in (True, False):
        with open(tmp_path / f"{chunked}.mcap", "rb") as f:
            summaries[chunked] = make_reader(f).get_summary()
    a, b = summaries[True], summaries[False]
    assert a.statistics.channel_message_counts == b.statistics.channel_message_counts
    assert a.statistics.message_count == b.statistics.message_count
    assert a.statistics.message_start_time == b.statistics.message_start_time
    assert a.statistics.message_end_time == b.statistics.message_end_time
    assert [(c.message_start_time, c.message_end_time) for c in a.chunk_indexes] == [
        (c.message_start_time, c.message_end_time) for c in b.chunk_indexes]
    assert {c.topic for c in a.channels.values()} == {c.topic for c in b.channels.values()}

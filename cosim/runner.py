"""Everything `fivebar run` does, as one function: check, then run with the observers."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import ScenarioError
from .observers.live import LivePacer  # stdlib only (the log's own modules load when logging)
from .output_paths import check_output_file

# The master (numpy, fmpy, the FMUs' checks) is imported where a run is prepared, not here:
# `fivebar run` imports this module to start the log's writer process first, which then
# boots on the other core while the master imports and loads (0.1 s earlier than after
# these imports); the log's modules are imported only by runs that log (lean start).
if TYPE_CHECKING:
    from .execution import Execution, RunResult
    from .observers import Observer
    from .observers.mcap_logger import ProcessSink
    from .scenario import Scenario
    from .summary import SummarySpec
    from .system import SystemPlan

# Run-size estimates, measured on the paper's system (2 instances, 38 logged values per
# communication point; docs/benchmarks.md): 13.4 MB of JSON MCAP for 20 001 points, /scene
# included, i.e. 17.6 bytes per logged value and point (protobuf: 7.9 MB, 10.4 bytes);
# 75 us per step with logging, 70 without, i.e. about 40 us per instance and step.
LOG_BYTES_PER_VALUE = {"protobuf": 10.4, "json": 17.6}
SECONDS_PER_INSTANCE_STEP = 40e-6
MAX_LOG_BYTES = 10e9  # refused above this unless --allow-large-run
MAX_RUN_SECONDS = 3600.0


@dataclass
class RunOutcome:
    result: RunResult
    summary: dict[str, str] = field(default_factory=dict)
    plan: SystemPlan | None = None
    execution: Execution | None = None
    log: Path | None = None  # the log file this run wrote (None: none was written)
    replaced: bool = False  # its rename replaced a file of that name (an earlier log, or
    # another run's written meanwhile)
    log_started: bool = False  # the log file was opened (the run got past set-up)
    before: tuple[int, ...] | None = None  # identity of the file at --out before the run
    ours: tuple[int, int] | None = None  # (device, inode) of the file this run wrote
    metrics: dict[str, float] = field(default_factory=dict)  # summary.metric_values


def _size(n: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def _duration(seconds: float) -> str:
    for unit, scale in (("d", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= scale:
            return f"{seconds / scale:.3g} {unit}"
    return f"{seconds:.2g} s"


def estimate(scenario: Scenario, plan: SystemPlan, log: bool,
             encoding: str = "protobuf") -> tuple[float, float]:
    """(log bytes, run seconds) expected for the run, from its step count."""
    values = sum(len(inst.log_names) for inst in plan.instances.values())
    n = scenario.steps + 1
    return (n * values * LOG_BYTES_PER_VALUE[encoding] if log else 0.0,
            scenario.steps * len(plan.instances) * SECONDS_PER_INSTANCE_STEP)


def run_size_problem(scenario: Scenario, plan: SystemPlan, log: bool,
                     encoding: str = "protobuf") -> tuple[str, bool] | None:
    """The rule for a run too large to start unasked (`fivebar run`, and every run of a
    `fivebar sweep` study): None, or (the figures, whether the log is over its limit)."""
    size, seconds = estimate(scenario, plan, log, encoding)
    if size <= MAX_LOG_BYTES and seconds <= MAX_RUN_SECONDS:
        return None
    log_text = f"write about {_size(size)} of log and " if log else ""
    return (f"{scenario.steps:,} steps "
            f"({scenario.stop_time - scenario.start_time:g} s at a step of {scenario.step:g} s) "
            f"would {log_text}take about {_duration(seconds)} (estimated at "
            f"{LOG_BYTES_PER_VALUE[encoding]:g} bytes per logged value and step ({encoding}) and "
            f"{SECONDS_PER_INSTANCE_STEP * 1e6:g} us per instance and step, as measured for the "
            f"paper's system); the limits are {_size(MAX_LOG_BYTES)} of log and "
            f"{_duration(MAX_RUN_SECONDS)} of run time", size > MAX_LOG_BYTES)


def check_run_size(scenario: Scenario, plan: SystemPlan, log: bool,
                   encoding: str = "protobuf") -> None:
    """Refuse, before anything is loaded, a run whose log or run time would be far beyond
    what anyone runs by accident (e.g. --stop-time 1e6: 670 GB of log)."""
    problem = run_size_problem(scenario, plan, log, encoding)
    if problem is None:
        return
    figures, log_too_large = problem
    fixes = ["Take a larger --step or a shorter --stop-time"]
    if log_too_large:
        fixes.append("run with --no-log (no log file)")
    fixes.append("or pass --allow-large-run to run it anyway")
    raise ScenarioError(f"this run is too large to start unasked: {figures}. "
                        f"{'; '.join(fixes)}")


def prepare(scenario: Scenario, log: bool = True) -> tuple[SystemPlan, SummarySpec]:
    """All checks that need no FMU loaded: files, archives, names, types, causality, loops."""
    from .reference_check import check_references
    from .run_setup import summary_variables
    from .summary import SummarySpec
    from .system import build_system, open_archives

    archives = open_archives(scenario)
    spec = SummarySpec.from_dict(scenario.summary)
    plan = build_system(scenario, archives, observe_all=log)
    wanted = summary_variables(spec, plan)
    if not wanted <= plan.observed:
        plan = build_system(scenario, archives, observe_all=log, observed=wanted)
    if log:
        from .observers.mcap_logger import check_scene

        check_scene(scenario.scene, plan)
    check_references(plan)  # the whole path of every reference, before anything runs
    return plan, spec


def cores_available() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def check_out_path(out: Path, inputs: tuple[Path, ...] = ()) -> None:
    """The log's file name, checked before anything runs."""
    check_output_file(Path(out), "--out", "the log's file name", "run.mcap", inputs)


def run(scenario: Scenario, out: Path | None, background_log: bool | None = None,
        progress: bool = True, verbose: bool = False,
        extra_observers: tuple[Observer, ...] = (), allow_large: bool = False,
        log_encoding: str = "protobuf", live: dict | None = None,
        live_rate: float = 1.0, writer: ProcessSink | None = None) -> RunOutcome:
    """Check and run the scenario; out=None runs without logging. The log is written by a
    writer process when a second core is available (background_log=None decides so), in
    `log_encoding` ("protobuf" or "json"). `live` ({"host", "port"}) also serves the run over
    the Foxglove WebSocket protocol, paced to `live_rate` x real time (0: not paced).
    `writer`: a writer process started earlier (see `start_writer`), used for the log and
    closed by this call whatever happens.

    The log is written to `partial_path(out)` and renamed to `out` when it is finished,
    whatever ended the run once it was set up; a run that fails during set-up writes
    nothing and leaves an existing `out` as it was (RunOutcome.log says which happened)."""
    if writer is not None and (out is None or background_log is False):
        writer.close()
        raise ValueError("a writer process was given to a run without a background log")
    from .execution import Execution
    from .observers.progress import ProgressBar
    from .observers.summary import SummaryObserver
    from .run_setup import print_fmu_log

    try:
        if background_log is None:
            background_log = writer is not None or cores_available() >= 2
        if out is not None:
            check_out_path(Path(out))
        plan, spec = prepare(scenario, log=out is not None)
        if not allow_large:
            check_run_size(scenario, plan, log=out is not None, encoding=log_encoding)
    except BaseException:
        if writer is not None:
            writer.close()  # it got no set-up: it exits, writing nothing
        raise
    summary = SummaryObserver(spec)
    observers: list[Observer] = [summary, *extra_observers]
    logger = None
    before = None
    if out is not None:
        from .observers.mcap_logger import McapLogger

        Path(out).parent.mkdir(parents=True, exist_ok=True)
        before = file_identity(Path(out))
        logger = McapLogger(Path(out), background=background_log,
                            summary_source=lambda: summary.result, encoding=log_encoding,
                            live=live, sink=writer)
        observers.append(logger)
        if live is not None and live_rate > 0:
            observers.append(LivePacer(live_rate))
    if progress:
        observers.append(ProgressBar())
    execution = Execution(scenario, plan, observers,
                          log_printer=lambda i, s, m: print_fmu_log(i, s, m, verbose))
    result = execution.run()
    written = logger.written if logger is not None else None
    return RunOutcome(result, summary.result, plan, execution, log=written,
                      replaced=written is not None and logger.replaced,
                      log_started=logger is not None and logger.started,
                      metrics=summary.metrics, before=before,
                      ours=logger.file_id if logger is not None else None)


def file_identity(path: Path) -> tuple[int, ...] | None:
    """(device, inode, size, mtime in ns) of the file at `path`, None if there is none: what
    tells whether another process replaced or changed it while this run ran (another run
    with the same --out renames its own file over it)."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns


def start_writer(out: Path | None, inline: bool = False) -> ProcessSink | None:
    """The writer process for a run that will log to `out` in the background, started now so
    that it boots while the scenario and the FMUs load (None: no log, or no second core)."""
    if out is None or inline or cores_available() < 2:
        return None
    from .observers.mcap_logger import ProcessSink

    return ProcessSink()


def describe_log(out: Path, outcome: RunOutcome, start_time: float) -> str:
    """One line on what this run did to the file named by --out (and to an earlier one)."""
    from .observers.recorder import partial_path

    result = outcome.result
    now = file_identity(Path(out))
    if outcome.log is not None:
        text = f"wrote {out}"
        if result.error is not None:
            status = ("interrupted" if getattr(result.error, "exit_code", 1) == 130
                      else "failed")
            text += (f": the log of this {status} run, communication points t = "
                     f"{start_time:g} .. {result.t_end:.9g} s")
        if outcome.replaced:
            text += (f" (it replaced the earlier {Path(out).name})" if outcome.before else
                     f" (it replaced a {Path(out).name} another process wrote meanwhile)")
        if outcome.ours is not None and (now is None or now[:2] != outcome.ours):
            text += ("; but another process has since replaced or removed it: the file "
                     f"now at {out} is not this run's log")
        return text
    # what is at --out now, said only as far as it is known (another run may have written it)
    if now is not None and now == outcome.before:
        kept = f"the earlier {out} is unchanged"
    elif now is not None:
        kept = (f"{out} was {'replaced' if outcome.before else 'created'} meanwhile by "
                "another process, not by this run")
    elif outcome.before is not None:
        kept = f"the earlier {out} was removed meanwhile by another process"
    else:
        kept = "no file was created"
    partial = partial_path(out)
    if outcome.log_started:  # set up, but the writer failed
        where = f"; what was written is in {partial}" if partial.exists() else ""
        return f"{out} not written: its log could not be finished{where}; {kept}"
    return (f"{out} not written: the run failed during set-up, before the first "
            f"communication point; {kept}")

"""Everything `fivebar run` does, as one function: check, then run with the observers."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from .execution import Execution, RunResult, print_fmu_log
from .observers import Observer
from .observers.mcap_logger import McapLogger, check_scene
from .observers.progress import ProgressBar
from .observers.summary import SummaryObserver, summary_variables
from .scenario import Scenario
from .summary import SummarySpec
from .system import SystemPlan, build_system, open_archives


@dataclass
class RunOutcome:
    result: RunResult
    summary: dict[str, str] = field(default_factory=dict)
    plan: SystemPlan | None = None
    execution: Execution | None = None


def prepare(scenario: Scenario, log: bool = True) -> tuple[SystemPlan, SummarySpec]:
    """All checks that need no FMU loaded: files, archives, names, types, causality, loops."""
    archives = open_archives(scenario)
    spec = SummarySpec.from_dict(scenario.summary)
    plan = build_system(scenario, archives, observe_all=log)
    wanted = summary_variables(spec, plan)
    if not wanted <= plan.observed:
        plan = build_system(scenario, archives, observe_all=log, observed=wanted)
    if log:
        check_scene(scenario.scene, plan)
    return plan, spec


def cores_available() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def run(scenario: Scenario, out: Path | None, background_log: bool | None = None,
        progress: bool = True, verbose: bool = False,
        extra_observers: tuple[Observer, ...] = ()) -> RunOutcome:
    """Check and run the scenario; out=None runs without logging. The log is written by a
    writer process when a second core is available (background_log=None decides so)."""
    if background_log is None:
        background_log = cores_available() >= 2
    plan, spec = prepare(scenario, log=out is not None)
    summary = SummaryObserver(spec)
    observers: list[Observer] = [summary, *extra_observers]
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        observers.append(McapLogger(Path(out), background=background_log,
                                    summary_source=lambda: summary.result))
    if progress:
        observers.append(ProgressBar())
    execution = Execution(scenario, plan, observers,
                          log_printer=lambda i, s, m: print_fmu_log(i, s, m, verbose))
    result = execution.run()
    return RunOutcome(result, summary.result, plan, execution)

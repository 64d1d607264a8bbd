"""An execution: load the slaves, initialise, then step (manipulators, algorithm, observers).

`Execution.step` does exactly what libcosim's does: manipulators, then the algorithm's step,
then the observers. Whatever ends the run (the horizon, an FMU failure, Ctrl-C, SIGTERM),
every observer gets `simulation_finished` (the MCAP logger finishes its file there) and every
slave is terminated and freed.
"""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from .algorithm import FixedStepAlgorithm
from .errors import CosimError, Interrupted, SimulationError
from .fmu import WARNING, Slave
from .manipulators import Manipulator
from .observers import Observer
from .scenario import Scenario
from .system import SystemPlan

LogPrinter = Callable[[str, int, str], None]


@dataclass
class RunResult:
    steps: int  # communication steps completed
    t_end: float  # last communication point reached
    wall_time: float  # seconds, from the first step to the end of the loop
    error: BaseException | None

    @property
    def ok(self) -> bool:
        return self.error is None


def print_fmu_log(instance: str, status: int, message: str, verbose: bool = False) -> None:
    """Default printer: warnings always, other lines when verbose (errors go in the failure
    message)."""
    if status == WARNING or verbose:
        label = {0: "info", 1: "warning", 2: "discard", 3: "error", 4: "fatal"}.get(status, "log")
        prefix = f"{instance}: "
        text = message[len(prefix):] if message.startswith(prefix) else message
        print(f"{label}: {instance}: {text}", file=sys.stderr)


class Execution:
    def __init__(self, scenario: Scenario, plan: SystemPlan,
                 observers: Sequence[Observer] = (), manipulators: Sequence[Manipulator] = (),
                 log_printer: LogPrinter | None = print_fmu_log) -> None:
        self.scenario = scenario
        self.plan = plan
        self.observers = list(observers)
        self.manipulators = list(manipulators)
        self.log_printer = log_printer
        self.slaves: dict[str, Slave] = {}
        self.algorithm: FixedStepAlgorithm | None = None
        self.parameter_values: dict[str, dict[str, Any]] = {}
        self.k = 0
        self.t = scenario.start_time
        self._stop_signal: int | None = None

    # ------------------------------------------------------------------ logging
    def _on_log(self, instance: str, status: int, message: str) -> None:
        if self.log_printer is not None:
            self.log_printer(instance, status, message)
        for o in self.observers:
            o.fmu_log(instance, status, message)

    # ------------------------------------------------------------------ set-up
    def initialize(self) -> None:
        """Load, set the parameters, initialise. A bad set-up is usually refused by the first
        call that needs the FMU's model: for this project's FMUs that is fmi2GetReal in
        initialisation mode (the master reads the outputs to feed the inputs before
        fmi2ExitInitializationMode), and the failure message says which call it was."""
        s = self.scenario
        self.warn_free_inputs()
        for name, inst in self.plan.instances.items():
            slave = Slave(name, inst.archive, on_log=self._on_log)
            self.slaves[name] = slave
            slave.phase = "during set-up, before initialisation"
            slave.load()
            for pname, value in inst.parameters.items():
                slave.set_value(inst.variable(pname), value)
        self.algorithm = FixedStepAlgorithm(self.plan, self.slaves, s.start_time, s.step)
        for slave in self.slaves.values():
            slave.call("fmi2SetupExperiment", 0, 0.0, s.start_time, 1, s.stop_time,
                       time=s.start_time)
        for slave in self.slaves.values():
            slave.call("fmi2EnterInitializationMode", time=s.start_time)
            slave.initialised = True
            slave.phase = "during set-up, in initialisation mode"
        self.algorithm.transfer(s.start_time)
        for slave in self.slaves.values():
            slave.call("fmi2ExitInitializationMode", time=s.start_time)
        for slave in self.slaves.values():
            slave.phase = "during set-up, after initialisation"
        self.algorithm.read_unconnected_inputs()
        self.algorithm.transfer(s.start_time)
        for name, inst in self.plan.instances.items():
            md = inst.archive.model_description
            params = [v for v in md.modelVariables if v.causality == "parameter"]
            self.parameter_values[name] = self.slaves[name].get_values(params)
        for slave in self.slaves.values():
            slave.phase = ""

    def warn_free_inputs(self) -> None:
        """Warn once, at the start, for every input that nothing drives: it keeps its start
        value for the whole run, which is rarely what a scenario means."""
        from .system import unused_inputs

        for name, inst in self.plan.instances.items():
            unused = unused_inputs(inst)  # e.g. the external reference's, kind != 'external'
            for var in inst.archive.model_description.modelVariables:
                if var.causality != "input" or var.name in inst.connected_inputs or (
                        var.name in inst.parameters) or var.name in unused:
                    continue
                unit = var.unit or (var.declaredType.unit if var.declaredType else None)
                start = " ".join(str(x) for x in (var.start, unit) if x is not None)
                self._on_log(name, WARNING,
                             f"(master) input {var.name} is driven by no connection and set by "
                             f"no parameter: it keeps its start value {start or '(none)'} for "
                             "the whole run; connect it or set it in the scenario")

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        """One macro step: manipulators, the algorithm, then the observers."""
        for m in self.manipulators:
            m.step_starting(self.k, self.t)
        self.t = self.algorithm.do_step(self.k)
        self.k += 1
        for o in self.observers:
            o.step_complete(self.k, self.t)

    def run(self) -> RunResult:
        """Run to the horizon; never raises for FMU failures or signals (see RunResult.error),
        and always finishes the observers and frees the slaves."""
        error: BaseException | None = None
        wall = 0.0
        previous = self._install_signal_handlers()
        try:
            self.initialize()
            for o in self.observers:
                o.simulation_initialized(self)
            for m in self.manipulators:
                m.simulation_initialized(self)
            for o in self.observers:
                o.step_complete(0, self.t)
            wall = self._loop()
        except (CosimError, KeyboardInterrupt) as exc:
            error = exc
        except OSError as exc:  # e.g. the log's disk is full, or its writer died
            error = CosimError(f"I/O error while running: {exc}")
        except BaseException as exc:  # a bug: the log must say the run failed, then re-raise
            error = CosimError(f"internal error at t = {self.t:.9g} s: "
                               f"{type(exc).__name__}: {exc}")
            raise
        finally:
            self._restore_signal_handlers(previous)
            if isinstance(error, KeyboardInterrupt):
                error = Interrupted(f"interrupted by SIGINT at t = {self.t:.9g} s")
            for o in self.observers:  # each one finishes, whatever the others do
                try:
                    o.simulation_finished(self, error)
                except CosimError as exc:
                    error = error or exc
                except Exception as exc:  # noqa: BLE001 - a bug: report it, finish the rest
                    error = error or CosimError(
                        f"{type(o).__name__} failed at the end of the run: "
                        f"{type(exc).__name__}: {exc}")
            for slave in self.slaves.values():  # each one is freed, whatever the others do
                try:
                    slave.close()
                except Exception as exc:  # noqa: BLE001 - report it, free the rest
                    error = error or CosimError(
                        f"{slave.name}: freeing the instance failed: {type(exc).__name__}: {exc}")
        return RunResult(self.k, self.t, wall, error)

    def _loop(self) -> float:
        n = self.scenario.steps
        algorithm_step = self.algorithm.do_step
        manipulators = [m.step_starting for m in self.manipulators]
        observers = [o.step_complete for o in self.observers]
        started = time.perf_counter()
        t = self.t
        for k in range(self.k, n):
            if self._stop_signal is not None:
                raise Interrupted(f"stopped by {signal.Signals(self._stop_signal).name} at "
                                  f"t = {t:.9g} s")
            for m in manipulators:
                m(k, t)
            self.k = k  # a failure inside the step is reported at t_k
            t = algorithm_step(k)
            self.t, self.k = t, k + 1
            for o in observers:
                o(k + 1, t)
        return time.perf_counter() - started

    # ------------------------------------------------------------------ signals
    def _install_signal_handlers(self) -> dict[int, Any]:
        """SIGINT and SIGTERM set a flag the loop checks between steps: never interrupt an
        FMU in the middle of a call (pythonfmu runs the FMU's Python code in this thread)."""
        previous: dict[int, Any] = {}

        def handler(signum, frame) -> None:
            if self._stop_signal is not None and signum == signal.SIGINT:
                raise KeyboardInterrupt  # a second Ctrl-C: stop now
            self._stop_signal = signum

        try:
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread: leave signals alone
            pass
        return previous

    def _restore_signal_handlers(self, previous: dict[int, Any]) -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)


def describe_failure(error: BaseException) -> str:
    if isinstance(error, SimulationError | CosimError):
        return str(error)
    return f"{type(error).__name__}: {error}"

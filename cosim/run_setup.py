"""What both ways of running a scenario share, free of numpy and fmpy so that the lean run
(cosim/lean_run.py) can use it: the FMU log printer, the summary's variables, and the set-up
sequence and signal handling of a run (cosim/execution.py's Execution and the lean run's
LeanExecution differ only in the slave class they load and in how they step)."""

from __future__ import annotations

import signal
import sys
from typing import Any

from .algorithm import FixedStepAlgorithm
from .errors import Interrupted, ScenarioError
from .fmu import WARNING
from .summary import SummarySpec
from .system import SystemPlan, unused_inputs


def print_fmu_log(instance: str, status: int, message: str, verbose: bool = False) -> None:
    """Default printer: warnings always, other lines when verbose (errors go in the failure
    message)."""
    if status == WARNING or verbose:
        label = {0: "info", 1: "warning", 2: "discard", 3: "error", 4: "fatal"}.get(status, "log")
        prefix = f"{instance}: "
        text = message[len(prefix):] if message.startswith(prefix) else message
        print(f"{label}: {instance}: {text}", file=sys.stderr)


def summary_variables(spec: SummarySpec, plan: SystemPlan) -> set[tuple[str, str]]:
    """The outputs the summary reads, checked against the system (before anything runs)."""
    wanted = set()
    for name in spec.variables:
        inst, _, var = name.partition(".")
        if inst not in plan.instances or var not in plan.instances[inst].outputs:
            raise ScenarioError(f"[summary] {name}: not a Real output of the scenario's "
                                "instances")
        wanted.add((inst, var))
    return wanted


class RunSetUp:
    """The set-up (load, parameters, initialisation in the master's order) and the signal
    handling of a run. The class using it has `scenario`, `plan`, `slaves`,
    `parameter_values`, `algorithm`, `t`, `_stop_signal`, `_on_log(instance, status,
    message)`, and names its slave class in `slave_class` (cosim.fmu.Slave or the lean run's
    ctypes LeanSlave: the same calls)."""

    slave_class: Any

    def initialize(self) -> None:
        """Load, set the parameters, initialise. A bad set-up is usually refused by the first
        call that needs the FMU's model: for this project's FMUs that is fmi2GetReal in
        initialisation mode (the master reads the outputs to feed the inputs before
        fmi2ExitInitializationMode), and the failure message says which call it was."""
        s = self.scenario
        self.warn_free_inputs()
        for name, inst in self.plan.instances.items():
            slave = self.slave_class(name, inst.archive, on_log=self._on_log)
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

    def _check_stop(self) -> None:
        if self._stop_signal is not None:
            raise Interrupted(f"stopped by {signal.Signals(self._stop_signal).name} at "
                              f"t = {self.t:.9g} s")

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

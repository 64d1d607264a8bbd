"""The lean start (issue 19): `fivebar run --native --no-log` without fmpy and numpy.

Importing fmpy (and the numpy it imports) costs a `fivebar run --native --no-log` process
more than its 20 000 steps. This path takes exactly the runs where it gives today's results:
the shipped scenario with the native FMUs, no log (hence no --live, no scene), no
manipulators, the compiled core available and both FMUs' bytes validated by fmpy before
(cosim.fmu's marker). Anything else returns None before anything is loaded, printed or
refused, and `fivebar run` takes today's path (cosim.runner.run).

It does what today's path does, in the same order, with the same checks and messages:
cosim.system plans the calls, cosim.reference_check checks the reference, the FMUs are
loaded by cosim.fmi2_ctypes.LeanSlave (the calls and callbacks of fmpy's FMU2Slave), the
algorithm (cosim.algorithm) and the compiled core (cosim/core) take the steps in blocks of
BLOCK_STEPS, and the summary's figures come from the compiled core's helpers: numpy's
pairwise summation for the RMS, maxima (the same in any order). A summary variable holding
a NaN anywhere is summarised by cosim.summary with numpy, as today (NaN-ignoring
reductions and their warnings). tests/test_lean_run.py compares both paths bit for bit.
"""

from __future__ import annotations

import ctypes
import math
import os
import time
from typing import Any

from .errors import CosimError, Interrupted
from .fmu import Slave
from .run_setup import RunSetUp, print_fmu_log, summary_variables
from .scenario import Scenario
from .summary import SummarySpec, _g
from .system import SystemPlan, build_system

BLOCK_STEPS = 250  # steps per call of the core, as the master's blocks (signals between)


class LeanResult:
    """cosim.execution.RunResult's fields (that module imports numpy; a plain class: a
    dataclass costs 0.5 ms to create)."""

    def __init__(self, steps: int, t_end: float, wall_time: float,
                 error: BaseException | None) -> None:
        self.steps, self.t_end, self.wall_time, self.error = steps, t_end, wall_time, error

    @property
    def ok(self) -> bool:
        return self.error is None


class LeanOutcome:
    """cosim.runner.RunOutcome's fields that `fivebar run --no-log` reads."""

    log = None  # no log is written

    def __init__(self, result: LeanResult, summary: dict[str, str],
                 execution: LeanExecution) -> None:
        self.result, self.summary, self.execution = result, summary, execution


def run_lean(scenario: Scenario, progress: bool = True, verbose: bool = False,
             allow_large: bool = False) -> LeanOutcome | None:
    """Run the scenario without a log as cosim.runner.run(scenario, None, ...) would, or
    None (nothing done) where this path cannot give the same results."""
    from . import core
    from .fmi2_ctypes import LeanSlave, open_validated

    if os.environ.get("FIVEBAR_LEAN") == "off":  # today's path (tests, benchmarks)
        return None
    lib = core.library(quiet=True)
    if lib is None:  # today's path says why, once, and takes the Python loop
        return None
    archives = {}
    for spec in scenario.instances:
        archive = open_validated(spec.fmu)
        if archive is None:
            return None
        archives[spec.name] = archive
    # cosim.runner.prepare(scenario, log=False) and check_run_size, in their order
    from .reference_check import check_references
    from .runner import check_run_size

    summary_spec = SummarySpec.from_dict(scenario.summary)
    plan = build_system(scenario, archives, observe_all=False)
    wanted = summary_variables(summary_spec, plan)
    if not wanted <= plan.observed:
        plan = build_system(scenario, archives, observe_all=False, observed=wanted)
    check_references(plan)
    if not allow_large:
        check_run_size(scenario, plan, log=False)
    LeanSlave.core = lib
    execution = LeanExecution(scenario, plan, summary_spec, lib, progress, verbose)
    result = execution.run()
    return LeanOutcome(result, execution.summary, execution)


class LeanExecution(RunSetUp):
    """cosim.execution.Execution for one observer (the summary) and a progress bar, the
    compiled core only."""

    def __init__(self, scenario: Scenario, plan: SystemPlan, spec: SummarySpec,
                 lib: ctypes.CDLL, progress: bool, verbose: bool) -> None:
        self.scenario, self.plan, self.spec, self.lib = scenario, plan, spec, lib
        self.verbose = verbose
        self.slaves: dict[str, Slave] = {}
        self.algorithm: Any = None
        self.parameter_values: dict[str, dict[str, Any]] = {}
        self.k, self.t = 0, scenario.start_time
        self.points = 0  # communication points the summary holds
        self.summary: dict[str, str] = {}
        self._stop_signal: int | None = None
        self._core_plan: Any = None
        self.progress = None
        if progress:
            from .observers.progress import ProgressBar

            self.progress = ProgressBar()

    @property
    def slave_class(self):  # imported here: the module is read by every `fivebar run`
        from .fmi2_ctypes import LeanSlave

        return LeanSlave

    # ------------------------------------------------------------------ as Execution's
    def _on_log(self, instance: str, status: int, message: str) -> None:
        if self._core_plan is not None:  # inside a call of the core: at step plan.k
            self.k = self._core_plan.k
            self.t = self.scenario.start_time + self.k * self.scenario.step
        print_fmu_log(instance, status, message, self.verbose)

    def run(self) -> LeanResult:
        error: BaseException | None = None
        wall = 0.0
        previous = self._install_signal_handlers()
        try:
            self.initialize()
            self._start_summary()
            if self.progress is not None:
                self.progress.simulation_initialized(self)
            wall = self._loop()
        except (CosimError, KeyboardInterrupt) as exc:
            error = exc
        except OSError as exc:
            error = CosimError(f"I/O error while running: {exc}")
        except BaseException as exc:  # a bug: said as the master says it, then re-raised
            error = CosimError(f"internal error at t = {self.t:.9g} s: "
                               f"{type(exc).__name__}: {exc}")
            raise
        finally:
            self._core_plan = None
            self._restore_signal_handlers(previous)
            if isinstance(error, KeyboardInterrupt):
                error = Interrupted(f"interrupted by SIGINT at t = {self.t:.9g} s")
            if self.progress is not None:
                self.progress.simulation_finished(self, error)
            self.summary = self._finish_summary()
            for slave in self.slaves.values():
                try:
                    slave.close()
                except Exception as exc:  # noqa: BLE001 - report it, free the rest
                    error = error or CosimError(
                        f"{slave.name}: freeing the instance failed: {type(exc).__name__}: {exc}")
        return LeanResult(self.k, self.t, wall, error)

    # ------------------------------------------------------------------ the loop
    def _start_summary(self) -> None:
        alg = self.algorithm
        names = self.spec.variables
        self.width = len(alg.buffer)
        self.columns = (ctypes.c_long * max(1, len(names)))(
            *(alg.offsets[i] + alg.index[i][v] for i, _, v in (n.partition(".") for n in names)))
        self.units = {n: self.plan.instances[n.partition(".")[0]].variable(
            n.partition(".")[2]).unit or "" for n in names}
        self.stride = self.scenario.steps + 1  # every point, one array per variable
        self.data = (ctypes.c_double * max(1, len(names) * self.stride))()
        self.rows = (ctypes.c_double * ((BLOCK_STEPS + 1) * self.width))()
        ctypes.memmove(self.rows, alg.buffer, self.width * 8)  # point t_0
        self._gather(0, 1, 0)
        self.wall_start = time.perf_counter()

    def _gather(self, row: int, n: int, at: int) -> None:
        if n > 0:
            self.lib.fb_gather(ctypes.addressof(self.rows) + row * self.width * 8, n,
                               self.width, self.columns, len(self.spec.variables),
                               self.data, self.stride, at)
            self.points = at + n

    def _loop(self) -> float:
        n, s = self.scenario.steps, self.scenario
        steps = self.algorithm.compiled(self.lib)
        plan = steps.plan
        plan.k, plan.op = 0, 0
        rows = ctypes.addressof(self.rows)
        started = time.perf_counter()
        while self.k < n:
            if plan.op == 0:
                self._check_stop()
            row0 = plan.k  # its point is in the summary already: the core writes from k + 1
            self._core_plan = plan
            try:
                ok = steps.run(min(n, row0 + BLOCK_STEPS), rows, row0)
            finally:
                self._core_plan = None
            self._gather(1, plan.k - row0, row0 + 1)
            self.k, self.t = plan.k, s.start_time + plan.k * s.step
            if self.progress is not None:
                self.progress.steps_complete(row0, (self.t,), None)
            if not ok:
                self.algorithm.report(plan.k, plan.op, plan.status)
                plan.op += 1  # a warning: the step goes on after that call
        return time.perf_counter() - started

    # ------------------------------------------------------------------ the summary
    def _column(self, j: int) -> int:
        return ctypes.addressof(self.data) + j * self.stride * 8

    def _finish_summary(self) -> dict[str, str]:
        """cosim.observers.summary.SummaryObserver.compute, the figures from the core."""
        if self.points == 0:  # failed before the first communication point
            return {}
        wall_time = time.perf_counter() - self.wall_start
        m, lib = self.points, self.lib
        if any(lib.fb_count_nan(self._column(j), m) for j in range(len(self.spec.variables))):
            out = self._numpy_summary()
        else:
            out = self._figures()
        s = self.scenario
        simulated = (s.start_time + (m - 1) * s.step) - s.start_time
        out["simulated"] = f"{simulated:.6g} s"
        out["wall time"] = f"{wall_time:.3g} s"
        if wall_time > 0:
            out["faster than real time"] = f"{simulated / wall_time:.3g}x"
        return out

    def _figures(self) -> dict[str, str]:
        return {label: "n/a (run ended before)" if value is None else _g(value, unit)
                for label, (value, unit) in self.figures().items()}

    def figures(self) -> dict[str, tuple[float | None, str]]:
        """cosim.summary.summarize's figures unrounded (label: value, unit; None: no point
        from the settle time on), for columns without NaN: np.nanmean(e * e) is numpy's
        pairwise sum over the count; the maxima are exact in any order."""
        spec, m, lib = self.spec, self.points, self.lib
        j = 0
        out: dict[str, tuple[float | None, str]] = {}
        for name in spec.tracking_error:
            e, unit = self._column(j), self.units[name]
            short = name.split(".", 1)[1]
            out[f"final |{short}|"] = abs(self.data[j * self.stride + m - 1]), unit
            out[f"RMS {short}"] = math.sqrt(lib.fb_sum_squares(e, m) / m), unit
            if spec.settle_time is not None:
                first = self._first_at(spec.settle_time - 1e-9, m)
                out[f"max |{short}| from {spec.settle_time:g} s"] = (
                    lib.fb_max_abs(e + first * 8, m - first) if first < m else None, unit)
            j += 1
        for name in spec.torque:
            short = name.split(".", 1)[1]
            out[f"peak |{short}|"] = lib.fb_max_abs(self._column(j), m), self.units[name]
            j += 1
        if spec.closure:
            out["largest closure residual"] = (
                lib.fb_max_norm(self._column(j), m, len(spec.closure), self.stride),
                self.units[spec.closure[0]])
            j += len(spec.closure)
        if spec.residuals:
            largest = max(lib.fb_max_abs(self._column(j + i), m)
                          for i in range(len(spec.residuals)))
            out["largest |closure_residual[k]|"] = largest, self.units[spec.residuals[0]]
        return out

    def _first_at(self, threshold: float, m: int) -> int:
        """The first point k < m with t_k = start + k h >= threshold (m: none); t_k grows
        with k (each rounding is monotonic), so the late points are a tail."""
        s = self.scenario
        k = min(m, max(0, int((threshold - s.start_time) / s.step)))
        while k > 0 and s.start_time + (k - 1) * s.step >= threshold:
            k -= 1
        while k < m and s.start_time + k * s.step < threshold:
            k += 1
        return k

    def _numpy_summary(self) -> dict[str, str]:
        """A NaN somewhere: cosim.summary.summarize itself, on the same values."""
        import numpy as np

        from .summary import summarize

        m, s = self.points, self.scenario
        data = np.frombuffer(self.data, dtype=np.float64).reshape(-1, self.stride)[:, :m]
        t = s.start_time + np.arange(0, m) * s.step
        index = {name: i for i, name in enumerate(self.spec.variables)}

        def column(name: str):
            return t, data[index[name]], self.units[name]

        return summarize(self.spec, column)

"""An execution: load the slaves, initialise, then step (manipulators, algorithm, observers).

`Execution.step` does exactly what libcosim's does: manipulators, then the algorithm's step,
then the observers. `run` does the same for many steps at a time in the compiled core
(cosim/core), which returns where a manipulator or a per-step observer must act; the
observers take the communication points as blocks of rows (`Observer.steps_complete`). Where
the core cannot be built, the Python loop takes the same steps and gives the same results.

Whatever ends the run (the horizon, an FMU failure, Ctrl-C, SIGTERM), every observer gets
`simulation_finished` (the MCAP logger finishes its file there) and every slave is
terminated and freed.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .algorithm import CompiledSteps, FixedStepAlgorithm
from .errors import CosimError, Interrupted, SimulationError
from .fmu import Slave
from .manipulators import Manipulator
from .observers import Observer
from .run_setup import RunSetUp, print_fmu_log
from .scenario import Scenario
from .system import SystemPlan

LogPrinter = Callable[[str, int, str], None]
BLOCK_STEPS = 250  # communication points per block of rows handed to the observers


def _takes_blocks(observer: Observer) -> bool:
    """An observer whose nearest class (in its MRO) that defines steps_complete or
    step_complete defines steps_complete takes blocks of rows; one whose nearest defines only
    step_complete is called at every step, with the algorithm's buffer holding that point
    (e.g. a subclass of a block observer that acts per step)."""
    for cls in type(observer).__mro__:
        if cls is Observer:
            return True
        if "steps_complete" in cls.__dict__:  # a class with both takes blocks
            return True
        if "step_complete" in cls.__dict__:
            return False
    return True


@dataclass
class RunResult:
    steps: int  # communication steps completed
    t_end: float  # last communication point reached
    wall_time: float  # seconds, from the first step to the end of the loop
    error: BaseException | None

    @property
    def ok(self) -> bool:
        return self.error is None


class Execution(RunSetUp):
    slave_class = Slave

    def __init__(self, scenario: Scenario, plan: SystemPlan,
                 observers: Sequence[Observer] = (), manipulators: Sequence[Manipulator] = (),
                 log_printer: LogPrinter | None = print_fmu_log,
                 stepping: str = "auto") -> None:
        """stepping: "auto" (the compiled core where it can be built, else the Python loop)
        or "python" (the Python loop); both give the same results, bit for bit."""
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
        if stepping not in ("auto", "python"):
            raise ValueError(f"stepping {stepping!r}: expected 'auto' or 'python'")
        self.stepping = stepping
        self.compiled = False  # the run used the compiled core
        self._rows: np.ndarray | None = None
        self._core_running = False
        self._steps: CompiledSteps | None = None

    # ------------------------------------------------------------------ logging
    def _on_log(self, instance: str, status: int, message: str) -> None:
        if self._core_running:  # inside a call of the core: the points up to t_k first
            k = self._steps.plan.k
            self.k, self.t = k, self.scenario.start_time + k * self.scenario.step
            self._filled = k - self._row0 + 1
            self._deliver()
        elif self._rows is not None:  # in the Python loop: the points up to t_k first
            self._deliver()
        if self.log_printer is not None:
            self.log_printer(instance, status, message)
        for o in self.observers:
            o.fmu_log(instance, status, message)

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        """One macro step: manipulators, the algorithm, then the observers."""
        if self._rows is None:
            self._start_block()
        for m in self.manipulators:
            m.step_starting(self.k, self.t)
        self.t = self.algorithm.do_step(self.k)
        self.k += 1
        self._store_point()
        self._deliver()

    def _start_block(self) -> None:
        """The block of rows the observers get (point k in row k - row0), holding point t_0."""
        alg = self.algorithm
        self._width = len(alg.buffer)
        self._rows = np.zeros((BLOCK_STEPS, self._width))
        self._row_views = [memoryview(self._rows[r]).cast("B") for r in range(BLOCK_STEPS)]
        self._source = memoryview(alg.buffer).cast("B")
        self._row0, self._filled, self._given = self.k, 0, 0
        self._legacy = [not _takes_blocks(o) for o in self.observers]
        limits = [o.max_block_steps for o in self.observers if o.max_block_steps]
        self._block_steps = max(1, min([BLOCK_STEPS, *limits]))
        self._store_point()
        self._deliver()

    def _store_point(self) -> None:
        """The algorithm's buffer (point self.k) into the next row of the block."""
        if self._filled == self._block_steps:
            self._deliver()
        self._row_views[self._filled][:] = self._source
        self._filled += 1

    def _deliver(self) -> None:
        """The rows not yet given, to every observer in order; then, outside the core, the
        block starts again empty."""
        first, last = self._given, self._filled
        if last > first:
            k0 = self._row0 + first
            s = self.scenario
            t = s.start_time + np.arange(k0, self._row0 + last) * s.step
            rows = self._rows[first:last]
            self._given = last  # given once, even if an observer fails on them
            for o, legacy in zip(self.observers, self._legacy, strict=True):
                if legacy:  # a per-step observer: the core returned after this one point
                    for r in range(last - first):
                        o.step_complete(k0 + r, float(t[r]))
                else:
                    o.steps_complete(k0, t, rows)
        if not self._core_running and self._given == self._filled:
            self._row0 += self._filled
            self._filled = self._given = 0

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
            self._start_block()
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
            self._core_running = False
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
        lib = None
        if self.stepping != "python":
            from . import core

            lib = core.library()
        self.compiled = lib is not None
        started = time.perf_counter()
        try:
            if lib is not None:
                self._compiled_loop(self.algorithm.compiled(lib))
            else:
                self._python_loop()
        finally:  # whatever stopped the run, the observers get every point reached
            self._core_running = False
            self._deliver()
        return time.perf_counter() - started

    def _manipulate(self, k: int, due: list[int]) -> int:
        """Before the step from t_k: the observers have every point up to t_k, the
        manipulators due at k act; returns the next step at which one is due."""
        self._deliver()
        for i, m in enumerate(self.manipulators):
            if due[i] == k:
                m.step_starting(k, self.t)
                nxt = m.next_step(k + 1)
                due[i] = self.scenario.steps if nxt is None else max(k + 1, nxt)
        return min(due, default=self.scenario.steps)

    def _schedule(self) -> tuple[list[int], int]:
        n = self.scenario.steps
        due = []
        for m in self.manipulators:
            nxt = m.next_step(self.k)
            due.append(n if nxt is None else max(self.k, nxt))
        return due, min(due, default=n)

    def _python_loop(self) -> None:
        """Today's loop, one step per Python iteration (where the core cannot be built)."""
        n = self.scenario.steps
        algorithm_step = self.algorithm.do_step
        due, next_due = self._schedule()
        legacy = any(self._legacy)
        for k in range(self.k, n):
            self._check_stop()
            if k == next_due:
                next_due = self._manipulate(k, due)
            self.k = k  # a failure inside the step is reported at t_k
            t = algorithm_step(k)
            self.t, self.k = t, k + 1
            self._store_point()
            if legacy:
                self._deliver()

    def _compiled_loop(self, steps: CompiledSteps) -> None:
        """Many steps per call of the compiled core, returning where a manipulator or a
        per-step observer must act, when the block of rows is full, and at a status that is
        not fmi2OK (reported as the Python loop does; after a warning the step goes on)."""
        n = self.scenario.steps
        plan = steps.plan
        plan.k, plan.op = self.k, 0
        self._steps = steps
        due, next_due = self._schedule()
        legacy = any(self._legacy)
        rows_address = self._rows.ctypes.data
        s, block = self.scenario, self._block_steps
        while self.k < n:
            if plan.op == 0:  # between steps
                self._check_stop()
                if self.k == next_due:
                    next_due = self._manipulate(self.k, due)
                if self._filled == block:
                    self._deliver()
            k_end = min(n, next_due, self.k + 1 if legacy else n,
                        self._row0 + block - 1)
            self._core_running = True
            try:
                ok = steps.run(k_end, rows_address, self._row0)
            finally:
                self._core_running = False
            self.k = plan.k
            self.t = s.start_time + plan.k * s.step
            self._filled = plan.k - self._row0 + 1
            if not ok:
                self._deliver()  # every point up to t_k, then what stopped step k
                self.algorithm.report(plan.k, plan.op, plan.status)
                plan.op += 1  # a warning: the step goes on after that call
            elif legacy:
                self._deliver()

def describe_failure(error: BaseException) -> str:
    if isinstance(error, SimulationError | CosimError):
        return str(error)
    return f"{type(error).__name__}: {error}"

"""The fixed-step algorithm: transfer values at a communication point, step every slave.

Buffers are allocated once: per instance one ctypes array of values (its outputs in the order
they are read, then its inputs), per planned call a value-reference array and a view into that
buffer. The hot loop calls the raw fmi2GetReal/fmi2SetReal/fmi2DoStep and checks the status
itself. Time is start + k h, never summed.

The same plan, handed to the compiled core (cosim/core/stepper.c, `CompiledSteps`), runs
many steps per call with the same calls in the same order; `report` turns a status the core
stopped at into exactly the error (or the warning) the Python loop gives.

The raw functions are called through prototypes without `argtypes`, with every argument
already a ctypes object: ctypes then converts nothing (measured: 1.5 instead of 2.0 us per
call through fmpy's bound functions, which check and convert each argument).
"""

from __future__ import annotations

import ctypes
from typing import TYPE_CHECKING, Any

from .fmu import Slave
from .system import Get, SystemPlan

if TYPE_CHECKING:
    from .core import FbPlan

Double = ctypes.c_double
UInt = ctypes.c_uint
_RAW = ctypes.CFUNCTYPE(ctypes.c_int)  # int f(...), arguments passed as given


def raw(function: Any) -> Any:
    """The same C function, callable without per-call argument conversion."""
    f = _RAW(ctypes.cast(function, ctypes.c_void_p).value)
    f.argtypes = None
    return f


class FixedStepAlgorithm:
    """Sample-and-hold coupling on the grid t_k = start + k h, k = 0..N."""

    def __init__(self, plan: SystemPlan, slaves: dict[str, Slave], start_time: float,
                 step: float) -> None:
        self.plan = plan
        self.slaves = slaves
        self.start_time = start_time
        self.step_size = step
        # one contiguous buffer, instances side by side in plan order: an observer copies a
        # whole communication point with one copy
        sizes = {name: len(inst.log_names) for name, inst in plan.instances.items()}
        self.buffer = (Double * max(1, sum(sizes.values())))()
        self.offsets: dict[str, int] = {}
        self.values: dict[str, Any] = {}
        self.index: dict[str, dict[str, int]] = {}
        offset = 0
        for name, inst in plan.instances.items():
            self.offsets[name] = offset
            self.values[name] = (Double * max(1, sizes[name])).from_buffer(self.buffer,
                                                                           offset * 8)
            self.index[name] = {n: i for i, n in enumerate(inst.log_names)}
            offset += sizes[name]
        self._calls: list[tuple] = []
        self._h = Double(step)
        self._t = {name: Double(start_time) for name in slaves}
        for op in plan.operations:
            slave = slaves[op.instance]
            inst = plan.instances[op.instance]
            idx = self.index[op.instance]
            first = idx[op.names[0]]
            n = len(op.names)
            assert [idx[x] for x in op.names] == list(range(first, first + n)), op
            vrs = (UInt * n)(*(inst.variable(x).valueReference for x in op.names))
            view = (Double * n).from_buffer(self.values[op.instance], first * 8)
            component = ctypes.c_void_p(slave.component)
            if isinstance(op, Get):
                self._calls.append((True, raw(slave.fmi2GetReal), component, vrs,
                                    ctypes.c_size_t(n), view, (), slave, "fmi2GetReal"))
            else:
                copies = tuple((view, j, self.values[src], self.index[src][out])
                               for j, (src, out) in enumerate(op.sources))
                self._calls.append((False, raw(slave.fmi2SetReal), component, vrs,
                                    ctypes.c_size_t(n), view, copies, slave, "fmi2SetReal"))
        self._steppers = [(raw(s.fmi2DoStep), ctypes.c_void_p(s.component), self._t[name], s)
                          for name, s in slaves.items()]
        self._true = ctypes.c_int(1)

    def time(self, k: int) -> float:
        return self.start_time + k * self.step_size

    def read_unconnected_inputs(self) -> None:
        """Inputs no connection drives hold their start (or set) value: read it once."""
        for name, inst in self.plan.instances.items():
            free = [n for n in inst.inputs if n not in inst.connected_inputs]
            if not free:
                continue
            values = self.slaves[name].get_values([inst.variable(n) for n in free])
            for n in free:
                self.values[name][self.index[name][n]] = values[n]

    def transfer(self, t: float) -> None:
        """Get outputs and set inputs in the planned order, at communication point t."""
        for is_get, fn, component, vrs, n, view, copies, slave, fname in self._calls:
            if not is_get:
                for dst, j, src, i in copies:
                    dst[j] = src[i]
            status = fn(component, vrs, n, view)
            if status:
                slave.check(status, fname, t)

    def do_step(self, k: int) -> float:
        """Step every slave from t_k to t_{k+1}, then transfer at t_{k+1}; returns t_{k+1}."""
        t = self.start_time + k * self.step_size
        h, true = self._h, self._true
        for fn, component, t_arg, slave in self._steppers:
            t_arg.value = t
            status = fn(component, t_arg, h, true)
            if status:
                slave.check(status, f"fmi2DoStep(t = {t:.9g} s, h = {h.value:g} s)", t)
        t_next = self.start_time + (k + 1) * self.step_size
        self.transfer(t_next)
        return t_next

    def report(self, k: int, op: int, status: int) -> None:
        """What the Python loop does for status `status` of operation `op` of step k (the
        core's numbering: the slaves' doSteps, then the planned calls): a warning is logged,
        anything worse raises the same SimulationError."""
        if op < len(self._steppers):
            t = self.start_time + k * self.step_size
            slave = self._steppers[op][3]
            slave.check(status, f"fmi2DoStep(t = {t:.9g} s, h = {self._h.value:g} s)", t)
        else:
            call = self._calls[op - len(self._steppers)]
            call[7].check(status, call[8], self.start_time + (k + 1) * self.step_size)

    def compiled(self, lib: Any) -> CompiledSteps:
        return CompiledSteps(self, lib)


def _address(pointer: Any) -> int:
    return ctypes.cast(pointer, ctypes.c_void_p).value


class CompiledSteps:
    """The algorithm's plan as the compiled core's structures (pointers into the algorithm's
    buffer and value-reference arrays, which this object keeps alive with the algorithm)."""

    def __init__(self, alg: FixedStepAlgorithm, lib: Any) -> None:
        from .core import FbCall, FbPlan, FbStepper

        self.algorithm = alg
        steppers = [FbStepper(_address(fn), ctypes.c_void_p(s.component).value)
                    for fn, _, _, s in alg._steppers]
        calls, self._keep = [], []
        for is_get, fn, component, vrs, n, view, copies, _, _ in alg._calls:
            base = ctypes.addressof(alg.buffer)
            pairs = [v for (dst, j, src, i) in copies
                     for v in ((ctypes.addressof(dst) - base) // 8 + j,
                               (ctypes.addressof(src) - base) // 8 + i)]
            flat = (ctypes.c_long * max(1, len(pairs)))(*pairs)
            self._keep.append(flat)
            calls.append(FbCall(_address(fn), component.value, ctypes.addressof(vrs), n.value,
                                (ctypes.addressof(view) - base) // 8, 1 if is_get else 0,
                                len(copies), ctypes.addressof(flat)))
        self._steppers = (FbStepper * max(1, len(steppers)))(*steppers)
        self._calls = (FbCall * max(1, len(calls)))(*calls)
        self.plan: FbPlan = FbPlan(alg.start_time, alg.step_size, len(steppers), len(calls),
                                   len(alg.buffer), self._steppers, self._calls,
                                   ctypes.addressof(alg.buffer), 0, 0, 0)
        self._run = lib.fb_run
        self._plan_ref = ctypes.byref(self.plan)

    def run(self, k_end: int, rows_address: int, row0: int) -> bool:
        """Steps from plan.k up to k_end, point k + 1 into row k + 1 - row0 of the block at
        rows_address; False when a status that is not fmi2OK stopped it (plan.k, plan.op,
        plan.status)."""
        return self._run(self._plan_ref, k_end, rows_address, row0) == 0

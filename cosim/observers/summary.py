"""Keeps the summary's variables at every communication point and reports at the end."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from ..summary import SummarySpec, metric_values, summarize
from . import Observer

if TYPE_CHECKING:
    from ..execution import Execution


class SummaryObserver(Observer):
    def __init__(self, spec: SummarySpec) -> None:
        self.spec = spec
        self.blocks: list[np.ndarray] = []  # per block: t, then the variables, one row a point
        self.wall_start: float | None = None
        self.wall_time = 0.0
        self.t_start = self.t_end = 0.0
        self.result: dict[str, str] = {}
        self.metrics: dict[str, float] = {}  # the same figures as numbers (fivebar sweep)

    def simulation_initialized(self, execution: Execution) -> None:
        alg = execution.algorithm
        self.units = {}
        self.columns = []
        for name in self.spec.variables:
            inst, _, var = name.partition(".")
            self.columns.append(alg.offsets[inst] + alg.index[inst][var])
            self.units[name] = execution.plan.instances[inst].variable(var).unit or ""
        self.t_start = self.t_end = execution.t

    def steps_complete(self, k0: int, t: np.ndarray, rows: np.ndarray) -> None:
        if k0 == 0:
            self.wall_start = time.perf_counter()
        block = np.empty((len(t), 1 + len(self.columns)))
        block[:, 0] = t
        block[:, 1:] = rows[:, self.columns]
        self.blocks.append(block)
        self.t_end = float(t[-1])

    def simulation_finished(self, execution: Execution, error: BaseException | None) -> None:
        if self.wall_start is not None:
            self.wall_time = time.perf_counter() - self.wall_start
        self.result = self.compute()
        if self.blocks:
            self.metrics = metric_values(self.spec, self._columns())

    def _columns(self):
        data = np.concatenate(self.blocks)
        index = {name: i + 1 for i, name in enumerate(self.spec.variables)}

        def column(name: str):
            return data[:, 0], data[:, index[name]], self.units[name]

        return column

    def compute(self) -> dict[str, str]:
        if not self.blocks:  # failed before the first communication point
            return {}
        out = summarize(self.spec, self._columns())
        simulated = self.t_end - self.t_start
        out["simulated"] = f"{simulated:.6g} s"
        out["wall time"] = f"{self.wall_time:.3g} s"
        if self.wall_time > 0:
            out["faster than real time"] = f"{simulated / self.wall_time:.3g}x"
        return out

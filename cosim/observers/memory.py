"""Keeps chosen variables of every communication point in memory (tests, notebooks)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import Observer

if TYPE_CHECKING:
    from ..execution import Execution


class MemoryRecorder(Observer):
    """Records `instance.variable` values (outputs or inputs) at every t_k."""

    def __init__(self, names: list[str]) -> None:
        self.names = list(names)
        self._rows: list[tuple[float, ...]] = []

    def simulation_initialized(self, execution: Execution) -> None:
        alg = execution.algorithm
        self._sources = []
        for name in self.names:
            inst, _, var = name.partition(".")
            self._sources.append((alg.values[inst], alg.index[inst][var]))

    def step_complete(self, k: int, t: float) -> None:
        self._rows.append((t,) + tuple(v[i] for v, i in self._sources))

    @property
    def t(self) -> np.ndarray:
        return np.array([r[0] for r in self._rows])

    def __getitem__(self, name: str) -> np.ndarray:
        j = self.names.index(name) + 1
        return np.array([r[j] for r in self._rows])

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
        self._blocks: list[np.ndarray] = []  # per block: t, then the names, one row a point

    def simulation_initialized(self, execution: Execution) -> None:
        alg = execution.algorithm
        self._columns = []
        for name in self.names:
            inst, _, var = name.partition(".")
            self._columns.append(alg.offsets[inst] + alg.index[inst][var])

    def steps_complete(self, k0: int, t: np.ndarray, rows: np.ndarray) -> None:
        block = np.empty((len(t), 1 + len(self._columns)))
        block[:, 0] = t
        block[:, 1:] = rows[:, self._columns]
        self._blocks.append(block)

    def _data(self) -> np.ndarray:
        if len(self._blocks) != 1:  # joined once, then kept as one block
            self._blocks = [np.concatenate(self._blocks) if self._blocks else
                            np.empty((0, 1 + len(self.names)))]
        return self._blocks[0]

    @property
    def t(self) -> np.ndarray:
        return self._data()[:, 0].copy()

    def __getitem__(self, name: str) -> np.ndarray:
        j = self.names.index(name) + 1
        return self._data()[:, j].copy()

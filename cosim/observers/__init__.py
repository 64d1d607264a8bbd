"""Observers of a co-simulation run: they read values, never write them.

Every callback has a no-op default, so an observer overrides only the events it needs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..execution import Execution


class Observer:
    """Called by the execution at its events; reads `execution.algorithm.values`."""

    def simulation_initialized(self, execution: Execution) -> None:
        """The slaves are initialised and the values at t_0 are transferred."""

    def step_complete(self, k: int, t: float) -> None:
        """Values at communication point t_k = t are transferred (outputs at t_k, inputs
        applied from t_k on)."""

    def fmu_log(self, instance: str, status: int, message: str) -> None:
        """An FMU (or the master about an FMU) logged a line."""

    def simulation_finished(self, execution: Execution, error: BaseException | None) -> None:
        """The run ended, normally (error is None) or not; release resources here."""

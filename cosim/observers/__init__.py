"""Observers of a co-simulation run: they read values, never write them.

Every callback has a no-op default, so an observer overrides only the events it needs.
An observer takes the communication points either as blocks of rows (`steps_complete`, what
the master's own observers do: the compiled core runs many steps per call) or one at a time
(`step_complete`, reading the algorithm's buffer; the core then returns after every step).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

    from ..execution import Execution


class Observer:
    """Called by the execution at its events; reads `execution.algorithm.values`."""

    def simulation_initialized(self, execution: Execution) -> None:
        """The slaves are initialised and the values at t_0 are transferred."""

    def step_complete(self, k: int, t: float) -> None:
        """Values at communication point t_k = t are transferred (outputs at t_k, inputs
        applied from t_k on)."""

    # at most this many points per block (None: any); e.g. a pacer that sleeps between steps
    max_block_steps: int | None = None

    def steps_complete(self, k0: int, t: np.ndarray, rows: np.ndarray) -> None:
        """Points t_k0 .. t_k0+n-1 are transferred: t holds their times, rows (n, width) the
        algorithm's buffer at each (instances side by side, `algorithm.offsets` and `index`
        say where each value is). Both are views valid during this call only: keep copies.
        Override this or step_complete, not both."""

    def fmu_log(self, instance: str, status: int, message: str) -> None:
        """An FMU (or the master about an FMU) logged a line."""

    def simulation_finished(self, execution: Execution, error: BaseException | None) -> None:
        """The run ended, normally (error is None) or not; release resources here."""

"""Manipulators may write: they run before each step (libcosim's split of roles).

The CLI's --set overrides are applied as parameters before initialisation, so no manipulator
is needed for them; this is the hook for time-stamped actions.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .execution import Execution


class Manipulator:
    def simulation_initialized(self, execution: Execution) -> None:
        """Called once the slaves are initialised, before the first step."""

    def step_starting(self, k: int, t: float) -> None:
        """Called before the step from t_k = t; may set inputs or tunable parameters."""

    def next_step(self, k: int) -> int | None:
        """The first step k' >= k before which step_starting must be called (None: never
        again). The default, k, calls it before every step; a manipulator that acts at given
        times says which steps, and the compiled core runs the steps in between in one call."""
        return k

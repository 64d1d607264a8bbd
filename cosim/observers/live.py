"""Paces a run to a multiple of real time, for the live view (`fivebar run --live`).

The live view itself is served by the recorder (the Foxglove SDK's WebSocket server, in the
writer process): a viewer that connects, disconnects or reads slowly only ever costs the
server's queue for that viewer, never a step of the run. Pacing only sleeps in the master,
between steps, when the simulated time is ahead of `rate` x the wall time since t_0.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from . import Observer

if TYPE_CHECKING:
    from ..execution import Execution

AHEAD_SECONDS = 0.002  # sleep only once the run is this far ahead (fewer, longer sleeps)


class LivePacer(Observer):
    def __init__(self, rate: float) -> None:
        if not rate > 0:
            raise ValueError(f"live rate {rate!r} must be > 0 (0: do not pace)")
        self.rate = float(rate)

    def simulation_initialized(self, execution: Execution) -> None:
        self.t0 = execution.scenario.start_time
        self.wall0 = time.perf_counter()
        # blocks of at most AHEAD_SECONDS of paced time: the sleeps stay as fine as before
        self.max_block_steps = max(1, int(AHEAD_SECONDS * self.rate / execution.scenario.step))

    def steps_complete(self, k0: int, t, rows) -> None:
        ahead = (float(t[-1]) - self.t0) / self.rate - (time.perf_counter() - self.wall0)
        if ahead > AHEAD_SECONDS:
            time.sleep(ahead)

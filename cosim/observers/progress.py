"""A one-line progress bar on stderr, for runs that last more than a second in a terminal."""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING, TextIO

from . import Observer

if TYPE_CHECKING:
    from ..execution import Execution

REDRAW_SECONDS = 0.1
SHOW_AFTER_SECONDS = 1.0
WIDTH = 30


class ProgressBar(Observer):
    def __init__(self, stream: TextIO | None = None, force: bool = False) -> None:
        self.stream = stream or sys.stderr
        self.enabled = force or (hasattr(self.stream, "isatty") and self.stream.isatty())
        self.shown = False

    def simulation_initialized(self, execution: Execution) -> None:
        s = execution.scenario
        self.t0, self.t1 = s.start_time, s.stop_time
        self.started = time.perf_counter()
        self.next_draw = self.started + SHOW_AFTER_SECONDS

    def steps_complete(self, k0: int, t, rows) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now < self.next_draw:
            return
        self.next_draw = now + REDRAW_SECONDS
        self.draw(float(t[-1]), now)

    def draw(self, t: float, now: float) -> None:
        fraction = (t - self.t0) / (self.t1 - self.t0)
        filled = int(WIDTH * fraction)
        elapsed = now - self.started
        speed = (t - self.t0) / elapsed if elapsed > 0 else 0.0
        self.stream.write(f"\r[{'#' * filled}{'-' * (WIDTH - filled)}] {100 * fraction:5.1f}%  "
                          f"t = {t:.3f} / {self.t1:g} s  {speed:.1f}x real time ")
        self.stream.flush()
        self.shown = True

    def simulation_finished(self, execution: Execution, error: BaseException | None) -> None:
        if self.shown:
            self.stream.write("\r" + " " * (WIDTH + 60) + "\r")
            self.stream.flush()

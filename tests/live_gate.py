"""`fivebar` with its live pacer gated by a test, so that live-view tests wait on events.

    python tests/live_gate.py GATES fivebar-arguments...

GATES: comma-separated simulated times (may be empty). The run stops before its first step
and, once paced, at the first communication point t >= each gate; at each stop it prints
`fivebar-test-gate: t=T paced=S` on stderr (S: wall seconds since the pacing began, for the
pacing check) and waits for one line on stdin (end of input also releases it: a test that
dies never leaves the run waiting). Only the master waits: the writer process, whose server
the viewers talk to, goes on serving meanwhile, as it does between any two steps of a run.
The gates live in the pacer: a gated run needs `--live-rate` > 0 (e.g. 1000: hardly paced).

Without it, a test had to hope that its viewers connected while a run of a second or two
went on, which a loaded machine does not promise.
"""

from __future__ import annotations

import sys
import time

from cosim import runner
from cosim.cli import main
from cosim.observers.live import LivePacer


def _wait(t: float, paced: float) -> None:
    print(f"fivebar-test-gate: t={t!r} paced={paced!r}", file=sys.stderr, flush=True)
    sys.stdin.readline()


class GatedPacer(LivePacer):
    gates: list[float] = []

    def simulation_initialized(self, execution) -> None:
        # after the logger's set-up (the server listens and has advertised the topics),
        # before the pacer's clock starts: the stop costs the pacing nothing
        _wait(execution.scenario.start_time, 0.0)
        super().simulation_initialized(execution)
        self.pending = sorted(self.gates)

    def step_complete(self, k: int, t: float) -> None:
        super().step_complete(k, t)
        if self.pending and t >= self.pending[0] - 1e-12:
            self.pending.pop(0)
            _wait(t, time.perf_counter() - self.wall0)


if __name__ == "__main__":
    GatedPacer.gates = [float(g) for g in sys.argv[1].split(",") if g.strip()]
    runner.LivePacer = GatedPacer
    sys.exit(main(sys.argv[2:]))

"""The pythonfmu FiveBarController on the generated torque terms, side by side with a former tree.

Run: .venv/bin/python benchmarks/bench_python_controller.py --before DIR [--repeats 5]
with DIR a checkout of the tree to compare with (`git worktree add /tmp/before <commit>`;
it runs this checkout's interpreter with PYTHONPATH=DIR, so it needs no install of its own).

In one run, interleaved, minimum of the repeats (median in brackets):
1. one evaluation of control.computed_torque (the pythonfmu controller's law: closed-form
   passive angles, M~ and h, the law) at the paper's defaults (the built version here) and
   with m11 changed (the run-time-p version), in each tree;
2. the 20 s pythonfmu closed loop as a whole process: `fivebar run --no-log` (the cached
   FMUs of each tree; built once per tree before the timing, not timed).
"""

from __future__ import annotations

from tree_compare import fmt, interleaved

EVALUATION = r"""
import timeit
from fmu_src.model.control import Gains, computed_torque
from fmu_src.model.parameters import FiveBarParameters
for p in (FiveBarParameters(), FiveBarParameters(m11=0.9)):
    args = (p, Gains(), (2.5, 0.6), (0.3, -0.2), (2.51, 0.61), (0.1, 0.1), (0.2, 0.3))
    n = 20000
    print(min(timeit.repeat(lambda: computed_torque(*args), number=n, repeat=5)) / n)
"""


def main() -> None:
    trees, numbers, loop = interleaved(__doc__.splitlines()[0], EVALUATION)
    built = {k: [r[0] for r in numbers[k]] for k in trees}
    run_time = {k: [r[1] for r in numbers[k]] for k in trees}
    print("computed_torque, one evaluation (defaults | m11 changed); fivebar run --no-log")
    for name in trees:
        print(f"  {name:6s} {fmt(built[name], 1e-6, 'us')} | {fmt(run_time[name], 1e-6, 'us')}"
              f";  {fmt(loop[name], 1.0, 's')}")


if __name__ == "__main__":
    main()

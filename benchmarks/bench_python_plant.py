"""The pythonfmu FiveBarPlant on the generated dynamics, side by side with a former tree.

Run: .venv/bin/python benchmarks/bench_python_plant.py --before DIR [--repeats 5]
with DIR a copy of the tree to compare with (`git archive main | tar -x -C DIR`, or a
worktree; it runs this checkout's interpreter with PYTHONPATH=DIR, so it needs no install of
its own).

In one run, interleaved, minimum of the repeats (median in brackets), ratio now / before:
1. one communication step of FiveBarDAE (the pythonfmu plant's model): step(tau, 1 ms) and
   outputs(), as the FMU does each step, over 200 steps of open-loop torques from the
   paper's start (one internal step each), at the paper's defaults (the built version here)
   and at asymmetric parameters with friction on all four joints (the run-time-p version);
   and its two parts: one right-hand side (_rhs, four per internal step) and one outputs();
2. the 20 s pythonfmu closed loop as a whole process: `fivebar run --no-log` (the cached
   FMUs of each tree; built once per tree before the timing, not timed).
"""

from __future__ import annotations

from tree_compare import fmt, interleaved

EVALUATION = r"""
import math, time, timeit
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.simulation import FiveBarDAE
asym = FiveBarParameters(l11=0.11, l12=0.19, l21=0.095, l22=0.175, m12=1.3, m21=0.7,
                         Iz12=0.0015, Iz21=0.003, r12=0.085, r21=0.045, base_distance=0.03,
                         friction11=0.004, friction21=0.003, friction12=0.0015,
                         friction22=0.001)
for p in (FiveBarParameters(), asym):
    best = math.inf
    for _ in range(20):  # short runs, their minimum: the machine is shared
        dae = FiveBarDAE(p)
        dae.initialise(2.3, 1.1, 0.3, -0.2, 0.7, 1.9)
        dae.outputs()
        n = 200
        start = time.perf_counter()
        for k in range(n):
            t = k * 1e-3
            dae.step(0.01 * math.sin(t), -0.02 * math.cos(1.3 * t), 1e-3)
            dae.outputs()
        best = min(best, (time.perf_counter() - start) / n)
    rhs = min(timeit.repeat(lambda: dae._rhs(2.3, 1.1, 0.3, -0.2, 0.01, 0.02, 0.0),
                            number=2000, repeat=40)) / 2000
    def outputs():
        dae._outputs = None
        dae.outputs()
    out = min(timeit.repeat(outputs, number=500, repeat=40)) / 500
    print(best, rhs, out)
"""


def main() -> None:
    trees, rows, loop = interleaved(__doc__.splitlines()[0], EVALUATION)
    # per repeat: (step, rhs, outputs) at the defaults, then the same asymmetric
    labels = ("step + outputs", "_rhs", "outputs()")
    print("FiveBarDAE per 1 ms step, min [median] of the repeats: defaults (built) | "
          "asymmetric with friction (run-time p)")
    for i, label in enumerate(labels):
        for name in trees:
            b = [r[i] for r in rows[name]]
            a = [r[3 + i] for r in rows[name]]
            print(f"  {label:15s} {name:6s} {fmt(b, 1e-6, 'us')} | {fmt(a, 1e-6, 'us')}")
        ratio = [min(r[3 * j + i] for r in rows["now"]) / min(r[3 * j + i] for r in
                                                               rows["before"]) for j in (0, 1)]
        print(f"  {label:15s} now / before: {ratio[0]:.2f} | {ratio[1]:.2f}")
    print("fivebar run --no-log (20 s closed loop, pythonfmu FMUs), min [median]")
    for name in trees:
        print(f"  {name:6s} {fmt(loop[name], 1.0, 's')}")
    print(f"  now / before: {min(loop['now']) / min(loop['before']):.2f}")


if __name__ == "__main__":
    main()

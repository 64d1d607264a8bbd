"""Time to design the paper's problem (16 vertices, 81 grouped LMIs): Clarabel vs SCS.

Run: .venv/bin/python benchmarks/bench_design.py   (or `make bench`)
Prints, for each solver in the same run, the median over REPEATS fresh builds of: build
(restrictions, bounds, cvxpy expressions), compile (cvxpy canonicalisation, once), solve
(first solve at alpha = 0.5: wall time and time inside the solver), re-solve (new alpha,
no re-compilation), verify (numpy); a --max-decay bisection (first build only: SCS takes
tens of seconds); the SCS/Clarabel ratios; the wall time of the whole `fivebar design`
command with its imports.
Targets (issue 4): whole command < 2 s, solve < 0.1 s with Clarabel.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

from design.config import Box, DesignConfig, default_initial_errors
from design.restrictions import check_box_covers, five_bar_restrictions
from design.solving import bisect_decay
from design.theorem1 import Theorem1Options, build_theorem1
from design.verify import verify_theorem1

REPEATS = 3
ROOT = Path(__file__).resolve().parent.parent
SOLVERS = ("CLARABEL", "SCS")


def one_run(solver: str, bisection: bool) -> dict[str, float | str]:
    config = DesignConfig()
    x0 = default_initial_errors(config)
    t0 = time.perf_counter()
    check_box_covers(config.box, config.params, config.reference, config.initial_active)
    restrictions = five_bar_restrictions("paper", config.params, Box())
    problem = build_theorem1(restrictions, Theorem1Options())
    t1 = time.perf_counter()
    problem.compile(solver)
    t2 = time.perf_counter()
    first = problem.solve(0.5)
    t3 = time.perf_counter()
    again = problem.solve(0.3)
    t4 = time.perf_counter()
    verified = first.feasible and verify_theorem1(
        first.values, restrictions, 0.5, first.status, config.margin, True, x0).passed
    t5 = time.perf_counter()
    solves_before = problem.timings.n_solves
    best, _ = bisect_decay(problem.solve) if bisection else (None, None)
    t6 = time.perf_counter()
    return {
        "build": t1 - t0, "compile": t2 - t1, "solve": t3 - t2,
        "solver": first.solver_time, "re-solve": t4 - t3, "verify": t5 - t4,
        "bisection": t6 - t5, "bisection solves": problem.timings.n_solves - solves_before,
        "status": f"{first.status}/{again.status}",
        "verified": "passed" if verified else "REJECTED",
        "max alpha": best.alpha if best else float("nan"),
        "groups": problem.n_groups, "vertices": restrictions.n_vertices,
    }


def median_runs(solver: str) -> dict[str, float | str]:
    """Median over REPEATS runs; the (slow with SCS) bisection runs in the first only."""
    runs = [one_run(solver, bisection=k == 0) for k in range(REPEATS)]
    out: dict[str, float | str] = {}
    for key, value in runs[0].items():
        if isinstance(value, str):
            out[key] = ", ".join(sorted({str(r[key]) for r in runs}))
        elif key.startswith(("bisection", "max alpha")):
            out[key] = float(value)
        else:
            out[key] = statistics.median(float(r[key]) for r in runs)
    return out


def command_time(args: list[str]) -> float:
    """Median wall time of `python -m design.cli ARGS` over 3 runs (imports included)."""
    times = []
    for _ in range(3):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "design.cli", *args], cwd=ROOT, check=True,
                       capture_output=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def import_time() -> float:
    code = "import time; t = time.perf_counter(); import cvxpy; print(time.perf_counter() - t)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    return float(out.stdout)


def main() -> None:
    results = {s: median_runs(s) for s in SOLVERS}
    print(f"Theorem 1, paper's box and Taylor R1: {results['CLARABEL']['vertices']:.0f} "
          f"vertices, {results['CLARABEL']['groups']:.0f} grouped LMIs; median of {REPEATS}")
    keys = ["build", "compile", "solve", "solver", "re-solve", "verify", "bisection"]
    print(f"{'':18}" + "".join(f"{s:>12}" for s in SOLVERS) + f"{'SCS/Clarabel':>14}")
    for key in keys:
        a, b = (float(results[s][key]) for s in SOLVERS)
        print(f"{key + ' [s]':18}{a:12.4f}{b:12.4f}{b / a:14.2f}")
    for key in ("bisection solves", "max alpha"):
        print(f"{key:18}" + "".join(f"{float(results[s][key]):12.6g}" for s in SOLVERS))
    for s in SOLVERS:
        print(f"{s}: statuses (alpha 0.5 / 0.3) {results[s]['status']}; verification "
              f"{results[s]['verified']}")
    print(f"import cvxpy [s]  {import_time():12.4f}")
    for args in ([], ["--max-decay"], ["--method", "lyapunov", "--decay-rate", "3",
                                        "--max-input", "20"]):
        print(f"whole `fivebar design {' '.join(args)}`: {command_time(args):.3f} s "
              "(target < 2 s)")
    solve = float(results["CLARABEL"]["solve"])
    print(f"Clarabel solve {solve:.4f} s: {'meets' if solve < 0.1 else 'misses'} the 0.1 s "
          "target; the rest of the command is Python start-up and imports (cvxpy pulls in "
          "scipy.stats), then cvxpy's compilation")


if __name__ == "__main__":
    main()

"""Running a timing script in this tree and in a former one, side by side.

The pythonfmu benchmarks that compare with a former tree (bench_python_controller.py,
bench_python_plant.py) run this checkout's interpreter with PYTHONPATH set to each tree, so
that the former tree needs no install of its own.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]


def _env(tree: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(tree)}


def evaluation(tree: Path, script: str) -> list[float]:
    """The numbers `script` prints (whitespace-separated), run in `tree`."""
    out = subprocess.run([sys.executable, "-c", script], cwd=tree, env=_env(tree),
                         capture_output=True, text=True, check=True).stdout
    return [float(x) for x in out.split()]


def closed_loop(tree: Path) -> float:
    """Wall time [s] of `fivebar run --no-log` (the 20 s pythonfmu closed loop) in `tree`."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--no-log"], cwd=tree,
                   env=_env(tree), capture_output=True, check=True)
    return time.perf_counter() - start


def fmt(values: list[float], unit: float, suffix: str) -> str:
    """Minimum of the repeats in `unit`, median in brackets."""
    return f"{min(values) / unit:7.2f} {suffix} [{statistics.median(values) / unit:.2f}]"


def interleaved(description: str, script: str):
    """The command line (--before DIR, --repeats N) and the interleaved measurement: each
    tree's FMU cache filled outside the timing, then per repeat and tree `script`'s numbers
    and one closed loop. Returns (trees, {tree: [numbers per repeat]}, {tree: [loop s]})."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--before", type=Path, required=True,
                        help="a checkout of the tree to compare with")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    trees = {"before": args.before.resolve(), "now": HERE}
    for tree in trees.values():
        closed_loop(tree)
    numbers: dict[str, list[list[float]]] = {k: [] for k in trees}
    loop: dict[str, list[float]] = {k: [] for k in trees}
    for _ in range(args.repeats):
        for name, tree in trees.items():
            numbers[name].append(evaluation(tree, script))
            loop[name].append(closed_loop(tree))
    return trees, numbers, loop

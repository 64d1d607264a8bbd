"""Time of the robust design (issue 12) against today's Theorem 1 design.

Run: .venv/bin/python benchmarks/bench_design_robust.py   (or `make bench`)
For 1, 2, 4 and 6 uncertain parameters (±20 %: m12; m12, m22; the four masses; the masses and
the distal inertias), the whole `fivebar design --method robust` command in a fresh process
(imports, the polytope, the lam/c0 search, the numpy verification and the co-simulations at
the 2^n vertices of the parameter box with the native FMUs of the cache, built beforehand),
with its build / compile / solve / verify split from the design record, the number of LMIs,
of Delta's vertices and of co-simulated plants; and the default `fivebar design` (Theorem 1,
16 vertices, 81 grouped LMIs) for comparison. Target: six parameters under 10 s.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FIVEBAR = [sys.executable, "-m", "cosim.cli", "design"]
PARAMETERS = ("m12", "m22", "m11", "m21", "Iz12", "Iz22")
COUNTS = (1, 2, 4, 6)


def command(argv: list[str]) -> tuple[float, dict]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "design.json"
        start = time.perf_counter()
        done = subprocess.run([*FIVEBAR, *argv, "--out", str(out)], cwd=ROOT,
                              capture_output=True, text=True)
        wall = time.perf_counter() - start
        if done.returncode != 0:
            sys.exit(f"fivebar design {' '.join(argv)} failed ({done.returncode}):\n"
                     f"{done.stderr}")
        return wall, json.loads(out.read_text())


def main() -> None:
    from cosim.pipeline.robust_vertices import native_fmu_dir

    native_fmu_dir()  # build the native FMUs into the cache first: not part of the timing
    wall, record = command([])
    t = record["timings"]
    print(f"theorem1 (default): whole command {wall:.2f} s, solve {t['solve_s']:.3f} s, "
          f"verify {t['verify_s']:.3f} s, {record['n_vertices']} vertices, "
          f"{record['n_lmis']} grouped LMIs")
    print(f"{'n':>2} {'wall [s]':>9} {'build':>7} {'compile':>8} {'solve':>7} {'solves':>6} "
          f"{'verify':>7} {'LMIs':>5} {'Delta v.':>8} {'plants':>6} {'bound [rad]':>11} "
          f"{'worst [rad]':>11} {'peak tau':>8}")
    for n in COUNTS:
        argv = ["--method", "robust"]
        for name in PARAMETERS[:n]:
            argv += ["--uncertainty", f"plant.{name}=±20%"]
        wall, record = command(argv)
        t, r = record["timings"], record["robust"]
        m = r["measured"]
        print(f"{n:>2} {wall:>9.2f} {t['build_s']:>7.3f} {t['compile_s']:>8.3f} "
              f"{t['solve_s']:>7.3f} {t['n_solves']:>6} {t['verify_s']:>7.3f} "
              f"{record['n_lmis']:>5} {record['n_vertices']:>8} {len(m['vertices']):>6} "
              f"{r['certified_bound_rad']:>11.4g} {m['worst_max_error_rad']:>11.4g} "
              f"{m['peak_torque_Nm']:>8.4f}")
    print("target: six parameters under 10 s (whole command, co-simulations included)")


if __name__ == "__main__":
    main()

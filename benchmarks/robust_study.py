"""Issue 12's acceptance over issue 11's study: the shipped mass-mismatch study with robust gains.

Run: .venv/bin/python benchmarks/robust_study.py [--workers N]   (about 2 min, native FMUs)
Designs the robust gains for the study's box (masses and distal inertias ±20 %,
`--max-input 40`, with and without `--integral`), writes a copy of
cosim/studies/mass_mismatch.toml whose [gains] are the paper's and those two (each with the
controller saturating at tau_max = 0.1 N.m), runs it with `fivebar sweep --native` (200
samples, seed 11) and prints, per gain set, the worst max |e| on [10, 20] s, the peak |tau|
and whether every sample stays within the certified bound. Acceptance (issue 12): the robust
gains' worst case <= 1e-3 rad with peak |tau| <= 0.1 N.m, no sample above the bound.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
STUDY = ROOT / "cosim" / "studies" / "mass_mismatch.toml"
BOX = tuple((n, 0.2) for n in ("m11", "m12", "m21", "m22", "Iz12", "Iz22"))
TAU_MAX = 0.1


def gain_table(values: dict, integral: bool) -> str:
    parts = []
    for m in ("Kp", "Kv") + (("Ki",) if integral else ()):
        k = values[m]
        parts += [f'"{m}[{i + 1},{j + 1}]" = {float(k[i][j])!r}' for i in range(2)
                  for j in range(2)]
    return "{ " + ", ".join(parts + [f'"tau_max" = {TAU_MAX!r}']) + " }"


def main() -> None:
    import pyarrow.parquet as pq

    from design.api import design
    from design.config import DesignConfig

    parser = argparse.ArgumentParser()
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    bounds, tables = {}, []
    for name, integral in (("robust", False), ("robust_integral", True)):
        r = design(DesignConfig(method="robust", uncertainty=BOX, max_input=40.0,
                                integral=integral, cosimulate=False))
        bounds[name] = r.robust["certified_bound_rad"]
        tables.append(f"{name} = {gain_table(r.values, integral)}")
    text = STUDY.read_text()
    study = text[:text.index("[gains]")] + '[gains]\npaper = "paper"\n' + "\n".join(tables) + "\n"
    with tempfile.TemporaryDirectory() as tmp:
        path, out = Path(tmp) / "robust_study.toml", Path(tmp) / "robust_study.parquet"
        path.write_text(study)
        done = subprocess.run([sys.executable, "-m", "cosim.cli", "sweep", str(path), "--native",
                               "--workers", str(args.workers), "--out", str(out),
                               "--figures", str(Path(tmp) / "figures")], cwd=ROOT)
        if done.returncode != 0:
            sys.exit(f"fivebar sweep failed ({done.returncode})")
        rows = pq.read_table(out).to_pydict()
    gains, error = np.array(rows["gains"]), np.array(rows["max_error"])
    torque, status = np.array(rows["peak_torque"]), np.array(rows["status"])
    print(f"{'gains':<16} {'runs ok':>7} {'worst max|e| [rad]':>18} {'peak |tau| [N.m]':>16} "
          f"{'certified [rad]':>15} {'all within':>10}")
    for name in ("paper", "robust", "robust_integral"):
        m = gains == name
        bound = bounds.get(name)
        within = "" if bound is None else str(bool(np.all(error[m] <= bound)))
        print(f"{name:<16} {int(np.sum(status[m] == 'ok')):>7} {np.max(error[m]):>18.4g} "
              f"{np.max(torque[m]):>16.4g} {'' if bound is None else f'{bound:.4g}':>15} "
              f"{within:>10}")
    print("acceptance: robust worst <= 1e-3 rad with peak |tau| <= 0.1 N.m, all within the bound")


if __name__ == "__main__":
    main()

"""`fivebar run` imports what the run needs and no more (issue 19, a lean start): no design
stack (cvxpy, scipy), no study stack (dask, pandas, pyarrow), and without a log none of the
log's libraries (foxglove, mcap, protobuf) and no importlib.metadata."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from native_helpers import native_dir  # noqa: F401  (fixture)

SHIPPED = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
NEVER = ("cvxpy", "scipy", "dask", "distributed", "pandas", "pyarrow", "design", "sympy")
NOT_WITHOUT_A_LOG = ("foxglove", "mcap", "mcap_protobuf", "google", "importlib.metadata")
PROBE = """
import json, sys
from cosim import cli
code = cli.main(sys.argv[1:])
print(json.dumps([code, sorted(sys.modules)]))
"""


def imported(*args: str, cwd: Path) -> tuple[int, set[str]]:
    proc = subprocess.run([sys.executable, "-c", PROBE, *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300)
    code, modules = json.loads(proc.stdout.strip().splitlines()[-1])
    return code, set(modules)


def roots(modules: set[str], wanted: tuple[str, ...]) -> set[str]:
    return {m for m in modules if any(m == w or m.startswith(w + ".") for w in wanted)}


def test_a_run_without_a_log_imports_neither_the_design_nor_the_log(native_dir,  # noqa: F811
                                                                     tmp_path) -> None:
    code, modules = imported("run", str(SHIPPED), "--fmu-dir", str(native_dir), "--no-log",
                             "--quiet", "--stop-time", "0.1", cwd=tmp_path)
    assert code == 0
    assert "cosim.execution" in modules  # it ran
    assert roots(modules, NEVER + NOT_WITHOUT_A_LOG) == set()


def test_a_logged_run_imports_no_design_or_study_stack(native_dir, tmp_path) -> None:  # noqa: F811
    code, modules = imported("run", str(SHIPPED), "--fmu-dir", str(native_dir), "--quiet",
                             "--stop-time", "0.1", "--out", "run.mcap", cwd=tmp_path)
    assert code == 0 and (tmp_path / "run.mcap").is_file()
    assert roots(modules, NEVER) == set()

"""The command line of the native back-end: `fivebar build --native`, `fivebar run --native`
(built and designed into the per-user cache) and the demo's side-by-side run."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest

from design.fmu_writer import read_design_record
from fmu_src.native.description import GENERATION_TOOL


def fivebar(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600,
                          env={**os.environ, **(env or {})})


def generation_tool(fmu: Path) -> str:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml")).get("generationTool")


def test_build_native_without_a_compiler_says_so_in_one_line(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "CC"}
    env["PATH"] = str(tmp_path / "empty")  # no cc, gcc or clang to find
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "build", "--native", "--out",
                           "out"], cwd=tmp_path, capture_output=True, text=True, env=env,
                          timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "no C compiler found" in proc.stderr
    assert not list(tmp_path.rglob("*.fmu"))
    # and everything else still works without it
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "build", "--out", "out"],
                          cwd=tmp_path, capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (tmp_path / "out").glob("*.fmu")) == [
        "FiveBarController.fmu", "FiveBarPlant.fmu", "FiveBarTrajectory.fmu"]


def test_build_native_writes_both_fmus(tmp_path: Path) -> None:
    proc = fivebar("build", "--native", "--out", "native", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    written = re.findall(r"wrote (\S+)", proc.stdout)
    assert [Path(p).name for p in written] == ["FiveBarPlant.fmu", "FiveBarController.fmu",
                                               "FiveBarTrajectory.fmu"]
    for path in written:
        assert generation_tool(tmp_path / path) == GENERATION_TOOL


def test_run_native_refuses_a_scenario_file(tmp_path: Path) -> None:
    proc = fivebar("run", "--native", "some.toml", cwd=tmp_path)
    assert proc.returncode == 2 and "--native runs the shipped paper scenario" in proc.stderr


@pytest.mark.slow
def test_run_native_builds_and_designs_into_the_cache_once(tmp_path: Path) -> None:
    env = {"FIVEBAR_CACHE_DIR": str(tmp_path / "cache")}
    args = ("run", "--native", "--stop-time", "1", "--no-log", "--quiet")
    first = fivebar(*args, cwd=tmp_path, env=env)
    assert first.returncode == 0, first.stderr
    assert "building the native FMUs" in first.stderr
    (entry,) = (tmp_path / "cache").glob("native-fmus-*")
    for name in ("FiveBarPlant.fmu", "FiveBarController.fmu"):
        assert generation_tool(entry / name) == GENERATION_TOOL
    assert read_design_record(entry / "FiveBarController.fmu")["verdict"] == "accepted"
    second = fivebar(*args, cwd=tmp_path, env=env)
    assert second.returncode == 0 and "building" not in second.stderr
    assert f"FMUs in {entry}" in second.stderr


@pytest.mark.slow
def test_demo_shows_both_back_ends_side_by_side(tmp_path: Path) -> None:
    proc = fivebar("demo", "--out", "out", "--stop-time", "0.5", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    header = proc.stdout.splitlines()[0]
    assert "designed gains" in header and "designed, native FMUs" in header
    wall = next(line for line in proc.stdout.splitlines() if line.startswith("wall time"))
    assert len(re.findall(r"[\d.]+ s", wall)) == 3
    # the native plant is the generic model of fivebar.xml, the pythonfmu plant today's
    # hand-written one: the same trajectories to round-off, no longer bit for bit
    gap = re.search(r"largest difference in the tracking error (\S+) rad", proc.stdout)
    assert gap is not None and float(gap.group(1)) < 1e-12, proc.stdout
    assert generation_tool(tmp_path / "out" / "native" / "FiveBarPlant.fmu") == GENERATION_TOOL

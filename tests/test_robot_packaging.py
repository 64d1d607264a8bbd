"""A non-editable install carries the robot layer and the shipped robot files."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

PROJECT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_wheel_contains_the_robot_files(tmp_path: Path) -> None:
    source = tmp_path / "src"  # a clean copy: an in-tree build/ would hide a missing entry
    shutil.copytree(PROJECT, source, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "*.egg-info", "out", "__pycache__", ".pytest_cache"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                           str(tmp_path), str(source)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    (wheel,) = tmp_path.glob("fivebar_cosim-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    robots = {f"fmu_src/robots/{p.name}" for p in (PROJECT / "fmu_src" / "robots").glob("*.xml")}
    modules = {f"fmu_src/robot/{p.name}" for p in (PROJECT / "fmu_src" / "robot").glob("*.py")}
    assert len(robots) >= 3 and robots <= names
    assert "fmu_src/robot/mjcf.py" in modules and modules <= names

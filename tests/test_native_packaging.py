"""A non-editable install carries the native FMUs' C sources (package data)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from fmu_src.native.build import C_DIR

PROJECT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_wheel_contains_every_c_source(tmp_path: Path) -> None:
    # build from a clean copy: an in-tree build/ directory would both hide a missing
    # package-data entry and litter the checkout
    source = tmp_path / "src"
    shutil.copytree(PROJECT, source, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "*.egg-info", "out", "__pycache__", ".pytest_cache"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                           str(tmp_path), str(source)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    (wheel,) = tmp_path.glob("fivebar_cosim-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {f"fmu_src/native/c/{p.name}" for p in C_DIR.glob("*.[ch]")}
    assert len(expected) >= 10 and expected <= names
    assert {"fmu_src/native/build.py", "fmu_src/native/description.py"} <= names

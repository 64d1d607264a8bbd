"""Shared fixtures: the FMUs are built once per test session into a temporary directory."""

from __future__ import annotations

from pathlib import Path

import pytest
from fmu_helpers import discard_instances

from fmu_src.build import build_fmus


@pytest.fixture(autouse=True)
def no_leftover_extractions():
    """Every fmu_helpers.Instance a test made is freed and its extraction removed after the
    test, closed or not; an extraction that stays behind is an error of that test."""
    yield
    left = discard_instances()
    assert left == [], f"FMU extractions left in the temporary folder: {left}"


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory holding freshly built FiveBarPlant.fmu (and FiveBarController.fmu)."""
    out = tmp_path_factory.mktemp("fmus")
    build_fmus(out)
    return out


@pytest.fixture(scope="session")
def plant_fmu(fmu_dir: Path) -> Path:
    return fmu_dir / "FiveBarPlant.fmu"


@pytest.fixture(scope="session")
def controller_fmu(fmu_dir: Path) -> Path:
    path = fmu_dir / "FiveBarController.fmu"
    if not path.is_file():
        pytest.fail("FiveBarController.fmu was not built")
    return path

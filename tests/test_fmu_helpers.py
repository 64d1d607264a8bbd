"""The test helpers clean up after themselves: no FMU extraction is left in the temp folder
(the autouse fixture in conftest.py also fails any test that leaves one)."""

from __future__ import annotations

import tempfile
from pathlib import Path

from fmu_helpers import EXTRACTION_PREFIX, Instance, discard_instances


def test_every_extraction_is_removed_closed_open_or_failed(plant_fmu: Path) -> None:
    closed, left_open, failed = (Instance(plant_fmu, n) for n in ("closed", "open", "failed"))
    folders = [Path(i.unzip) for i in (closed, left_open, failed)]
    for folder in folders:  # the extractions are where the session check looks for them
        assert folder.is_dir() and folder.parent == Path(tempfile.gettempdir())
        assert folder.name.startswith(EXTRACTION_PREFIX)
    closed.initialise()
    closed.step(1e-3)
    closed.close()
    assert not folders[0].exists()
    left_open.initialise()
    left_open.step(1e-3)
    failed.enter()
    failed.set(m12=-1.0)  # initialisation fails: its extraction must go all the same
    try:
        failed.exit()
    except Exception:  # noqa: BLE001 - fmpy's FMICallException
        pass
    assert discard_instances() == []
    assert not any(folder.exists() for folder in folders)

"""A review of the native FiveBarPlant (the generic plant of fmu_src/robots/fivebar.xml
behind today's variables) against the pythonfmu plant (today's hand-written model): what a
user sets, the native plant does as today's did."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from fmu_helpers import Instance
from native_helpers import native_dir  # noqa: F401  (fixture)

PASSIVE = ("theta12", "theta22", "omega12", "omega22")


def start(fmu: Path, **values: float) -> list[float]:
    plant = Instance(fmu / "FiveBarPlant.fmu")
    try:
        plant.initialise(**values)
        return plant.get(*PASSIVE)
    finally:
        plant.close()


# guesses the damped path from the guess alone took elsewhere: in the other assembly's basin
# (it went to the far assembly), on Phi_p's singularity (it found none), at another actuated
# start (the far one)
@pytest.mark.parametrize("values", [
    {"theta12_start": 2.5, "theta22_start": 0.2},
    {"theta12_start": 1.4, "theta22_start": 1.4},
    {"theta21_start": -3.0},
    {"theta12_start": 1.4 + 2 * math.pi, "theta22_start": 2.0 - 2 * math.pi},
    {"theta11_start": 2.0, "theta12_start": -1.0, "theta22_start": -1.8},
], ids=["other basin", "singular guess", "theta21 -3", "a turn away", "down guess"])
def test_the_start_is_the_assembly_nearest_the_guesses(native_dir: Path,  # noqa: F811
                                                        fmu_dir: Path, values) -> None:
    native, python = start(native_dir, **values), start(fmu_dir, **values)
    for name, a, b in zip(PASSIVE, native, python, strict=True):
        assert abs(a - b) <= 1e-12, (name, a, b)

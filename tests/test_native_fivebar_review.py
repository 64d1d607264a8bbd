"""A review of the native FiveBarPlant (the generic plant of fmu_src/robots/fivebar.xml
behind today's variables) against the pythonfmu plant (today's hand-written model): what a
user sets, the native plant does as today's did."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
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


RECORDED = [f"plant.{n}" for n in ("theta11", "theta21", "theta12", "theta22", "omega11",
                                   "omega21", "omega12", "omega22", "tau1", "tau2",
                                   "lambda_x", "lambda_y", "singularity_measure")]


# what a user sets with `fivebar run --set`, on the plant and the controller alike
@pytest.mark.parametrize("overrides", [
    ["plant.l11=0.11", "controller.l11=0.11"],
    ["plant.base_distance=0.05", "controller.base_distance=0.05"],
    ["plant.l21=0.13", "plant.l22=0.18", "controller.l21=0.13", "controller.l22=0.18"],
    ["plant.m12=0.3", "plant.Iz22=0.002", "controller.m12=0.3"],
    ["plant.friction12=0.01", "plant.friction22=0.02", "controller.friction12=0.01",
     "controller.friction22=0.02"],
    ["plant.theta12_start=2.5", "plant.theta22_start=0.2", "plant.omega11_start=0.5"],
    ["plant.theta12_start=-1.1", "plant.theta22_start=-1.8"],
], ids=["l11", "base distance", "asymmetric", "masses", "passive friction",
        "guesses in the other basin", "down assembly"])
def test_the_closed_loop_with_changed_parameters_equals_the_pythonfmu_run(
        native_dir: Path, fmu_dir: Path, tmp_path: Path, overrides) -> None:  # noqa: F811
    from fmu_helpers import run_shipped_scenario
    from native_helpers import mixed_dir

    native = run_shipped_scenario(mixed_dir(tmp_path, native_dir, native_dir), 20.0,
                                  overrides, RECORDED)
    python = run_shipped_scenario(fmu_dir, 20.0, overrides, RECORDED)
    for name in RECORDED:
        difference = float(np.max(np.abs(native[name] - python[name])))
        assert difference <= 1e-10, (name, difference)
    assert np.max(np.abs(np.diff(native["plant.theta11"]))) > 1e-5  # the loop moves


def refusal(fmu: Path, **values: float) -> str:
    plant = Instance(fmu / "FiveBarPlant.fmu")
    try:
        with pytest.raises(Exception, match="fmi2ExitInitializationMode failed with status 3"):
            plant.initialise(**values)
        return plant.messages()
    finally:
        plant.close()


@pytest.mark.parametrize("values", [{"base_distance": 1.0}, {"l12": 0.05, "l22": 0.05},
                                    {"l11": 0.3, "theta11_start": 0.0, "theta21_start": 3.1,
                                     "theta12_start": -4.0}])
def test_a_start_with_no_assembly_is_refused_in_the_users_start_angles(
        native_dir: Path, fmu_dir: Path, values) -> None:  # noqa: F811
    native, python = refusal(native_dir, **values), refusal(fmu_dir, **values)
    theta11, theta21 = values.get("theta11_start", 2.3), values.get("theta21_start", 1.1)
    # the same actuated angles as today's words, by today's names, with the values given
    assert f"th11 = {theta11:g} rad, th21 = {theta21:g} rad" in python, python
    assert (f"no assembly found for theta11_start = {theta11:g}, theta21_start = {theta21:g} "
            "rad") in native, native
    guesses = f"theta12_start = {values.get('theta12_start', 0.7):g}, theta22_start = 1.9 rad"
    assert f"neither near the guesses {guesses}" in native, native
    assert native.count("\n") == 0 and "closure residual" in native


def test_random_starts_take_todays_assembly(native_dir: Path, fmu_dir: Path) -> None:  # noqa: F811
    """300 random actuated starts and guesses: the native start is the pythonfmu one's (the
    damped path alone differed in 136 of them), except where the two assemblies lie equally
    near the guesses (a tie round-off decides)."""
    import random

    from fmu_src.model.kinematics import passive_angles
    from fmu_src.model.parameters import FiveBarParameters

    p, rng = FiveBarParameters(), random.Random(3)
    plants = {k: Instance(d / "FiveBarPlant.fmu", k) for k, d in
              (("native", native_dir), ("python", fmu_dir))}
    compared = 0
    try:
        for _ in range(300):
            v = {"theta11_start": rng.uniform(1.2, 3.0), "theta21_start": rng.uniform(0.2, 2.0),
                 "theta12_start": rng.uniform(-4, 7), "theta22_start": rng.uniform(-4, 7)}
            distances = [sum(abs(math.remainder(a - g, 2 * math.pi)) for a, g in
                             zip(passive_angles(p, v["theta11_start"], v["theta21_start"], mode),
                                 (v["theta12_start"], v["theta22_start"]), strict=True))
                         for mode in ("up", "down")]
            if abs(distances[0] - distances[1]) < 1e-9:
                continue
            got = {}
            for k, plant in plants.items():
                plant.fmu.reset()
                plant.fmu.setupExperiment(startTime=0.0)
                plant.initialise(**v)
                got[k] = plant.get("theta12", "theta22")
            # the same assembly (near a singularity Newton's round-off is larger than 1e-12)
            assert max(abs(a - b) for a, b in zip(*got.values(), strict=True)) <= 1e-9, (v, got)
            compared += 1
    finally:
        for plant in plants.values():
            plant.close()
    assert compared >= 290

"""The native FiveBarPlant is the generic plant of fmu_src/robots/fivebar.xml behind today's
variables (fmu_src/native/plant_contract.py, c/contract_plant.c): joint by joint the plant
`fivebar build --robot fivebar.xml --native` writes, today's hand-written trajectories where
the semantics did not change, the file's friction where it did (the passive hinges' damping on
the relative rate), and a build that depends on the file and its derivation."""

from __future__ import annotations

import importlib.util
import math
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from fmu_helpers import Instance
from native_helpers import native_dir  # noqa: F401  (fixture)

from fmu_src.model.file_parameters import FIVEBAR_FILE, file_parameters
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.native import build as native_build

ROOT = Path(__file__).resolve().parents[1]
# asymmetric: unequal chains, bases apart, every joint with friction
P_ASYM = FiveBarParameters(l11=0.11, l12=0.19, l21=0.095, l22=0.175, m12=1.3, m21=0.7,
                           Iz12=0.0015, Iz21=0.003, r12=0.085, r21=0.045, base_distance=0.03,
                           friction11=0.004, friction21=0.003, friction12=0.0015,
                           friction22=0.001)
START = {"theta11_start": 2.3, "theta21_start": 1.1, "omega11_start": 0.3,
         "omega21_start": -0.2, "theta12_start": 0.7, "theta22_start": 1.9}
TODAY = ("theta11", "theta21", "theta12", "theta22", "omega11", "omega21", "omega12", "omega22",
         "x_E", "y_E", "constraint_x", "constraint_y", "constraint_vx", "constraint_vy",
         "lambda_x", "lambda_y", "kinetic_energy", "singularity_measure")
FILE = ("theta11", "theta12", "theta21", "theta22", "theta11_rate", "theta12_rate",
        "theta21_rate", "theta22_rate", "x_E", "y_E", "closure_residual[1]",
        "closure_residual[2]", "closure_rate_residual[1]", "closure_rate_residual[2]",
        "constraint_force[1]", "constraint_force[2]", "kinetic_energy")


def torques(t: float) -> tuple[float, float]:
    return 0.01 * math.sin(t), -0.02 * math.cos(1.3 * t)


def run(fmu: Path, names, values: dict, steps: int, inputs=("tau1", "tau2"),
        torque=torques) -> np.ndarray:
    """The outputs `names` at the start and after each 1 ms step of the open-loop torques."""
    plant = Instance(fmu, "file")
    plant.initialise(**values)
    rows = [plant.get(*names)]
    for k in range(steps):
        t = k * 1e-3
        plant.set(**dict(zip(inputs, torque(t), strict=True)))
        plant.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3)
        rows.append(plant.get(*names))
    plant.close()
    return np.array(rows)


@pytest.fixture(scope="module")
def file_plant(tmp_path_factory) -> Path:
    """`fivebar build --robot fmu_src/robots/fivebar.xml --native`'s plant."""
    from fmu_src.native.robot_build import build_robot_native

    return build_robot_native(FIVEBAR_FILE, "plant", tmp_path_factory.mktemp("file_plant"))


@pytest.fixture(scope="module")
def handwritten_plant(tmp_path_factory) -> Path:
    """Today's hand-written native FiveBarPlant (retired; benchmarks/handwritten_plant.py)."""
    spec = importlib.util.spec_from_file_location(
        "handwritten_plant", ROOT / "benchmarks" / "handwritten_plant.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.build_handwritten_plant(tmp_path_factory.mktemp("handwritten"))


def test_the_plant_is_the_file_plant_joint_by_joint(native_dir: Path,  # noqa: F811
                                                    file_plant: Path) -> None:
    """Mutation: the absolute angle of link 12 without theta11 (plant_contract.py's
    absolute_angle dropping the root hinge): theta12 and omega12 differ by theta11."""
    today = run(native_dir / "FiveBarPlant.fmu", TODAY, {**P_ASYM.as_dict(), **START}, 2000)
    # the file's coordinates: the passive hinges relative to the proximal links
    generic_start = {"theta11_start": START["theta11_start"],
                     "theta21_start": START["theta21_start"],
                     "theta12_start": START["theta12_start"] - START["theta11_start"],
                     "theta22_start": START["theta22_start"] - START["theta21_start"],
                     "theta11_rate_start": START["omega11_start"],
                     "theta21_rate_start": START["omega21_start"]}
    file = run(file_plant, FILE, {**file_parameters(P_ASYM), **generic_start}, 2000)
    g = dict(zip(FILE, file.T, strict=True))
    expected = {
        "theta11": g["theta11"], "theta21": g["theta21"],
        "theta12": g["theta11"] + g["theta12"], "theta22": g["theta21"] + g["theta22"],
        "omega11": g["theta11_rate"], "omega21": g["theta21_rate"],
        "omega12": g["theta11_rate"] + g["theta12_rate"],
        "omega22": g["theta21_rate"] + g["theta22_rate"],
        "x_E": g["x_E"], "y_E": g["y_E"],
        "constraint_x": g["closure_residual[1]"], "constraint_y": g["closure_residual[2]"],
        "constraint_vx": g["closure_rate_residual[1]"],
        "constraint_vy": g["closure_rate_residual[2]"],
        "lambda_x": g["constraint_force[1]"], "lambda_y": g["constraint_force[2]"],
        "kinetic_energy": g["kinetic_energy"],
        # today's measure: |sin| of the angle between the distal links
        "singularity_measure": np.abs(np.sin(g["theta12"] + g["theta11"]
                                             - g["theta22"] - g["theta21"])),
    }
    for i, name in enumerate(TODAY):
        gap = np.max(np.abs(today[:, i] - expected[name]))
        assert gap <= 1e-12, (name, gap)
    # not empty: the mechanism moves, away from the start
    assert np.ptp(today[:, TODAY.index("theta12")]) > 0.05


def test_the_plant_follows_todays_handwritten_trajectories(native_dir: Path,  # noqa: F811
                                                           handwritten_plant: Path) -> None:
    """Where the semantics did not change (no passive friction; the actuated joints' friction
    is on the base, where relative and absolute rates agree), every output is today's to
    round-off: 1e-11 (measured 1e-13). Mutation: the start rates not mapped (qvel from
    omega11_start dropped in plant_contract.start_terms): the trajectories part at once."""
    p = replace(P_ASYM, friction12=0.0, friction22=0.0)
    for values in ({}, {**p.as_dict(), **START}):
        new = run(native_dir / "FiveBarPlant.fmu", TODAY, values, 3000)
        old = run(handwritten_plant, TODAY, values, 3000)
        gap = np.max(np.abs(new - old) / np.maximum(1.0, np.abs(old)), axis=0)
        assert np.all(gap <= 1e-11), dict(zip(TODAY, gap, strict=True))
        assert np.ptp(old[:, 2]) > 0.05


def test_passive_friction_dissipates_on_the_relative_rates(native_dir: Path) -> None:  # noqa: F811
    """No torque, friction on the passive hinges only: the kinetic energy falls at the rate
    friction12 (omega12 - omega11)^2 + friction22 (omega22 - omega21)^2 (the file's hinge
    damping on the relative rate; today's hand-written model took the absolute rates).
    Mutation: the passive dampings not mapped from friction12/22 (plant_contract.py's
    parameter_terms skipping them): the energy is kept, the test fails."""
    p = FiveBarParameters(friction12=0.02, friction22=0.015)
    names = ("omega11", "omega21", "omega12", "omega22", "kinetic_energy")
    rows = run(native_dir / "FiveBarPlant.fmu", names,
               {**p.as_dict(), "omega11_start": 0.8, "omega21_start": -0.6}, 400,
               torque=lambda t: (0.0, 0.0))
    w11, w21, w12, w22, energy = rows.T
    relative = p.friction12 * (w12 - w11) ** 2 + p.friction22 * (w22 - w21) ** 2
    absolute = p.friction12 * w12 ** 2 + p.friction22 * w22 ** 2
    lost = -(energy[1:] - energy[:-1])
    trapezoid = 0.5e-3 * (relative[1:] + relative[:-1])
    assert np.all(lost > 0.0)
    assert np.max(np.abs(lost - trapezoid)) <= 1e-4 * np.max(lost)
    # the two semantics are far apart here: the test tells them apart
    assert np.max(np.abs(0.5e-3 * (absolute[1:] + absolute[:-1]) - lost)) > 0.1 * np.max(lost)


def test_the_build_derives_the_plant_from_the_file(native_dir: Path, monkeypatch,  # noqa: F811
                                                   tmp_path: Path) -> None:
    """The FMU's sources are the generic plant and the generated model, not today's
    hand-written one; the GUID's and the cache's digest covers the robot file and the
    derivation. Mutation: fivebar.xml left out of native/build.py's derivation_files."""
    with zipfile.ZipFile(native_dir / "FiveBarPlant.fmu") as z:
        shipped = {Path(n).name for n in z.namelist() if n.startswith("sources/")}
    assert {"robot_plant.c", "robot_model.c", "contract_plant.c", "contract_config.h",
            "robot_config.h"} <= shipped
    assert not {"plant_model.c", "five_bar.c"} & shipped
    assert not (native_build.C_DIR / "plant_model.c").exists()
    files = native_build.derivation_files()
    assert FIVEBAR_FILE.resolve() in [f.resolve() for f in files]
    assert any(f.name == "codegen.py" for f in files)
    # a change of the robot file changes the digest
    before = native_build.sources_digest()
    copy = tmp_path / "fivebar.xml"
    copy.write_bytes(FIVEBAR_FILE.read_bytes().replace(b"0.102 0 0", b"0.103 0 0"))
    monkeypatch.setattr(native_build, "derivation_files",
                        lambda: [copy if f.resolve() == FIVEBAR_FILE.resolve() else f
                                 for f in files])
    assert native_build.sources_digest() != before

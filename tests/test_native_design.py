"""`fivebar design --controller` writes into a native controller exactly as into a pythonfmu
one, and the C code runs the written gains by default (read from resources/gains.json)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from fmu_helpers import Instance
from native_helpers import native_dir  # noqa: F401  (fixture)

from cosim.cache import DEMO_DESIGN
from design.cli import main as design_main
from design.fmu_writer import (
    GAIN_VARIABLES,
    read_design_record,
    read_internal_gains,
    read_start_values,
    write_gains,
)

MEASUREMENTS = [dict(theta11=2.3, theta21=1.1, omega11=0.0, omega21=0.0),
                dict(theta11=2.6, theta21=0.5, omega11=0.3, omega21=-0.2)]


def torques(fmu: Path) -> list[float]:
    """tau at a few measurements and times, with no parameter set by the master."""
    inst = Instance(fmu, "designed")
    inst.initialise()
    values = inst.get(*GAIN_VARIABLES)
    for m in MEASUREMENTS:
        inst.set(**m)
        values += inst.get("tau1", "tau2", "u1", "u2")
        inst.step(0.25)
    inst.close()
    return values


def test_design_writes_into_a_native_controller_which_runs_the_gains(
        native_dir: Path, controller_fmu: Path, tmp_path: Path, capsys) -> None:  # noqa: F811
    native = tmp_path / "native" / "FiveBarController.fmu"
    native.parent.mkdir()
    shutil.copy2(native_dir / "FiveBarController.fmu", native)
    baseline = torques(native)
    assert design_main([*DEMO_DESIGN, "--controller", str(native)]) == 0
    assert f"wrote the gains into {native}" in capsys.readouterr().out
    record = read_design_record(native)
    flat = list(np.ravel(record["gains"]["Kp"])) + list(np.ravel(record["gains"]["Kv"]))
    assert read_start_values(native) == dict(zip(GAIN_VARIABLES, flat, strict=True))
    internal = read_internal_gains(native)
    assert list(np.ravel(internal["Kp"])) + list(np.ravel(internal["Kv"])) == flat
    designed = torques(native)
    assert designed[:8] == flat  # the C code read resources/gains.json at instantiation
    assert designed[8:] != baseline[8:]
    # the same gains written into the pythonfmu controller give the same torques
    python = tmp_path / "python" / "FiveBarController.fmu"
    python.parent.mkdir()
    shutil.copy2(controller_fmu, python)
    write_gains(python, np.array(record["gains"]["Kp"]), np.array(record["gains"]["Kv"]), record)
    same = torques(python)
    assert same[:8] == designed[:8]  # the gains exactly; the torques to round-off (the native
    assert np.allclose(same[8:], designed[8:], rtol=1e-12, atol=1e-15)  # M~, V~ generated)

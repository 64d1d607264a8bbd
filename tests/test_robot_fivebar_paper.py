"""The paper's five-bar from its MJCF file reproduces today's paper figures (issue 17).

The generic native plant and controller built from fmu_src/robots/fivebar.xml (its default
reference is the paper's circle, <custom><numeric name="reference_circle">), run for 20 s at
1 ms in the master's order (plant outputs, controller, torque held over the step), against
today's hand-written closed loop (cosim/reference_loop.closed_loop, which today's FMUs follow
to 1e-9, tests/test_cosim_master.py): the active angles and the errors at every point, and
|e| at 5, 10 and 20 s, to 1e-10 rad, with the baseline gains and with the paper's LMI gains.
The pythonfmu pair is held to the same loop over 2 s (20 s of it take about two minutes).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from robot_loop import run_loop

from cosim.reference_loop import closed_loop
from fmu_src.model.control import PAPER_KP, PAPER_KV, Gains
from fmu_src.robot_build import build_robot_fmus

FIVEBAR = Path(__file__).resolve().parents[1] / "fmu_src" / "robots" / "fivebar.xml"
STEP = 1e-3


def _run(fmu_dir: Path, workdir: Path, stop_time: float, gains: Gains) -> dict[str, np.ndarray]:
    names = [f"{g}[{i},{j}]" for g in ("Kp", "Kv") for i in (1, 2) for j in (1, 2)]
    values = [gains.Kp[i][j] for i in range(2) for j in range(2)] + [
        gains.Kv[i][j] for i in range(2) for j in range(2)]
    got = run_loop(fmu_dir / "FiveBarPlant.fmu", fmu_dir / "FiveBarController.fmu", workdir,
                   stop_time, STEP, dict(zip(names, values, strict=True)))
    return {"theta": np.column_stack([got["theta11"], got["theta21"]]),
            "error": np.column_stack([got["error_theta11"], got["error_theta21"]])}


@pytest.fixture(scope="module")
def native_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fivebar_xml_native")
    build_robot_fmus(FIVEBAR, out, native=True)
    return out


@pytest.mark.parametrize("gains", [Gains(), Gains(Kp=PAPER_KP, Kv=PAPER_KV)],
                         ids=["baseline", "paper"])
def test_native_fmus_of_the_file_reproduce_the_paper_figures(native_dir, tmp_path,
                                                             gains) -> None:
    got = _run(native_dir, tmp_path, 20.0, gains)
    ref = closed_loop(20.0, STEP, gains)
    # the MJCF coordinates of the actuated joints are today's absolute angles
    assert np.max(np.abs(got["theta"] - ref.theta)) <= 1e-10
    assert np.max(np.abs(got["error"] - ref.error)) <= 1e-10
    for t in (5.0, 10.0, 20.0):
        k = round(t / STEP)
        np.testing.assert_allclose(np.abs(got["error"][k]), np.abs(ref.error[k]), rtol=0,
                                   atol=1e-10)
    # and the figures are the paper's regime, not a trivially zero error
    assert np.all(np.abs(ref.error[round(5.0 / STEP)]) > 1e-3)


def test_pythonfmu_fmus_of_the_file_follow_the_same_loop(tmp_path) -> None:
    out = tmp_path / "fmus"
    build_robot_fmus(FIVEBAR, out, native=False)
    got = _run(out, tmp_path, 2.0, Gains(Kp=PAPER_KP, Kv=PAPER_KV))
    ref = closed_loop(2.0, STEP, Gains(Kp=PAPER_KP, Kv=PAPER_KV))
    assert np.max(np.abs(got["theta"] - ref.theta)) <= 1e-10
    assert np.max(np.abs(got["error"] - ref.error)) <= 1e-10

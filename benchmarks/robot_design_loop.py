"""The acceptance figure of the design for any robot (issue 17): per shipped robot, the
Lyapunov design (design_robot's defaults) and 20 s of the closed loop at 1 ms on the generic
model under the controller's law (design/robot_closed_loop.py), with max |e| from 10 s
(target <= 1e-4 rad), the predicted hold floor, the peak input and the time taken
(docs/design.md, "Design for any robot", quotes the output).

Run: .venv/bin/python benchmarks/robot_design_loop.py [ROBOT ...]   (fivebar threerrr
fivebar_vertical; about 1-2 min per robot on the shared 2-core machine)
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

TESTS = Path(__file__).resolve().parents[1] / "tests"
sys.path.insert(0, str(TESTS))

from test_robot_design import NAMES, ROBOTS, robot_circle  # noqa: E402

from design.robot_closed_loop import simulate  # noqa: E402
from design.robot_design import RobotDesignOptions, design_robot  # noqa: E402
from fmu_src.robot.model import load_model  # noqa: E402


def main(names: list[str]) -> None:
    for name in names:
        start = time.perf_counter()
        r = design_robot(ROBOTS / f"{name}.xml", "lyapunov",
                         RobotDesignOptions(circle=robot_circle(name)))
        designed = time.perf_counter() - start
        start = time.perf_counter()
        run = simulate(load_model(ROBOTS / f"{name}.xml"), r.Kp, r.Kv, 20.0, circle=r.circle)
        ran = time.perf_counter() - start
        print(f"{name + '.xml:':22s} decay rate {r.decay_rate:.4g} 1/s, max |e| from 10 s "
              f"{run.max_error_after(10.0):.3g} rad (predicted hold floor "
              f"{r.predicted_floor:.3g}), peak |ctrl| {np.abs(run.inputs).max():.3g}, "
              f"saturated steps {run.saturated_steps}, max |Phi| {run.max_closure:.2g} m; "
              f"design {designed:.2f} s, 20 s loop {ran:.0f} s", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:] or list(NAMES))

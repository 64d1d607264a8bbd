"""Agreement of the generic robot layer with Pinocchio for every shipped robot: the largest
differences of M (relative), bias forces, Phi_q and gamma at the test configurations, and of the
joint positions over the tests' 2 s runs of held inputs (docs/robots.md quotes the output).

Run: .venv/bin/python benchmarks/robot_agreement.py   (needs `pin`, a test extra)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

TESTS = Path(__file__).resolve().parents[1] / "tests"
sys.path.insert(0, str(TESTS))

from pinocchio_reference import PinocchioRobot  # noqa: E402
from test_robot_pinocchio import ROBOTS, RUNS, configurations  # noqa: E402

from fmu_src.robot import dynamics as dyn  # noqa: E402
from fmu_src.robot import kinematics as kin  # noqa: E402
from fmu_src.robot import load_model  # noqa: E402
from fmu_src.robot.simulation import PlanarDAE  # noqa: E402


def main(scratch: Path = Path("/tmp")) -> None:
    for name, (u, rates) in RUNS.items():
        model, ref = load_model(ROBOTS / name), PinocchioRobot(ROBOTS / name, scratch)
        dm = db = dj = dg = 0.0
        for q, v in configurations(model):
            m = np.array(dyn.mass_matrix(model, q))
            dm = max(dm, np.max(np.abs(m - ref.mass_matrix(q))) / np.max(np.abs(m)))
            b = np.array(dyn.velocity_terms(model, q, v)) + np.array(dyn.gravity_terms(model, q))
            db = max(db, np.max(np.abs(b - ref.bias(q, v))))
            dj = max(dj, np.max(np.abs(np.array(kin.closure_jacobian(model, q))
                                       - ref.closure_jacobian(q))))
            dg = max(dg, np.max(np.abs(np.array(kin.closure_bias(model, q, v))
                                       - ref.closure_bias(q, v))))
        qvel = [0.0] * model.nq
        for k, w in rates.items():
            qvel[k] = w
        dae = PlanarDAE(model, tolerance=1e-11)
        start = dae.initialise(qvel=qvel)
        u = np.asarray(u, dtype=float)
        ours, closure = [dae.q.copy()], 0.0
        for _ in range(40):
            dae.step(u, 0.05)
            ours.append(dae.q.copy())
            closure = max(closure, float(np.max(np.abs(kin.closure(model, dae.q)))))
        theirs = ref.integrate(np.array(start.q), np.array(start.qd), u, np.arange(41) * 0.05)
        gap = np.max(np.abs(np.array(ours) - theirs))
        print(f"{name}: M rel {dm:.1e}, bias {db:.1e}, Phi_q {dj:.1e}, gamma {dg:.1e}; "
              f"2 s run: max |q - q_pinocchio| {gap:.1e} rad, max |Phi| {closure:.1e} m")


if __name__ == "__main__":
    main()

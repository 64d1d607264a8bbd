"""Per-call cost of the generic robot layer (fmu_src/robot) for every shipped robot, next to
the five-bar model (fmu_src/model; its reduced terms row is the hand-written derivation, now
the tests' oracle tests/handwritten_dynamics.py) measured in the same run.

Run: .venv/bin/python benchmarks/bench_robot_model.py [--casadi]
Prints absolute times [us per call] and, for the five-bar, the ratio generic / hand-written.
--casadi adds the CasADi-generated C of each robot's reduced terms (needs casadi and cc).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from handwritten_dynamics import reduced_terms as hand_reduced_terms  # noqa: E402

from fmu_src.model.parameters import FiveBarParameters  # noqa: E402
from fmu_src.model.simulation import FiveBarDAE  # noqa: E402
from fmu_src.robot import load_model  # noqa: E402
from fmu_src.robot.dynamics import mass_matrix  # noqa: E402
from fmu_src.robot.kinematics import closure_from_frames, closure_jacobian_from_frames, frames  # noqa: E402
from fmu_src.robot.reduction import newton_closure, reduced_terms, split  # noqa: E402
from fmu_src.robot.simulation import PlanarDAE  # noqa: E402

ROBOTS = Path(__file__).resolve().parents[1] / "fmu_src" / "robots"
H = 1e-3


def per_call(fn, budget: float = 0.4) -> float:
    """Microseconds per call: the best of 5 rounds, each about budget/5 seconds."""
    n, t = 1, 0.0
    while t < budget / 25:
        n *= 2
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        t = time.perf_counter() - t0
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def generic(name: str) -> dict[str, float]:
    model = load_model(ROBOTS / name)
    dae = PlanarDAE(model)
    dae.initialise()
    q = list(dae.q)
    q_a, q_p = split(model, q)
    fr = frames(model, q)
    qd_a = [0.1] * len(q_a)
    near = [v + 1e-4 for v in q_p]
    u = np.full(len(q_a), 1e-3)
    y = dae._y.copy()

    def step() -> None:
        dae.step(u, H)
        dae.outputs()

    return {
        "positions pass (frames)": per_call(lambda: frames(model, q)),
        "closure Phi + Phi_q": per_call(lambda: (closure_from_frames(model, fr),
                                                 closure_jacobian_from_frames(model, fr))),
        "mass matrix M": per_call(lambda: mass_matrix(model, q)),
        "reduced terms (eq. 7)": per_call(lambda: reduced_terms(model, fr, q, qd_a)),
        "Newton, guess 1e-4 off": per_call(lambda: newton_closure(model, q_a, near)),
        "ODE right-hand side": per_call(lambda: dae._rhs(y, list(u), q_p, 0.0)),
        "plant step 1 ms + outputs": per_call(step, budget=1.0),
    }


def hand_written() -> dict[str, float]:
    p = FiveBarParameters()
    dae = FiveBarDAE(p)
    dae.initialise(2.3, 1.1, 0.0, 0.0, 0.7, 1.9)
    th = dae.outputs()
    q = (th["theta11"], th["theta21"], th["theta12"], th["theta22"])

    def step() -> None:
        dae.step(1e-3, 1e-3, H)
        dae.outputs()

    return {
        "reduced terms (eq. 7)": per_call(lambda: hand_reduced_terms(p, q, 0.1, 0.1)),
        "ODE right-hand side": per_call(lambda: dae._rhs(q[0], q[1], 0.1, 0.1, 1e-3, 1e-3,
                                                         0.0)),
        "plant step 1 ms + outputs": per_call(step, budget=1.0),
    }


def casadi_robot(name: str) -> dict[str, float]:
    """The robot's reduced terms traced with CasADi SX and compiled to C
    (fmu_src/robot/codegen.py): the native per-call time from a C loop, and the call through
    ctypes (list conversions included)."""
    from fmu_src.robot.codegen import compile_reduced_terms

    model = load_model(ROBOTS / name)
    dae = PlanarDAE(model)
    dae.initialise()
    q = list(dae.q)
    qd_a = [0.1] * len(model.actuated)
    fn, info = compile_reduced_terms(model, q, qd_a)
    args = q + qd_a
    return {**info, "via ctypes [us]": per_call(lambda: fn(args))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--casadi", action="store_true")
    args = parser.parse_args()
    hand = hand_written()
    print("hand-written five-bar (fmu_src/model):")
    for k, v in hand.items():
        print(f"  {k:30s} {v:9.1f} us")
    for name in ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml"):
        print(f"generic {name}:")
        for k, v in generic(name).items():
            ratio = f"  ({v / hand[k]:.1f}x hand-written)" if name == "fivebar.xml" and k in hand \
                else ""
            print(f"  {k:30s} {v:9.1f} us{ratio}")
    if args.casadi:
        for name in ("fivebar.xml", "threerrr.xml", "fivebar_vertical.xml"):
            print(f"CasADi-generated C of the reduced terms, {name}:")
            for k, v in casadi_robot(name).items():
                print(f"  {k:30s} {v:9.3f}")


if __name__ == "__main__":
    main()

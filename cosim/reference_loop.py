"""The paper's closed loop without FMI: the model's own functions in the master's order.

Same hold and order as the co-simulation of the shipped scenario: at every t_k = k h the
controller reads the plant's active angles and rates, computes the torque (computed torque on
the reduced model, reference from the circle), and the plant integrates one step with that
torque held. The tests compare the master against it (to 1e-9 rad); the benchmark uses it as
the cost floor of the same computation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fmu_src.model.control import Gains, computed_torque
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.reference import CircleReference, desired_active
from fmu_src.model.simulation import FiveBarDAE

PAPER_START = (2.3, 1.1, 0.0, 0.0, 0.7, 1.9)  # theta11, theta21, omega11, omega21, guesses


@dataclass
class LoopResult:
    t: np.ndarray
    theta: np.ndarray  # (N+1, 2) active angles
    error: np.ndarray  # (N+1, 2)
    tau: np.ndarray  # (N+1, 2)
    closure: np.ndarray  # (N+1,) |Phi| (only when outputs=True, else NaN)


def closed_loop(stop_time: float, step: float, gains: Gains | None = None,
                params: FiveBarParameters | None = None,
                reference: CircleReference | None = None,
                outputs: bool = True, record: bool = True) -> LoopResult:
    """Run the loop; outputs=True also evaluates every plant output at each point (the work
    the plant FMU does for its getters), record=False keeps nothing (for timing)."""
    gains = gains or Gains()
    p = params or FiveBarParameters()
    ref = reference or CircleReference()
    dae = FiveBarDAE(p)
    dae.initialise(*PAPER_START)
    n = round(stop_time / step)
    rows = []
    for k in range(n + 1):
        t = k * step
        if outputs:
            o = dae.outputs()
            closure = (o["constraint_x"] ** 2 + o["constraint_y"] ** 2) ** 0.5
            ref.point(t)
        else:
            closure = float("nan")
        th11, th21, w11, w21 = dae.state
        qd, qd_dot, qd_ddot = desired_active(p, ref, t, "left", "right")
        out = computed_torque(p, gains, (th11, th21), (w11, w21), qd, qd_dot, qd_ddot,
                              "up", 0.0, 1e-3)
        if record:
            rows.append((t, th11, th21, out.error[0], out.error[1], out.tau[0], out.tau[1],
                         closure))
        if k < n:
            dae.step(out.tau[0], out.tau[1], step)
    a = np.array(rows, dtype=float).reshape(len(rows), 8)
    return LoopResult(a[:, 0], a[:, 1:3], a[:, 3:5], a[:, 5:7], a[:, 7])

"""The plant and the controller coupled in-process, without FMI: the reference loop.

Same hold and same order as the co-simulation master: at each communication point t_k the
controller is evaluated on the plant's outputs at t_k, its torque is held over [t_k, t_k+1).
Tests compare the FMUs against this loop, and the benchmarks use it as the baseline.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .control import Gains, computed_torque
from .parameters import FiveBarParameters
from .reference import CircleReference, desired_active
from .simulation import FiveBarDAE


@dataclass(frozen=True)
class LoopSettings:
    plant: FiveBarParameters = field(default_factory=FiveBarParameters)
    controller: FiveBarParameters = field(default_factory=FiveBarParameters)
    gains: Gains = field(default_factory=Gains)
    reference: CircleReference = field(default_factory=CircleReference)
    start: tuple[float, float, float, float, float, float] = (2.3, 1.1, 0.0, 0.0, 0.7, 1.9)
    step: float = 1e-3
    stop_time: float = 20.0
    working_modes: tuple[str, str] = ("left", "right")
    assembly_mode: str = "up"
    tau_max: float = 0.0


@dataclass(frozen=True)
class LoopResult:
    """Rows k = 0..N at t_k: time, active angles, errors, torques applied from t_k on."""

    time: np.ndarray
    theta: np.ndarray  # (N+1, 2)
    error: np.ndarray  # (N+1, 2)
    error_rate: np.ndarray  # (N+1, 2)
    tau: np.ndarray  # (N+1, 2)
    closure: np.ndarray  # (N+1,) max |Phi|


def run_closed_loop(s: LoopSettings) -> LoopResult:
    plant = FiveBarDAE(s.plant)
    plant.initialise(*s.start)
    n = round(s.stop_time / s.step)
    time = np.arange(n + 1) * s.step
    theta, error, error_rate, tau = (np.zeros((n + 1, 2)) for _ in range(4))
    closure = np.zeros(n + 1)
    for k in range(n + 1):
        t = k * s.step
        th11, th21, w11, w21 = plant.state
        qd, qd_dot, qd_ddot = desired_active(s.controller, s.reference, t, *s.working_modes)
        out = computed_torque(s.controller, s.gains, (th11, th21), (w11, w21), qd, qd_dot,
                              qd_ddot, s.assembly_mode, s.tau_max)
        o = plant.outputs()
        theta[k] = th11, th21
        error[k], error_rate[k], tau[k] = out.error, out.error_rate, out.tau
        closure[k] = max(abs(o["constraint_x"]), abs(o["constraint_y"]))
        if k < n:
            plant.step(out.tau[0], out.tau[1], s.step)
    return LoopResult(time, theta, error, error_rate, tau, closure)

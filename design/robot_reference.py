"""The controller's circle reference of a robot file, as the design stage needs it.

The numerics are the controller's own (fmu_src/robot/control.py: the task Newton on
[Phi; E - x_d], the working mode of the keyframe, rates and accelerations from the
differentiated closure), so the design sees the reference the FMU will follow. The circle is
the file's `reference_circle`, else the contract's default (fmu_src/robot/interface.py). The
design needs the start error (the reference at t = 0 against the keyframe) and, for torque
limits, the reference's torques over one period; the closed-loop check the whole trajectory.
"""

from __future__ import annotations

import math

import numpy as np

from fmu_src.robot.control import Circle, reference_at, reference_start, start_posture
from fmu_src.robot.interface import default_reference_circle
from fmu_src.robot.model import RobotModel
from fmu_src.robot.simulation import consistent_start

__all__ = ["Circle", "JointReference", "default_circle", "start_error"]


def default_circle(model: RobotModel) -> Circle:
    """The file's reference_circle, else the contract's default (interface.py)."""
    c = default_reference_circle(model)
    return Circle(c.center_x, c.center_y, c.radius, c.rate, c.phase)


class JointReference:
    """q_ref(t), q_ref'(t), q_ref''(t) (all n coordinates, numpy) of the circle, each solve
    from the previous solution: call at increasing, close times (as the controller does)."""

    def __init__(self, model: RobotModel, circle: Circle | None = None) -> None:
        self.model = model
        self.circle = default_circle(model) if circle is None else circle
        self.start = consistent_start(model)  # the plant's start (keyframe on the closure)
        self._state = reference_start(model, start_posture(model))

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ref = reference_at(self.model, self.circle, float(t), self._state)
        self._state = ref.state
        return np.array(ref.q), np.array(ref.qd), np.array(ref.qdd)


def start_error(model: RobotModel, circle: Circle | None = None) -> np.ndarray:
    """x0 = [e(0); e'(0)] in actuator order: the reference at t = 0 minus the keyframe (the
    hinge errors as the controller takes them: the shortest angle)."""
    ref = JointReference(model, circle)
    q, qd, _ = ref(0.0)
    q0, qd0 = np.array(ref.start.q), np.array(ref.start.qd)
    e = []
    for k in model.actuated:
        d = q[k] - q0[k]
        e.append(math.remainder(d, 2.0 * math.pi) if model.joints[k].kind == "hinge" else d)
    de = [qd[k] - qd0[k] for k in model.actuated]
    return np.array(e + de)

"""The closed loop of a robot file in-process: the generic plant (fmu_src.robot PlanarDAE)
under the controller's law (fmu_src/robot/control.py: the circle reference, the passive
reconstruction from the measured actuated coordinates, paper eq. 8 on the reduced model,
ctrlrange clipping), to check designed gains without building FMUs. The law is sampled at
every communication step and held over it (zero-order hold, as the master does); the
controller's model is the plant's (no mismatch), Ki = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fmu_src.robot.control import assembly_label, control_law, ctrl_limits
from fmu_src.robot.kinematics import closure
from fmu_src.robot.model import RobotModel
from fmu_src.robot.simulation import PlanarDAE

from .robot_reference import Circle, JointReference


@dataclass
class LoopResult:
    times: np.ndarray  # communication points [s]
    errors: np.ndarray  # (len(times), n) e = q_a,ref - q_a [rad or m]
    inputs: np.ndarray  # (len(times) - 1, n) the held inputs (after clipping)
    saturated_steps: int  # steps on which some input was clipped
    max_closure: float  # max |Phi| over the run [m]

    def max_error_after(self, t: float) -> float:
        return float(np.max(np.abs(self.errors[self.times >= t - 1e-12])))


def simulate(model: RobotModel, kp: np.ndarray, kv: np.ndarray, t_end: float,
             step: float = 1e-3, circle: Circle | None = None,
             tolerance: float = 1e-10, on_reference: bool = False,
             plant_model: RobotModel | None = None) -> LoopResult:
    """Run the closed loop from the keyframe (on_reference: from the reference's state at
    t = 0, so that the error is what the hold alone leaves) for t_end seconds; plant_model:
    a plant other than the controller's model (a mismatch, e.g. `with_parameters`)."""
    kp = np.asarray(kp, dtype=float).tolist()
    kv = np.asarray(kv, dtype=float).tolist()
    na = len(model.actuated)
    ki, z = [[0.0] * na for _ in range(na)], [0.0] * na
    reference = JointReference(model, circle)
    plant = PlanarDAE(model if plant_model is None else plant_model, tolerance=tolerance)
    if on_reference:
        q0, qd0, _ = JointReference(model, reference.circle)(0.0)
        start = plant.initialise(q0, qd0)
    else:
        start = plant.initialise()
    act = list(model.actuated)
    lo, hi = ctrl_limits(model)
    q_start = start.q
    guess, label = assembly_label(model, [q_start[k] for k in act],
                                  [q_start[k] for k in model.passive])
    n_steps = int(round(t_end / step))
    times = step * np.arange(n_steps + 1)
    errors = np.empty((n_steps + 1, na))
    inputs = np.empty((n_steps, na))
    saturated, worst_closure = 0, 0.0
    for k, t in enumerate(times):
        q, qd = plant.q, plant.qd
        q_ref, qd_ref, qdd_ref = reference(float(t))
        law = control_law(model, kp, kv, ki, q[act].tolist(), qd[act].tolist(), guess, label,
                          q_ref[act].tolist(), qd_ref[act].tolist(), qdd_ref[act].tolist(),
                          z, lo, hi)
        guess = [law.q[j] for j in model.passive]
        errors[k] = law.error
        worst_closure = max(worst_closure, float(np.max(np.abs(closure(model, list(q))))))
        if k == n_steps:
            break
        saturated += law.saturated
        inputs[k] = law.ctrl
        plant.step(law.ctrl, step)
    return LoopResult(times, errors, inputs, saturated, worst_closure)

"""The controls a robot design asks along the reference, against the motors' ctrlrange
(docs/design.md, "Design for any robot"): the robot files' counterpart of the five-bar's
torque limit (design/robust_torque.py, docs/robust.md section 7).

Nominal plant. With the controller's model equal to the plant, computed torque leaves the
error system exactly e'' = u (continuous time), so the designed closed loop's error is
x(t) = expm(A_cl t) x0 from the start error (z(0) = 0 with integral action), and the control
it asks is the controller's own law (fmu_src/robot/control.py control_law, unclipped) at
q_a = q_a,ref(t) - e(t), q_a' = q_a,ref'(t) - e'(t): sampled at TRANSIENT_SAMPLES points of
[0, TRANSIENT_TIME] (where the start error decays) and then every 1/N_PERIOD of the reference
period up to STOP_TIME. The rule is the five-bar's for its torque limit: in the regime the
design is for (the settle window [SETTLE_TIME, STOP_TIME] of the default scenario, where the
five-bar's certified set is) a control outside ctrlrange is refused (SpecificationError,
exit 2, nothing written); the transient from the start error may ask more, which the
controller clips (reported, and only measured, as the five-bar's |tau(0)|).

Perturbed plants: the robust design's co-simulations (design/robot_runs.py) record every
actuator's control; one clipped on the settle window fails the verification (exit 3), as
the five-bar's vertex runs do at tau_max; clipping in the transient is reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from fmu_src.robot.control import assembly_label, control_law
from fmu_src.robot.interface import UNLIMITED, actuator_names
from fmu_src.robot.model import RobotModel

from .errors import SpecificationError
from .robot_reference import Circle, JointReference
from .robust import error_system

# the default scenario's window (cosim/scenario.py robot_scenario_text: 20 s, settle 10 s)
SETTLE_TIME, STOP_TIME = 10.0, 20.0
TRANSIENT_TIME = 1.0  # s sampled finely from t = 0 (the start error's decay)
TRANSIENT_SAMPLES = 201
N_PERIOD = 256  # samples per reference period after the transient (the torque rule's)


@dataclass(frozen=True)
class ControlRange:
    """What one actuator's control reaches (min, max) and its ctrlrange (None: unlimited)."""

    name: str
    run: tuple[float, float]  # over [0, STOP_TIME]
    window: tuple[float, float]  # over [SETTLE_TIME, STOP_TIME]
    limits: tuple[float, float] | None
    peak_time: float  # where |control| peaks over the run [s]

    @property
    def peak(self) -> float:
        return max(abs(self.run[0]), abs(self.run[1]))

    @property
    def window_peak(self) -> float:
        return max(abs(self.window[0]), abs(self.window[1]))

    def outside(self, span: tuple[float, float]) -> bool:
        """Whether `span` reaches the limits (the controller clips at c >= hi or c <= lo)."""
        return self.limits is not None and (span[0] <= self.limits[0]
                                            or span[1] >= self.limits[1])

    def text(self) -> str:
        lim = "no ctrlrange" if self.limits is None else \
            f"ctrlrange [{self.limits[0]:g}, {self.limits[1]:g}]"
        return (f"{self.name} {self.window[0]:.4g} .. {self.window[1]:.4g} on the window, "
                f"peak |{self.name}| {self.peak:.4g} at t = {self.peak_time:.3g} s ({lim})")

    def record(self) -> dict:
        return {"actuator": self.name, "run": list(self.run), "window": list(self.window),
                "ctrlrange": None if self.limits is None else list(self.limits),
                "peak": self.peak, "peak_time_s": self.peak_time,
                "clipped_on_window": self.outside(self.window),
                "clipped_in_transient": self.outside(self.run)}


def ctrlranges(model: RobotModel) -> list[tuple[float, float] | None]:
    """Each actuator's ctrlrange (ctrl units: torque / gear), None when it has none."""
    return [None if a.ctrlrange is None else (float(a.ctrlrange[0]), float(a.ctrlrange[1]))
            for a in model.actuators]


def sample_times(period: float) -> np.ndarray:
    fine = np.linspace(0.0, TRANSIENT_TIME, TRANSIENT_SAMPLES)
    coarse = np.arange(TRANSIENT_TIME, STOP_TIME, period / N_PERIOD)[1:]
    return np.concatenate([fine, coarse, [STOP_TIME]])


def nominal_controls(model: RobotModel, circle: Circle, kp, kv, ki, x0: np.ndarray
                     ) -> list[ControlRange]:
    """The controls the designed closed loop asks on the nominal plant (module docstring),
    per actuator; ki None or zero: no integral action."""
    reference = JointReference(model, circle)
    rate = abs(reference.circle.rate)
    times = sample_times(2.0 * math.pi / rate if rate > 0.0 else 1.0)
    controls = control_history(model, reference, kp, kv, ki, x0, times)
    late = times >= SETTLE_TIME - 1e-12
    peak_at = np.argmax(np.abs(controls), axis=0)
    return [ControlRange(name, (float(controls[:, j].min()), float(controls[:, j].max())),
                         (float(controls[late, j].min()), float(controls[late, j].max())),
                         lim, float(times[peak_at[j]]))
            for j, (name, lim) in enumerate(zip(actuator_names(model), ctrlranges(model),
                                                strict=True))]


def control_history(model: RobotModel, reference: JointReference, kp, kv, ki,
                    x0: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(len(times), n) the unclipped controls (torque / gear) of the nominal closed loop at
    increasing, close `times` (the reference's Newton follows), x(t) = expm(A_cl t) x0."""
    n = len(model.actuated)
    kp, kv = np.asarray(kp, dtype=float), np.asarray(kv, dtype=float)
    integral = ki is not None and bool(np.any(ki))
    ki = np.zeros((n, n)) if ki is None else np.asarray(ki, dtype=float)
    a, b, i = error_system(integral, n)
    k = np.hstack(([ki] if integral else []) + [kp, kv])
    a_cl = a - b @ k
    x_start = np.concatenate([np.zeros(i), np.asarray(x0, dtype=float)])
    act, pas = list(model.actuated), list(model.passive)
    unlimited = [-UNLIMITED] * n, [UNLIMITED] * n
    gears = np.array([a.gear for a in model.actuators])
    guess, label = None, None
    controls = np.empty((len(times), n))
    kpl, kvl, kil = kp.tolist(), kv.tolist(), ki.tolist()
    for s, t in enumerate(times):
        q, qd, qdd = reference(float(t))
        x = expm(a_cl * float(t)) @ x_start
        z, e, ed = x[:i] if integral else np.zeros(n), x[i:i + n], x[i + n:i + 2 * n]
        q_a, qd_a = (q[act] - e).tolist(), (qd[act] - ed).tolist()
        if label is None:  # the reference's own assembly mode, as the plant starts in it
            guess, label = assembly_label(model, q_a, q[pas].tolist())
        law = control_law(model, kpl, kvl, kil, q_a, qd_a, guess, label, q[act].tolist(),
                          qd[act].tolist(), qdd[act].tolist(), list(z), *unlimited)
        guess = [law.q[j] for j in pas]
        controls[s] = np.array(law.tau) / gears
    return controls


def check_nominal_controls(model: RobotModel, ranges: list[ControlRange]) -> list[str]:
    """SpecificationError when a control leaves its ctrlrange on the settle window; the
    warnings (one line each) for the transient's clipping."""
    for r in ranges:
        if r.outside(r.window):
            raise SpecificationError(
                f"robot {model.name}: the designed closed loop asks {r.name} from "
                f"{r.window[0]:.4g} to {r.window[1]:.4g} on [{SETTLE_TIME:g}, {STOP_TIME:g}] s "
                f"along the reference (nominal plant), reaching its ctrlrange [{r.limits[0]:g}, "
                f"{r.limits[1]:g}]: the controller would clip while tracking (the error has "
                "decayed there: it is the reference's own torque); give a slower or smaller "
                "reference circle or a wider ctrlrange")
    return [f"the transient from the start error asks |{r.name}| up to {r.peak:.4g} at "
            f"t = {r.peak_time:.3g} s, beyond its ctrlrange [{r.limits[0]:g}, "
            f"{r.limits[1]:g}]: the controller clips it there (not certified: measured only, "
            "by the co-simulations of a robust design)"
            for r in ranges if not r.outside(r.window) and r.outside(r.run)]

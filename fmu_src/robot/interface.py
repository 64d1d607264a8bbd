"""The variables of the generic robot FMUs: the single source of truth for both back-ends.

`fivebar build --robot R.xml` writes `<Model>Plant.fmu` and `<Model>Controller.fmu`; the
pythonfmu slaves (fmu_src/robot_fmus) and the native C back-end (fmu_src/native) declare
exactly the variables listed here, in this order, with value references 0, 1, 2, ... (all
Reals: pythonfmu's registration order), the same units, starts, causality and variability.
The contract is /work/wt/ROBOT_FMU_CONTRACT.md (issue 17); this module is its executable form.

Ordering rule: every item of the contract's lists is one block, and a block runs over its
index set before the next block starts (all `<joint>` outputs, then all `<joint>_rate`; all
`Kp[i,j]` row-major, then all `Kv`, then all `Ki`; all `<actuator>_ctrl_min`, then all
`<actuator>_ctrl_max`; ...). Indices in brackets are 1-based. Joints are in MJCF file order,
the actuated joints and the actuators in actuator order.

Starts come from the first keyframe (`model.qpos0`/`qvel0`: the joints' `ref` values and zero
rates without one). Outputs carry no start (FMI 2.0: they are calculated).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from .control import task_rows
from .errors import RobotError, RobotFileError
from .model import RobotModel, parameters

INPUT = "input"
OUTPUT = "output"
PARAMETER = "parameter"
CONTINUOUS = "continuous"
FIXED = "fixed"
TUNABLE = "tunable"
KINDS = ("plant", "controller")

TOLERANCE = 1e-10  # the plant integrator's error tolerance per internal step
SINGULARITY_THRESHOLD = 1e-3  # a step below this measure is refused
# the paper's baseline outer-loop gains (u = -(Kp e + Kv e' + Ki z)), as multiples of I
BASELINE_KP, BASELINE_KV, BASELINE_KI = 1.5, 2.5, 0.0
UNLIMITED = 1e300  # ctrl_min/ctrl_max of a motor without ctrlrange
# the reference circle's radius without <custom><numeric name="reference_circle">
DEFAULT_RADIUS_FRACTION = 0.1
DEFAULT_RADIUS_HALVINGS = 10  # ... halved until reachable: down to 1e-4 x the length scale
REACH_SAMPLES = 720  # points per revolution of the reachability check (0.5 degree)


@dataclass(frozen=True)
class Variable:
    """One FMI variable: a Real. `start` is None for outputs."""

    name: str
    causality: str  # "input" | "output" | "parameter"
    variability: str  # "continuous" | "fixed" | "tunable"
    unit: str
    start: float | None
    description: str


# the controller's circle parameters, in ReferenceCircle's order (also gains.json's "circle")
CIRCLE_NAMES = ("center_x", "center_y", "radius", "rate", "phase")


@dataclass(frozen=True)
class ReferenceCircle:
    """The controller's task-space circle: x = cx + r cos(rate t + phase), y likewise."""

    center_x: float  # [m]
    center_y: float  # [m]
    radius: float  # [m]
    rate: float  # [rad/s]
    phase: float  # [rad]


# ---------------------------------------------------------------------- names and units
def model_identifier(model: RobotModel, kind: str) -> str:
    """`<Model>Plant` / `<Model>Controller`: the MJCF model name made a C identifier
    (non-alphanumerics -> `_`, a leading digit prefixed `R`)."""
    if kind not in KINDS:
        raise ValueError(f"FMU kind {kind!r} must be one of {', '.join(KINDS)}")
    base = re.sub(r"[^A-Za-z0-9]", "_", model.name) or "Robot"
    if base[0].isdigit():
        base = "R" + base
    return base + kind.capitalize()


def joint_unit(model: RobotModel, k: int) -> str:
    return "rad" if model.joints[k].kind == "hinge" else "m"


def rate_unit(model: RobotModel, k: int) -> str:
    return joint_unit(model, k) + "/s"


def force_unit(model: RobotModel, k: int) -> str:
    """The generalised force on joint k: N.m on a hinge, N on a slide."""
    return "N.m" if model.joints[k].kind == "hinge" else "N"


def actuator_names(model: RobotModel) -> list[str]:
    """The actuators' names (the reader names a nameless motor `<joint>_motor`)."""
    return [a.name or f"{model.joints[a.joint].name}_motor" for a in model.actuators]


def has_orientation(model: RobotModel) -> bool:
    """phi_E / phi_ref exist for three or more degrees of freedom (a platform)."""
    return model.dof >= 3


def _parameter_unit(model: RobotModel, name: str) -> str:
    if name.startswith("gravity_"):
        return "m/s2"
    field = name.rsplit(".", 1)[1]
    if field == "mass":
        return "kg"
    if field == "Izz":
        return "kg.m2"
    if field == "damping":
        joint = next(j for j in model.joints if f"{j.name}.damping" == name)
        return "N.m.s/rad" if joint.kind == "hinge" else "N.s/m"
    return "m"  # com_x/com_y, pos_x/pos_y


def _parameter_description(model: RobotModel, name: str) -> str:
    if name.startswith("gravity_"):
        return f"Gravity, {name[-1]} component (in the plane of motion)"
    owner, field = name.rsplit(".", 1)
    return {
        "mass": f"Mass of body {owner}",
        "Izz": f"Inertia of body {owner} about z through its centre of mass",
        "com_x": f"Centre of mass of body {owner}, x in the body frame",
        "com_y": f"Centre of mass of body {owner}, y in the body frame",
        "pos_x": f"Position of {owner}, x in its parent's frame (link vector)"
        if any(b.name == owner for b in model.bodies)
        else f"Position of site {owner}, x in its body's frame",
        "pos_y": f"Position of {owner}, y in its parent's frame (link vector)"
        if any(b.name == owner for b in model.bodies)
        else f"Position of site {owner}, y in its body's frame",
        "damping": f"Viscous friction on joint {owner}'s own rate",
    }[field]


def model_parameter_variables(model: RobotModel, prefix: str = "") -> list[Variable]:
    """Every entry of `parameters(model)`, in its order, under its name (fixed)."""
    return [Variable(name, PARAMETER, FIXED, _parameter_unit(model, name), float(value),
                     prefix + _parameter_description(model, name))
            for name, value in parameters(model).items()]


def _checked(model: RobotModel, variables: list[Variable], kind: str) -> list[Variable]:
    """Refuse a robot whose names collide in the FMU (e.g. a joint named `x_E`)."""
    seen: set[str] = set()
    for v in variables:
        if v.name in seen:
            raise RobotFileError(
                f"{model.path}: the {kind} FMU would have two variables named {v.name!r}; "
                "rename the joint, body, site or actuator whose name makes it")
        seen.add(v.name)
    return variables


# ---------------------------------------------------------------------- the plant
def plant_variables(model: RobotModel) -> list[Variable]:
    """`<Model>Plant`'s variables in value-reference order (vr = index in the list)."""
    joints = model.joints
    out: list[Variable] = []
    for a, name in zip(model.actuators, actuator_names(model), strict=True):
        out.append(Variable(
            name, INPUT, CONTINUOUS, force_unit(model, a.joint), 0.0,
            f"Actuator input; the generalised force on joint {joints[a.joint].name} is "
            f"gear ({a.gear:g}) x input, held over the step"))
    for k, j in enumerate(joints):
        what = "Angle relative to the parent body" if j.kind == "hinge" else "Displacement"
        out.append(Variable(j.name, OUTPUT, CONTINUOUS, joint_unit(model, k), None,
                            f"{what} of joint {j.name} (MJCF coordinate)"))
    for k, j in enumerate(joints):
        out.append(Variable(f"{j.name}_rate", OUTPUT, CONTINUOUS, rate_unit(model, k), None,
                            f"Rate of joint {j.name}"))
    out.append(Variable("x_E", OUTPUT, CONTINUOUS, "m", None, "End-effector site, x"))
    out.append(Variable("y_E", OUTPUT, CONTINUOUS, "m", None, "End-effector site, y"))
    if has_orientation(model):
        out.append(Variable("phi_E", OUTPUT, CONTINUOUS, "rad", None,
                            "Angle of the end effector's body (the platform) from the x axis"))
    rows = closure_rows(model)
    for k, row in enumerate(rows, start=1):
        out.append(Variable(f"closure_residual[{k}]", OUTPUT, CONTINUOUS, "m", None,
                            f"Closure residual {row}"))
    for k, row in enumerate(rows, start=1):
        out.append(Variable(f"closure_rate_residual[{k}]", OUTPUT, CONTINUOUS, "m/s", None,
                            f"Velocity closure residual (Phi_q q') of {row}"))
    for k, row in enumerate(rows, start=1):
        out.append(Variable(f"constraint_force[{k}]", OUTPUT, CONTINUOUS, "N", None,
                            f"Constraint force lambda of {row} (M q'' + V + G + F q' = B u + "
                            "Phi_q^T lambda), with the input held over the last step"))
    out.append(Variable("kinetic_energy", OUTPUT, CONTINUOUS, "J", None,
                        "Kinetic energy of the mechanism"))
    out.append(Variable("potential_energy", OUTPUT, CONTINUOUS, "J", None,
                        "Potential energy in gravity (zero at the world origin)"))
    out.append(Variable("singularity_parallel", OUTPUT, CONTINUOUS, "1", None,
                        "Parallel singularity measure: smallest singular value of Phi_p with "
                        "unit columns (0: Phi_p singular)"))
    out.append(Variable("singularity_serial", OUTPUT, CONTINUOUS, "1", None,
                        "Serial singularity measure: smallest singular value of [Phi_q; J_E] "
                        "with unit columns (0: the actuated Jacobian loses rank)"))
    out += model_parameter_variables(model)
    for k, j in enumerate(joints):
        text = (f"Start of actuated joint {j.name}" if k in model.actuated else
                f"Guess for the start of passive joint {j.name} (polished onto the closure "
                "by Newton)")
        out.append(Variable(f"{j.name}_start", PARAMETER, FIXED, joint_unit(model, k),
                            float(model.qpos0[k]), text))
    for k in model.actuated:
        out.append(Variable(f"{joints[k].name}_rate_start", PARAMETER, FIXED,
                            rate_unit(model, k), float(model.qvel0[k]),
                            f"Start rate of actuated joint {joints[k].name}"))
    out.append(Variable("tolerance", PARAMETER, FIXED, "1", TOLERANCE,
                        "Integrator error tolerance per internal step (relative to 1 + |state|)"))
    out.append(Variable("singularity_threshold", PARAMETER, FIXED, "1", SINGULARITY_THRESHOLD,
                        "Refuse a step whose parallel or serial singularity measure falls "
                        "below this"))
    return _checked(model, out, "plant")


def plant_output_names(model: RobotModel) -> list[str]:
    """The plant's outputs, in value-reference order."""
    return [v.name for v in plant_variables(model) if v.causality == OUTPUT]


def closure_rows(model: RobotModel) -> list[str]:
    """What each scalar restriction k = 1..m is: `site1 - site2, x` (two rows per connect)."""
    rows = []
    for s1, s2 in model.closures:
        for axis in "xy":
            rows.append(f"{model.sites[s1].name} - {model.sites[s2].name}, {axis}")
    return rows


# ---------------------------------------------------------------------- the controller
def controller_variables(model: RobotModel) -> list[Variable]:
    """`<Model>Controller`'s variables in value-reference order (vr = index in the list)."""
    joints, act = model.joints, model.actuated
    na = len(act)
    out: list[Variable] = []
    for k in act:
        out.append(Variable(joints[k].name, INPUT, CONTINUOUS, joint_unit(model, k),
                            float(model.qpos0[k]),
                            f"Measured position of actuated joint {joints[k].name}"))
    for k in act:
        out.append(Variable(f"{joints[k].name}_rate", INPUT, CONTINUOUS, rate_unit(model, k),
                            float(model.qvel0[k]),
                            f"Measured rate of actuated joint {joints[k].name}"))
    for a, name in zip(model.actuators, actuator_names(model), strict=True):
        out.append(Variable(
            name, OUTPUT, CONTINUOUS, force_unit(model, a.joint), None,
            f"Control of joint {joints[a.joint].name}: computed torque / gear ({a.gear:g}), "
            "clipped to ctrlrange"))
    for prefix, text, unit in (("error_", "Position error (reference - measured)", joint_unit),
                               ("error_rate_", "Rate error (reference - measured)", rate_unit)):
        for k in act:
            out.append(Variable(f"{prefix}{joints[k].name}", OUTPUT, CONTINUOUS,
                                unit(model, k), None, f"{text} of joint {joints[k].name}"))
    for suffix, text, unit in (("_ref", "Reference position", joint_unit),
                               ("_rate_ref", "Reference rate", rate_unit),
                               ("_accel_ref", "Reference acceleration",
                                lambda m, k: joint_unit(m, k) + "/s2")):
        for k in act:
            out.append(Variable(f"{joints[k].name}{suffix}", OUTPUT, CONTINUOUS,
                                unit(model, k), None, f"{text} of joint {joints[k].name}"))
    out.append(Variable("x_ref", OUTPUT, CONTINUOUS, "m", None, "Reference end effector, x"))
    out.append(Variable("y_ref", OUTPUT, CONTINUOUS, "m", None, "Reference end effector, y"))
    if has_orientation(model):
        out.append(Variable("phi_ref", OUTPUT, CONTINUOUS, "rad", None,
                            "Reference platform angle (held at its keyframe value)"))
    for gain, unit, default, text in (
            ("Kp", "1/s2", BASELINE_KP, "Proportional gain"),
            ("Kv", "1/s", BASELINE_KV, "Derivative gain"),
            ("Ki", "1/s3", BASELINE_KI, "Integral gain")):
        for i in range(1, na + 1):
            for j in range(1, na + 1):
                out.append(Variable(
                    f"{gain}[{i},{j}]", PARAMETER, TUNABLE, unit,
                    default if i == j else 0.0,
                    f"{text} ({i},{j}) in u = -(Kp e + Kv e' + Ki z), actuator order"))
    circle = default_reference_circle(model)
    for name, unit, value, text in (
            ("center_x", "m", circle.center_x, "Reference circle centre, x"),
            ("center_y", "m", circle.center_y, "Reference circle centre, y"),
            ("radius", "m", circle.radius, "Reference circle radius"),
            ("rate", "rad/s", circle.rate, "Reference circle angular rate"),
            ("phase", "rad", circle.phase, "Reference circle phase at t = 0")):
        out.append(Variable(name, PARAMETER, FIXED, unit, float(value), text))
    out += model_parameter_variables(model, prefix="Controller's model: ")
    for k in model.passive:
        out.append(Variable(f"{joints[k].name}_start", PARAMETER, FIXED, joint_unit(model, k),
                            float(model.qpos0[k]),
                            f"First guess of passive joint {joints[k].name} for the "
                            "reconstruction from the measured actuated joints"))
    for bound, index, text in (("min", 0, "Lower"), ("max", 1, "Upper")):
        for a, name in zip(model.actuators, actuator_names(model), strict=True):
            value = (a.ctrlrange[index] if a.ctrlrange is not None
                     else (-UNLIMITED if index == 0 else UNLIMITED))
            out.append(Variable(f"{name}_ctrl_{bound}", PARAMETER, FIXED,
                                force_unit(model, a.joint), float(value),
                                f"{text} limit of the control {name} (ctrlrange)"))
    return _checked(model, out, "controller")


def default_reference_circle(model: RobotModel) -> ReferenceCircle:
    """The file's `<custom><numeric name="reference_circle" data="cx cy r rate phase"/>`, else
    the default: centred on the end effector at the keyframe (the start polished onto the
    closure), rate 1 rad/s, phase 0, radius DEFAULT_RADIUS_FRACTION x the model's length
    scale, halved (at most DEFAULT_RADIUS_HALVINGS times) until the whole circle is
    reachable (circle_unreachable, with the serial measure held too). Why: a fixed fraction
    of the length scale (the sum of all offsets) can be larger than the workspace around the
    keyframe (the five-bar without <custom> left it at t = 0.37 s); the keyframe is a posture
    the file declares assembled, so a small enough circle about it stays in its working mode.
    The FMUs' start values, the design (design/robot_reference.py) and the run all take it
    from here."""
    if model.reference_circle is not None:
        return ReferenceCircle(*(float(v) for v in model.reference_circle))
    cached = _DEFAULT_CIRCLES.get(id(model))
    if cached is not None and cached[0] is model:
        return cached[1]
    from .kinematics import end_effector_pose
    from .simulation import consistent_start  # the polish sits above the model

    x, y, _ = end_effector_pose(model, consistent_start(model).q)
    radius = DEFAULT_RADIUS_FRACTION * model.length_scale
    if not (math.isfinite(x) and math.isfinite(y) and radius > 0.0):
        raise RobotFileError(f"{model.path}: no default reference circle (end effector at "
                             f"({x}, {y}), radius {radius}); give <custom><numeric "
                             "name=\"reference_circle\" data=\"cx cy r rate phase\"/></custom>")
    if not model.closures or model.dof not in (2, 3):  # check_runnable refuses these: the
        return ReferenceCircle(float(x), float(y), radius, 1.0, 0.0)  # search cannot run
    for _ in range(DEFAULT_RADIUS_HALVINGS + 1):
        circle = ReferenceCircle(float(x), float(y), radius, 1.0, 0.0)
        if circle_unreachable(model, circle, serial=True) is None:
            _DEFAULT_CIRCLES[id(model)] = (model, circle)
            return circle
        radius *= 0.5
    raise RobotFileError(
        f"{model.path}: no default reference circle: none of radius down to {2 * radius:.3g} m "
        f"about the end effector's keyframe position ({x:.6g}, {y:.6g}) m is reachable clear "
        "of singularities; give <custom><numeric name=\"reference_circle\" data=\"cx cy r "
        "rate phase\"/></custom>")


# the default circle per model object (the search costs a few hundred inverse kinematics
# solves; the variable tables ask for it at every build, check and FMU start)
_DEFAULT_CIRCLES: dict[int, tuple[RobotModel, ReferenceCircle]] = {}


@dataclass(frozen=True)
class Unreachable:
    """Where a reference circle first fails: the time, the circle angle there, the reason."""

    time: float  # [s]
    angle: float  # rate t + phase [rad]
    reason: str


def circle_unreachable(model: RobotModel, circle: ReferenceCircle,
                       samples: int = REACH_SAMPLES, serial: bool = False,
                       q_start=None) -> Unreachable | None:
    """The first point of one revolution of `circle` the controller's reference cannot
    follow, else None. The controller's own numerics (control.reference_start/reference_at:
    the continuation from the start posture at t = 0, then each Newton from the previous
    solution, the working mode of the keyframe held), at `samples` equal steps of the angle
    (0.5 degree by default: finer than the controller's step on the shipped circles
    would add solves, not points, as a circle is smooth), plus the plant's refusal: a
    parallel measure below SINGULARITY_THRESHOLD; `serial` also requires the serial measure
    above it (the default circle's margin). `q_start`: the controller's start posture
    (default: the keyframe polished onto the closure)."""
    from .control import Circle, reference_at, reference_start, start_posture
    from .errors import AssemblyError, SingularConfiguration
    from .reduction import parallel_singularity_measure, serial_singularity_measure

    c = Circle(circle.center_x, circle.center_y, circle.radius, circle.rate, circle.phase)
    period = 2.0 * math.pi / abs(c.rate) if c.rate != 0.0 else 0.0
    count = samples if period > 0.0 and c.radius > 0.0 else 1
    try:
        state = reference_start(model, start_posture(model) if q_start is None else q_start)
    except (AssemblyError, SingularConfiguration) as exc:
        return Unreachable(0.0, c.phase, str(exc))
    for i in range(count + 1 if count > 1 else 1):
        t = period * i / count
        angle = c.rate * t + c.phase
        try:
            ref = reference_at(model, c, t, state)
        except (AssemblyError, SingularConfiguration) as exc:
            return Unreachable(t, angle, str(exc))
        state = ref.state
        measure = parallel_singularity_measure(model, ref.q)
        if measure < SINGULARITY_THRESHOLD:
            return Unreachable(t, angle, f"parallel singularity measure {measure:.3g} < "
                               f"{SINGULARITY_THRESHOLD:g} (the plant refuses it)")
        if serial:
            measure = serial_singularity_measure(model, ref.q)
            if measure < SINGULARITY_THRESHOLD:
                return Unreachable(t, angle, f"serial singularity measure {measure:.3g} < "
                                   f"{SINGULARITY_THRESHOLD:g}")
    return None


def check_circle_reachable(model: RobotModel, circle: ReferenceCircle | None = None,
                           source: str | None = None) -> None:
    """Refuse (RobotError, one line) a reference circle the controller cannot follow for
    one revolution (circle_unreachable): naming the file, the circle, the first failing
    time and angle, and what to change. `circle`: the one the run takes (default: the
    file's or the default); `source`: where it came from, when not the file."""
    circle = default_reference_circle(model) if circle is None else circle
    where = circle_unreachable(model, circle)
    if where is None:
        return
    fix = (f"change {source}" if source is not None else
           "change <custom><numeric name=\"reference_circle\" data=\"cx cy r rate phase\"/>"
           " in the file" if model.reference_circle is not None else
           "give <custom><numeric name=\"reference_circle\" data=\"cx cy r rate phase\"/>"
           "</custom> in the file")
    reason = _bare_reason(model, where.reason)
    x = circle.center_x + circle.radius * math.cos(where.angle)
    y = circle.center_y + circle.radius * math.sin(where.angle)
    raise RobotError(
        f"{model.path}: the reference circle (centre ({circle.center_x:.6g}, "
        f"{circle.center_y:.6g}) m, radius {circle.radius:.6g} m, rate {circle.rate:g} rad/s, "
        f"phase {circle.phase:g} rad) is not reachable at t = {where.time:.6g} s (angle "
        f"{math.degrees(where.angle):.4g} deg, point ({x:.6g}, {y:.6g}) m): {reason}; {fix} "
        "(a smaller radius or a "
        "centre nearer the end effector's keyframe position)")


def keyframe_orientation(model: RobotModel) -> float:
    """phi_E at the keyframe (polished onto the closure): the held `phi_ref`."""
    from .kinematics import end_effector_pose
    from .simulation import consistent_start

    return float(end_effector_pose(model, consistent_start(model).q)[2])


def variables(model: RobotModel, kind: str) -> list[Variable]:
    """plant_variables or controller_variables by kind."""
    if kind == "plant":
        return plant_variables(model)
    if kind == "controller":
        return controller_variables(model)
    raise ValueError(f"FMU kind {kind!r} must be one of {', '.join(KINDS)}")


def _bare_reason(model: RobotModel, text: str) -> str:
    """The controller's message without what check_circle_reachable's line says already
    (the robot's name, the time, the advice to shrink or move the circle)."""
    text = re.sub(rf"^(at t = \S+ s )?(the reference of )?robot {re.escape(model.name)}:? ",
                  "", text)
    return re.split(r"[:;] (the circle may leave|the circle crosses)", text)[0].rstrip(";: ")


def check_runnable(model: RobotModel) -> None:
    """Refuse, with the reason (RobotError), a robot file the generic FMUs cannot run: names
    that collide in their variable tables or lack a default circle, no closure (the plant's
    reduction and singularity measures are of closed chains), a degree-of-freedom count the
    controller's circle cannot drive (2 or 3), a reference circle (the file's or the
    default) the controller cannot follow for one revolution (check_circle_reachable). The
    build and every `--robot` command call it before anything is made."""
    for kind in KINDS:
        variables(model, kind)
    if not model.closures:
        raise RobotError(f"{model.path}: no <equality><connect site1=\"..\" site2=\"..\"/> "
                         "closure; the FMUs are of parallel robots (closed chains), not "
                         "serial ones: close the chain with a connect of two sites")
    task_rows(model)
    check_circle_reachable(model)

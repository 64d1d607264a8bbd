"""Today's FiveBarPlant as a contract layer over the generic plant of its robot file.

The native FiveBarPlant.fmu runs the generic derivation of `fmu_src/robots/fivebar.xml`
(fmu_src/robot/codegen.py's generated C and c/robot_plant.c, as `fivebar build --robot
fivebar.xml --native`) behind today's variables (names and value references a contract,
declared by the pythonfmu FiveBarPlant, fmu_src/plant_slave.py). This module is the table
between the two, as data: each of today's quantities is a linear map of the generic ones,
and `contract_header` writes it into the FMU's sources as contract_config.h, read by
c/contract_plant.c (which has no robot's formula in it).

- parameters: fmu_src/model/file_parameters.py (the one table of today's parameter names ->
  the file's parameters), linear in today's values; probed here into a base and terms.
- starts and outputs: today's angles are ABSOLUTE (a body's angle from the x axis), the
  file's hinges relative to the parent body; the absolute angle of a joint's body is the sum
  of the hinge coordinates from the root to it (`absolute_angle`, from the model's tree), and
  the starts are its inverse. The closure residual, its rate and the multipliers keep their
  sign (Phi = site1 - site2 = E1 - E2, M q'' + ... = B u + Phi_q^T lambda in both).
- singularity_measure: |det| of Phi_p with unit columns (robot_plant.c's slot
  RB_SLOT_PARALLEL_DET, for any square Phi_p), which for the five-bar is |sin(theta12 -
  theta22)|; it is also the measure the plant refuses below singularity_threshold (option
  RB_PARALLEL_DET), and the serial measure, which today's plant neither outputs nor checks,
  is not computed (RB_SERIAL_MEASURE 0).
- messages: today's words for today's checks (the parameter checks in FiveBarParameters'
  order, the threshold's range, the starts, the inputs, the refused steps).
Passive-joint friction follows the file (the damping of a relative hinge acts on the relative
rate; see file_parameters.py).
"""

from __future__ import annotations

import types
from pathlib import Path

from fmu_src.model import file_parameters as fp
from fmu_src.model import parameters as fb_parameters
from fmu_src.robot.model import RobotModel, load_model, parameters

PARALLEL_DET = "|det Phi_p| (unit columns)"  # robot_plant.c's slot after the outputs

# today's output -> {generic slot: coefficient}; ("absolute", joint) / ("absolute rate",
# joint): the absolute angle (rate) of the joint's body, resolved on the model's tree
OUTPUTS: dict[str, object] = {
    "theta11": ("absolute", "theta11"), "theta21": ("absolute", "theta21"),
    "theta12": ("absolute", "theta12"), "theta22": ("absolute", "theta22"),
    "omega11": ("absolute rate", "theta11"), "omega21": ("absolute rate", "theta21"),
    "omega12": ("absolute rate", "theta12"), "omega22": ("absolute rate", "theta22"),
    "x_E": {"x_E": 1.0}, "y_E": {"y_E": 1.0},
    "constraint_x": {"closure_residual[1]": 1.0}, "constraint_y": {"closure_residual[2]": 1.0},
    "constraint_vx": {"closure_rate_residual[1]": 1.0},
    "constraint_vy": {"closure_rate_residual[2]": 1.0},
    "lambda_x": {"constraint_force[1]": 1.0}, "lambda_y": {"constraint_force[2]": 1.0},
    "kinetic_energy": {"kinetic_energy": 1.0},
    "singularity_measure": {PARALLEL_DET: 1.0},
}
# today's starts, in the order today's plant checks them: (position | rate, absolute angle of
# the joint's body); the passive positions are guesses (polished onto the closure)
STARTS: dict[str, tuple[str, str]] = {
    "theta11_start": ("position", "theta11"), "theta21_start": ("position", "theta21"),
    "omega11_start": ("rate", "theta11"), "omega21_start": ("rate", "theta21"),
    "theta12_start": ("position", "theta12"), "theta22_start": ("position", "theta22"),
}
INPUTS = ("tau1", "tau2")  # in actuator order
INPUT_UNIT = "N.m"
THRESHOLD_MIN = 1e-6  # today's lower end of singularity_threshold
MEASURE_LABEL = "|sin(theta12 - theta22)|"  # today's name of the parallel measure
NEAR_SINGULARITY = 0.05
# today's start polished the closed-form assembly nearest the guesses: the generic start
# takes the nearest of the solutions Newton reaches, in steps of at most this [rad], from the
# guesses and a grid about them (robot_plant.c, nearest_assembly)
START_STEP_LIMIT = 0.1
MAX_PHYSICAL_INPUT = 1e9
MAX_PHYSICAL_ACCELERATION = 1e9
# today's words (fmu_src/model/simulation.py, FiveBarDAE), the measure's name filled in
MESSAGES = {
    "PARALLEL": "at t = {g6} s the mechanism reached a parallel singularity (distal links "
                "aligned): LABEL = {g3} < singularity_threshold = {g6}; passive rates are not "
                "determined there. Reduce the torques or change the trajectory so that it "
                "stays clear of it",
    "THRESHOLD": "singularity_threshold = {r} must lie in [1e-6, 1)",
    # the start's search (robot_plant.c, nearest_assembly) found no closed configuration
    "NO_ASSEMBLY": "no assembly found for {s} rad, neither near the guesses {s} rad nor from "
                   "a grid of starts about them (closure residual {g3} m): the actuated start "
                   "angles may be outside the workspace (the links cannot close there), or a "
                   "guess too large for its angle to be resolved; choose angles inside it",
    "INPUT_NOT_FINITE": "input {s} = {r} N.m is not finite at t = {g6} s; check the "
                        "controller's output",
    "INPUT_BEYOND_PHYSICAL": "at t = {g9} s the input torque ({s}) is beyond any physical "
                             "range (above 1e+09 N.m): {s}. Check the torques sent to the "
                             "plant (the controller's gains, its tau_max)",
    "AT_SINGULARITY": "at t = {g9} s {s}: the motion is at a singularity of the dynamics "
                      "(LABEL = {g3}, below 0.05); reduce the torques or change the trajectory "
                      "so that it stays clear of it",
    "ACCELERATION_BEYOND_PHYSICAL": "at t = {g9} s the torques {s} give joint accelerations "
                                    "of {s}, beyond any physical range (above 1e+09 rad/s^2): "
                                    "{s}. Check the torques and the plant's masses and "
                                    "inertias",
    "TOO_FAST_FOR_TOLERANCE": "at t = {g9} s {s}, clear of any singularity (LABEL = {g3}) "
                              "with joint accelerations of {g3} rad/s^2: the motion changes "
                              "faster than the tolerance can follow; loosen tolerance or check "
                              "the inputs",
}
INPUT_ITEM = "{s} = {g3} N.m"  # one input in a message's list


def model() -> RobotModel:
    """The five-bar's robot file, the FMU's model."""
    return load_model(fp.FIVEBAR_FILE)


def generic_outputs(m: RobotModel) -> list[str]:
    """The generic plant's output slots in robot_plant.c's order (rb_outputs)."""
    from fmu_src.native.robot_build import plant_output_names

    return [*plant_output_names(m), PARALLEL_DET]


def absolute_angle(m: RobotModel, joint: str) -> dict[int, float]:
    """The absolute angle of a hinge's body as {joint index: coefficient}: the sum of the
    hinge coordinates from the root to it (planar: angles add along a chain)."""
    j = m.joint_names.index(joint)
    body = m.joints[j].body
    if any(b.angle != 0.0 for b in _chain(m, body)):
        raise ValueError(f"{joint}: a body on its chain has a fixed angle (not handled)")
    terms = {k: m.hinge_signs[k] for k in m.ancestors[body] if m.joints[k].kind == "hinge"}
    if m.joints[j].kind != "hinge":
        raise ValueError(f"{joint} is not a hinge: it has no absolute angle")
    return terms


def _chain(m: RobotModel, body: int):
    while body >= 0:
        yield m.bodies[body]
        body = m.bodies[body].parent


def output_terms(m: RobotModel) -> dict[str, dict[int, float]]:
    """Today's output -> {generic slot index: coefficient}."""
    slots = {n: i for i, n in enumerate(generic_outputs(m))}
    names = m.joint_names
    out: dict[str, dict[int, float]] = {}
    for name, spec in OUTPUTS.items():
        if isinstance(spec, tuple):
            kind, joint = spec
            suffix = "_rate" if kind == "absolute rate" else ""
            out[name] = {slots[names[k] + suffix]: c
                         for k, c in absolute_angle(m, joint).items()}
        else:
            out[name] = {slots[s]: c for s, c in spec.items()}
    return out


def _inverse_rows(m: RobotModel, wanted: dict[str, str]) -> dict[int, dict[str, float]]:
    """joint index -> {start name: coefficient}: the relative coordinates from the absolute
    angles given (wanted: start name -> joint), the inverse of absolute_angle on the tree
    (a hinge's relative angle = its body's absolute angle - its parent body's)."""
    by_joint = {joint: start for start, joint in wanted.items()}
    rows: dict[int, dict[str, float]] = {}
    for joint, start in by_joint.items():
        j = m.joint_names.index(joint)
        row = {start: m.hinge_signs[j] ** -1}
        parent_hinges = [k for k in m.ancestors[m.joints[j].body] if k != j]
        if parent_hinges:  # the parent's absolute angle: given by the nearest hinge above
            above = m.joint_names[parent_hinges[-1]]
            if above not in by_joint:
                raise ValueError(f"{joint}: its parent's angle ({above}) is not a start")
            row[by_joint[above]] = -m.hinge_signs[j] ** -1
        rows[j] = row
    return rows


def start_terms(m: RobotModel):
    """(qpos rows, qvel rows): joint index -> {start name: coefficient}."""
    positions = {s: j for s, (kind, j) in STARTS.items() if kind == "position"}
    rates = {s: j for s, (kind, j) in STARTS.items() if kind == "rate"}
    qpos = _inverse_rows(m, positions)
    if sorted(qpos) != list(range(m.nq)):
        raise ValueError("the contract's starts must give every joint's position")
    qvel = _inverse_rows(m, rates)
    if sorted(qvel) != sorted(m.actuated):
        raise ValueError("the contract's rate starts must be the actuated joints'")
    return qpos, qvel


def parameter_terms(m: RobotModel):
    """(base [n_p], {file index: {contract index: coefficient}}): file_parameters as the
    affine map it is, probed at zero and at each unit vector (and checked at the defaults)."""
    names = fb_parameters.PARAMETER_NAMES
    file_names = list(parameters(m))
    index = {n: i for i, n in enumerate(file_names)}

    def probe(values: dict[str, float]) -> dict[str, float]:
        return fp.file_parameters(types.SimpleNamespace(**values))

    zero = probe(dict.fromkeys(names, 0.0))
    base = list(parameters(m).values())
    for k, v in zero.items():
        base[index[k]] = v
    terms: dict[int, dict[int, float]] = {}
    for c, name in enumerate(names):
        one = probe({**dict.fromkeys(names, 0.0), name: 1.0})
        for k, v in one.items():
            if v != zero[k]:
                terms.setdefault(index[k], {})[c] = v - zero[k]
    default = fb_parameters.FiveBarParameters()
    mapped = fp.file_parameters(default)
    for k, v in mapped.items():
        at = base[index[k]] + sum(coef * getattr(default, names[c])
                                  for c, coef in terms.get(index[k], {}).items())
        if at != v:
            raise ValueError(f"file_parameters is not affine in {k} ({at} != {v})")
    return base, terms


def _c_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _table(ctype: str, name: str, values, fmt=str) -> str:
    values = list(values)
    return (f"static const {ctype} {name}[{max(len(values), 1)}] = "
            f"{{{', '.join(fmt(v) for v in values) or '0'}}};")


def _pairs(name: str, rows: dict[int, dict[int, float]]) -> list[str]:
    flat = [(r, c, v) for r, cols in sorted(rows.items()) for c, v in sorted(cols.items())]
    return [f"#define CT_N_{name}_TERMS {len(flat)}",
            f"static const int CT_{name}_TERM_INDEX[{max(len(flat), 1)}][2] = "
            f"{{{', '.join(f'{{{r}, {c}}}' for r, c, _ in flat) or '{0, 0}'}}};",
            _table("double", f"CT_{name}_TERM_COEF", (v for *_, v in flat), repr)]


def robot_options() -> list[str]:
    """The lines of robot_config.h that make robot_plant.c the contract's DAE."""
    message = MESSAGES["PARALLEL"].replace("LABEL", MEASURE_LABEL)
    return ["#define RB_CONTRACT 1 /* FMI callbacks: contract_plant.c */",
            "#define RB_PARALLEL_DET 1 /* refuse by |det Phi_p| with unit columns */",
            "#define RB_SERIAL_MEASURE 0 /* today's plant neither outputs nor checks it */",
            f"#define RB_START_STEP_LIMIT {START_STEP_LIMIT!r} /* the nearest assembly */",
            "#define RB_PARALLEL_REFUSAL(why, time, measure, threshold) \\",
            f"    format_message(why, MESSAGE_CAPACITY, {_c_string(message)}, \\",
            "                   time, measure, threshold)"]


def contract_header(m: RobotModel, vr: dict[str, int]) -> str:
    """contract_config.h: the tables of c/contract_plant.c; vr: today's value references."""
    names = fb_parameters.PARAMETER_NAMES
    units = fb_parameters.UNITS
    at = {n: i for i, n in enumerate(names)}
    positive = [at[n] for n in fb_parameters.LENGTHS + fb_parameters.MASSES
                + fb_parameters.INERTIAS]
    nonnegative = [at[n] for n in fb_parameters.COM_DISTANCES + fb_parameters.FRICTIONS
                   + ("base_distance",)]
    base, file_terms = parameter_terms(m)
    starts = list(STARTS)
    start_at = {n: i for i, n in enumerate(starts)}
    qpos, qvel = start_terms(m)
    outputs = list(OUTPUTS)
    out_terms = output_terms(m)
    if len(INPUTS) != len(m.actuators):
        raise ValueError("one contract input per actuator")
    passive = [m.joint_names[k] for k in m.passive]
    angle_rows = [outputs.index(o) for k in passive for o in outputs
                  if OUTPUTS[o] == ("absolute", k)]
    rate_rows = [outputs.index(o) for k in passive for o in outputs
                 if OUTPUTS[o] == ("absolute rate", k)]
    # the position starts of the actuated and of the passive joints (the no-assembly words)
    position = [(i, m.joint_names.index(j)) for i, (kind, j) in enumerate(STARTS.values())
                if kind == "position"]
    actuated_starts = [i for i, j in position if j in m.actuated]
    passive_starts = [i for i, j in position if j in m.passive]
    if len(angle_rows) != m.nc or len(rate_rows) != m.nc:
        raise ValueError("the contract must output every passive joint's angle and rate")
    msg = {k: v.replace("LABEL", MEASURE_LABEL) for k, v in MESSAGES.items()}
    lines = [
        "/* Generated by fmu_src/native/plant_contract.py (today's FiveBarPlant over the",
        f" * generic plant of {Path(m.path).name}): do not edit. */",
        "#ifndef FIVEBAR_CONTRACT_CONFIG_H", "#define FIVEBAR_CONTRACT_CONFIG_H", "",
        "/* the contract's parameters, their units and their checks' order */",
        f"#define CT_N_PARAMETERS {len(names)}",
        _table("int", "CT_PARAMETER_VRS", (vr[n] for n in names)),
        _table("char *const", "CT_PARAMETER_NAMES", names, _c_string),
        _table("char *const", "CT_PARAMETER_UNITS", (units[n] for n in names), _c_string),
        f"#define CT_N_POSITIVE {len(positive)}",
        _table("int", "CT_POSITIVE_ORDER", positive),
        f"#define CT_N_NONNEGATIVE {len(nonnegative)}",
        _table("int", "CT_NONNEGATIVE_ORDER", nonnegative),
        "/* the file's parameters = CT_FILE_BASE + terms {file index, contract index} */",
        _table("double", "CT_FILE_BASE", base, repr),
        *_pairs("FILE", file_terms),
        "/* the starts (in the contract's order of checks) and qpos, qvel from them */",
        f"#define CT_N_STARTS {len(starts)}",
        _table("int", "CT_START_VRS", (vr[n] for n in starts)),
        _table("char *const", "CT_START_NAMES", starts, _c_string),
        *_pairs("QPOS", {j: {start_at[s]: c for s, c in row.items()} for j, row in qpos.items()}),
        *_pairs("QVEL", {j: {start_at[s]: c for s, c in row.items()} for j, row in qvel.items()}),
        "/* the inputs in actuator order */",
        _table("int", "CT_INPUT_VRS", (vr[n] for n in INPUTS)),
        _table("char *const", "CT_INPUT_NAMES", INPUTS, _c_string),
        "/* the outputs: row i = sum of coef * slot (rb_outputs) over its terms {row, slot} */",
        f"#define CT_N_OUTPUT_SLOTS {len(outputs)}",
        _table("int", "CT_OUTPUT_VRS", (vr[n] for n in outputs)),
        *_pairs("OUTPUT", {i: out_terms[o] for i, o in enumerate(outputs)}),
        "/* the start report's passive angles and rates (rows of the outputs) */",
        _table("int", "CT_REPORT_ANGLE_ROWS", angle_rows),
        _table("char *const", "CT_REPORT_ANGLE_NAMES", (outputs[i] for i in angle_rows),
               _c_string),
        _table("int", "CT_REPORT_RATE_ROWS", rate_rows),
        _table("char *const", "CT_REPORT_RATE_NAMES", (outputs[i] for i in rate_rows),
               _c_string),
        f"#define CT_N_ACTUATED_STARTS {len(actuated_starts)}",
        _table("int", "CT_ACTUATED_STARTS", actuated_starts),
        f"#define CT_N_PASSIVE_STARTS {len(passive_starts)}",
        _table("int", "CT_PASSIVE_STARTS", passive_starts),
        f"#define CT_VR_TOLERANCE {vr['tolerance']}",
        f"#define CT_VR_THRESHOLD {vr['singularity_threshold']}",
        f"#define CT_THRESHOLD_MIN {THRESHOLD_MIN!r}",
        f"#define CT_NEAR_SINGULARITY {NEAR_SINGULARITY!r}",
        f"#define CT_MAX_PHYSICAL_INPUT {MAX_PHYSICAL_INPUT!r}",
        f"#define CT_MAX_PHYSICAL_ACCELERATION {MAX_PHYSICAL_ACCELERATION!r}",
        "/* the contract's words */",
        f"#define CT_INPUT_ITEM {_c_string(INPUT_ITEM)}",
        *(f"#define CT_MSG_{k} {_c_string(v)}" for k, v in msg.items() if k != "PARALLEL"),
        "", "#endif", ""]
    return "\n".join(lines)

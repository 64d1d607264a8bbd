"""C code of what the generic computed-torque controller evaluates, traced with CasADi SX.

The controller (fmu_src/robot/control.py, mirrored in fmu_src/native/c/robot_controller.c)
needs, besides numeric Newton and small linear solves:

* `rc_kin(q, p) -> (Phi [m], E [n_t], A [n x n])`: the closure, the task equations E(q)
  (end-effector position, plus its body's angle for >= 3 DOF) and A = [Phi_q; J_E], the
  Jacobian of both (square: m + n_t = n). Newton on [Phi; E - E_ref] solves the inverse
  kinematics, A's passive columns of Phi_q are Phi_p (the reconstruction's Newton matrix).
* `rc_bias(q, q', p) -> b [n]`: [gamma; a_E(q'' = 0)], the velocity-product part of the
  second derivative of [Phi; E], so that A q'' = [0; E_ref''] - b (the angle row is linear in
  q: its bias is 0).
* `rc_reduced(q, q_a', p) -> (M~ [n_a x n_a], V~, G~, F~ q_a' [n_a])`: eq. 7 at a q on the
  closure, as fmu_src/robot/codegen.py's reduced terms.
* `rc_scale(p) -> length_scale`: the unit of the Newton tolerances (model.length_scale).

Every model parameter (`fmu_src.robot.model.parameters`, in its order) is a runtime input `p`:
the controller's own copy of the model can differ from the plant's (robust studies) without a
rebuild. The tracing is the plant's (fmu_src/robot/codegen.py: the symbolic copy of the model,
G by superposition in g, its reduced terms inlined); the outputs are made dense, so that the C
side indexes full column-major matrices. casadi is imported lazily.
"""

from __future__ import annotations

import math

from . import codegen
from .control import task_rows
from .kinematics import (
    closure_bias_from_frames,
    closure_from_frames,
    closure_jacobian_from_frames,
    end_effector_jacobian_from_frames,
    frames,
    motion,
    point_bias_acceleration,
    point_position,
)
from .model import RobotModel

FUNCTIONS = ("rc_kin", "rc_bias", "rc_reduced", "rc_scale")


def task_count(model: RobotModel) -> int:
    """n_t: the end effector's x, y, plus its body's angle for 3 DOF (control.task_rows:
    other DOF are refused)."""
    return task_rows(model)


def _dense_function(ca, name, inputs, outputs, in_names, out_names):
    """A casadi.Function whose outputs are dense (the C caller indexes full column-major
    matrices; a structural zero would otherwise be left out of the output buffer)."""
    return ca.Function(name, inputs, [ca.densify(o) for o in outputs], in_names, out_names,
                       codegen._FUNCTION_OPTIONS)


def control_functions(model: RobotModel) -> list:
    """The four casadi.Functions (see the module docstring), in FUNCTIONS' order."""
    import casadi as ca

    n, na, m = model.nq, len(model.actuated), model.nc
    # the plant's tracing: the same symbolic copy of the model (p in parameters' order)
    qs, ps, sym, q = codegen._symbols(ca, model)
    qds, qdas = ca.SX.sym("qd", n), ca.SX.sym("qd_a", na)
    fr = frames(sym, q, ca.sin, ca.cos)
    site = sym.sites[sym.end_effector]
    ex, ey = point_position(fr, site.body, site.pos)
    e = [ex, ey]
    task_rows = end_effector_jacobian_from_frames(sym, fr)[:task_count(model)]
    if task_count(model) == 3:
        e.append(fr[0][site.body][2] if site.body >= 0 else 0.0)
    a_mat = codegen._matrix(ca, closure_jacobian_from_frames(sym, fr) + task_rows)
    phi = ca.vertcat(*closure_from_frames(sym, fr)) if m else ca.SX.zeros(1, 1)
    kin = _dense_function(ca, "rc_kin", [qs, ps], [phi, ca.vertcat(*e), a_mat],
                          ["q", "p"], ["phi", "e", "a"])

    mo = motion(sym, fr, [qds[i] for i in range(n)])
    bias = closure_bias_from_frames(sym, fr, mo) if m else []
    bias += list(point_bias_acceleration(fr, mo, site.body, ex, ey))
    if task_count(model) == 3:
        bias.append(0.0)  # the angle is linear in q
    bias_fn = _dense_function(ca, "rc_bias", [qs, qds, ps], [ca.vertcat(*bias)],
                              ["q", "qd", "p"], ["b"])

    # eq. 7: the plant's reduced terms, inlined (M~, V~, G~, F~ q_a')
    terms = codegen.reduced_terms_function(model)(qs, qdas, ps)[:4]
    reduced = _dense_function(ca, "rc_reduced", [qs, qdas, ps], terms,
                              ["q", "qd_a", "p"], ["M", "V", "G", "Fqd"])

    # model.length_scale of the controller's model (joint anchors are no parameters)
    scale = sum(math.hypot(*j.pos) for j in model.joints)
    for point in [b.pos for b in sym.bodies] + [st.pos for st in sym.sites]:
        scale = scale + ca.sqrt(point[0] ** 2 + point[1] ** 2)
    scale_fn = _dense_function(ca, "rc_scale", [ps], [ca.if_else(scale > 0.0, scale, 1.0)],
                               ["p"], ["scale"])
    return [kin, bias_fn, reduced, scale_fn]

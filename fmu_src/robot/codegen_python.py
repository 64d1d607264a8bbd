"""Python source of a robot's model, from the same CasADi SX functions the C comes from.

The pythonfmu robot FMUs cannot carry casadi (their host has only the FMU's resources and
numpy), and the scalar core (kinematics, dynamics, reduction) evaluated in plain Python walks
the tree, builds lists and calls small helpers at every evaluation: about 100 us for the
five-bar's reduced terms. The traced functions of codegen.py (closure, reduced terms, the
outputs' terms) and codegen_control.py (the controller's kinematics, bias, reduced terms,
length scale) are a few hundred scalar operations each. This module walks each SX
Function's algorithm (`n_instructions`, `instruction_id/input/output/constant`) and writes
it as one straight-line Python function: a local per work entry, constants inlined, the
inputs read once, the dense outputs returned as tuples (column-major). Evaluating it costs
what its operations cost (5-10 us for the five-bar's reduced terms).

Each function comes twice, as in the C: with the parameters a run-time input `p`, and
specialised to the file's values (`codegen.specialised`, suffix `_built`; it ignores `p`),
which fmu_src/robot/kernel.py runs while every parameter is bit for bit the built value.
The functions are the ones without the C's angle table (sines and cosines inline): the table
saves libm calls in C, in Python a call to math.sin is a small part of an evaluation.

The generated module (`python_module_source`) holds the functions, the parameter names and
built values and a structure signature of the model, so that kernel.py can refuse a module
that does not belong to the model it is given. casadi is needed to generate it, never to run
it. Build time only: the FMU build bundles the generated source, not this file.
"""

from __future__ import annotations

import math

from . import codegen, codegen_control
from .model import RobotModel, parameters

# work entries named w<k>; the inputs read once into them; constants inlined
_BINARY = {"OP_ADD": "({a}+{b})", "OP_SUB": "({a}-{b})", "OP_MUL": "({a}*{b})",
           "OP_DIV": "({a}/{b})", "OP_POW": "pow({a},{b})", "OP_CONSTPOW": "pow({a},{b})",
           "OP_ATAN2": "atan2({a},{b})", "OP_HYPOT": "hypot({a},{b})",
           "OP_COPYSIGN": "copysign({a},{b})", "OP_FMIN": "min({a},{b})",
           "OP_FMAX": "max({a},{b})",
           "OP_LT": "(1.0 if {a}<{b} else 0.0)", "OP_LE": "(1.0 if {a}<={b} else 0.0)",
           "OP_EQ": "(1.0 if {a}=={b} else 0.0)", "OP_NE": "(1.0 if {a}!={b} else 0.0)",
           "OP_AND": "(1.0 if ({a} and {b}) else 0.0)",
           "OP_OR": "(1.0 if ({a} or {b}) else 0.0)",
           # CasADi's C: (a ? b : 0); a NaN condition is true there and here
           "OP_IF_ELSE_ZERO": "({b} if {a} else 0.0)"}
_UNARY = {"OP_ASSIGN": "{a}", "OP_NEG": "(-{a})", "OP_SQ": "({a}*{a})",
          "OP_TWICE": "(2.0*{a})", "OP_INV": "(1.0/{a})", "OP_SQRT": "sqrt({a})",
          "OP_SIN": "sin({a})", "OP_COS": "cos({a})", "OP_TAN": "tan({a})",
          "OP_EXP": "exp({a})", "OP_LOG": "log({a})", "OP_FABS": "abs({a})",
          "OP_ASIN": "asin({a})", "OP_ACOS": "acos({a})", "OP_ATAN": "atan({a})",
          "OP_TANH": "tanh({a})", "OP_FLOOR": "float(floor({a}))",
          "OP_CEIL": "float(ceil({a}))", "OP_NOT": "(0.0 if {a} else 1.0)"}
# what the generated module imports from math (every name the templates use)
_MATH_NAMES = ("acos", "asin", "atan", "atan2", "ceil", "copysign", "cos", "exp", "floor",
               "hypot", "log", "sin", "sqrt", "tan", "tanh")


def _literal(value: float) -> str:
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf" if value > 0 else "(-inf)"
    return repr(float(value))


# a work entry read once is written into its reader's expression instead of a local of its
# own (27 % less time per evaluation: the STORE/LOAD pair is most of an operation's cost in
# CPython), up to this nesting depth (the parser's limit on nested parentheses is far above)
MAX_INLINE_DEPTH = 12


def function_source(fn, name: str | None = None) -> str:
    """`def <name>(<inputs>): ...` for a casadi SX Function: its algorithm as straight-line
    Python over floats (inputs: sequences of the dense input entries, column-major; returns
    one tuple per output, dense, column-major). The same operations in the same order as the
    C CasADi generates from the same Function (with common subexpressions merged once): an
    entry read once is inlined into its reader's expression, which Python evaluates in the
    same order, so the results are the same bits."""
    import casadi as ca

    names = {getattr(ca, k): k for k in dir(ca) if k.startswith("OP_")}
    # one work entry per instruction (no reuse), so that an output names its entry at the end
    fn = ca.Function(fn.name(), fn.sx_in(), fn.call(fn.sx_in()), fn.name_in(), fn.name_out(),
                     {"cse": True, "live_variables": False})
    args = list(fn.name_in())
    program = []
    reads: dict[int, int] = {}
    for k in range(fn.n_instructions()):
        op = names.get(fn.instruction_id(k), str(fn.instruction_id(k)))
        ins, outs = fn.instruction_input(k), fn.instruction_output(k)
        program.append((k, op, ins, outs))
        operands = ins[:2] if op in _BINARY else ins[:1] if op in _UNARY else []
        for w in operands:  # a template naming its operand twice reads it twice
            template = _BINARY.get(op) or _UNARY.get(op, "")
            reads[w] = reads.get(w, 0) + (2 if template.count("{a}") > 1 else 1)
        if op == "OP_OUTPUT":
            reads[ins[0]] = reads.get(ins[0], 0) + 2  # an output keeps its local
    consts: dict[int, str] = {}
    inlined: dict[int, tuple[str, int]] = {}  # entry -> (expression, nesting depth)
    lines: list[str] = []
    outputs = [[None] * fn.nnz_out(i) for i in range(fn.n_out())]

    def ref(w: int) -> tuple[str, int]:
        if w in consts:
            return consts[w], 0
        if w in inlined:
            return inlined.pop(w)
        return f"w{w}", 0

    for k, op, ins, outs in program:
        if op == "OP_INPUT":
            lines.append(f"w{outs[0]} = {args[ins[0]]}[{ins[1]}]")
        elif op == "OP_OUTPUT":
            outputs[outs[0]][outs[1]] = ref(ins[0])[0]
        elif op == "OP_CONST":
            consts[outs[0]] = _literal(fn.instruction_constant(k))
        elif op in _BINARY or op in _UNARY:
            if op in _BINARY:
                (a, da), (b, db) = ref(ins[0]), ref(ins[1])
                expr, depth = _BINARY[op].format(a=a, b=b), 1 + max(da, db)
            else:
                a, da = ref(ins[0])
                expr, depth = _UNARY[op].format(a=a), 1 + da
            w = outs[0]
            if reads.get(w, 0) == 1 and depth < MAX_INLINE_DEPTH:
                inlined[w] = (expr, depth)
            else:
                lines.append(f"w{w} = {expr}")
        else:
            raise ValueError(f"{fn.name()}: CasADi operation {op} has no Python form in "
                             "codegen_python (add it to _BINARY or _UNARY)")
    if inlined:  # every entry read once was read: a left-over is a bug here
        raise AssertionError(f"{fn.name()}: entries {sorted(inlined)} never read")
    for out in outputs:
        for j, v in enumerate(out):
            if v is None:  # an entry the algorithm never writes is a zero
                out[j] = "0.0"
    body = [f"    {line}" for line in lines]
    returned = ", ".join("(" + "".join(f"{v}, " for v in out) + ")" for out in outputs)
    body.append(f"    return {returned}," if outputs else "    return ()")
    head = f"def {name or fn.name()}({', '.join(args)}):"
    doc = (f'    """{fn.name()}({", ".join(args)}) -> ({", ".join(fn.name_out())}), '
           f'generated: {fn.n_instructions()} instructions."""')
    return "\n".join([head, doc, *body]) + "\n"


def structure(model: RobotModel) -> dict:
    """What a generated module must agree with to be run on `model`: sizes, partition and the
    parameter names in order (the values may differ: the run-time-p functions take them)."""
    return {"name": model.name, "nq": model.nq, "nc": model.nc,
            "actuated": list(model.actuated), "passive": list(model.passive),
            "joints": list(model.joint_names), "parameters": list(parameters(model))}


def _column_norms_product(ca, a):
    out = 1.0
    for j in range(a.size2()):
        out = out * ca.sqrt(ca.sumsqr(a[:, j]))
    return out


def _closure_terms(ca, model: RobotModel, qs, ps):
    """(Phi, Phi_p) at q: codegen.closure_function's, to be inlined."""
    return codegen.closure_function(model)(qs, ps)


def stage_function(model: RobotModel, name: str = "stage"):
    """casadi.Function (q [n], qd_a [n_a], u [n_a], p) -> (Phi [m], Phi_p [m x m],
    q_a'' [n_a], q' [n], det Phi_p, prod_j |Phi_p column j|): one Kutta-Merson stage.

    Phi and Phi_p come first: the caller evaluates the stage at Newton's guess and keeps the
    rest when Phi is within Newton's tolerance there (where Newton would stop without an
    iteration: most stages at 1 ms), else runs Newton from these and evaluates again. The
    right-hand side is q_a'' = M~^-1 (gear u - V~ - G~ - F~ q_a') with
    codegen.reduced_terms_function's terms (the C's eq. 7, inlined) and CasADi's solve; det
    Phi_p labels the assembly mode and with the column norms bounds the parallel measure
    (PlanarDAE._check_parallel)."""
    import casadi as ca

    qs, ps, _, _ = codegen._symbols(ca, model)
    na = len(model.actuated)
    qda, us = ca.SX.sym("qd_a", na), ca.SX.sym("u", na)
    phi, _ = _closure_terms(ca, model, qs, ps)
    mt, vt, gt, ft, qd, phi_p = codegen.reduced_terms_function(model)(qs, qda, ps)
    gear = ca.vertcat(*[a.gear for a in model.actuators])
    acc = ca.solve(mt, gear * us - vt - gt - ft)
    return codegen._function(
        ca, name, [qs, qda, us, ps],
        [phi, phi_p, acc, qd, ca.det(phi_p), _column_norms_product(ca, phi_p)],
        ["q", "qd_a", "u", "p"], ["Phi", "Phi_p", "qdd_a", "qd", "det", "norms"])


def point_function(model: RobotModel, name: str = "point"):
    """casadi.Function (q [n], qd_a [n_a], u [n_a], p) -> the plant's outputs at a
    communication point but the two singular values: (Phi [m], Phi_p [m x m], q' [n],
    (x_E, y_E, phi_E), Phi_q q' [m], lambda [m], (T, U), det Phi_p, prod of Phi_p's column
    norms, [Phi_q; J_E position rows; angle row for 3 DOF] [n_s x n]); Phi and Phi_p
    first as in stage_function (Newton's test at the guess).

    The terms are codegen.py's reduced and outputs' terms (inlined; common subexpressions
    merged); lambda from the reduced solution as simulation.plant_outputs: q_a'' from eq. 7,
    q_p'' = -Phi_p^-1 (Phi_a q_a'' + gamma), lambda = Phi_p^-T (M q'' + V + G + F q')_p."""
    import casadi as ca

    qs, ps, _, _ = codegen._symbols(ca, model)
    act, pas = list(model.actuated), list(model.passive)
    n, na = model.nq, len(act)
    qda, us = ca.SX.sym("qd_a", na), ca.SX.sym("u", na)
    mt, vt, gt, ft, qd, phi_p = codegen.reduced_terms_function(model)(qs, qda, ps)
    mass, h, jac, gamma, phi, pose, je, energy = codegen.outputs_function(model)(qs, qd, ps)
    gear = ca.vertcat(*[a.gear for a in model.actuators])
    acc = ca.solve(mt, gear * us - vt - gt - ft)
    qdd = ca.SX.zeros(n, 1)
    qdd[act] = acc
    qdd[pas] = -ca.solve(phi_p, jac[:, act] @ acc + gamma)
    lam = ca.solve(phi_p.T, (mass @ qdd + h)[pas])
    kinetic = 0.5 * ca.dot(qd, mass @ qd)
    rows = [jac, je[0:2, :]]
    if model.dof >= 3:  # its scaling by L is the caller's (L depends on the parameters)
        rows.append(je[2, :])
    return codegen._function(
        ca, name, [qs, qda, us, ps],
        [phi, phi_p, qd, pose, jac @ qd, lam, ca.vertcat(kinetic, energy), ca.det(phi_p),
         _column_norms_product(ca, phi_p), ca.vertcat(*rows)],
        ["q", "qd_a", "u", "p"],
        ["Phi", "Phi_p", "qd", "pose", "Phi_qd", "lambda", "energy", "det", "norms",
         "serial"])


def _task_matrix(ca, model: RobotModel, a, scale):
    """A = [Phi_q; J_T] with the angle row (3 DOF) scaled by L (control._task_matrix)."""
    if model.dof == 3:
        a = ca.vertcat(a[:-1, :], scale * a[-1, :])
    return a


def task_functions(model: RobotModel) -> list[tuple[str, object]]:
    """The controller's reference, traced from codegen_control's rc_kin and rc_bias (the
    native controller's functions), L = the controller model's length scale an input:

    task_step(q, target, scale, p) -> (r [n], A^-1 r [n]): one iteration of the task Newton
        (control.solve_task), r = [Phi; x_E - x; y_E - y; L (phi_E - phi)];
    task_point(q, rate, accel, scale, p) -> ((det A, det Phi_p), q' [n], q'' [n]) at the
        solution: the labels, A q' = [0; x_d'], A q'' = [-gamma; x_d'' - a_E] (rate, accel:
        the task's x_d', x_d'', the angle's entries 0), control.reference_at's step 4.
    CasADi's symbolic solve (as the plant's eq. 7 terms) instead of smalllinalg's
    elimination: the same solutions to round-off."""
    import casadi as ca

    kin, bias = codegen_control.control_functions(model)[:2]
    qs, ps, _, _ = codegen._symbols(ca, model)
    k, m = codegen_control.task_count(model), model.nc
    target, rate, accel = (ca.SX.sym(n, k) for n in ("target", "rate", "accel"))
    scale = ca.SX.sym("scale")
    phi, e, a = kin(qs, ps)
    a = _task_matrix(ca, model, a, scale)
    weights = ca.vertcat(*([1.0, 1.0, scale][:k]))
    r = ca.vertcat(phi, weights * (e - target)) if m else weights * (e - target)
    step = codegen._function(ca, "task_step", [qs, target, scale, ps], [r, ca.solve(a, r)],
                             ["q", "target", "scale", "p"], ["r", "delta"])
    zeros = ca.SX.zeros(m, 1)
    qd = ca.solve(a, ca.vertcat(zeros, rate))
    b = bias(qs, qd, ps)
    qdd = ca.solve(a, ca.vertcat(-b[:m], accel - b[m:]))
    phi_p = a[:m, list(model.passive)]
    labels = ca.vertcat(ca.det(a), ca.det(phi_p) if m else 1.0)
    point = codegen._function(ca, "task_point", [qs, rate, accel, scale, ps],
                              [labels, qd, qdd], ["q", "rate", "accel", "scale", "p"],
                              ["labels", "qd", "qdd"])
    return [("task_step", step), ("task_point", point)]


def law_function(model: RobotModel, name: str = "law"):
    """casadi.Function (q [n], qd_a [n_a], p) -> (Phi [m], Phi_p [m x m], M~ [n_a x n_a],
    V~ + G~ + F~ q_a' [n_a], det Phi_p): the reconstruction's Newton data at the guess and
    the law's reduced terms (control.reconstruct and control_law), Phi and Phi_p first as
    in stage_function."""
    import casadi as ca

    qs, ps, _, _ = codegen._symbols(ca, model)
    qda = ca.SX.sym("qd_a", len(model.actuated))
    phi, _ = _closure_terms(ca, model, qs, ps)
    mt, vt, gt, ft, _, phi_p = codegen.reduced_terms_function(model)(qs, qda, ps)
    return codegen._function(ca, name, [qs, qda, ps], [phi, phi_p, mt, vt + gt + ft,
                                                      ca.det(phi_p)],
                             ["q", "qd_a", "p"], ["Phi", "Phi_p", "M", "bias", "det"])


def kernel_functions(model: RobotModel) -> list[tuple[str, object]]:
    """(name, casadi.Function) of everything kernel.py evaluates, run-time-p versions: the
    plant's closure, reduced terms and outputs' terms (codegen.py) and its stage and
    communication point (above, from the same terms), the controller's kinematics, bias,
    reduced terms and length scale (codegen_control.py)."""
    plant = [("closure", codegen.closure_function(model)),
             ("reduced", codegen.reduced_terms_function(model)),
             ("outputs", codegen.outputs_function(model)),
             ("stage", stage_function(model)), ("point", point_function(model))]
    control = list(zip(("kin", "bias", "control_reduced", "scale"),
                       codegen_control.control_functions(model), strict=True))
    return plant + control + task_functions(model) + [("law", law_function(model))]


def python_module_source(model: RobotModel) -> str:
    """The generated module for `model`: every kernel function twice (`<name>(..., p)` and
    `<name>_built(..., p)` with p folded in), STRUCTURE, BUILT (the parameter values the
    `_built` functions were specialised to) and the operation counts."""
    values = list(parameters(model).values())
    parts = [
        f'"""Generated by fmu_src/robot/codegen_python.py for robot {model.name}: do not '
        'edit.\n\nStraight-line Python from the CasADi SX functions of codegen.py and '
        'codegen_control.py\n(the C back-end\'s derivation); see fmu_src/robot/kernel.py."""',
        "# ruff: noqa",
        f"from math import {', '.join(_MATH_NAMES)}, inf, nan",
        "",
        f"STRUCTURE = {structure(model)!r}",
        f"BUILT = ({''.join(_literal(v) + ', ' for v in values)})",
    ]
    counts = {}
    for name, fn in kernel_functions(model):
        built = codegen.specialised(fn, values, f"{name}_built")
        counts[name] = (fn.n_instructions(), built.n_instructions())
        parts += ["", function_source(fn, name), function_source(built, f"{name}_built")]
    parts.insert(6, f"INSTRUCTIONS = {counts!r}  # (run-time p, built) per function")
    return "\n".join(parts) + "\n"


def load_python_module(model: RobotModel, name: str | None = None):
    """The generated module for `model`, compiled in this process (needs casadi): what the
    FMU build bundles, for in-process use and the tests."""
    import types

    source = python_module_source(model)
    module = types.ModuleType(name or f"robot_kernel_{model.name}")
    exec(compile(source, f"<generated kernel of {model.name}>", "exec"), module.__dict__)
    return module

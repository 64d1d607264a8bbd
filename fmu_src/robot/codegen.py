"""C code of a robot's model, traced from the same scalar core with CasADi SX.

`frames`, `motion`, the closure and `dynamics_terms` are run on SX symbols instead of floats
(the core only uses + - * /, sin, cos and lists, and branches on the model's structure only),
the eq. 7 algebra is written with SX matrices (Phi_p^-1 by CasADi's symbolic solve), and
CasADi generates self-contained C (math.h only, `with_mem` off, nothing exported). Newton, the
integrator, the KKT solve and the SVDs stay numeric (fmu_src/native/c/robot_plant.c).

Every model parameter (`fmu_src.robot.model.parameters`, in its order) is an input `p` of the
generated functions, not a constant folded into them, so that a native FMU's parameters stay
tunable before initialisation: the core is run on a symbolic copy of the model whose masses,
inertias, offsets, dampings and gravity are SX entries of `p`. The core's one branch on a
parameter (`dynamics_terms` skips G when the gravity is zero) is avoided by superposition: G is
linear in g, so G(g) = g_x G(e_x) + g_y G(e_y). casadi is imported lazily: nothing else in
the package needs it.

The generated functions (all take p [n_p]; matrices column-major):
    <prefix>closure(q, p) -> (Phi [m], Phi_p [m x m])                     Newton's residual
    <prefix>reduced(q, qd_a, p) -> (M~, V~, G~, F~ q_a', q', Phi_p)        eq. 7
    <prefix>outputs(q, qd, p) -> (M [n x n], V + G + F q' [n], Phi_q [m x n], gamma [m],
                                  Phi [m], (x_E, y_E, phi_E), J_E [3 x n], U)

The plant's copies (`plant_functions`) take the sines and cosines as an input instead:
    <prefix>angles(q, p) -> theta [K]     the K body angles the frames pass turns by
and closure, reduced and outputs_terms each take sc = (cos theta_1, sin theta_1, ...) [2K]
after p. The sines and cosines were about a quarter of the plant's step, and most of them
are of an angle already evaluated: Newton moves the passive coordinates only (the actuated
joints' angles stay), and the reduced terms and the outputs come at Newton's converged q.
robot_plant.c keeps the last theta and its (cos, sin) per angle and recomputes only the
angles that changed (the same expression for theta; a small change turns the cached pair by
the series of sin and cos of the difference, to an ulp or two of libm's values).
Each of the three also comes specialised to the file's parameter values (`specialised`,
suffix `_built`: p folded in as constants), the version robot_plant.c runs while the FMU's
parameters are the built ones; a changed parameter takes the run-time-p version. Both are
traced from the same derivation.
"""

from __future__ import annotations

import ctypes
import re
import subprocess
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from .dynamics import dynamics_terms, potential_energy_from_frames
from .kinematics import (
    closure_bias_from_frames,
    closure_from_frames,
    closure_jacobian_from_frames,
    end_effector_jacobian_from_frames,
    frames,
    motion,
    point_position,
)
from .model import RobotModel, parameters

# casadi Function options: merge the common subexpressions of the traced core (the
# superposed gravity pass and the repeated point Jacobians trace the same terms again)
_FUNCTION_OPTIONS = {"cse": True}
_GENERATOR_OPTIONS = {"with_header": False, "with_mem": False, "with_export": False,
                      "casadi_real": "double", "casadi_int": "long long int"}


def _matrix(ca, rows):
    """SX matrix from a list of rows whose entries are SX or floats."""
    return ca.vertcat(*[ca.horzcat(*row) for row in rows])


def symbolic_model(model: RobotModel, p) -> RobotModel:
    """A copy of the model whose parameters are the entries of `p` (an SX vector in
    `parameters(model)` order); the structure (tree, joints' kinds, anchors, axes) is kept."""
    index = {name: i for i, name in enumerate(parameters(model))}

    def v(name):
        return p[index[name]]

    bodies = tuple(replace(
        b, mass=v(f"{b.name}.mass"), izz=v(f"{b.name}.Izz"),
        com=(v(f"{b.name}.com_x"), v(f"{b.name}.com_y")),
        pos=(v(f"{b.name}.pos_x"), v(f"{b.name}.pos_y"))) for b in model.bodies)
    sites = tuple(replace(s, pos=(v(f"{s.name}.pos_x"), v(f"{s.name}.pos_y")))
                  for s in model.sites)
    joints = tuple(replace(j, damping=v(f"{j.name}.damping")) for j in model.joints)
    return replace(model, bodies=bodies, sites=sites, joints=joints,
                   gravity=(v("gravity_x"), v("gravity_y")))


def _gravity_terms(ca, sym: RobotModel, fr):
    """G = g_x G(e_x) + g_y G(e_y) (the core skips G for a zero gravity: a branch on a value
    that is a symbol here)."""
    gx, gy = sym.gravity
    g1 = ca.vertcat(*dynamics_terms(replace(sym, gravity=(1.0, 0.0)), fr, None)[2])
    g2 = ca.vertcat(*dynamics_terms(replace(sym, gravity=(0.0, 1.0)), fr, None)[2])
    return gx * g1 + gy * g2


def _function(ca, name: str, inputs, outputs, in_names, out_names):
    """casadi.Function with dense outputs: the C caller reads every entry, column-major
    (structural zeros of Phi_p or J_E would otherwise be left out of the buffers)."""
    return ca.Function(name, inputs, [ca.densify(o) for o in outputs], in_names, out_names,
                       _FUNCTION_OPTIONS)


class _AngleTable:
    """sin and cos for `frames` that hand out symbols: each angle theta the frames pass turns
    by gets two entries (cos theta, sin theta) of an input sc, in the order the pass meets
    them (the same for every function traced from the same model). `frames` asks for
    cos(theta) and then sin(theta) of the same theta; a constant angle (a body's fixed
    `angle` alone) stays a constant."""

    def __init__(self, ca) -> None:
        self.ca = ca
        self.angles: list = []
        self.symbols: list = []

    def cos(self, theta):
        ca = self.ca
        if not isinstance(theta, ca.SX) or theta.is_constant():
            return ca.cos(theta)
        k = len(self.angles)
        c, s = ca.SX.sym(f"c{k}"), ca.SX.sym(f"s{k}")
        self.angles.append(theta)
        self.symbols += [c, s]
        return c

    def sin(self, theta):
        ca = self.ca
        if not isinstance(theta, ca.SX) or theta.is_constant():
            return ca.sin(theta)
        if not self.angles or not ca.is_equal(theta, self.angles[-1], 64):
            raise ValueError("frames asked for sin(theta) without cos(theta) of the same angle "
                             "just before it: the angle table cannot pair them")
        return self.symbols[-1]

    def input(self):
        return self.ca.vertcat(*self.symbols) if self.symbols else self.ca.SX(0, 1)


class _Trig:
    """CasADi's own sin and cos (the functions' default: theta traced inline)."""

    def __init__(self, ca) -> None:
        self.sin, self.cos = ca.sin, ca.cos


def _trig(ca, angle_table: bool):
    return _AngleTable(ca) if angle_table else _Trig(ca)


def _with_table(trig, inputs, in_names):
    """The inputs (and names) of a function, with sc appended when traced on a table."""
    if isinstance(trig, _AngleTable):
        return [*inputs, trig.input()], [*in_names, "sc"]
    return inputs, in_names


def _symbols(ca, model: RobotModel):
    n, np_ = model.nq, len(parameters(model))
    qs, ps = ca.SX.sym("q", n), ca.SX.sym("p", np_)
    return qs, ps, symbolic_model(model, ps), [qs[i] for i in range(n)]


def _jacobian(ca, model: RobotModel, fr):
    return _matrix(ca, closure_jacobian_from_frames(model, fr)) if model.nc \
        else ca.SX(0, model.nq)


def closure_function(model: RobotModel, name: str = "closure", angle_table: bool = False):
    """casadi.Function (q [n], p) -> (Phi [m], Phi_p [m x m]): one Newton iteration's data
    (angle_table: the sines and cosines an input sc after p, see the module's notes)."""
    import casadi as ca

    qs, ps, sym, q = _symbols(ca, model)
    trig = _trig(ca, angle_table)
    fr = frames(sym, q, trig.sin, trig.cos)
    phi = ca.vertcat(*closure_from_frames(sym, fr)) if model.nc else ca.SX(0, 1)
    phi_p = _jacobian(ca, sym, fr)[:, list(model.passive)]
    inputs, names = _with_table(trig, [qs, ps], ["q", "p"])
    return _function(ca, name, inputs, [phi, phi_p], names, ["Phi", "Phi_p"])


def angles_function(model: RobotModel, name: str = "angles"):
    """casadi.Function (q [n], p) -> theta [K]: the angles whose (cos, sin) are the input sc
    of the functions traced on an angle table, in its order."""
    import casadi as ca

    qs, ps, sym, q = _symbols(ca, model)
    table = _AngleTable(ca)
    frames(sym, q, table.sin, table.cos)
    theta = ca.vertcat(*table.angles) if table.angles else ca.SX(0, 1)
    return _function(ca, name, [qs, ps], [theta], ["q", "p"], ["theta"])


def angle_count(model: RobotModel) -> int:
    """K: the number of angles of the plant's angle table."""
    return angles_function(model).size1_out(0)


def reduced_terms_function(model: RobotModel, name: str = "reduced_terms",
                           angle_table: bool = False):
    """casadi.Function (q [n], qd_a [n_a], p) -> (M~ [n_a x n_a], V~, G~, F~ q_a' [n_a],
    q' [n], Phi_p [m x m]) (angle_table: sc an input after p)."""
    import casadi as ca

    n, na = model.nq, len(model.actuated)
    act, pas = list(model.actuated), list(model.passive)
    qs, ps, sym, q = _symbols(ca, model)
    qda = ca.SX.sym("qd_a", na)
    trig = _trig(ca, angle_table)
    fr = frames(sym, q, trig.sin, trig.cos)
    jac = _jacobian(ca, sym, fr)
    s = ca.SX.zeros(n, na)
    for i, k in enumerate(act):
        s[k, i] = 1
    phi_p = jac[:, pas]
    if model.nc:
        s[pas, :] = -ca.solve(phi_p, jac[:, act])
    qd_sx = s @ qda
    qd = [qd_sx[i] for i in range(n)]
    mo = motion(sym, fr, qd)
    c = ca.SX.zeros(n, 1)
    if model.nc:
        gamma = ca.vertcat(*closure_bias_from_frames(sym, fr, mo))
        c[pas] = -ca.solve(phi_p, gamma)
    mass, v, _ = dynamics_terms(replace(sym, gravity=(0.0, 0.0)), fr, mo)  # G: below
    mass, v, g = _matrix(ca, mass), ca.vertcat(*v), _gravity_terms(ca, sym, fr)
    damping = ca.vertcat(*[j.damping for j in sym.joints])
    mt = s.T @ mass @ s
    vt = s.T @ (mass @ c + v)
    gt = s.T @ g
    ft = s.T @ (damping * qd_sx)
    inputs, names = _with_table(trig, [qs, qda, ps], ["q", "qd_a", "p"])
    return _function(ca, name, inputs, [mt, vt, gt, ft, qd_sx, phi_p], names,
                     ["M", "V", "G", "Fqd", "qd", "Phi_p"])


def outputs_function(model: RobotModel, name: str = "outputs", angle_table: bool = False):
    """casadi.Function (q [n], qd [n], p) -> (M [n x n], V + G + F q' [n], Phi_q [m x n],
    gamma [m], Phi [m], (x_E, y_E, phi_E), J_E [3 x n], U): the KKT solve's pieces (the
    constraint forces), the residuals, the end effector and what the measures need
    (angle_table: sc an input after p)."""
    import casadi as ca

    n = model.nq
    qs, ps, sym, q = _symbols(ca, model)
    qds = ca.SX.sym("qd", n)
    qd = [qds[i] for i in range(n)]
    trig = _trig(ca, angle_table)
    fr = frames(sym, q, trig.sin, trig.cos)
    mo = motion(sym, fr, qd)
    mass, v, _ = dynamics_terms(replace(sym, gravity=(0.0, 0.0)), fr, mo)  # G: below
    damping = ca.vertcat(*[j.damping for j in sym.joints])
    h = ca.vertcat(*v) + _gravity_terms(ca, sym, fr) + damping * qds
    jac = _jacobian(ca, sym, fr)
    if model.nc:
        gamma = ca.vertcat(*closure_bias_from_frames(sym, fr, mo))
        phi = ca.vertcat(*closure_from_frames(sym, fr))
    else:
        gamma = phi = ca.SX(0, 1)
    site = sym.sites[sym.end_effector]
    x, y = point_position(fr, site.body, site.pos)
    pose = ca.vertcat(x, y, fr[0][site.body][2] if site.body >= 0 else 0.0)
    task = _matrix(ca, end_effector_jacobian_from_frames(sym, fr))
    energy = potential_energy_from_frames(sym, fr)
    inputs, names = _with_table(trig, [qs, qds, ps], ["q", "qd", "p"])
    return _function(ca, name, inputs,
                     [_matrix(ca, mass), h, jac, gamma, phi, pose, task, energy],
                     names, ["M", "h", "Phi_q", "gamma", "Phi", "pose", "J_E", "U"])


def torque_terms_function(model: RobotModel, name: str = "torque_terms",
                          angle_table: bool = False):
    """casadi.Function (q [n], qd_a [n_a], p) -> (M~ [n_a x n_a], h = V~ + G~ + F~ q_a'
    [n_a]): the two terms of the computed-torque law (eq. 8, tau = M~ a + h), from
    reduced_terms_function's eq. 7 (angle_table: sc an input after p)."""
    import casadi as ca

    fn = reduced_terms_function(model, f"{name}_reduced", angle_table)
    inputs = fn.sx_in()
    mt, vt, gt, ft, _, _ = fn.call(inputs)
    return _function(ca, name, inputs, [mt, vt + gt + ft], fn.name_in(), ["M", "h"])


def substituted_inputs(fn, name: str, inputs, in_names, arguments):
    """fn called on `arguments`, SX expressions of the new symbols `inputs` (named
    `in_names`): e.g. a robot's terms in another coordinate set or parameter table. The same
    outputs and output names; one function, its common subexpressions merged."""
    import casadi as ca

    outputs = fn.call(list(arguments))
    return _function(ca, name, list(inputs), outputs, list(in_names), fn.name_out())


# the plant's functions on the angle table: (suffix, builder); robot_plant.c calls them
PLANT_FUNCTIONS = (("closure", closure_function), ("reduced", reduced_terms_function),
                   ("outputs_terms", outputs_function))


# CasADi reads an input as `arg[i]? arg[i][k] : 0` (a null input: zeros); the branch per read
# keeps the compiler from pairing sin(x) and cos(x) of the same angle into one sincos call
_OPTIONAL_READ = re.compile(r"arg\[(\d+)\]\? arg\[\1\]\[(\d+)\] : 0")


def generate_functions(functions, directory: Path, name: str,
                       inputs_given: bool = False) -> Path:
    """Write <name>.c holding the given casadi Functions (self-contained: math.h only, no
    memory objects, no exported symbols) into directory. `inputs_given`: every caller passes
    every input (no null pointers), so the inputs are read without CasADi's null test (which
    lets the compiler compute each angle's sine and cosine in one call)."""
    import casadi as ca

    gen = ca.CodeGenerator(f"{name}.c", _GENERATOR_OPTIONS)
    for fn in functions:
        gen.add(fn)
    gen.generate(f"{directory}/")  # the prefix: written into directory, not the cwd
    path = Path(directory) / f"{name}.c"
    text = path.read_text()
    if inputs_given:
        text = _OPTIONAL_READ.sub(r"arg[\1][\2]", text)
    # CasADi's entry points keep their unused work and memory arguments: quiet -Wextra there
    path.write_text("/* Generated by fmu_src/robot/codegen.py (CasADi): do not edit. */\n"
                    "#pragma GCC diagnostic ignored \"-Wunused-parameter\"\n" + text)
    return path


def specialised(fn, values, name: str):
    """fn with its input p replaced by the numbers `values` (the same signature: p is read no
    more). CasADi folds every operation on constants alone when the function is built, with
    the same IEEE operations the run-time version does on them, and drops the terms of the
    parameters that are zero (most offsets' y, the centres of mass): about a third fewer
    operations in the five-bar's and the 3-RRR's terms."""
    import casadi as ca

    inputs = fn.sx_in()
    k = fn.index_in("p")
    outputs = fn.call(inputs)
    folded = ca.substitute(outputs, [inputs[k]], [ca.DM([float(v) for v in values])])
    return ca.Function(name, inputs, [ca.densify(o) for o in folded], fn.name_in(),
                       fn.name_out(), _FUNCTION_OPTIONS)


def plant_functions(model: RobotModel, prefix: str = "rb_") -> list:
    """The plant's casadi Functions: <prefix>angles, then <prefix>closure, <prefix>reduced,
    <prefix>outputs_terms on the angle table (sc their last input), then the same three
    specialised to the model's own parameter values (suffix `_built`), which robot_plant.c
    calls while every parameter has its built value (the run-time-p ones otherwise)."""
    angles = angles_function(model, f"{prefix}angles")
    functions = [build(model, f"{prefix}{suffix}", angle_table=True)
                 for suffix, build in PLANT_FUNCTIONS]
    k = angles.size1_out(0)
    assert all(fn.size1_in(fn.n_in() - 1) == 2 * k for fn in functions), "angle tables differ"
    values = list(parameters(model).values())
    built = [specialised(fn, values, f"{fn.name()}_built") for fn in functions]
    return [angles, *functions, *built]


def work_sizes(functions) -> dict[str, tuple[int, int, int, int]]:
    """name -> (sz_arg, sz_res, sz_iw, sz_w) of each Function (the C caller's buffers)."""
    return {fn.name(): (fn.sz_arg(), fn.sz_res(), fn.sz_iw(), fn.sz_w()) for fn in functions}


def generate_c(model: RobotModel, directory: Path, name: str = "reduced_terms") -> Path:
    """Write <name>.c with the reduced terms alone (named <name>) into directory."""
    return generate_functions([reduced_terms_function(model, name)], directory, name)


_HARNESS = r"""
#include <stdio.h>
#include <time.h>
int %(name)s(const double** arg, double** res, long long int* iw, double* w, int mem);
int main(void) {
  double q[%(n)d] = {%(q)s}, qd[%(na)d] = {%(qd)s}, p[%(np)d] = {%(p)s};
  double m[%(nm)d], v[%(na)d], g[%(na)d], f[%(na)d], r[%(n)d], pp[%(npp)d], w[%(nw)d];
  long long int iw[%(niw)d];
  const double* arg[%(narg)d] = {q, qd, p};
  double* res[%(nres)d] = {m, v, g, f, r, pp};
  struct timespec a, b;
  long k, reps = 200000;
  double sink = 0.0;
  clock_gettime(CLOCK_MONOTONIC, &a);
  for (k = 0; k < reps; ++k) { q[0] += 1e-12; %(name)s(arg, res, iw, w, 0); sink += m[0]; }
  clock_gettime(CLOCK_MONOTONIC, &b);
  printf("%%.6g %%.17g\n", ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / reps, sink);
  return 0;
}
"""


def compile_reduced_terms(model: RobotModel, q=None, qd_a=None):
    """(call, info): `call(q, qd_a, p=None) -> (M~ flat, V~, G~, F~ q_a', q')` through ctypes
    on the generated, compiled C (p: the parameter values in `parameters(model)` order, the
    model's own when None); info holds generation and build times [s], the C size [kB] and
    the native per-call time [us] measured by a C loop (no Python in it)."""
    n, na = model.nq, len(model.actuated)
    p0 = list(parameters(model).values())
    work = Path(tempfile.mkdtemp(prefix="robot_codegen_"))
    t0 = time.perf_counter()
    fn = reduced_terms_function(model)
    src = generate_functions([fn], work, "reduced_terms")
    t1 = time.perf_counter()
    lib = work / "libreduced.so"
    subprocess.run(["cc", "-O2", "-shared", "-fPIC", str(src), "-o", str(lib), "-lm"],
                   check=True)
    t2 = time.perf_counter()
    sz_arg, sz_res, sz_iw, sz_w = fn.sz_arg(), fn.sz_res(), fn.sz_iw(), fn.sz_w()
    q = list(model.qpos0) if q is None else list(q)
    qd_a = [0.1] * na if qd_a is None else list(qd_a)
    harness = work / "harness.c"
    harness.write_text(_HARNESS % dict(
        name="reduced_terms", n=n, na=na, np=len(p0), nm=na * na, npp=max(model.nc ** 2, 1),
        nw=max(sz_w, 1), niw=max(sz_iw, 1), narg=max(sz_arg, 3), nres=max(sz_res, 6),
        q=", ".join(repr(float(v)) for v in q), qd=", ".join(repr(float(v)) for v in qd_a),
        p=", ".join(repr(float(v)) for v in p0)))
    exe = work / "harness"
    subprocess.run(["cc", "-O2", str(harness), str(src), "-o", str(exe), "-lm"], check=True)
    native = float(subprocess.run([str(exe)], check=True, capture_output=True,
                                  text=True).stdout.split()[0]) / 1e3
    so = ctypes.CDLL(str(lib))
    cfun = so.reduced_terms
    dbl_p = ctypes.POINTER(ctypes.c_double)
    cfun.argtypes = [ctypes.POINTER(dbl_p), ctypes.POINTER(dbl_p),
                     ctypes.POINTER(ctypes.c_longlong), dbl_p, ctypes.c_int]
    q_buf, qd_buf = (ctypes.c_double * n)(), (ctypes.c_double * na)()
    p_buf = (ctypes.c_double * len(p0))(*p0)
    outs = [(ctypes.c_double * k)() for k in (na * na, na, na, na, n, max(model.nc ** 2, 1))]
    args = (dbl_p * max(sz_arg, 3))(*[ctypes.cast(b, dbl_p) for b in (q_buf, qd_buf, p_buf)])
    res = (dbl_p * max(sz_res, 6))(*[ctypes.cast(o, dbl_p) for o in outs])
    iw = (ctypes.c_longlong * max(sz_iw, 1))()
    w = (ctypes.c_double * max(sz_w, 1))()

    def call(q_values, qd_values, p=None):
        q_buf[:] = list(q_values)
        qd_buf[:] = list(qd_values)
        p_buf[:] = p0 if p is None else [float(v) for v in p]
        cfun(args, res, iw, w, 0)
        return tuple(list(o) for o in outs[:5])

    info = {"generate [s]": t1 - t0, "compile [s]": t2 - t1,
            "C source [kB]": src.stat().st_size / 1e3, "native per call [us]": native}
    return call, info

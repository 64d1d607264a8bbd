"""C code of a robot's reduced terms, traced from the same scalar core with CasADi SX.

A first step towards the native back-end of issue 17 (measured in
benchmarks/bench_robot_model.py --casadi): `frames`, `motion`, the closure Jacobian and
`dynamics_terms` are run on SX symbols instead of floats (the core only uses + - * /, sin, cos
and lists, and branches on the model only), the eq. 7 algebra is written with SX matrices
(Phi_p^-1 by CasADi's symbolic solve), and CasADi generates self-contained C (math.h only,
`with_mem` off). Newton and the integrator stay numeric. casadi is imported lazily: nothing
else in the package needs it.
"""

from __future__ import annotations

import ctypes
import subprocess
import tempfile
import time
from pathlib import Path

from .dynamics import dynamics_terms
from .kinematics import closure_bias_from_frames, closure_jacobian_from_frames, frames, motion
from .model import RobotModel


def _matrix(ca, rows):
    """SX matrix from a list of rows whose entries are SX or floats."""
    return ca.vertcat(*[ca.horzcat(*row) for row in rows])


def reduced_terms_function(model: RobotModel, name: str = "reduced_terms"):
    """casadi.Function (q [n], qd_a [n_a]) -> (M~ [n_a x n_a], V~, G~, F~ q_a' [n_a], q' [n])."""
    import casadi as ca

    n, na = model.nq, len(model.actuated)
    act, pas = list(model.actuated), list(model.passive)
    qs, qda = ca.SX.sym("q", n), ca.SX.sym("qd_a", na)
    q = [qs[i] for i in range(n)]
    fr = frames(model, q, ca.sin, ca.cos)
    jac = _matrix(ca, closure_jacobian_from_frames(model, fr)) if model.nc else ca.SX(0, n)
    s = ca.SX.zeros(n, na)
    for i, k in enumerate(act):
        s[k, i] = 1
    phi_p = jac[:, pas]
    if model.nc:
        s[pas, :] = -ca.solve(phi_p, jac[:, act])
    qd_sx = s @ qda
    qd = [qd_sx[i] for i in range(n)]
    mo = motion(model, fr, qd)
    c = ca.SX.zeros(n, 1)
    if model.nc:
        gamma = ca.vertcat(*closure_bias_from_frames(model, fr, mo))
        c[pas] = -ca.solve(phi_p, gamma)
    mass, v, g = dynamics_terms(model, fr, mo)
    mass = _matrix(ca, mass)
    v, g = ca.vertcat(*v), ca.vertcat(*g)
    damping = ca.DM([j.damping for j in model.joints])
    mt = s.T @ mass @ s
    vt = s.T @ (mass @ c + v)
    gt = s.T @ g
    ft = s.T @ (damping * qd_sx)
    return ca.Function(name, [qs, qda], [mt, vt, gt, ft, qd_sx],
                       ["q", "qd_a"], ["M", "V", "G", "Fqd", "qd"])


def generate_c(model: RobotModel, directory: Path, name: str = "reduced_terms") -> Path:
    """Write <name>.c (self-contained: math.h only, no memory objects) into directory."""
    import casadi as ca

    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False, "with_mem": False,
                                         "casadi_real": "double"})
    gen.add(reduced_terms_function(model, name))
    gen.generate(f"{directory}/")  # the prefix: written into directory, not the cwd
    return directory / f"{name}.c"


_HARNESS = r"""
#include <stdio.h>
#include <time.h>
int %(name)s(const double** arg, double** res, long long int* iw, double* w, int mem);
int main(void) {
  double q[%(n)d] = {%(q)s}, qd[%(na)d] = {%(qd)s};
  double m[%(nm)d], v[%(na)d], g[%(na)d], f[%(na)d], r[%(n)d], w[%(nw)d];
  long long int iw[%(niw)d];
  const double* arg[2] = {q, qd};
  double* res[5] = {m, v, g, f, r};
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
    """(call, info): `call(list q + qd_a) -> (M~ flat, V~, G~, F~ q_a', q')` through ctypes on
    the generated, compiled C; info holds generation and build times [s], the C size [kB] and
    the native per-call time [us] measured by a C loop (no Python in it)."""
    n, na = model.nq, len(model.actuated)
    work = Path(tempfile.mkdtemp(prefix="robot_codegen_"))
    t0 = time.perf_counter()
    fn = reduced_terms_function(model)
    src = generate_c(model, work)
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
        name="reduced_terms", n=n, na=na, nm=na * na, nw=max(sz_w, 1), niw=max(sz_iw, 1),
        q=", ".join(repr(float(v)) for v in q), qd=", ".join(repr(float(v)) for v in qd_a)))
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
    outs = [(ctypes.c_double * k)() for k in (na * na, na, na, na, n)]
    args = (dbl_p * max(sz_arg, 2))(ctypes.cast(q_buf, dbl_p), ctypes.cast(qd_buf, dbl_p))
    res = (dbl_p * max(sz_res, 5))(*[ctypes.cast(o, dbl_p) for o in outs])
    iw = (ctypes.c_longlong * max(sz_iw, 1))()
    w = (ctypes.c_double * max(sz_w, 1))()

    def call(values):
        q_buf[:] = values[:n]
        qd_buf[:] = values[n:]
        cfun(args, res, iw, w, 0)
        return tuple(list(o) for o in outs)

    info = {"generate [s]": t1 - t0, "compile [s]": t2 - t1,
            "C source [kB]": src.stat().st_size / 1e3, "native per call [us]": native}
    return call, info

"""The measurement behind issue 9's choice of a hand-written C mirror over SymPy codegen.

Run: .venv/bin/python benchmarks/sympy_vs_handwritten.py   (needs sympy; not run by run_all)
Derives the reduced dynamics (M~, V~ of paper eqs. 7-8) symbolically from the cut-open
chains (docs/method.md sections 1-3), generates C with common-subexpression elimination, and
times it against the hand-written fb_reduced_terms_trig (the retired plant's, in
benchmarks/c/handwritten_plant/five_bar_dynamics.c) on
the same random states, reporting the difference from the Python model.
"""

from __future__ import annotations

import ctypes
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np
import sympy as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from handwritten_dynamics import chain_inertia_constants, reduced_terms_trig  # noqa: E402

from fmu_src.model.parameters import FiveBarParameters  # noqa: E402
from fmu_src.native.build import ROUNDING_FLAGS, find_compiler  # noqa: E402
from fmu_src.native.description import parameters_header  # noqa: E402

C_DIR = Path(__file__).resolve().parents[1] / "fmu_src" / "native" / "c"
HANDWRITTEN_DIR = Path(__file__).resolve().parent / "c" / "handwritten_plant"
N = 1_000_000


def symbolic_reduced_terms() -> tuple[list, list[sp.Expr]]:
    s11, c11, s21, c21, s12, c12, s22, c22, w11, w21 = sp.symbols(
        "s11 c11 s21 c21 s12 c12 s22 c22 w11 w21")
    l11, l12, l21, l22, a1, b1, d1, a2, b2, d2, f11, f21, f12, f22 = sp.symbols(
        "l11 l12 l21 l22 a1 b1 d1 a2 b2 d2 f11 f21 f12 f22")
    phi_a = sp.Matrix([[-l11 * s11, l21 * s21], [l11 * c11, -l21 * c21]])
    phi_p = sp.Matrix([[-l12 * s12, l22 * s22], [l12 * c12, -l22 * c22]])
    g = -phi_p.inv() * phi_a
    wa = sp.Matrix([w11, w21])
    w12, w22 = g * wa
    gamma = -sp.Matrix([l11 * c11 * w11**2 - l21 * c21 * w21**2 + l12 * c12 * w12**2
                        - l22 * c22 * w22**2,
                        l11 * s11 * w11**2 - l21 * s21 * w21**2 + l12 * s12 * w12**2
                        - l22 * s22 * w22**2])
    c = -phi_p.inv() * gamma
    cos1, sin1 = c11 * c12 + s11 * s12, s11 * c12 - c11 * s12
    cos2, sin2 = c21 * c22 + s21 * s22, s21 * c22 - c21 * s22
    m = sp.Matrix([[a1, 0, b1 * cos1, 0], [0, a2, 0, b2 * cos2],
                   [b1 * cos1, 0, d1, 0], [0, b2 * cos2, 0, d2]])
    v = sp.Matrix([b1 * sin1 * w12**2 + f11 * w11, b2 * sin2 * w22**2 + f21 * w21,
                   -b1 * sin1 * w11**2 + f12 * w12, -b2 * sin2 * w21**2 + f22 * w22])
    s = sp.Matrix.vstack(sp.eye(2), g)
    mt = s.T * m * s
    vt = s.T * (m * sp.Matrix([0, 0, c[0], c[1]]) + v)
    inputs = [s11, c11, s21, c21, s12, c12, s22, c22, w11, w21, l11, l12, l21, l22, a1, b1, d1,
              a2, b2, d2, f11, f21, f12, f22]
    return inputs, [mt[0, 0], mt[0, 1], mt[1, 1], vt[0], vt[1]]


def generated_c(inputs, outputs) -> str:
    replacements, reduced = sp.cse(outputs)
    lines = [f"    const double {sp.ccode(x)} = {sp.ccode(e)};" for x, e in replacements]
    lines += [f"    out[{i}] = {sp.ccode(e)};" for i, e in enumerate(reduced)]
    args = ", ".join(f"double {x}" for x in inputs)
    return ("#include <math.h>\n"
            f"void generated(double out[5], {args}) {{\n" + "\n".join(lines) + "\n}\n")


def main() -> None:
    inputs, outputs = symbolic_reduced_terms()
    code = generated_c(inputs, outputs)
    rng = np.random.default_rng(0)
    p = FiveBarParameters()
    angles = rng.uniform(-np.pi, np.pi, (N, 4))
    rates = rng.normal(0.0, 2.0, (N, 2))
    trig = np.column_stack([np.sin(angles[:, 0]), np.cos(angles[:, 0]), np.sin(angles[:, 1]),
                            np.cos(angles[:, 1]), np.sin(angles[:, 2]), np.cos(angles[:, 2]),
                            np.sin(angles[:, 3]), np.cos(angles[:, 3]), rates])
    (a1, b1, d1), (a2, b2, d2) = chain_inertia_constants(p)
    constants = [p.l11, p.l12, p.l21, p.l22, a1, b1, d1, a2, b2, d2, 0.0, 0.0, 0.0, 0.0]
    driver = textwrap.dedent(f"""
        #define _POSIX_C_SOURCE 199309L
        #include <time.h>
        #include "five_bar_dynamics.h"
        void generated(double out[5], {", ".join(f"double {x}" for x in inputs)});
        static double now(void) {{
            struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t);
            return t.tv_sec + 1e-9 * t.tv_nsec;
        }}
        /* ns per evaluation of each form; out_* hold every result for the comparison */
        void run(const FiveBarParams *p, const double *x, int n, const double *k,
                 double *out_hand, double *out_gen, double *ns) {{
            char why[MESSAGE_CAPACITY];
            ChainInertia inertia;
            fb_chain_inertia(p, &inertia);
            double t[FB_N_TERMS], a = now();
            for (int i = 0; i < n; i++) {{
                const double *s = x + 10 * i;
                fb_reduced_terms_trig(p, &inertia, s[0], s[1], s[2], s[3], s[4], s[5], s[6],
                                      s[7], s[8], s[9], t, why);
                for (int j = 0; j < 5; j++) out_hand[5 * i + j] = t[j];
            }}
            double b = now();
            for (int i = 0; i < n; i++) {{
                const double *s = x + 10 * i;
                generated(out_gen + 5 * i, {", ".join(f"s[{j}]" for j in range(10))},
                          {", ".join(f"k[{j}]" for j in range(14))});
            }}
            double c = now();
            ns[0] = (b - a) / n * 1e9;
            ns[1] = (c - b) / n * 1e9;
        }}
    """)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        (work / "generated.c").write_text(code)
        (work / "driver.c").write_text(driver)
        (work / "five_bar_parameters.h").write_text(parameters_header())
        lib = work / "compare.so"
        subprocess.run([find_compiler(), *ROUNDING_FLAGS, "-fPIC", "-shared", f"-I{C_DIR}",
                        f"-I{HANDWRITTEN_DIR}", f"-I{work}", "-o", str(lib),
                        str(work / "driver.c"), str(work / "generated.c"),
                        str(HANDWRITTEN_DIR / "five_bar_dynamics.c"), str(C_DIR / "five_bar.c"),
                        str(C_DIR / "text_format.c"), "-lm"], check=True)
        so = ctypes.CDLL(str(lib))

        class Params(ctypes.Structure):
            _fields_ = [(f"f{i}", ctypes.c_double) for i in range(21)]  # FiveBarParams

        params, why = Params(), ctypes.create_string_buffer(2048)
        from fmu_src.model.parameters import PARAMETER_NAMES
        values = (ctypes.c_double * 21)(*(getattr(p, n) for n in PARAMETER_NAMES))
        so.fb_make_parameters(ctypes.byref(params), values, why)
        x = np.ascontiguousarray(trig, dtype=float)
        hand, gen, ns = np.zeros((N, 5)), np.zeros((N, 5)), np.zeros(2)
        dp = ctypes.POINTER(ctypes.c_double)
        so.run(ctypes.byref(params), x.ctypes.data_as(dp), N,
               (ctypes.c_double * 14)(*constants), hand.ctypes.data_as(dp),
               gen.ctypes.data_as(dp), ns.ctypes.data_as(dp))
    sample = range(0, N, N // 2000)
    python = np.array([reduced_terms_trig(p, *trig[i])[:5] for i in sample])
    scale = np.abs(python)
    print(f"reduced dynamics M~, V~ at {N} random states (paper parameters):")
    print(f"  generated by SymPy (cse, {len(code.splitlines())} lines of C): {ns[1]:6.1f} ns")
    print(f"  hand-written mirror (five_bar_dynamics.c):       {ns[0]:6.1f} ns")
    for label, values in (("hand-written", hand), ("SymPy", gen)):
        rel = np.max(np.abs(values[list(sample)] - python) / scale)
        same = np.mean(values[list(sample)] == python)
        print(f"  {label:>12} vs the Python model: max relative difference {rel:.2e}, "
              f"{100 * same:.1f}% of the values bit for bit")


if __name__ == "__main__":
    main()

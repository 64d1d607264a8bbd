"""The native five-bar controller's dynamics, generated from fmu_src/robots/fivebar.xml.

The computed-torque law needs M~ and h = V~ + G~ + F~ q_a' (paper eqs. 7-8). They are not
written by hand for the five-bar: fmu_src/robot/codegen.py traces the generic derivation of
the robot file (`torque_terms_function`) and this module puts it in the controller's terms:
- coordinates: the file's joints are (theta11, theta12, theta21, theta22), its passive
  hinges relative to the proximal links (theta12 = th12 - th11 in the controller's absolute
  angles); its frames turn by theta11, theta11 + theta12, theta21, theta21 + theta22, which
  are the absolute angles (checked here symbolically). Their (cos, sin) are an input sc
  (codegen's angle table), so the controller passes the closed form's own: sin and cos of
  the measured th11, th21 and the distal links' directions, and the generated code calls no
  trigonometric function;
- parameters: the 21 FiveBarParameters values (the FMU's contract names) become the file's
  parameters through the one table, fmu_src/model/file_parameters.py, traced on symbols
  (so it is the table itself, not a copy, that the C applies); what it does not set keeps
  the file's value.
Two versions, from the same derivation: `fbg_torque_terms` with the 21 values a run-time
input (a study's `--set controller.m11=...` takes effect), and `fbg_torque_terms_built`
with the defaults (the FMU's start values) folded in, which five_bar_control.c runs while
the values are bit for bit those.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

from fmu_src.model.file_parameters import FIVEBAR_FILE, file_parameters
from fmu_src.model.parameters import PARAMETER_NAMES, FiveBarParameters

PREFIX = "fbg_"
MODEL_C = "five_bar_torque_model.c"
MODEL_H = "five_bar_torque_model.h"
# the file's joints and the actuated ones as the coordinate map below expects them
_FILE_JOINTS = ("theta11", "theta12", "theta21", "theta22")


def built_values() -> list[float]:
    """The 21 values the `_built` version folds in: FiveBarParameters' defaults, which are
    the controller FMU's start values."""
    defaults = FiveBarParameters()
    return [float(getattr(defaults, n)) for n in PARAMETER_NAMES]


def file_symbols() -> SimpleNamespace:
    """fivebar.xml's model and the controller's coordinates on it, as CasADi symbols: q [4]
    (th11, th21, th12, th22 absolute), w [2] (w11, w21), p [21] (FiveBarParameters'
    values), sc [8] (c11, s11, c12, s12, c21, s21, c22, s22), and q_file, p_file: the file's
    joints (passive hinges relative) and its parameters (p through file_parameters.py's
    table, the rest the file's values). Checked: the joints and actuators are the expected
    ones, the table names only file parameters, and the angle table's angles are the
    absolute ones (so sc is their sines and cosines). Shared by the controller's terms here
    and the plant's outputs (five_bar_plant_outputs.py)."""
    import casadi as ca

    from fmu_src.robot import codegen, load_model
    from fmu_src.robot.model import parameters

    model = load_model(FIVEBAR_FILE)
    if model.joint_names != _FILE_JOINTS or tuple(model.actuated) != (0, 2):
        raise ValueError(f"{FIVEBAR_FILE}: expected the joints {_FILE_JOINTS} with theta11 "
                         "and theta21 actuated (the controller's coordinate map)")
    file_values = parameters(model)
    q, w, p = ca.SX.sym("q", 4), ca.SX.sym("w", 2), ca.SX.sym("p", len(PARAMETER_NAMES))
    mapped = file_parameters(SimpleNamespace(**{n: p[i] for i, n in
                                                enumerate(PARAMETER_NAMES)}))
    unknown = sorted(set(mapped) - set(file_values))
    if unknown:
        raise ValueError(f"{FIVEBAR_FILE} has no parameters {', '.join(unknown)} "
                         "(fmu_src/model/file_parameters.py names them)")
    p_file = ca.vertcat(*[mapped.get(name, value) for name, value in file_values.items()])
    q_file = ca.vertcat(q[0], q[2] - q[0], q[1], q[3] - q[1])
    # the angle table's angles are the absolute ones, in the order (th11, th12, th21, th22)
    table = codegen.angles_function(model)(q_file, p_file)
    absolute = ca.vertcat(q[0], q[2], q[1], q[3])
    if table.shape != (4, 1) or not all(ca.is_equal(ca.simplify(table[k] - absolute[k]), 0)
                                        for k in range(4)):
        raise ValueError(f"{FIVEBAR_FILE}: the frames' angles are not the absolute joint "
                         "angles (the controller passes their sines and cosines)")
    return SimpleNamespace(model=model, q=q, w=w, p=p, sc=ca.SX.sym("sc", 8), q_file=q_file,
                           p_file=p_file)


def torque_functions() -> list:
    """[fbg_torque_terms, fbg_torque_terms_built]: (w [2], p [21], sc [8]) -> (M~ [2 x 2],
    h [2]) with w = (w11, w21), p the FiveBarParameters values, sc = (c11, s11, c12, s12,
    c21, s21, c22, s22) the cosines and sines of the absolute angles."""
    from fmu_src.robot import codegen

    s = file_symbols()
    terms = codegen.torque_terms_function(s.model, f"{PREFIX}file_torque_terms",
                                          angle_table=True)
    # q enters the hinge frames only through the table: the function's inputs are w, p, sc
    run_time = codegen.substituted_inputs(terms, f"{PREFIX}torque_terms", [s.w, s.p, s.sc],
                                          ["w", "p", "sc"], [s.q_file, s.w, s.p_file, s.sc])
    built = codegen.specialised(run_time, built_values(), f"{PREFIX}torque_terms_built")
    return [run_time, built]


def _c_list(values) -> str:
    return "{" + ", ".join(repr(float(v)) for v in values) + "}"


def write_torque_model(sources: Path) -> list[str]:
    """Write five_bar_torque_model.c (CasADi, math.h only) and .h (prototypes, work sizes,
    the built values) into `sources`; returns the C file's name (to compile)."""
    from fmu_src.robot import codegen

    functions = torque_functions()
    codegen.generate_functions(functions, sources, MODEL_C.removesuffix(".c"),
                               inputs_given=True)
    sizes = codegen.work_sizes(functions).values()
    arg, res, iw, w = (max(max(s[k] for s in sizes), 1) for k in range(4))
    protos = "\n".join(
        f"int {fn.name()}(const double **arg, double **res, long long int *iw, double *w, "
        "int mem);" for fn in functions)
    (sources / MODEL_H).write_text(
        "/* Generated by fmu_src/native/five_bar_torque.py from fmu_src/robots/fivebar.xml\n"
        " * (fmu_src/robot/codegen.py): do not edit. (w [2], p [21], sc = (c11, s11, c12,\n"
        " * s12, c21, s21, c22, s22) of the absolute angles) -> (M~ [2 x 2] column-major,\n"
        " * h = V~ + G~ + F~ q_a' [2]). */\n"
        "#ifndef FIVEBAR_TORQUE_MODEL_H\n#define FIVEBAR_TORQUE_MODEL_H\n\n"
        f"{protos}\n\n"
        f"#define FBG_SZ_ARG {arg}\n#define FBG_SZ_RES {res}\n"
        f"#define FBG_SZ_IW {iw}\n#define FBG_SZ_W {w}\n"
        "/* FiveBarParameters' defaults, in its field order: the _built version's values */\n"
        f"#define FBG_BUILT_VALUES {_c_list(built_values())}\n\n#endif\n")
    return [MODEL_C]


# The pythonfmu controller's copy of the same two functions (fmu_src/model/control.py):
# checked in, because the pythonfmu FMU cannot carry casadi to generate it and the bundle
# is the plain fmu_src/model package; tests/test_generated_torque.py regenerates it and
# compares the text, so it cannot go stale.
PYTHON_MODULE = Path(__file__).resolve().parents[1] / "model" / "generated_torque.py"
REGENERATE = "python -m fmu_src.native.five_bar_torque --python"


def python_module_source() -> str:
    """fmu_src/model/generated_torque.py's text: fbg_torque_terms and fbg_torque_terms_built
    as straight-line Python (fmu_src/robot/codegen_python.py, the same operations as the
    C), the parameter names and the built values."""
    run_time, built = torque_functions()
    return "\n".join([
        '"""Generated by fmu_src/native/five_bar_torque.py from fmu_src/robots/fivebar.xml: '
        "do not edit.\n\n"
        f"Regenerate with `{REGENERATE}`\n"
        "(needs casadi; tests/test_generated_torque.py fails while this text differs from\n"
        "what it generates).\n\n"
        "The five-bar controller's M~ and h = V~ + G~ + F~ q_a' from the robot file's\n"
        "derivation (fmu_src/robot/codegen.py's torque_terms_function), the same CasADi\n"
        "functions as the native controller's five_bar_torque_model.c, written as Python by\n"
        "fmu_src/robot/codegen_python.py. It is checked in rather than generated at build time\n"
        "because fmu_src/model is bundled into the pythonfmu FMUs as it is and is imported by\n"
        "every in-process user of control.computed_torque, none of which may need casadi at\n"
        "run time.\n\n"
        "torque_terms(w [2], p [21], sc [8]) -> (M~ [4] column-major, h [2]): w = (w11, w21),\n"
        "p the FiveBarParameters values in PARAMETER_NAMES' order, sc = (c11, s11, c12, s12,\n"
        "c21, s21, c22, s22) of the absolute angles; torque_terms_built ignores p and is\n"
        'valid while p is bit for bit BUILT."""',
        python_module_body(run_time, built, "torque_terms"),
    ])


def python_module_body(run_time, built, name: str) -> str:
    """What follows the docstring of a checked-in generated module (generated_torque.py,
    generated_plant.py): the math import, the parameter names, the built values, the
    instruction counts, then `name` and `name`_built as straight-line Python."""
    from fmu_src.robot import codegen_python

    return "\n".join([
        "# ruff: noqa",
        f"from math import {', '.join(codegen_python._MATH_NAMES)}, inf, nan",
        "",
        f"PARAMETER_NAMES = {tuple(PARAMETER_NAMES)!r}",
        f"BUILT = ({''.join(codegen_python._literal(v) + ', ' for v in built_values())})",
        f"INSTRUCTIONS = {(run_time.n_instructions(), built.n_instructions())!r}"
        "  # (run-time p, built)",
        "",
        codegen_python.function_source(run_time, name),
        codegen_python.function_source(built, f"{name}_built"),
    ])


def main(argv: list[str] | None = None) -> int:
    """`python -m fmu_src.native.five_bar_torque --python`: rewrite PYTHON_MODULE and the
    plant's generated_plant.py (five_bar_plant_outputs.py): both come from fivebar.xml's
    derivation and go stale together."""
    import argparse

    from . import five_bar_plant_outputs as plant

    parser = argparse.ArgumentParser(prog="python -m fmu_src.native.five_bar_torque",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--python", action="store_true", required=True,
                        help=f"write {PYTHON_MODULE.name} (the pythonfmu controller's copy) "
                             f"and {plant.PYTHON_MODULE.name} (the pythonfmu plant's outputs)")
    parser.parse_args(argv)
    for path, source in ((PYTHON_MODULE, python_module_source),
                         (plant.PYTHON_MODULE, plant.python_module_source)):
        path.write_text(source())
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The pythonfmu controller's dynamics are the native one's derivation of fivebar.xml.

control.computed_torque (the pythonfmu FiveBarController and every in-process loop) runs
fmu_src/model/generated_torque.py: fmu_src/native/five_bar_torque.py's two functions written
as Python by codegen_python. Held here: it equals the generated C and fmu_src/robot's
derivation at asymmetric parameters with friction, the built version runs exactly at the
defaults, the controller calls no hand-written dynamics, and the checked-in text is what
the generator writes now.
"""

from __future__ import annotations

import math
from pathlib import Path

import handwritten_dynamics as dynamics
import numpy as np
import pytest
from native_helpers import native_dir  # noqa: F401  (fixture)
from test_native_model import (
    TERMS_TOLERANCE,
    TO_ABSOLUTE,
    c_params,
    c_torque_terms,
    call_generated,
    file_model,
    lib,  # noqa: F401  (fixture)
    random_parameters,
)

from fmu_src.model import control, generated_torque, kinematics
from fmu_src.model.errors import ModelError
from fmu_src.model.parameters import PARAMETER_NAMES, FiveBarParameters


def values_of(p: FiveBarParameters) -> list[float]:
    return [float(getattr(p, n)) for n in PARAMETER_NAMES]


def sines_and_cosines(q) -> tuple[float, ...]:
    """(c11, s11, c12, s12, c21, s21, c22, s22) of q = (th11, th21, th12, th22)."""
    return tuple(f(q[k]) for k in (0, 2, 1, 3) for f in (math.cos, math.sin))


def within_scale(ours, theirs, mass, w) -> bool:
    """|ours - theirs| <= 1e-12 of the terms' scale: M~'s largest entry for M~, and for h
    the larger of h's and M~ |w|^2 (the Coriolis terms' size)."""
    ours, theirs = np.asarray(ours, dtype=float), np.asarray(theirs, dtype=float)
    m_scale = float(np.max(np.abs(mass)))
    h_scale = max(float(np.max(np.abs(theirs[4:]))), m_scale * max(map(abs, w)) ** 2)
    return bool(np.all(np.abs(ours[:4] - theirs[:4]) <= TERMS_TOLERANCE * m_scale)
                and np.all(np.abs(ours[4:] - theirs[4:]) <= TERMS_TOLERANCE * h_scale))


def test_generated_python_equals_the_generated_c_and_the_files_derivation(lib) -> None:  # noqa: F811
    """At random asymmetric parameters with friction on all four joints (run-time p) and at
    the defaults (built and run-time p): generated_torque's M~ (column-major) and h equal
    the C's fbg_torque_terms(_built) and fmu_src/robot's reduced_dynamics of fivebar.xml to
    1e-12 of the terms' scale; control.torque_terms equals the C's fb_torque_terms."""
    from fmu_src.robot.reduction import reduced_dynamics

    rng = np.random.default_rng(23)
    compared = 0
    for k in range(240):
        p = random_parameters(rng) if k % 4 else FiveBarParameters()
        th11, th21 = rng.uniform(-math.pi, math.pi, 2)
        try:
            th12, th22 = kinematics.passive_angles(p, th11, th21, "up" if k % 2 else "down")
        except ModelError:
            continue
        if abs(math.sin(th12 - th22)) < 1e-2:
            continue
        q, w, values = (th11, th21, th12, th22), tuple(rng.normal(0.0, 2.0, 2)), values_of(p)
        sc = sines_and_cosines(q)
        mass, h = generated_torque.torque_terms(w, values, sc)
        ours = [*mass, *h]
        red = reduced_dynamics(file_model(p), np.linalg.solve(TO_ABSOLUTE, q), w)
        derivation = [*red.M.T.ravel(), *(red.V + red.G + red.F @ red.qd_a)]
        c_run_time = call_generated(lib, "fbg_torque_terms", q, w, values)
        assert within_scale(ours, c_run_time, red.M, w)
        assert within_scale(ours, derivation, red.M, w)
        if k % 4 == 0:
            built_mass, built_h = generated_torque.torque_terms_built(w, values, sc)
            c_built = call_generated(lib, "fbg_torque_terms_built", q, w, values)
            assert within_scale([*built_mass, *built_h], c_built, red.M, w)
            assert within_scale([*built_mass, *built_h], derivation, red.M, w)
        # the dispatching entry against the C's, both choosing their version themselves
        c_mass, c_h = c_torque_terms(lib, c_params(lib, p), q, w)
        c_terms = [c_mass[0, 0], c_mass[1, 0], c_mass[0, 1], c_mass[1, 1], *c_h]
        m11, m12, m22, h1, h2 = control.torque_terms(p, sc, w)
        assert within_scale([m11, m12, m12, m22, h1, h2], c_terms, red.M, w)
        compared += 1
    assert compared > 150


def test_the_built_version_runs_exactly_at_the_defaults(monkeypatch) -> None:
    """control.torque_terms takes torque_terms_built while every parameter is bit for bit
    the default (-0.0 friction is not), the run-time-p version otherwise; a changed m11 or
    friction takes effect (the hand-written terms at the changed values, to 1e-12)."""
    calls: list[str] = []
    for name in ("torque_terms", "torque_terms_built"):
        original = getattr(generated_torque, name)

        def traced(*args, _name=name, _original=original):
            calls.append(_name)
            return _original(*args)

        monkeypatch.setattr(generated_torque, name, traced)
    w = (0.4, -0.7)

    def terms(p: FiveBarParameters) -> tuple[float, ...]:
        q = (2.3, 1.1, *kinematics.passive_angles(p, 2.3, 1.1, "up"))
        return control.torque_terms(p, sines_and_cosines(q), w), dynamics.reduced_terms(
            p, q, *w)[:5]

    assert tuple(generated_torque.BUILT) == tuple(values_of(FiveBarParameters()))
    default, _ = terms(FiveBarParameters())
    assert calls == ["torque_terms_built"]
    for changed in (FiveBarParameters(m11=1.3), FiveBarParameters(friction12=0.01),
                    FiveBarParameters(friction11=-0.0)):
        calls.clear()
        ours, hand_written = terms(changed)
        assert calls == ["torque_terms"]
        assert np.allclose(ours, hand_written, rtol=1e-12, atol=1e-15)
        if changed.friction11 == 0.0 and changed.as_dict() == FiveBarParameters().as_dict():
            assert np.allclose(ours, default, rtol=1e-14)  # -0.0: the same terms
        else:
            assert not np.allclose(ours, default, rtol=1e-6)  # the change takes effect


def test_the_pythonfmu_controller_runs_no_hand_written_dynamics(monkeypatch) -> None:
    """With the hand-written reduced terms (tests/handwritten_dynamics.py) made to raise
    (and any name control.py could have bound them to), the pythonfmu FiveBarController
    (in-process) initialises, gives its outputs and steps; its torque is the generated
    terms' law."""
    from fmu_src.controller_slave import FiveBarController

    def hand_written(*args, **kwargs):
        raise AssertionError("the controller called dynamics.py's hand-written model")

    for name in ("reduced_model", "reduced_terms", "reduced_terms_trig"):
        monkeypatch.setattr(dynamics, name, hand_written)
        monkeypatch.setattr(control, name, hand_written, raising=False)
    slave = FiveBarController(instance_name="x", resources=None)
    vr = {v.name: v.value_reference for v in slave.vars.values()}
    slave.enter_initialization_mode()
    slave.set_real([vr["m11"], vr["friction12"]], [0.9, 0.004])
    slave.exit_initialization_mode()
    measured = {"theta11": 2.5, "theta21": 0.6, "omega11": 0.3, "omega21": -0.2}
    slave.set_real([vr[n] for n in measured], list(measured.values()))
    tau = slave.get_real([vr["tau1"], vr["tau2"]])
    slave.do_step(0.0, 1e-3)
    assert not [m.msg for m in slave.log_queue if m.status >= 2]
    p = FiveBarParameters(m11=0.9, friction12=0.004)
    q = (2.5, 0.6, *kinematics.passive_angles(p, 2.5, 0.6, "up"))
    monkeypatch.undo()
    expected = dynamics.reduced_terms(p, q, 0.3, -0.2)[:5]
    ours = control.torque_terms(p, sines_and_cosines(q), (0.3, -0.2))
    assert np.allclose(ours, expected, rtol=1e-12) and all(map(math.isfinite, tau))


def test_control_imports_no_hand_written_dynamics() -> None:
    """fmu_src/model/control.py (bundled into the FMU) imports no dynamics module."""
    import ast

    tree = ast.parse(Path(control.__file__).read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert not any(m.split(".")[-1] == "dynamics" for m in imported)


def test_the_checked_in_module_is_what_the_generator_writes(tmp_path, monkeypatch) -> None:
    """generated_torque.py's text is what `python -m fmu_src.native.five_bar_torque
    --python` writes from today's fivebar.xml, table and codegen (it cannot go stale)."""
    from fmu_src.native import five_bar_plant_outputs, five_bar_torque

    checked_in = five_bar_torque.PYTHON_MODULE
    assert checked_in == Path(generated_torque.__file__).resolve()
    target = tmp_path / "generated_torque.py"
    monkeypatch.setattr(five_bar_torque, "PYTHON_MODULE", target)
    # the same command writes the plant's module (test_generated_plant.py checks it)
    monkeypatch.setattr(five_bar_plant_outputs, "PYTHON_MODULE", tmp_path / "generated_plant.py")
    assert five_bar_torque.main(["--python"]) == 0
    assert target.read_text() == checked_in.read_text(), (
        "fmu_src/model/generated_torque.py is stale: regenerate it with "
        f"`{five_bar_torque.REGENERATE}`")


def test_the_controller_fmu_bundles_the_generated_module(controller_fmu: Path) -> None:
    """The pythonfmu FiveBarController.fmu carries generated_torque.py beside control.py."""
    import zipfile

    with zipfile.ZipFile(controller_fmu) as z:
        names = z.namelist()
    bundled = [n for n in names if n.endswith("/model/generated_torque.py")]
    assert len(bundled) == 1
    assert bundled[0].replace("generated_torque.py", "control.py") in names


def test_the_generated_module_needs_only_math() -> None:
    """The module imports nothing but math (the FMU's host has no casadi)."""
    import ast

    tree = ast.parse(Path(generated_torque.__file__).read_text())
    modules = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    modules |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert modules == {"math"}


def test_a_torque_limit_names_the_first_of_peaks_equal_to_round_off() -> None:
    """check_torques' worst point is the first of the peaks within round-off of the largest
    (a symmetric path's two joints tie; the generated and hand-written terms differ there by
    an ulp), so the message does not depend on the derivation's rounding."""
    from fmu_src.model.feasibility import TorqueLimitExceeded, check_torques

    peaks = {0.0: (0.005, 0.0), 1.0: (0.024482263992910203, 0.0),
             2.0: (0.0, -0.024482263992910206)}
    with pytest.raises(TorqueLimitExceeded, match="t = 1 s the torque on tau1 would be 0.0245"):
        check_torques(peaks, lambda t: (t,), lambda t: peaks[t], (0.01, 0.01), ("tau1", "tau2"))

"""The pythonfmu FiveBarPlant's dynamics are the native one's derivation of fivebar.xml.

FiveBarDAE (fmu_src/model/simulation.py, the pythonfmu plant's model and every in-process
loop's) runs generated_torque.torque_terms for its right-hand side and
generated_plant.plant_outputs (fmu_src/native/five_bar_plant_outputs.py) for its outputs.
Held here: its trajectory and every output equal the native FiveBarPlant's (the generic plant
of the file) at asymmetric parameters with friction on all four joints, the generated outputs
equal the hand-written oracle (tests/handwritten_dynamics.py), the file's in-plane gravity
acts, the plant imports no hand-written dynamics, the FMU bundles the module, and the
checked-in text is what the generator writes now.
"""

from __future__ import annotations

import ast
import math
import zipfile
from pathlib import Path

import handwritten_dynamics as hd
import handwritten_kinematics as hand_kin
import numpy as np
import pytest
from fmu_helpers import Instance
from native_helpers import native_dir  # noqa: F401  (fixture)
from test_native_plant_file import P_ASYM, TODAY

from fmu_src.model import generated_plant, kinematics, simulation
from fmu_src.model.parameters import PARAMETER_NAMES, FiveBarParameters

# a start away from the paper's: other actuated angles, both rates nonzero, guesses off
START = {"theta11_start": 2.6, "theta21_start": 0.75, "omega11_start": -0.4,
         "omega21_start": 0.6, "theta12_start": 1.3, "theta22_start": 2.2}


def torques(t: float) -> tuple[float, float]:
    return 0.01 + 0.03 * math.sin(2.0 * t), -0.02 * math.cos(1.3 * t)


def values_of(p: FiveBarParameters) -> list[float]:
    return [float(getattr(p, n)) for n in PARAMETER_NAMES]


def sines_and_cosines(q) -> tuple[float, ...]:
    """(c11, s11, c12, s12, c21, s21, c22, s22) of q = (th11, th21, th12, th22)."""
    return tuple(f(q[k]) for k in (0, 2, 1, 3) for f in (math.cos, math.sin))


def run_dae(p: FiveBarParameters, steps: int) -> np.ndarray:
    dae = simulation.FiveBarDAE(p)
    dae.initialise(*(START[n] for n in ("theta11_start", "theta21_start", "omega11_start",
                                        "omega21_start", "theta12_start", "theta22_start")))
    rows = [[dae.outputs()[n] for n in TODAY]]
    for k in range(steps):
        dae.step(*torques(k * 1e-3), 1e-3)
        rows.append([dae.outputs()[n] for n in TODAY])
    return np.array(rows)


def run_native(fmu: Path, p: FiveBarParameters, steps: int) -> np.ndarray:
    plant = Instance(fmu, "native")
    plant.initialise(**p.as_dict(), **START)
    rows = [plant.get(*TODAY)]
    for k in range(steps):
        t = k * 1e-3
        plant.set(**dict(zip(("tau1", "tau2"), torques(t), strict=True)))
        plant.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=1e-3)
        rows.append(plant.get(*TODAY))
    plant.close()
    return np.array(rows)


@pytest.mark.parametrize("p", [P_ASYM, FiveBarParameters()], ids=["asymmetric", "defaults"])
def test_the_plant_is_the_native_plant_output_by_output(native_dir: Path, p) -> None:  # noqa: F811
    """3 s of open-loop torques from a non-paper start: every output of FiveBarDAE equals the
    native FiveBarPlant's (fivebar.xml's generic plant) to 1e-10, at asymmetric parameters
    with friction on all four joints (the run-time-p functions) and at the defaults (the
    built ones). Mutation: the plant's lambda from tau = 0 instead of the held torque
    (outputs() passing (0.0, 0.0)): lambda_x, lambda_y part by 4e-2, 5e-2 N."""
    ours = run_dae(p, 3000)
    native = run_native(native_dir / "FiveBarPlant.fmu", p, 3000)
    gap = np.max(np.abs(ours - native), axis=0)
    assert np.all(gap <= 1e-10), dict(zip(TODAY, gap, strict=True))
    assert np.ptp(ours[:, TODAY.index("theta12")]) > 0.05  # the mechanism moves
    assert np.min(np.abs(ours[1:, TODAY.index("lambda_x")])) > 0.0


def random_states(count: int, seed: int):
    """(p, q, w, tau): asymmetric parameters with friction, closed q in either assembly."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        p = FiveBarParameters(
            **{n: rng.uniform(0.08, 0.2) for n in ("l11", "l21")},
            **{n: rng.uniform(0.17, 0.25) for n in ("l12", "l22")},
            **{n: rng.uniform(0.3, 1.5) for n in ("m11", "m12", "m21", "m22")},
            **{n: rng.uniform(5e-4, 4e-3) for n in ("Iz11", "Iz12", "Iz21", "Iz22")},
            **{n: rng.uniform(0.02, 0.1) for n in ("r11", "r12", "r21", "r22")},
            base_distance=rng.uniform(0.0, 0.05),
            **{n: rng.uniform(1e-3, 1e-2) for n in ("friction11", "friction21",
                                                    "friction12", "friction22")})
        th11, th21 = rng.uniform(1.5, 3.0), rng.uniform(0.1, 1.6)
        try:
            passive = kinematics.passive_angles(p, th11, th21, rng.choice(["up", "down"]))
        except Exception:
            continue
        q = (th11, th21, *passive)
        if hand_kin.singularity_measure(q) < 0.1:
            continue
        out.append((p, q, tuple(rng.uniform(-2, 2, 2)), tuple(rng.uniform(-0.1, 0.1, 2))))
    return out


def test_the_generated_outputs_equal_the_hand_written_oracle() -> None:
    """At 200 random asymmetric states with friction: the passive rates, lambda (from the
    torque given, through the reduced model and from the full KKT solve), the kinetic energy,
    E and the residuals of plant_outputs (run-time p) equal tests/handwritten_dynamics.py and
    the closed-form kinematics to 1e-12 of their scale. Mutation: lambda = Phi_p^-1 (...)
    instead of Phi_p^-T in five_bar_plant_outputs (regenerated): lambda parts at once."""
    for p, q, (w11, w21), tau in random_states(200, 11):
        (w12, w22), lam, (energy,), e, phi, phi_rate = generated_plant.plant_outputs(
            (w11, w21), values_of(p), sines_and_cosines(q), tau)
        red = hd.reduced_model(p, q, w11, w21)
        w = (w11, w21, w12, w22)
        assert np.allclose((w12, w22), red.passive_rates, rtol=1e-12, atol=1e-14)
        expected = hd.constraint_force_from_reduced(p, q, w, red, *red.accelerations(*tau))
        _, kkt = hd.constrained_accelerations(p, q, w, tau)
        scale = max(1.0, *map(abs, expected))
        assert np.allclose(lam, expected, rtol=0, atol=1e-12 * scale), (lam, expected)
        assert np.allclose(lam, kkt, rtol=0, atol=1e-11 * scale), (lam, kkt)
        assert energy == pytest.approx(hd.kinetic_energy(p, q, w), rel=1e-12)
        tips = hand_kin.chain_tips(p, q)
        assert np.allclose(e, tips[:2], rtol=0, atol=1e-15)
        assert np.allclose(phi, (tips[0] - tips[2], tips[1] - tips[3]), rtol=0, atol=1e-15)
        assert np.max(np.abs(phi_rate)) <= 1e-14


def test_the_singularity_measure_is_det_phi_p_with_unit_columns() -> None:
    """The plant's |sin(theta12 - theta22)| is |det Phi_p| over its columns' norms from the
    file's generated closure (the native plant's measure). Mutation: the measure as
    |sin(theta12 + theta22)|: it differs at every state."""
    import casadi as ca

    from fmu_src.model.file_parameters import FIVEBAR_FILE, file_parameters
    from fmu_src.robot import codegen, load_model
    from fmu_src.robot.model import parameters

    model = load_model(FIVEBAR_FILE)
    closure = codegen.closure_function(model)
    for p, q, (w11, w21), _ in random_states(50, 12):
        values = {**parameters(model), **file_parameters(p)}
        q_file = [q[0], q[2] - q[0], q[1], q[3] - q[1]]
        phi_p = np.array(closure(ca.DM(q_file), ca.DM(list(values.values())))[1])
        det = abs(np.linalg.det(phi_p)) / np.prod(np.linalg.norm(phi_p, axis=0))
        dae = simulation.FiveBarDAE(p)
        dae.initialise(q[0], q[1], w11, w21, q[2], q[3])
        assert dae.outputs()["singularity_measure"] == pytest.approx(det, rel=1e-12)


def test_the_file_in_plane_gravity_acts_in_the_generated_plant(tmp_path, monkeypatch) -> None:
    """The generator on a copy of fivebar.xml whose gravity lies in the plane (0, -9.81):
    h at rest is the reduced gravity torque, the gradient of U = 9.81 sum m_i y_ci along the
    closure (central differences), and lambda under tau = h at rest is the statics of the
    cut-open chains; with the file's own gravity (along -z) h at rest is zero. Mutation: G~
    dropped from h in codegen.torque_terms_function (vt + ft): h at rest is zero."""
    import casadi as ca

    from fmu_src.model import file_parameters as fp
    from fmu_src.native import five_bar_plant_outputs, five_bar_torque

    tilted = tmp_path / "fivebar_tilted.xml"
    tilted.write_text(fp.FIVEBAR_FILE.read_text().replace('gravity="0 0 -9.81"',
                                                           'gravity="0 -9.81 0"'))
    p = P_ASYM
    values = values_of(p)
    th11, th21 = 2.4, 0.9
    q = (th11, th21, *kinematics.passive_angles(p, th11, th21, "up"))
    sc = sines_and_cosines(q)
    flat_h = np.array(five_bar_torque.torque_functions()[0]([0, 0], values, sc)[1]).ravel()
    assert np.all(flat_h == 0.0)
    monkeypatch.setattr(five_bar_torque, "FIVEBAR_FILE", tilted)
    torque = five_bar_torque.torque_functions()[0]
    outputs = five_bar_plant_outputs.plant_output_functions()[0]
    h = np.array(torque([0, 0], values, sc)[1]).ravel()

    def potential(a11: float, a21: float) -> float:
        t12, t22 = kinematics.passive_angles(p, a11, a21, "up")
        y = (p.m11 * p.r11 * math.sin(a11)
             + p.m12 * (p.l11 * math.sin(a11) + p.r12 * math.sin(t12))
             + p.m21 * p.r21 * math.sin(a21)
             + p.m22 * (p.l21 * math.sin(a21) + p.r22 * math.sin(t22)))
        return 9.81 * y

    eps = 1e-6
    gradient = [(potential(th11 + eps, th21) - potential(th11 - eps, th21)) / (2 * eps),
                (potential(th11, th21 + eps) - potential(th11, th21 - eps)) / (2 * eps)]
    assert np.allclose(h, gradient, rtol=1e-7, atol=1e-9), (h, gradient)
    assert np.max(np.abs(h)) > 0.1
    # at rest under tau = h nothing accelerates: lambda holds each distal link up,
    # Phi_p^T lambda = the passive rows of G (link 12's weight about joint 12, likewise 22)
    lam = np.array(outputs([0, 0], values, sc, ca.DM(h))[1]).ravel()
    g_passive = [9.81 * p.m12 * p.r12 * math.cos(q[2]), 9.81 * p.m22 * p.r22 * math.cos(q[3])]
    phi_p_t = np.array([[-p.l12 * math.sin(q[2]), p.l12 * math.cos(q[2])],
                        [p.l22 * math.sin(q[3]), -p.l22 * math.cos(q[3])]])
    assert np.allclose(phi_p_t @ lam, g_passive, rtol=1e-10, atol=1e-12)


def test_the_plant_imports_no_hand_written_dynamics() -> None:
    """fmu_src/model/simulation.py (bundled into the FMU) imports no dynamics module, and
    fmu_src/model holds none (tests/handwritten_dynamics.py is the oracle). Mutation: the
    import of dynamics.reduced_terms_trig back in simulation.py: the first assert fails."""
    tree = ast.parse(Path(simulation.__file__).read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert not any(m.split(".")[-1] == "dynamics" for m in imported), imported
    assert {"generated_plant", "generated_torque"} <= {
        a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names}
    assert not (Path(simulation.__file__).parent / "dynamics.py").exists()


def test_the_built_version_runs_exactly_at_the_defaults() -> None:
    """FiveBarDAE takes the _built functions while the 21 values are bit for bit the
    defaults, the run-time-p ones otherwise (-0.0 included); at the defaults both give the
    same outputs to round-off. Mutation: the built test reversed in FiveBarDAE.__init__."""
    assert simulation.FiveBarDAE(FiveBarParameters())._plant_outputs \
        is generated_plant.plant_outputs_built
    for p in (FiveBarParameters(m11=0.81), FiveBarParameters(friction12=-0.0)):
        assert simulation.FiveBarDAE(p)._plant_outputs is generated_plant.plant_outputs
    p = FiveBarParameters()
    q = (2.3, 1.1, *kinematics.passive_angles(p, 2.3, 1.1, "up"))
    args = ((0.3, -0.7), values_of(p), sines_and_cosines(q), (0.02, -0.01))
    built = np.concatenate(generated_plant.plant_outputs_built(*args))
    run_time = np.concatenate(generated_plant.plant_outputs(*args))
    assert np.allclose(built, run_time, rtol=1e-13, atol=1e-16)
    assert generated_plant.INSTRUCTIONS[1] < generated_plant.INSTRUCTIONS[0]


def test_the_checked_in_module_is_what_the_generator_writes(tmp_path, monkeypatch) -> None:
    """generated_plant.py's text is what `python -m fmu_src.native.five_bar_torque --python`
    writes from today's fivebar.xml, table and codegen (it cannot go stale). Mutation: one
    character of the checked-in module changed: the comparison fails."""
    from fmu_src.native import five_bar_plant_outputs, five_bar_torque

    checked_in = five_bar_plant_outputs.PYTHON_MODULE
    assert checked_in == Path(generated_plant.__file__).resolve()
    monkeypatch.setattr(five_bar_torque, "PYTHON_MODULE", tmp_path / "generated_torque.py")
    monkeypatch.setattr(five_bar_plant_outputs, "PYTHON_MODULE", tmp_path / "generated_plant.py")
    assert five_bar_torque.main(["--python"]) == 0
    assert (tmp_path / "generated_plant.py").read_text() == checked_in.read_text(), (
        "fmu_src/model/generated_plant.py is stale: regenerate it with "
        f"`{five_bar_torque.REGENERATE}`")


def test_the_plant_fmu_bundles_the_generated_modules(plant_fmu: Path) -> None:
    """The pythonfmu FiveBarPlant.fmu carries generated_plant.py and generated_torque.py
    beside simulation.py. Mutation: build._stage skipping generated_plant.py: the FMU's
    build fails on the import (the fixture errors)."""
    with zipfile.ZipFile(plant_fmu) as z:
        names = z.namelist()
    for module in ("generated_plant.py", "generated_torque.py"):
        bundled = [n for n in names if n.endswith(f"/model/{module}")]
        assert len(bundled) == 1, (module, bundled)
        assert bundled[0].replace(module, "simulation.py") in names


def test_the_generated_module_needs_only_math() -> None:
    """The module imports nothing but math (the FMU's host has no casadi)."""
    tree = ast.parse(Path(generated_plant.__file__).read_text())
    modules = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    modules |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert modules == {"math"}

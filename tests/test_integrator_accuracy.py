"""The plant's integrator: the accuracy it achieves against an independent reference solution
(scipy's DOP853 at 1e-13 on the same ODE, written in numpy in independent_model.py), at
communication steps long enough that the error control, not the step, sets the internal
steps; and that the `tolerance` it is given is the one it works to."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from fmu_helpers import Instance
from independent_model import (
    P_ASYM,
    P_ASYM_FREE,
    PLANT_PARAMETERS_ASYM,
    START_ASYM,
    active_rhs,
    kinetic_energy,
    open_loop_torque,
    passive_angles,
    passive_rates,
)
from scipy.integrate import solve_ivp

from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.simulation import FiveBarDAE

DEFAULT_TOLERANCE = FiveBarDAE(FiveBarParameters()).tolerance


def reference_run(p: FiveBarParameters, step: float, stop: float, free: bool = False
                  ) -> np.ndarray:
    """(th11, th21, w11, w21) at every communication point, by DOP853 at rtol = atol = 1e-13
    with the same torque held over each step."""
    y = np.array(START_ASYM[:4], dtype=float)
    rows = [y]
    for k in range(round(stop / step)):
        tau = (0.0, 0.0) if free else open_loop_torque(k * step)
        sol = solve_ivp(active_rhs(p, tau), (0.0, step), y, method="DOP853", rtol=1e-13,
                        atol=1e-13)
        assert sol.success, sol.message
        y = sol.y[:, -1]
        rows.append(y)
    return np.array(rows)


def plant_run(p: FiveBarParameters, step: float, stop: float, tolerance: float | None = None,
              free: bool = False) -> np.ndarray:
    dae = FiveBarDAE(p) if tolerance is None else FiveBarDAE(p, tolerance=tolerance)
    dae.initialise(*START_ASYM)
    rows = [dae.state]
    for k in range(round(stop / step)):
        dae.step(*((0.0, 0.0) if free else open_loop_torque(k * step)), step)
        rows.append(dae.state)
    return np.array(rows)


@pytest.fixture(scope="module")
def reference() -> np.ndarray:
    return reference_run(P_ASYM, 0.5, 3.0)


def test_default_tolerance_reaches_the_reference_solution(reference) -> None:
    """Measured: 4.2e-10 at the default 1e-10 after 3 s of 0.5 s steps (the state moves by
    3 rad); an integrator at 1000 x its tolerance gives 3.9e-7."""
    states = plant_run(P_ASYM, 0.5, 3.0)
    assert np.max(np.abs(states[-1] - states[0])) > 1.0  # it really moved
    assert np.max(np.abs(states - reference)) < 20 * DEFAULT_TOLERANCE


@pytest.mark.parametrize("tolerance", [1e-6, 1e-8, 1e-12])
def test_the_tolerance_parameter_is_the_one_honoured(reference, tolerance) -> None:
    """The error follows the tolerance it is given, over six decades (measured: about
    4 x tolerance after 3 s); an integrator working to another tolerance misses either bound."""
    error = np.max(np.abs(plant_run(P_ASYM, 0.5, 3.0, tolerance) - reference))
    assert error < 20 * tolerance
    assert error > 0.05 * tolerance  # not working to a much tighter one either


# held torques that jump between long communication steps, as a sample-and-hold controller
# gives: the internal step carried over from the coast is far too long for the first step
# under torque, and only the error control's rejection keeps the accuracy
JUMPS = [((0.0, 0.0), 1.0), ((0.08, -0.06), 0.2), ((0.0, 0.0), 1.0), ((-0.08, 0.06), 0.2),
         ((0.0, 0.0), 1.0)]


@pytest.mark.parametrize("tolerance", [1e-8, DEFAULT_TOLERANCE, 1e-12])
def test_steps_over_the_tolerance_are_rejected_when_the_torque_jumps(tolerance) -> None:
    """Measured: 2.8 x tolerance after the jumps, 4 rejected steps; accepting steps up to
    1e4 x over the tolerance gives 2.3e-8 at the default 1e-10 (3.6e-6 at 1e-8)."""
    dae = FiveBarDAE(P_ASYM, tolerance=tolerance)
    dae.initialise(*START_ASYM)
    y, worst = np.array(dae.state), 0.0
    for tau, step in JUMPS:
        dae.step(*tau, step)
        y = solve_ivp(active_rhs(P_ASYM, tau), (0.0, step), y, method="DOP853", rtol=1e-13,
                      atol=1e-13).y[:, -1]
        worst = max(worst, float(np.max(np.abs(np.array(dae.state) - y))))
    assert worst < 20 * tolerance
    assert dae.rejected_steps > 0  # the situation this test is about did arise


def test_the_plant_fmu_integrates_to_its_tolerance_parameter(plant_fmu: Path, reference):
    """The `tolerance` FMU parameter reaches the integrator."""
    errors = {}
    for tolerance in (1e-7, 1e-11):
        plant = Instance(plant_fmu, "tolerance")
        plant.initialise(**PLANT_PARAMETERS_ASYM, tolerance=tolerance)
        rows = [plant.get("theta11", "theta21", "omega11", "omega21")]
        for k in range(6):
            tau = open_loop_torque(k * 0.5)
            plant.set(tau1=tau[0], tau2=tau[1])
            plant.step(0.5)
            rows.append(plant.get("theta11", "theta21", "omega11", "omega21"))
        plant.close()
        errors[tolerance] = np.max(np.abs(np.array(rows) - reference))
    assert errors[1e-11] < 20e-11 and 0.05e-7 < errors[1e-7] < 20e-7


def test_free_motion_at_half_second_steps_conserves_energy_and_the_closure() -> None:
    """No torque, no friction, 20 s in 0.5 s communication steps. Measured drift 6.4e-10 at
    the default tolerance (an integrator at 1000 x its tolerance: 6.2e-7)."""
    p = P_ASYM_FREE
    dae = FiveBarDAE(p)
    dae.initialise(*START_ASYM)
    e0 = dae.outputs()["kinetic_energy"]
    worst = 0.0
    for _ in range(40):
        dae.step(0.0, 0.0, 0.5)
        o = dae.outputs()
        worst = max(worst, abs(o["kinetic_energy"] / e0 - 1.0))
        assert max(abs(o[n]) for n in ("constraint_x", "constraint_y", "constraint_vx",
                                       "constraint_vy")) < 1e-14
        # the energy the plant reports is the one of its state (independent formula)
        q = tuple(o[n] for n in ("theta11", "theta21", "theta12", "theta22"))
        w = (o["omega11"], o["omega21"], *passive_rates(p, q, o["omega11"], o["omega21"]))
        assert o["kinetic_energy"] == pytest.approx(kinetic_energy(p, q, w), rel=1e-12)
    assert abs(dae.state[0] - START_ASYM[0]) > 1.0
    assert worst < 5e-9


def test_long_and_short_communication_steps_agree() -> None:
    """The same held torque over 0.5 s, given as one step or as 500: the same motion."""
    coarse = plant_run(P_ASYM, 0.5, 3.0)
    dae = FiveBarDAE(P_ASYM)
    dae.initialise(*START_ASYM)
    fine = [dae.state]
    for k in range(6):
        tau = open_loop_torque(k * 0.5)
        for _ in range(500):
            dae.step(*tau, 1e-3)
        fine.append(dae.state)
    assert np.max(np.abs(np.array(fine) - coarse)) < 20 * DEFAULT_TOLERANCE


def test_the_reference_solution_is_itself_consistent() -> None:
    """The independent ODE keeps the closure by construction; check it and the solution's
    convergence (1e-13 against 1e-12), so that the bounds above measure the plant."""
    tight = reference_run(P_ASYM, 0.5, 1.0)
    y = np.array(START_ASYM[:4], dtype=float)
    loose = [y]
    for k in range(2):
        sol = solve_ivp(active_rhs(P_ASYM, open_loop_torque(k * 0.5)), (0.0, 0.5), y,
                        method="DOP853", rtol=1e-12, atol=1e-12)
        y = sol.y[:, -1]
        loose.append(y)
    assert np.max(np.abs(np.array(loose) - tight)) < 1e-11
    th12, th22 = passive_angles(P_ASYM, *tight[-1][:2])
    assert math.sin(th22 - th12) > 0.1  # still in the 'up' assembly, clear of singularity

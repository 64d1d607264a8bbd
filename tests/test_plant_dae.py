"""The plant's DAE integrator in-process: invariants, step independence, singularity."""

import math

import pytest

from fmu_src.model.errors import ModelError, SingularConfiguration
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.simulation import FiveBarDAE

PAPER_START = (2.3, 1.1, 0.0, 0.0, 0.7, 1.9)


def fold(dae: FiveBarDAE, h: float = 1e-3) -> None:
    """20 s of the open-loop torque 0.01 [sin t, -cos t], which folds the chains."""
    for k in range(round(20.0 / h)):
        t = k * h
        dae.step(0.01 * math.sin(t), -0.01 * math.cos(t), h)


def test_friction_dissipates_exactly_the_power_it_takes() -> None:
    """T(t) - T(0) = -integral of each joint's f (its own rate)^2 (trapezoid), friction on
    all joints: the passive hinges' on w12 - w11, w22 - w21."""
    p = FiveBarParameters(friction11=0.002, friction21=0.001, friction12=0.0005,
                          friction22=0.0007)
    dae = FiveBarDAE(p)
    dae.initialise(2.3, 1.1, 0.1, -0.1, 0.7, 1.9)
    h, dissipated = 1e-3, 0.0

    def loss() -> float:
        o = dae.outputs()
        return (p.friction11 * o["omega11"] ** 2 + p.friction21 * o["omega21"] ** 2
                + p.friction12 * (o["omega12"] - o["omega11"]) ** 2
                + p.friction22 * (o["omega22"] - o["omega21"]) ** 2)

    t0 = dae.outputs()["kinetic_energy"]
    for _ in range(2000):
        before = loss()
        dae.step(0.0, 0.0, h)
        dissipated += 0.5 * h * (before + loss())
    t1 = dae.outputs()["kinetic_energy"]
    assert t1 < t0
    assert abs((t0 - t1) - dissipated) < 1e-6 * dissipated


def test_initialisation_reports_mode_and_how_far_guesses_moved() -> None:
    dae = FiveBarDAE(FiveBarParameters())
    report = dae.initialise(*PAPER_START)
    assert report.mode == "up"
    assert report.moved12 == pytest.approx(0.674, abs=1e-3)
    assert "up" in report.message() and "moved by" in report.message()
    down = FiveBarDAE(FiveBarParameters()).initialise(2.3, 1.1, 0, 0, -1.1, -1.8)
    assert down.mode == "down"


def test_folding_motion_stops_at_the_branch_point_with_a_clear_error() -> None:
    """tau = 0.01 [sin t, -cos t] folds the chains onto each other near 6.3 s."""
    dae = FiveBarDAE(FiveBarParameters())
    dae.initialise(*PAPER_START)
    with pytest.raises(SingularConfiguration, match="branch point") as info:
        fold(dae)
    assert 5.0 < dae.time < 7.0
    assert "singularity_threshold" in str(info.value)
    # the state was left at the start of the failed step: still a consistent assembly
    o = dae.outputs()
    assert abs(o["constraint_x"]) < 1e-12 and o["singularity_measure"] > 0.0


def test_non_finite_torque_and_bad_settings_are_refused() -> None:
    dae = FiveBarDAE(FiveBarParameters())
    dae.initialise(*PAPER_START)
    with pytest.raises(ModelError, match="tau2"):
        dae.step(0.0, math.inf, 1e-3)
    with pytest.raises(ModelError, match="tolerance"):
        FiveBarDAE(FiveBarParameters(), tolerance=-1.0)
    with pytest.raises(ModelError, match="theta12_start"):
        FiveBarDAE(FiveBarParameters()).initialise(2.3, 1.1, 0, 0, math.nan, 1.9)


def test_the_start_takes_the_assembly_nearest_the_guesses() -> None:
    """Plain Newton from these guesses lands on the far 'up' assembly (2.5 rad away); the
    'down' one is 0.84 rad away and is the one docs/method.md asks for."""
    report = FiveBarDAE(FiveBarParameters()).initialise(2.3, 1.1, 0, 0, -1.1, -0.942)
    assert report.mode == "down"
    assert report.moved12 + report.moved22 < 0.9


def test_a_step_at_the_singularity_fails_in_bounded_work() -> None:
    """With the smallest allowed threshold the step-size floor ends the step (no hang, no
    acceptance of steps that miss the tolerance); a zero threshold is refused."""
    with pytest.raises(ModelError, match="singularity_threshold"):
        FiveBarDAE(FiveBarParameters(), singularity_threshold=0.0)
    dae = FiveBarDAE(FiveBarParameters(), singularity_threshold=1e-6)
    dae.initialise(*PAPER_START)
    with pytest.raises(SingularConfiguration, match="singularity"):
        fold(dae)
    assert 6.0 < dae.time < 6.5
    assert abs(dae.outputs()["constraint_x"]) < 1e-12  # still at the start of the failed step


def test_unequal_distal_links_meet_a_parallel_singularity_not_the_branch_point() -> None:
    """With l22 != l12 the elbows can never coincide; the folding motion ends where the distal
    links align, and the message says which singularity it is."""
    dae = FiveBarDAE(FiveBarParameters(l22=0.14))
    dae.initialise(*PAPER_START)
    with pytest.raises(SingularConfiguration, match="parallel singularity") as info:
        fold(dae)
    assert "branch point" not in str(info.value)
    assert 1.0 < dae.time < 20.0

"""Feasibility of a whole reference before anything runs (`fivebar run`, `fivebar design`).

A path is feasible when every point of it is reachable in the fixed working and assembly
modes, the parallel-singularity measure stays above the controller's threshold by a margin,
and the torque the inverse dynamics needs along the desired motion stays within the actuator
limit (the controller's tau_max; 0 means no limit). A failing path raises with the place:
"waypoint 3 (t = 2.5 s, x = 0.31 m, y = 0.05 m) is outside the workspace of chain 2", "at
t = 1.2 s the torque on tau2 would be 3.1 N.m, above its limit 2".

`check_torques` is robot-agnostic (the desired motion and the inverse dynamics are passed
in); `check_fivebar_reference` binds it and the reachability checks to the five-bar.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

from . import reference, reference_parameters
from .control import Gains, computed_torque
from .errors import InvalidParameter
from .parameters import PARAMETER_NAMES, FiveBarParameters

# on top of the controller's singularity_threshold: tracking errors move the robot off the
# path, and the plant warns below 0.05 (docs/method.md section 2)
SINGULARITY_MARGIN = 0.05
CIRCLE_SAMPLES = 720  # one revolution, as check_reference_reachable samples it


class TorqueLimitExceeded(InvalidParameter):
    """The desired motion needs more torque than the actuators give."""


def check_torques(
    samples: Iterable[float],
    desired: Callable[[float], tuple],
    inverse_dynamics: Callable[[tuple, tuple, tuple], Sequence[float]],
    limits: Sequence[float],
    names: Sequence[str],
) -> None:
    """The worst |tau_k| / limit_k over the sampled times must not exceed 1 (limit 0: none).

    `desired(t)` -> (q, q', q'') of the actuated joints, `inverse_dynamics(q, q', q'')` ->
    torques; both are the robot's."""
    over = []
    for t in samples:
        tau = inverse_dynamics(*desired(t))
        for k, (value, limit) in enumerate(zip(tau, limits, strict=True)):
            if limit > 0.0 and abs(value) > limit:
                over.append((abs(value) / limit, t, k, value))
    if over:
        # the first (in time, then joint) of the peaks equal to round-off: a symmetric path's
        # peaks on two joints tie, and which is an ulp larger is no property of the path
        top = max(r for r, _, _, _ in over)
        _, t, k, value = next(w for w in over if w[0] >= top * (1.0 - 1e-12))
        raise TorqueLimitExceeded(
            f"at t = {t:.4g} s the torque on {names[k]} would be {value:.3g} N.m, above its "
            f"limit {limits[k]:g} N.m (the worst point of the path); slow the path down or "
            "raise tau_max")


def reference_samples(kind: str, ref) -> list[float]:
    """The times at which a path is checked: one revolution of a circle, every waypoint and
    64 points per segment of a waypoint path."""
    if kind == "circle":
        if ref.angular_rate == 0.0:
            return [0.0]
        period = 2.0 * math.pi / abs(ref.angular_rate)
        return [period * k / CIRCLE_SAMPLES for k in range(CIRCLE_SAMPLES + 1)]
    return [t for t, _ in ref.sample_times()]


def check_fivebar_reference(values: dict[str, Any]) -> str | None:
    """Check the reference the parameter `values` of a controller or trajectory FMU describe
    (every reference parameter, the geometry, the modes, singularity_threshold, tau_max);
    returns its kind, or None for 'external' (whose reference another instance makes).

    Raises UnreachablePose, SingularConfiguration or InvalidParameter (TorqueLimitExceeded)
    naming the place."""
    p = FiveBarParameters(**{n: float(values[n]) for n in PARAMETER_NAMES})
    circle = reference.CircleReference(
        **{n: float(values[n]) for n in ("center_x", "center_y", "radius", "angular_rate",
                                         "phase")})
    kind, ref = reference_parameters.reference_from_values(values, circle)
    if ref is None:
        return None
    threshold = float(values.get("singularity_threshold", 1e-3))
    margined = dict(values, singularity_threshold=threshold + SINGULARITY_MARGIN)
    mode = reference_parameters.check_reference(p, kind, ref, margined)
    if mode != values["assembly_mode"]:
        raise InvalidParameter(
            f"working modes ({values['working_mode1']}, {values['working_mode2']}) put the "
            f"reference in assembly mode '{mode}' but assembly_mode = "
            f"'{values['assembly_mode']}'; make them agree")
    tau_max = float(values.get("tau_max", 0.0))
    if tau_max > 0.0:
        modes = (values["working_mode1"], values["working_mode2"])
        check_torques(
            reference_samples(kind, ref),
            lambda t: reference.desired_active(p, ref, t, *modes),
            lambda q, w, a: computed_torque(p, Gains(), q, w, q, w, a, mode, 0.0,
                                            threshold).tau,
            (tau_max, tau_max), ("tau1", "tau2"))
    return kind

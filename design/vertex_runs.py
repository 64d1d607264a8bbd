"""What the robust design asks of the co-simulation at the vertices of the parameter box: the
record of one run, and the runner's signature.

The runner itself co-simulates through the master, a layer the design stage does not import
(docs/layers.md): it is cosim/pipeline/robust_vertices.py, and reaches the design stage as
`design.api.design(config, vertex_runner=...)` (the command line passes it).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fmu_src.model.parameters import FiveBarParameters


@dataclass(frozen=True)
class VertexRun:
    """One co-simulated plant of the box: its relative errors and what was measured."""

    d: tuple[float, ...]
    plant: dict[str, float]
    max_error: float  # max |e|_2 on the settle window [rad]
    max_error_rate: float  # max |e'_k| on the window [rad/s]
    max_error_component: float  # max |e_k| on the window [rad]
    peak_torque: float  # max |tau_k| over the whole run [N.m]
    window: tuple[float, float]
    failure: str | None = None  # the run itself failed (the message)
    settle_peak_torque: float = float("nan")  # max |tau_k| on the settle window [N.m]
    # the uncertain parameters as both instances report them after initialisation
    # (fmi2GetReal), "plant.NAME" and "controller.NAME": the plant must hold the vertex's
    # values, the controller the nominal model
    received: dict[str, float] | None = None
    # (min, max) of each input the controller drives the plant with (the five-bar's tau_k, a
    # robot's actuator controls) over the whole run and on the settle window
    input_range: tuple[tuple[float, float], ...] | None = None
    settle_input_range: tuple[tuple[float, float], ...] | None = None


class RunVertices(Protocol):
    """Co-simulate the gains on every plant of `vertices` (rows of relative errors d over
    `names` from `nominal`: the five-bar's parameters, or a robot's `parameters(model)`);
    extra: more `--set`-style assignments for every run (e.g. 'controller.tau_max=0.1')."""

    def __call__(self, kp: np.ndarray, kv: np.ndarray, names: tuple[str, ...],
                 vertices: np.ndarray, nominal: FiveBarParameters | Mapping[str, float], *,
                 ki: np.ndarray | None = None, extra: tuple[str, ...] = ()) -> list[VertexRun]:
        ...


# Called once, before the design's solve (it finds or builds the FMUs the runs need, so a
# missing tool is said before minutes of solving); returns the runner for the vertices.
VertexRunner = Callable[[], RunVertices]

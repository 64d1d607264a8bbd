"""The robot robust design's certified bound checked by co-simulation, as the five-bar's
(design/robust_design.py, docs/robust.md section 6): the designed gains in closed loop with
perturbed plants through the master, measured on the default scenario's settle window.

Which plants (`run_points`): the nominal one, then every vertex of the parameter box when it
has at most N_RUNS of them (2^p for p uncertain parameters: the five-bar's rule); above
that, N_RUNS parameter sets: first those at which the mismatch grid found each Delta entry's
smallest and largest value, ||Delta||_2's and |w|'s largest (the entry-wise extremes,
design/robot_mismatch.py `extreme_points`), then distinct vertices drawn with RUN_SEED.

Each run is the robot's default scenario (its plant's `plant.NAME` at the point, the
controller keeping the file's model and running the designed Kp, Kv, Ki and the circle the
design was made on); the runner is given by the layer above
(cosim/pipeline/robust_vertices.py `robot_vertex_runner`: native FMUs, or pythonfmu without
a C compiler), since the design stage does not import the master (docs/layers.md).
Checked (design/robust_verify.py check_vertex_runs, the five-bar's function): no run failed,
the plant instance holds the point and the controller the nominal model, the error stays in
the error box on the window and max |e|_2 there within the certified bound; then no control
clipped at its ctrlrange on the window (design/robot_torque.py). A failure fails the
verification: DesignRejected, exit 3, nothing written.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from fmu_src.robot.interface import actuator_names
from fmu_src.robot.model import RobotModel, parameters

from .robot_mismatch import RobotMismatch
from .robot_reference import Circle
from .robot_torque import ctrlranges
from .robust_verify import check_vertex_runs, vertex_name
from .verify import Verification
from .vertex_runs import RunVertices, VertexRun

N_RUNS = 16  # perturbed plants co-simulated at most (besides the nominal one)
RUN_SEED = 2026

# given the robot file, finds (or builds) its FMUs and returns the runner (called before
# the design's solve, so a build that cannot be made is said before the work)
RobotRunner = Callable[[Path], RunVertices]


def run_points(mismatch: RobotMismatch, count: int = N_RUNS, seed: int = RUN_SEED
               ) -> tuple[np.ndarray, str]:
    """Rows of relative errors d (the first the nominal plant, d = 0) and what they are."""
    box = mismatch.box
    p = len(box.names)
    nominal = np.zeros((1, p))
    vertices = box.vertices()
    if len(vertices) <= count:
        return np.vstack([nominal, vertices]), (
            f"the nominal plant and the {len(vertices)} vertices of the parameter box")
    rows = [tuple(r) for r in (mismatch.extreme_points if mismatch.extreme_points is not None
                               else np.zeros((0, p)))][:count]
    n_extreme = len(rows)
    rng = np.random.default_rng(seed)
    while len(rows) < count:
        d = tuple(float(x) for x in np.where(rng.random(p) < 0.5, -1.0, 1.0) * box.bounds)
        if d not in rows:
            rows.append(d)
    return np.vstack([nominal, np.array(rows)]), (
        f"the nominal plant, the {n_extreme} parameter sets where the grid's Delta entries, "
        f"||Delta||_2 and |w| are extreme and {count - n_extreme} random vertices of the "
        f"parameter box (seed {seed}; it has {len(vertices)})")


def point_name(r: VertexRun) -> str:
    """'nominal', or each parameter's relative error: 'platform.mass -10%'."""
    if not any(r.d):
        return "nominal"
    return ", ".join(f"{n} {100 * dk:+.4g}%" for n, dk in zip(r.plant, r.d, strict=True))


def circle_assignments(circle: Circle) -> tuple[str, ...]:
    """The controller's circle the design was made on, for every run."""
    return tuple(f"controller.{n}={float(v)!r}" for n, v in (
        ("center_x", circle.center_x), ("center_y", circle.center_y),
        ("radius", circle.radius), ("rate", circle.rate), ("phase", circle.phase)))


def run_and_check(run_vertices: RunVertices, model: RobotModel, mismatch: RobotMismatch,
                  circle: Circle, values: dict[str, np.ndarray], bound: float | None,
                  verification: Verification) -> tuple[list[VertexRun], str]:
    """The co-simulations (module docstring), their checks added to `verification`."""
    points, which = run_points(mismatch)
    runs = run_vertices(values["Kp"], values["Kv"], mismatch.box.names, points,
                        parameters(model), ki=values.get("Ki"),
                        extra=circle_assignments(circle))
    check_vertex_runs(verification, runs, bound, mismatch)
    if verification.passed:
        check_run_controls(verification, model, runs)
    return runs, which


def check_run_controls(v: Verification, model: RobotModel, runs: list[VertexRun]) -> None:
    """No actuator's control at its ctrlrange on the settle window (the controller clips
    there, and the certificate assumes no saturation)."""
    limits = ctrlranges(model)
    for i, r in enumerate(runs):
        for name, lim, (lo, hi) in zip(actuator_names(model), limits, r.settle_input_range,
                                       strict=True):
            if lim is not None and (lo <= lim[0] or hi >= lim[1]):
                v.add("controls within ctrlrange on the window", False, max(abs(lo), abs(hi)),
                      f"run {i} ({vertex_name(r)}): on [{r.window[0]:g}, {r.window[1]:g}] s "
                      f"{name} reaches its ctrlrange [{lim[0]:g}, {lim[1]:g}] ({lo:.4g} .. "
                      f"{hi:.4g}, clipped): the certificate assumes no saturation there")
                return
    v.add("controls within ctrlrange on the window", True, None,
          f"{len(runs)} plants: no control clipped on the window")


def runs_record(runs: list[VertexRun], which: str, backend: str, bound: float | None,
                model: RobotModel) -> dict:
    names = actuator_names(model)
    worst = max(runs, key=lambda r: r.max_error)
    return {
        "plants": which, "fmus": backend, "certified_bound_rad": bound,
        "window_s": list(worst.window), "worst_max_error_rad": worst.max_error,
        "worst_plant": worst.plant, "ctrlrange": dict(zip(names, ctrlranges(model),
                                                          strict=True)),
        "runs": [{"d": list(r.d), "plant": r.plant, "plant_received": r.received,
                  "max_error_rad": r.max_error,
                  "max_error_component_rad": r.max_error_component,
                  "max_error_rate_rad_s": r.max_error_rate,
                  "controls": None if r.input_range is None else {
                      n: {"run": list(a), "window": list(b)} for n, a, b in
                      zip(names, r.input_range, r.settle_input_range, strict=True)},
                  "failure": r.failure} for r in runs]}


def runs_report(runs: list[VertexRun], which: str, backend: str, bound: float | None,
                model: RobotModel) -> list[str]:
    """Per run: the measured max |e|_2 on the window against the certified bound, and the
    peak control per actuator against its ctrlrange."""
    names, limits = actuator_names(model), ctrlranges(model)
    w = runs[0].window
    lines = [f"  co-simulated ({backend} FMUs, {len(runs)} plants: {which}); max |e|_2 on "
             f"[{w[0]:g}, {w[1]:g}] s" + ("" if bound is None else
                                          f" against the certified {bound:.4g} rad") + ":"]
    for r in runs:
        if r.failure is not None:
            lines.append(f"    {point_name(r)}: the run failed: {r.failure}")
            continue
        peaks = []
        for n, lim, (lo, hi), (wlo, whi) in zip(names, limits, r.input_range,
                                                r.settle_input_range, strict=True):
            clip = lim is not None and (lo <= lim[0] or hi >= lim[1])
            peaks.append(f"|{n}| {max(abs(lo), abs(hi)):.3g}"
                         + ("" if lim is None else f"/{min(abs(lim[0]), abs(lim[1])):g}")
                         + (" clipped" + ("" if wlo > lim[0] and whi < lim[1] else
                                          " on the window") if clip else ""))
        verdict = "" if bound is None else ("  within" if r.max_error <= bound else "  EXCEEDS")
        lines.append(f"    {point_name(r)}: {r.max_error:.3g} rad{verdict}; peak "
                     + ", ".join(peaks))
    return lines

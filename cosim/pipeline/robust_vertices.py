"""The nonlinear closed loop at the vertices of the parameter box (docs/robust.md, section 5).

Each vertex is one run of the shipped paper scenario through the co-simulation master
(`cosim.Execution` as `cosim.runner.run` drives it, but with no log, summary or progress
observer: one observer recording the four variables measured), with the native FMUs of the
per-user cache. The plant gets the vertex's masses and inertias (`plant.NAME` overrides),
the controller keeps the nominal model and runs the gains under test (`controller.Kp[i,j]`,
`Kv[i,j]` overrides). Measured on the scenario's settle window [settle_time, stop_time]:
max |e|_2, whether the error stays in the error box (the certificate's precondition); the
peak |tau_k| over the whole run and on the window; and the uncertain parameters as the plant
and the controller instances report them (the plant must hold the vertex, the controller
the nominal model: the check that the perturbation reached the plant).

Any robot file (issue 17) is run by the same functions on its own default scenario (the
cached `<Model>Plant`, `<Model>Controller` FMUs connected by name, cosim/pipeline/
designed_fmus.py): `robot_vertex_runner(R.xml)`, its plant's parameters (`plant.payload.mass`)
perturbed, the controller keeping the file's, its `error_<joint>` and actuator outputs
recorded; native FMUs, or the pythonfmu ones (said, and slower) without a C compiler.

It sits above both the design stage and the master (docs/layers.md): the design stage asks
for these runs through the runner it is given (`vertex_runner`, design/vertex_runs.py), so
it never imports the master.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing
import sys
from collections.abc import Callable, Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.observers import Observer
from design.vertex_runs import RunVertices, VertexRun
from fmu_src.model.parameters import FiveBarParameters

PROJECT = Path(__file__).resolve().parents[2]
SCENARIO = PROJECT / "cosim" / "scenarios" / "paper.toml"
# what the master observes without a log (the summary's variables); e' is the central
# difference of e (O(h^2), ample for the error-box check)
RECORDED = ("controller.error1", "controller.error2", "controller.tau1", "controller.tau2")


@dataclass(frozen=True)
class Recorded:
    """The variables a run records: the actuated joints' errors, then the inputs the
    controller drives the plant with (the five-bar's torques, a robot's actuator controls)."""

    errors: tuple[str, ...]
    inputs: tuple[str, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return self.errors + self.inputs


FIVEBAR = Recorded(RECORDED[:2], RECORDED[2:])


def native_fmu_dir() -> Path:
    """The cached native FMUs (built on first use; progress goes to stderr)."""
    from cosim.errors import CosimError
    from design.errors import SpecificationError

    from .designed_fmus import ensure_fmus

    try:
        with contextlib.redirect_stdout(sys.stderr):
            return ensure_fmus(say=lambda s: print(f"fivebar design: {s}", file=sys.stderr),
                               native=True)
    except CosimError as exc:  # e.g. no C compiler: say so, exit 2, nothing written
        raise SpecificationError(
            f"the robust verification co-simulates with the native FMUs, which could not be "
            f"built: {exc}") from None


class _FourValues(Observer):
    """What MemoryRecorder does for the recorded variables (the five-bar's four RECORDED):
    t and their columns of each block of points (the master's compiled core hands them over
    many steps at a time)."""

    def __init__(self, names: tuple[str, ...] = (), recorded: tuple[str, ...] = RECORDED
                 ) -> None:
        self.blocks: list[np.ndarray] = []
        self.names = names
        self.recorded = recorded
        self.received: dict[str, float] = {}

    def simulation_initialized(self, execution) -> None:
        self.received = {f"{inst}.{n}": float(execution.parameter_values[inst][n])
                         for inst in ("plant", "controller") for n in self.names}
        alg = execution.algorithm
        # "controller.error_a1", "plant.payload.mass": the instance, then the variable
        self._columns = [alg.offsets[n.split(".", 1)[0]]
                         + alg.index[n.split(".", 1)[0]][n.split(".", 1)[1]]
                         for n in self.recorded]

    def steps_complete(self, k0: int, t: np.ndarray, rows: np.ndarray) -> None:
        block = np.empty((len(t), 1 + len(self._columns)))
        block[:, 0] = t
        block[:, 1:] = rows[:, self._columns]
        self.blocks.append(block)

    @property
    def rows(self) -> np.ndarray:
        return (np.concatenate(self.blocks) if self.blocks
                else np.empty((0, 1 + len(self.recorded))))


def _assignments(kp: np.ndarray, kv: np.ndarray, plant: dict[str, float],
                 ki: np.ndarray | None = None) -> list[str]:
    out = [f"plant.{n}={v!r}" for n, v in plant.items()]
    gains = (("Kp", kp), ("Kv", kv)) + ((("Ki", ki),) if ki is not None else ())
    n = np.asarray(kp).shape[0]  # actuated joints: 2 for the five-bar
    for name, m in gains:
        out += [f"controller.{name}[{i + 1},{j + 1}]={float(m[i][j])!r}"
                for i in range(n) for j in range(n)]
    return out


def run_vertex(fmu_dir: Path, kp: np.ndarray, kv: np.ndarray, plant: dict[str, float],
               d: tuple[float, ...], ki: np.ndarray | None = None,
               extra: tuple[str, ...] = (), scenario_path: Path = SCENARIO,
               recorded: Recorded = FIVEBAR) -> VertexRun:
    """The scenario (the paper's; a robot's default one) with this plant and these gains,
    measured on its settle window."""
    from cosim.errors import CosimError
    from cosim.execution import Execution
    from cosim.scenario import load_scenario, with_overrides
    from cosim.system import build_system, open_archives

    scenario = with_overrides(load_scenario(scenario_path, fmu_dir=fmu_dir),
                              _assignments(kp, kv, plant, ki) + list(extra))
    settle = float(scenario.summary.get("settle_time", 0.5 * scenario.stop_time))
    window = (settle, scenario.stop_time)
    recorder = _FourValues(tuple(plant), recorded.names)
    try:
        observed = {tuple(n.split(".", 1)) for n in recorded.names}
        plan = build_system(scenario, open_archives(scenario), observe_all=False,
                            observed=observed)
        result = Execution(scenario, plan, [recorder], log_printer=None).run()
        failure = None if result.error is None else str(result.error)
    except CosimError as exc:
        failure = str(exc)
    if failure is not None:
        nan = float("nan")
        return VertexRun(d, plant, nan, nan, nan, nan, window, failure,
                         received=recorder.received or None)
    rows = np.array(recorder.rows)
    ne = len(recorded.errors)
    t, e, tau = rows[:, 0], rows[:, 1:1 + ne], rows[:, 1 + ne:]
    late = t >= settle - 1e-9
    ed = np.gradient(e, t, axis=0)

    def ranges(x: np.ndarray) -> tuple[tuple[float, float], ...]:
        return tuple((float(lo), float(hi)) for lo, hi in zip(x.min(axis=0), x.max(axis=0),
                                                               strict=True))

    return VertexRun(d, plant, float(np.max(np.linalg.norm(e[late], axis=1))),
                     float(np.max(np.abs(ed[late]))), float(np.max(np.abs(e[late]))),
                     float(np.max(np.abs(tau))), window,
                     settle_peak_torque=float(np.max(np.abs(tau[late]))),
                     received=recorder.received, input_range=ranges(tau),
                     settle_input_range=ranges(tau[late]))


def _run_packed(args) -> VertexRun:
    return run_vertex(*args)


def run_vertices(kp: np.ndarray, kv: np.ndarray, names: tuple[str, ...],
                 vertices: np.ndarray, nominal: FiveBarParameters | Mapping[str, float],
                 workers: int | None = None, ki: np.ndarray | None = None,
                 extra: tuple[str, ...] = (), fmu_dir: Path | None = None,
                 scenario_path: Path = SCENARIO, recorded: Recorded = FIVEBAR
                 ) -> list[VertexRun]:
    """Every vertex (rows of relative errors d over `names` from `nominal`: the five-bar's
    parameters, or a robot's `parameters(model)`), on as many processes as there are cores
    (each run is independent: its own FMU instances); extra: more `--set`-style assignments
    for every run (e.g. 'controller.tau_max=0.1'); fmu_dir: the native FMUs, if already
    found; scenario_path, recorded: the scenario run and what it records (default the
    paper's)."""
    from cosim.runner import cores_available

    fmu_dir = fmu_dir or native_fmu_dir()

    def value(name: str) -> float:
        return nominal[name] if isinstance(nominal, Mapping) else getattr(nominal, name)

    jobs = []
    for d in vertices:
        plant = {n: value(n) * (1.0 + float(dk)) for n, dk in zip(names, d, strict=True)}
        jobs.append((fmu_dir, np.asarray(kp), np.asarray(kv), plant, tuple(map(float, d)),
                     None if ki is None else np.asarray(ki), tuple(extra), scenario_path,
                     recorded))
    workers = min(workers or cores_available(), len(jobs))
    if workers <= 1:
        return [_run_packed(j) for j in jobs]
    context = multiprocessing.get_context("fork")  # the workers inherit the loaded modules
    with ProcessPoolExecutor(workers, mp_context=context) as pool:
        return list(pool.map(_run_packed, jobs, chunksize=max(1, len(jobs) // (4 * workers))))


def vertex_runner() -> RunVertices:
    """The runner `design.api.design(config, vertex_runner=...)` is given: finds (or builds)
    the native FMUs now, when the design stage asks before its solve (a missing compiler is
    said before minutes of solving), and co-simulates the vertices with them later."""
    return functools.partial(run_vertices, fmu_dir=native_fmu_dir())


# ---------------------------------------------------------------------------- any robot
def robot_fmu_dir(robot: Path, say: Callable[[str], None]) -> tuple[Path, str]:
    """The cached FMUs of the robot file and their back-end: native, else (no C compiler)
    the pythonfmu ones, said; a build that fails otherwise is one line (exit 2)."""
    from cosim.errors import CosimError, MissingToolError
    from design.errors import SpecificationError

    from .designed_fmus import ensure_robot_fmus

    try:
        with contextlib.redirect_stdout(sys.stderr):
            try:
                return ensure_robot_fmus(robot, say, native=True), "native"
            except MissingToolError as exc:
                say(f"no native FMUs ({exc}); the co-simulations use the pythonfmu FMUs, "
                    "about a thousand times slower")
                return ensure_robot_fmus(robot, say, native=False), "pythonfmu"
    except CosimError as exc:
        raise SpecificationError(
            f"the robust verification co-simulates the robot's FMUs, which could not be "
            f"built: {exc}") from None


def robot_recorded(model) -> Recorded:
    """A robot controller's `error_<joint>` (actuated joints, actuator order) and its
    actuator outputs (the controls, ctrlrange-clipped: fmu_src/robot/interface.py)."""
    from fmu_src.robot.interface import actuator_names

    return Recorded(tuple(f"controller.error_{model.joints[k].name}" for k in model.actuated),
                    tuple(f"controller.{n}" for n in actuator_names(model)))


@dataclass(frozen=True)
class RobotRuns:
    """A RunVertices for one robot file: run_vertices on its default scenario."""

    fmu_dir: Path
    recorded: Recorded
    backend: str  # "native" or "pythonfmu"

    def __call__(self, kp, kv, names, vertices, nominal, *, ki=None, extra=()
                 ) -> list[VertexRun]:
        from .designed_fmus import ROBOT_SCENARIO

        return run_vertices(kp, kv, names, vertices, nominal, ki=ki, extra=extra,
                            fmu_dir=self.fmu_dir, scenario_path=self.fmu_dir / ROBOT_SCENARIO,
                            recorded=self.recorded)


def robot_vertex_runner(robot: Path) -> RobotRuns:
    """The runner `design.robot_design.design_robot(..., vertex_runner=...)` is given for a
    robot file: finds (or builds) its FMUs now, before the design's solve."""
    from fmu_src.robot import load_model

    fmu_dir, backend = robot_fmu_dir(Path(robot), lambda s: print(f"fivebar design: {s}",
                                                                  file=sys.stderr))
    return RobotRuns(fmu_dir, robot_recorded(load_model(Path(robot))), backend)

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

It sits above both the design stage and the master (docs/layers.md): the design stage asks
for these runs through the runner it is given (`vertex_runner`, design/vertex_runs.py), so
it never imports the master.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor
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
    """What MemoryRecorder does for the four RECORDED variables: t and their columns of each
    block of points (the master's compiled core hands them over many steps at a time)."""

    def __init__(self, names: tuple[str, ...] = ()) -> None:
        self.blocks: list[np.ndarray] = []
        self.names = names
        self.received: dict[str, float] = {}

    def simulation_initialized(self, execution) -> None:
        self.received = {f"{inst}.{n}": float(execution.parameter_values[inst][n])
                         for inst in ("plant", "controller") for n in self.names}
        alg = execution.algorithm
        self._columns = [alg.offsets[n.split(".")[0]] + alg.index[n.split(".")[0]][n.split(".")[1]]
                         for n in RECORDED]

    def steps_complete(self, k0: int, t: np.ndarray, rows: np.ndarray) -> None:
        block = np.empty((len(t), 1 + len(self._columns)))
        block[:, 0] = t
        block[:, 1:] = rows[:, self._columns]
        self.blocks.append(block)

    @property
    def rows(self) -> np.ndarray:
        return np.concatenate(self.blocks) if self.blocks else np.empty((0, 5))


def _assignments(kp: np.ndarray, kv: np.ndarray, plant: dict[str, float],
                 ki: np.ndarray | None = None) -> list[str]:
    out = [f"plant.{n}={v!r}" for n, v in plant.items()]
    gains = (("Kp", kp), ("Kv", kv)) + ((("Ki", ki),) if ki is not None else ())
    for name, m in gains:
        out += [f"controller.{name}[{i + 1},{j + 1}]={float(m[i][j])!r}"
                for i in range(2) for j in range(2)]
    return out


def run_vertex(fmu_dir: Path, kp: np.ndarray, kv: np.ndarray, plant: dict[str, float],
               d: tuple[float, ...], ki: np.ndarray | None = None,
               extra: tuple[str, ...] = ()) -> VertexRun:
    """The paper scenario with this plant and these gains, measured on its settle window."""
    from cosim.errors import CosimError
    from cosim.execution import Execution
    from cosim.scenario import load_scenario, with_overrides
    from cosim.system import build_system, open_archives

    scenario = with_overrides(load_scenario(SCENARIO, fmu_dir=fmu_dir),
                              _assignments(kp, kv, plant, ki) + list(extra))
    settle = float(scenario.summary.get("settle_time", 0.5 * scenario.stop_time))
    window = (settle, scenario.stop_time)
    recorder = _FourValues(tuple(plant))
    try:
        observed = {tuple(n.split(".", 1)) for n in RECORDED}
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
    t, e, tau = rows[:, 0], rows[:, 1:3], rows[:, 3:5]
    late = t >= settle - 1e-9
    ed = np.gradient(e, t, axis=0)
    return VertexRun(d, plant, float(np.max(np.linalg.norm(e[late], axis=1))),
                     float(np.max(np.abs(ed[late]))), float(np.max(np.abs(e[late]))),
                     float(np.max(np.abs(tau))), window,
                     settle_peak_torque=float(np.max(np.abs(tau[late]))),
                     received=recorder.received)


def _run_packed(args) -> VertexRun:
    return run_vertex(*args)


def run_vertices(kp: np.ndarray, kv: np.ndarray, names: tuple[str, ...],
                 vertices: np.ndarray, nominal: FiveBarParameters,
                 workers: int | None = None, ki: np.ndarray | None = None,
                 extra: tuple[str, ...] = (), fmu_dir: Path | None = None) -> list[VertexRun]:
    """Every vertex (rows of relative errors d over `names`), on as many processes as there
    are cores (each run is independent: its own FMU instances); extra: more `--set`-style
    assignments for every run (e.g. 'controller.tau_max=0.1'); fmu_dir: the native FMUs,
    if already found."""
    from cosim.runner import cores_available

    fmu_dir = fmu_dir or native_fmu_dir()
    jobs = []
    for d in vertices:
        plant = {n: getattr(nominal, n) * (1.0 + float(dk))
                 for n, dk in zip(names, d, strict=True)}
        jobs.append((fmu_dir, np.asarray(kp), np.asarray(kv), plant, tuple(map(float, d)),
                     None if ki is None else np.asarray(ki), tuple(extra)))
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

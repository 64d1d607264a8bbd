"""A study: many runs of one scenario, its parameters varied (`fivebar sweep STUDY.toml`).

The TOML format (cosim/studies/mass_mismatch.toml is the shipped one)::

    scenario = "paper"        # the shipped scenario, or a path to a scenario file
    stop_time = 2.0           # optional override of the scenario's horizon [s]
    settle_time = 1.0         # optional override of the scenario's [summary] settle_time [s]
    step = 1e-3               # optional override of the communication step [s]
    samples = 8               # Monte Carlo samples; without it, the full grid of the lists
    seed = 1                  # the Monte Carlo draws (default 0): same seed, same samples
    relative_to = "controller"  # the instance whose model a "±20%" is relative to
    metrics = ["max_error", "rms_error"]   # reported in the summary and figures (default all)

    [vary]
    "plant.m12" = "±20%"                   # uniform within ±20 % of controller.m12 ("+-20%"
                                           # too; [0, 100) %, as for `fivebar design`)
    "plant.m22" = [1.0, 1.2, 1.4]          # a list (Monte Carlo: one of them, uniformly)
    "controller.Kp[1,1]" = { min = 1.0, max = 4.0 }             # uniform (grid: add num)
    "plant.m11" = { mean = 0.8, std = 0.05, min = 0.7, max = 0.9 }  # normal, bounds redrawn

    [gains]                   # optional: every sample is run with each named gain set
    baseline = "baseline"     # Kp = diag(1.5, 1.5), Kv = diag(2.5, 2.5)
    paper = "paper"           # the paper's LMI gains (section IV)
    designed = {}             # the controller FMU's own gains
    mine = { "Kp[1,1]" = 2.0, "Kv[1,1]" = 3.0 }   # parameters of the controller

Parsing checks the file alone (`load_study`); `check_study` checks it against the FMUs' model
descriptions (every varied name a settable parameter of the right type, a "±%" only on a
name the controller's model also has), so that a bad study is refused before any run starts.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from fmu_src.model.relative import parse_percent, spread_problem

from .errors import ScenarioError
from .scenario import Scenario, load_scenario, read_toml, with_overrides

SHIPPED_SCENARIOS = {"paper": Path(__file__).resolve().parent / "scenarios" / "paper.toml"}
SHIPPED_STUDIES = Path(__file__).resolve().parent / "studies"
METRICS = {  # name: (unit, what); summary.metric_values computes them
    "max_error": ("rad", "max over both joints of |e| from the scenario's settle time on"),
    "rms_error": ("rad", "RMS of e over the run, the worse joint"),
    "final_error": ("rad", "|e| at the last communication point, the worse joint"),
    "peak_torque": ("N.m", "max over both joints of |tau|"),
    "max_closure": ("m", "largest closure residual"),
}
KNOWN_KEYS = {"scenario", "stop_time", "step", "settle_time", "samples", "seed", "relative_to",
              "metrics", "vary", "gains"}
# named gain sets (fmu_src/model/control.py); {} runs the controller FMU's own gains
NAMED_GAINS = ("baseline", "paper")


@dataclass(frozen=True)
class Variation:
    """How one parameter varies: exactly one of values / (low, high) / (mean, std)."""

    name: str  # "instance.parameter", as in [vary]
    values: tuple[float, ...] | None = None  # a list
    low: float | None = None  # a range (uniform, or num points on a grid)
    high: float | None = None
    num: int | None = None
    mean: float | None = None  # a normal distribution, redrawn outside [low, high]
    std: float | None = None
    relative: float | None = None  # "±p%": a fraction p/100 of the model's value

    @property
    def instance(self) -> str:
        return self.name.partition(".")[0]

    @property
    def parameter(self) -> str:
        return self.name.partition(".")[2]


@dataclass(frozen=True)
class Study:
    scenario: Scenario  # the base scenario, stop_time and step applied
    vary: tuple[Variation, ...]
    samples: int | None = None  # None: the full grid
    seed: int = 0
    relative_to: str = "controller"
    metrics: tuple[str, ...] = tuple(METRICS)
    gains: dict[str, tuple[str, ...]] = field(default_factory=dict)  # name: --set assignments
    source: Path | None = None
    scenario_argument: str | None = None  # the study's `scenario` (None: shipped paper)
    scenario_path: Path | None = None  # the scenario file it names

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.vary)


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(f"{what} = {value!r} must be a finite number")
    return float(value)


def parse_variation(name: str, spec: Any, where: str, grid: bool) -> Variation:
    """One [vary] entry; `grid` is true when the study has no `samples` (a full grid)."""
    what = f"{where}[vary] {name!r}"
    instance, dot, parameter = name.partition(".")
    if not dot or not instance or not parameter:
        raise ScenarioError(f"{what}: a varied name is 'instance.parameter', e.g. "
                            "\"plant.m12\"")
    if isinstance(spec, str):
        fraction = parse_percent(spec)
        if fraction is None:
            raise ScenarioError(f"{what} = {spec!r}: a string must be a relative range such "
                                "as \"±20%\" (or \"+-20%\")")
        if not fraction > 0.0:
            raise ScenarioError(f"{what} = {spec!r}: an empty range; give a positive "
                                "percentage")
        problem = spread_problem(fraction)  # the rule of `fivebar design --uncertainty`
        if problem:
            raise ScenarioError(f"{what} = {spec!r}: {problem}")
        if grid:
            raise ScenarioError(f"{what} = {spec!r} is drawn at random: give `samples = N` "
                                "(Monte Carlo), or a grid's points as { min, max, num }")
        return Variation(name, relative=fraction)
    if isinstance(spec, list):
        if not spec:
            raise ScenarioError(f"{what} = []: an empty list; give at least one value")
        # integers stay integers: an Integer parameter is set as one ("3", not "3.0"); a
        # string is kept for check_variables, which knows the parameter's type
        values = tuple(v if isinstance(v, int | str) and not isinstance(v, bool) else
                       _number(v, f"{what} value") for v in spec)
        return Variation(name, values=values)
    if not isinstance(spec, dict):
        raise ScenarioError(f"{what} = {spec!r}: give a list of values, \"±20%\", "
                            "{ min, max } or { mean, std, min, max }")
    unknown = sorted(set(spec) - {"min", "max", "num", "mean", "std"})
    if unknown:
        raise ScenarioError(f"{what}: unknown key(s) {', '.join(unknown)}; expected min, max, "
                            "num (a range) or mean, std, min, max (a normal distribution)")
    low = _number(spec["min"], f"{what} min") if "min" in spec else None
    high = _number(spec["max"], f"{what} max") if "max" in spec else None
    if low is not None and high is not None and not high > low:
        raise ScenarioError(f"{what}: an empty range, min = {low:g} is not below max = "
                            f"{high:g}")
    if "mean" in spec or "std" in spec:
        if "num" in spec or "mean" not in spec or "std" not in spec:
            raise ScenarioError(f"{what}: a normal distribution needs mean and std (and "
                                "optional min, max bounds), no num")
        mean, std = _number(spec["mean"], f"{what} mean"), _number(spec["std"], f"{what} std")
        if not std > 0.0:
            raise ScenarioError(f"{what}: std = {std:g} must be positive")
        if (low is not None and mean < low) or (high is not None and mean > high):
            raise ScenarioError(f"{what}: mean = {mean:g} lies outside its bounds")
        if grid:
            raise ScenarioError(f"{what}: a normal distribution is drawn at random: give "
                                "`samples = N` (Monte Carlo)")
        return Variation(name, low=low, high=high, mean=mean, std=std)
    if low is None or high is None:
        raise ScenarioError(f"{what}: a range needs both min and max")
    num = None
    if "num" in spec:
        num = spec["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 2:
            raise ScenarioError(f"{what}: num = {num!r} must be an integer >= 2 (the grid's "
                                "points, ends included)")
    elif grid:
        raise ScenarioError(f"{what}: a range on a grid needs num = N (its points, ends "
                            "included), or give `samples = N` to draw it at random")
    return Variation(name, low=low, high=high, num=num)


def _parse_gains(data: Any, where: str, relative_to: str) -> dict[str, tuple[str, ...]]:
    from fmu_src.model.control import BASELINE_KP, BASELINE_KV, PAPER_KP, PAPER_KV

    named = {"baseline": (BASELINE_KP, BASELINE_KV), "paper": (PAPER_KP, PAPER_KV)}
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}[gains] must be a table of name = \"baseline\" | "
                            "\"paper\" | { parameters of the controller }")
    gains = {}
    for label, spec in data.items():
        if isinstance(spec, str):
            if spec not in named:
                raise ScenarioError(f"{where}[gains] {label} = {spec!r}: a named gain set is "
                                    f"one of {', '.join(NAMED_GAINS)}; or give a table of the "
                                    "controller's parameters ({} for the FMU's own gains)")
            kp, kv = named[spec]
            gains[label] = tuple(f"{relative_to}.{m}[{i},{j}]={g[i - 1][j - 1]!r}"
                                 for m, g in (("Kp", kp), ("Kv", kv))
                                 for i in (1, 2) for j in (1, 2))
        elif isinstance(spec, dict):
            gains[label] = tuple(
                f"{relative_to}.{key}={_number(value, f'{where}[gains] {label}.{key}')!r}"
                for key, value in spec.items())
        else:
            raise ScenarioError(f"{where}[gains] {label} = {spec!r}: give \"baseline\", "
                                "\"paper\" or a table of the controller's parameters")
    return gains


def parse_study(data: dict[str, Any], path: Path | None = None,
                fmu_dir: Path | None = None, robot_scenario: Path | None = None) -> Study:
    """robot_scenario: a robot's default scenario (`fivebar sweep --robot`) in place of the
    shipped paper scenario."""
    where = f"{path}: " if path else ""
    unknown = sorted(set(data) - KNOWN_KEYS)
    if unknown:
        raise ScenarioError(f"{where}unknown key(s) {', '.join(unknown)}; a study has "
                            f"{', '.join(sorted(KNOWN_KEYS))}")
    name = data.get("scenario", "paper")
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{where}scenario = {name!r}: give \"paper\" or a scenario file's "
                            "path")
    if robot_scenario is not None and name in SHIPPED_SCENARIOS:
        scenario_path = robot_scenario
        data = {**data, "scenario": str(robot_scenario)}  # the file reproductions run
    elif name in SHIPPED_SCENARIOS:
        scenario_path = SHIPPED_SCENARIOS[name]
    else:
        scenario_path = Path(name).expanduser()
        if not scenario_path.is_absolute() and path is not None:
            scenario_path = path.parent / scenario_path
        if not scenario_path.is_file():
            raise ScenarioError(f"{where}scenario = {name!r}: no such file {scenario_path}; "
                                f"give {' or '.join(SHIPPED_SCENARIOS)} or a scenario file's "
                                "path (relative to the study file)")
    times = {}
    for key in ("stop_time", "step"):
        if key in data:
            times[key] = _number(data[key], f"{where}{key}")
    scenario = load_scenario(scenario_path, fmu_dir=fmu_dir)
    scenario = with_overrides(scenario, [], times.get("stop_time"), times.get("step"))
    if "settle_time" in data:  # max_error is taken from here on
        settle = _number(data["settle_time"], f"{where}settle_time")
        if not scenario.start_time <= settle < scenario.stop_time:
            raise ScenarioError(f"{where}settle_time = {settle:g} s must lie in the run, "
                                f"[{scenario.start_time:g}, {scenario.stop_time:g}) s")
        scenario = replace(scenario, summary={**(scenario.summary or {}),
                                              "settle_time": settle})
    samples = data.get("samples")
    if samples is not None and (isinstance(samples, bool) or not isinstance(samples, int)
                                or samples < 1):
        raise ScenarioError(f"{where}samples = {samples!r} must be a positive integer (the "
                            "Monte Carlo draws); leave it out for the full grid")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"{where}seed = {seed!r} must be a non-negative integer")
    relative_to = data.get("relative_to", "controller")
    instances = [s.name for s in scenario.instances]
    if relative_to not in instances:
        raise ScenarioError(f"{where}relative_to = {relative_to!r}: the scenario has no such "
                            f"instance; it has {', '.join(instances)}")
    metrics = data.get("metrics", list(METRICS))
    if not isinstance(metrics, list) or not metrics or any(m not in METRICS for m in metrics):
        raise ScenarioError(f"{where}metrics = {metrics!r}: give a list of "
                            f"{', '.join(METRICS)}")
    vary_data = data.get("vary")
    if not isinstance(vary_data, dict) or not vary_data:
        raise ScenarioError(f"{where}no [vary] table: name at least one parameter to vary, "
                            "e.g. \"plant.m12\" = \"±20%\"")
    vary = tuple(parse_variation(n, s, where, grid=samples is None)
                 for n, s in vary_data.items())
    for v in vary:
        if v.instance not in instances:
            raise ScenarioError(f"{where}[vary] {v.name!r}: the scenario has no instance "
                                f"{v.instance!r}; it has {', '.join(instances)}")
    gains = _parse_gains(data.get("gains", {}), where, relative_to)
    varied_gains = {v.name for v in vary} & {a.partition("=")[0] for g in gains.values()
                                             for a in g}
    if varied_gains:
        raise ScenarioError(f"{where}{', '.join(sorted(varied_gains))} is both varied and set "
                            "by a [gains] set; drop one of the two")
    return Study(scenario, vary, samples, seed, relative_to, tuple(metrics), gains,
                 source=path, scenario_argument=data.get("scenario"),
                 scenario_path=scenario_path)


def load_study(path: Path, fmu_dir: Path | None = None,
               robot_scenario: Path | None = None) -> Study:
    path = Path(path)
    if path.is_dir():
        raise ScenarioError(f"study file {path} is a directory; give a study's TOML file, e.g. "
                            f"{SHIPPED_STUDIES / 'mass_mismatch.toml'}")
    if not path.is_file():
        shipped = sorted(p.name for p in SHIPPED_STUDIES.glob("*.toml"))
        hint = f"; shipped studies: {', '.join(shipped)} in {SHIPPED_STUDIES}" if shipped else ""
        raise ScenarioError(f"study file {path} does not exist{hint}")
    _, data = read_toml(path, "study file", "give a study TOML file (e.g. "
                        "cosim/studies/mass_mismatch.toml)")
    return parse_study(data, path=path, fmu_dir=fmu_dir, robot_scenario=robot_scenario)


# ---------------------------------------------------------------------------- against the FMUs
def model_value(study: Study, archives: dict[str, Any], parameter: str, what: str) -> float:
    """The relative_to instance's value of `parameter`: the scenario's, else the FMU's start."""
    instance = study.relative_to
    spec = study.scenario.instance(instance)
    var = archives[instance].variables.get(parameter)
    if var is None or var.causality != "parameter" or var.type != "Real":
        raise ScenarioError(
            f"{what}: \"±%\" is relative to {instance}.{parameter}, the {instance}'s model of "
            f"the same parameter, but {archives[instance].path.name} has no Real parameter "
            f"{parameter!r}; give the range as {{ min, max }} instead")
    value = spec.parameters.get(parameter, var.start)
    try:
        value = float(value)
    except (TypeError, ValueError):
        value = math.nan
    if not math.isfinite(value) or value == 0.0:
        raise ScenarioError(f"{what}: {instance}.{parameter} = {value!r} gives no relative "
                            "range; give { min, max } instead")
    return value


def check_variables(study: Study, archives: dict[str, Any]) -> None:
    """Every varied name is a parameter its own instance's FMU declares, of a type a study can
    vary, with values of that type: checked before "±%" looks at the controller's model."""
    import difflib

    for v in study.vary:
        archive = archives[v.instance]
        var = archive.variables.get(v.parameter)
        if var is None:
            close = difflib.get_close_matches(v.parameter, list(archive.variables), n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise ScenarioError(f"[vary] {v.name!r}: {archive.path.name} (instance "
                                f"{v.instance}) has no parameter {v.parameter!r}{hint}")
        if var.type not in ("Real", "Integer"):
            raise ScenarioError(f"[vary] {v.name!r}: {v.name} is a {var.type}; only Real and "
                                "Integer parameters can be varied")
        for x in v.values or ():
            if isinstance(x, str):
                raise ScenarioError(f"[vary] {v.name!r} value = {x!r} must be a finite number "
                                    f"({v.name} is {var.type})")


def resolve(study: Study, archives: dict[str, Any]) -> Study:
    """The "±p%" entries turned into ranges around the controller's model values."""
    vary = []
    for v in study.vary:
        if v.relative is not None:
            center = model_value(study, archives, v.parameter, f"[vary] {v.name!r}")
            a, b = center * (1 - v.relative), center * (1 + v.relative)
            v = replace(v, low=min(a, b), high=max(a, b))
        vary.append(v)
    return replace(study, vary=tuple(vary))


def check_study(study: Study, archives: dict[str, Any]) -> None:
    """Every varied name is a settable numeric parameter of its instance's FMU, and every gain
    set names the controller's parameters: refused here, before any run starts."""
    from .system import build_system

    for v in study.vary:
        var = archives[v.instance].variables.get(v.parameter)
        if var is not None and var.type not in ("Real", "Integer"):
            raise ScenarioError(f"[vary] {v.name!r}: {v.name} is a {var.type}; only Real and "
                                "Integer parameters can be varied")
        if var is not None and var.type == "Integer" and (v.values is None or any(
                x != int(x) for x in v.values)):
            raise ScenarioError(f"[vary] {v.name!r}: {v.name} is an Integer; give a list of "
                                "integers")
    for assignments in gain_sets(study).values():
        first = with_overrides(study.scenario, list(assignments) + sample_assignments(
            study, first_sample(study)))
        build_system(first, archives, observe_all=False)  # names, causality, types


# ---------------------------------------------------------------------------- the samples
def first_sample(study: Study) -> dict[str, float]:
    """Any one sample's values (all are typed alike): for the checks."""
    return {v.name: (v.values[0] if v.values else v.mean if v.mean is not None else
                     v.low if v.low is not None else 1.0) for v in study.vary}


def draw(study: Study) -> list[dict[str, float]]:
    """The samples, in order: the full grid (last name fastest), or Monte Carlo draws from
    numpy's PCG64 seeded by `seed`, one parameter after the other, so that a seed always
    gives the same samples (and --resume finds them)."""
    if study.samples is None:
        axes = [v.values if v.values is not None else
                tuple(float(x) for x in np.linspace(v.low, v.high, v.num)) for v in study.vary]
        return [dict(zip(study.names, point, strict=True)) for point in itertools.product(*axes)]
    rng = np.random.default_rng(study.seed)
    n = study.samples
    columns = {}
    for v in study.vary:
        if v.values is not None:
            columns[v.name] = np.asarray(v.values)[rng.integers(0, len(v.values), n)]
        elif v.mean is not None:
            columns[v.name] = _truncated_normal(rng, v, n)
        else:
            if v.low is None:
                raise ScenarioError(f"[vary] {v.name!r}: its range is not resolved (a bug)")
            columns[v.name] = rng.uniform(v.low, v.high, n)
    return [{name: float(columns[name][i]) for name in study.names} for i in range(n)]


def _truncated_normal(rng: np.random.Generator, v: Variation, n: int) -> np.ndarray:
    """Normal draws, each one outside [min, max] drawn again (the bounds' probability mass is
    refused if it is below 1e-3: the loop would take too long)."""
    low = -math.inf if v.low is None else v.low
    high = math.inf if v.high is None else v.high
    from statistics import NormalDist

    dist = NormalDist(v.mean, v.std)
    mass = dist.cdf(high) - dist.cdf(low) if math.isfinite(high - low) else (
        1 - dist.cdf(low) if math.isfinite(low) else dist.cdf(high))
    if mass < 1e-3:
        raise ScenarioError(f"[vary] {v.name!r}: the bounds keep {mass:.1e} of the normal "
                            "distribution; widen them or move the mean")
    out = rng.normal(v.mean, v.std, n)
    bad = (out < low) | (out > high)
    while bad.any():
        out[bad] = rng.normal(v.mean, v.std, int(bad.sum()))
        bad = (out < low) | (out > high)
    return out


def sample_assignments(study: Study, sample: dict[str, float]) -> list[str]:
    """A sample as --set assignments: repr() gives the shortest text that reads back to the
    same double, so `fivebar run --set` with it runs exactly this sample."""
    out = []
    for v in study.vary:
        value = sample[v.name]
        out.append(f"{v.name}={int(value)}" if value == int(value) and abs(value) < 2**53
                   and _is_integer(study, v) else f"{v.name}={float(value)!r}")
    return out


def _is_integer(study: Study, v: Variation) -> bool:
    return v.values is not None and all(isinstance(x, int) for x in v.values)


def gain_sets(study: Study) -> dict[str, tuple[str, ...]]:
    """The gain sets to run every sample with ({"": ()}: the scenario's own)."""
    return study.gains or {"": ()}

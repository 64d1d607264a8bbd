"""The end-of-run summary: tracking error, torques, closure residual, speed.

The scenario's [summary] table names the variables (`instance.variable`); the same function
computes the figures during a run (from the values the observer kept) and afterwards from an
MCAP file (`fivebar info`), so both report the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .errors import ScenarioError

if TYPE_CHECKING:  # numpy is imported where figures are computed: the lean start
    import numpy as np  # (cosim/lean_run.py) reads SummarySpec and the table without it

Column = Callable[[str], tuple[Any, Any, str]]  # name -> (t, values, unit), numpy arrays


@dataclass(frozen=True)
class SummarySpec:
    tracking_error: tuple[str, ...] = ()
    torque: tuple[str, ...] = ()
    closure: tuple[str, ...] = ()  # the components of one residual vector: its norm
    settle_time: float | None = None
    residuals: tuple[str, ...] = ()  # scalar residuals (a robot's closure_residual[k]): max |.|

    @classmethod
    def from_dict(cls, data: dict | None) -> SummarySpec:
        if not data:
            return cls()
        known = {"tracking_error", "torque", "closure", "residuals", "settle_time"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ScenarioError(f"unknown key(s) in [summary]: {', '.join(unknown)}; expected "
                                f"{', '.join(sorted(known))}")
        lists = {}
        for key in ("tracking_error", "torque", "closure", "residuals"):
            names = data.get(key, [])
            if not isinstance(names, list) or not all(
                    isinstance(n, str) and "." in n for n in names):
                raise ScenarioError(f"[summary] {key} must be a list of 'instance.variable'")
            lists[key] = tuple(names)
        settle = data.get("settle_time")
        if settle is not None and (isinstance(settle, bool) or
                                   not isinstance(settle, int | float)):
            raise ScenarioError(f"[summary] settle_time = {settle!r} must be a number [s]")
        return cls(settle_time=None if settle is None else float(settle), **lists)

    @property
    def variables(self) -> tuple[str, ...]:
        return self.tracking_error + self.torque + self.closure + self.residuals


def _g(x: float, unit: str) -> str:
    return f"{x:.3g} {unit}".strip() if math.isfinite(x) else "n/a"


def _late(t: np.ndarray, values: np.ndarray, settle_time: float | None) -> np.ndarray:
    """The values from settle_time on (all of them without a settle time)."""
    return values if settle_time is None else values[t >= settle_time - 1e-9]


def _largest(values: list[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return max(finite) if finite else math.nan


def metric_values(spec: SummarySpec, column: Column) -> dict[str, float]:
    """The summary's figures as numbers, one per quantity (the worse joint of the two): what
    `fivebar sweep` records per run. NaN where a variable has no data."""
    import numpy as np

    errors = [column(n)[:2] for n in spec.tracking_error]
    errors = [(t, e) for t, e in errors if len(e)]
    torques = [column(n)[1] for n in spec.torque]
    closure = [column(n)[1] for n in spec.closure]
    late = [np.abs(_late(t, e, spec.settle_time)) for t, e in errors]
    out = {
        "max_error": _largest([float(np.nanmax(x)) if len(x) else math.nan for x in late]),
        "rms_error": _largest([float(np.sqrt(np.nanmean(e * e))) for _, e in errors]),
        "final_error": _largest([float(abs(e[-1])) for _, e in errors]),
        "peak_torque": _largest([float(np.nanmax(np.abs(tau))) for tau in torques if len(tau)]),
        "max_closure": math.nan,
    }
    if closure and all(len(c) for c in closure):
        out["max_closure"] = float(np.nanmax(np.sqrt(sum(c ** 2 for c in closure))))
    residuals = [column(n)[1] for n in spec.residuals]
    if residuals and all(len(r) for r in residuals):
        out["max_closure"] = _largest([float(np.nanmax(np.abs(r))) for r in residuals])
    return out


def summarize(spec: SummarySpec, column: Column) -> dict[str, str]:
    """Labelled figures; a variable that is missing (or a run with no data) is skipped."""
    import numpy as np

    out: dict[str, str] = {}
    for name in spec.tracking_error:
        t, e, unit = column(name)
        if not len(e):
            continue
        short = name.split(".", 1)[1]
        out[f"final |{short}|"] = _g(abs(e[-1]), unit)
        out[f"RMS {short}"] = _g(float(np.sqrt(np.nanmean(e * e))), unit)
        if spec.settle_time is not None:
            late = np.abs(_late(t, e, spec.settle_time))
            out[f"max |{short}| from {spec.settle_time:g} s"] = (
                _g(float(np.nanmax(late)), unit) if len(late) else "n/a (run ended before)")
    for name in spec.torque:
        _, tau, unit = column(name)
        if len(tau):
            short = name.split(".", 1)[1]
            out[f"peak |{short}|"] = _g(float(np.nanmax(np.abs(tau))), unit)
    if spec.closure:
        parts = [column(n) for n in spec.closure]
        if all(len(p[1]) for p in parts):
            norm = np.sqrt(sum(p[1] ** 2 for p in parts))
            out["largest closure residual"] = _g(float(np.nanmax(norm)), parts[0][2])
    if spec.residuals:
        parts = [column(n) for n in spec.residuals]
        if all(len(p[1]) for p in parts):
            # each restriction on its own (the contract's summary line, issue 17)
            largest = _largest([float(np.nanmax(np.abs(p[1]))) for p in parts])
            out["largest |closure_residual[k]|"] = _g(largest, parts[0][2])
    return out


def format_summaries(titles: list[str], summaries: list[dict[str, str]]) -> str:
    """Side-by-side table of one or more summaries (rows: the union of labels)."""
    labels: list[str] = []
    for s in summaries:
        labels += [k for k in s if k not in labels]
    width = max([len(label) for label in labels] + [0]) + 2
    cols = [max([len(t)] + [len(s.get(label, "")) for label in labels]) + 2
            for t, s in zip(titles, summaries, strict=True)]
    lines = [" " * width + "".join(t.rjust(c) for t, c in zip(titles, cols, strict=True))]
    for label in labels:
        lines.append(label.ljust(width) + "".join(
            s.get(label, "-").rjust(c) for s, c in zip(summaries, cols, strict=True)))
    return "\n".join(lines)

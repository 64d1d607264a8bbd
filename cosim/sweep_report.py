"""What `fivebar sweep` prints and draws at the end: the summary table (per gain set: worst
case and percentiles of each metric), the figures (each metric against each varied
parameter; a heat map for two), and the worst run as a `fivebar run --set ...` line."""

from __future__ import annotations

import json
import math
import re
import shlex
from pathlib import Path
from typing import Any

import numpy as np

from .scenario import Scenario
from .study import METRICS, Study
from .summary import format_summaries

PERCENTILES = (50, 90, 99)


def _g(x: float, unit: str) -> str:
    return f"{x:.3g} {unit}" if math.isfinite(x) else "n/a"


def by_gains(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    groups: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(row["gains"] or "runs", []).append(row)
    return groups


def summary_table(rows: list[dict[str, Any]], study: Study) -> str:
    """Side by side per gain set: runs ok/failed, then per metric the median, 90th and 99th
    percentiles and the worst case over the runs that finished."""
    titles, columns = [], []
    for label, group in by_gains(rows).items():
        ok = [r for r in group if r["status"] == "ok"]
        column = {"runs": f"{len(ok)} ok, {len(group) - len(ok)} failed"}
        for metric in study.metrics:
            unit = METRICS[metric][0]
            values = np.array([r[metric] for r in ok], dtype=float)
            values = values[np.isfinite(values)]
            for p in PERCENTILES:
                column[f"{metric} p{p}"] = (_g(float(np.percentile(values, p)), unit)
                                            if len(values) else "n/a")
            column[f"{metric} worst"] = _g(float(values.max()), unit) if len(values) else "n/a"
        titles.append(label)
        columns.append(column)
    return format_summaries(titles, columns)


def worst_row(rows: list[dict[str, Any]], metric: str) -> dict[str, Any] | None:
    ok = [r for r in rows if r["status"] == "ok" and math.isfinite(r[metric])]
    return max(ok, key=lambda r: r[metric]) if ok else None


def run_command(study: Study, assignments: tuple[str, ...], *, native: bool = False,
                fmu_dir: Path | None = None, scenario_file: Path | None = None) -> str:
    """The `fivebar run` command line that runs a row again, alone: its scenario (a file
    written by `scenario_toml` when the options cannot say it), FMUs, grid and --set values."""
    words = ["fivebar", "run"]
    if scenario_file is not None:  # its own FMUs, grid and settle time
        words.append(str(scenario_file))
    else:
        shipped = study.scenario_argument in (None, "paper")
        if not shipped:
            words.append(str(Path(study.scenario_path).resolve()))
        if fmu_dir is not None:
            words += ["--fmu-dir", str(Path(fmu_dir).resolve())]
        if native and shipped:  # a scenario file (a robot's cached one) names its own FMUs,
            words.append("--native")  # and `run FILE --native` is refused
        words += ["--stop-time", repr(study.scenario.stop_time), "--step",
                  repr(study.scenario.step)]
    if assignments:
        words += ["--set", *assignments]
    return " ".join(shlex.quote(w) for w in words)


def needs_scenario_file(study: Study, scenario: Scenario) -> bool:
    """Whether `fivebar run`'s options cannot say how a run of the study is set up: another
    controller FMU (--compare) or the study's own settle_time."""
    from .scenario import load_scenario

    base = load_scenario(study.scenario_path, fmu_dir=None)
    settle = (study.scenario.summary or {}).get("settle_time")
    changed_fmu = any(spec.fmu != study.scenario.instance(spec.name).fmu
                      for spec in scenario.instances)
    return changed_fmu or settle != (base.summary or {}).get("settle_time")


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else (
            "nan" if math.isnan(value) else "inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a valid TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_toml(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"no TOML for {value!r}")


def _key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)


def scenario_toml(scenario: Scenario, header: str = "") -> str:
    """The scenario as a scenario file (FMUs by absolute path), for `fivebar run`."""
    lines = [f"# {line}" for line in header.splitlines()]
    lines += ["connections = [", *(f"    {_toml(str(c))}," for c in scenario.connections), "]",
              "", "[simulation]", f"name = {_toml(scenario.name)}",
              f"start_time = {_toml(scenario.start_time)}",
              f"stop_time = {_toml(scenario.stop_time)}", f"step = {_toml(scenario.step)}"]
    for spec in scenario.instances:
        lines += ["", f"[instances.{spec.name}]", f"fmu = {_toml(str(Path(spec.fmu).resolve()))}"]
        if spec.parameters:
            lines += ["", f"[instances.{spec.name}.parameters]"]
            lines += [f"{_key(k)} = {_toml(v)}" for k, v in spec.parameters.items()]
    for section in ("scene", "summary"):
        table = getattr(scenario, section)
        if table:
            lines += ["", f"[{section}]", *(f"{_key(k)} = {_toml(v)}" for k, v in table.items())]
    return "\n".join(lines) + "\n"


def figures(rows: list[dict[str, Any]], study: Study, out: Path) -> list[Path]:
    """Per metric, one figure with a panel per varied parameter (a point per run, a colour
    per gain set); for two varied parameters also a heat map of each metric."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    groups = by_gains(rows)
    names = study.names
    written = []
    for metric in study.metrics:
        unit = METRICS[metric][0]
        cols = min(3, len(names))
        nrows = math.ceil(len(names) / cols)
        fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.2 * nrows), squeeze=False)
        for ax, name in zip(axes.flat, names, strict=False):
            for label, group in groups.items():
                ok = [r for r in group if r["status"] == "ok"]
                ax.plot([r[name] for r in ok], [r[metric] for r in ok], ".", ms=4, label=label)
            ax.set_xlabel(name)
            ax.set_ylabel(f"{metric} [{unit}]")
            values = [r[metric] for r in rows if r["status"] == "ok"]
            if values and min(values) > 0 and max(values) / min(values) > 20:
                ax.set_yscale("log")
            ax.grid(True, alpha=0.3)
        for ax in list(axes.flat)[len(names):]:
            ax.set_visible(False)
        if len(groups) > 1:
            axes.flat[0].legend(fontsize=8)
        fig.suptitle(f"{metric}: {METRICS[metric][1]}", fontsize=10)
        fig.tight_layout()
        path = out / f"{metric}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    if len(names) == 2:
        written += _heat_maps(rows, study, out, plt)
    return written


def _heat_maps(rows, study: Study, out: Path, plt) -> list[Path]:
    """Mean of each metric over the runs in each cell: the grid's own cells, or 12 x 12 bins
    of a Monte Carlo study."""
    from scipy.stats import binned_statistic_2d

    x_name, y_name = study.names
    written = []
    for metric in study.metrics:
        groups = by_gains(rows)
        fig, axes = plt.subplots(1, len(groups), figsize=(4.6 * len(groups), 3.8),
                                 squeeze=False)
        for ax, (label, group) in zip(axes.flat, groups.items(), strict=True):
            ok = [r for r in group if r["status"] == "ok" and math.isfinite(r[metric])]
            if not ok:
                ax.set_visible(False)
                continue
            x = np.array([r[x_name] for r in ok])
            y = np.array([r[y_name] for r in ok])
            z = np.array([r[metric] for r in ok])
            xs, ys = np.unique(x), np.unique(y)
            if study.samples is None:
                edges = [_edges(xs), _edges(ys)]
            else:
                edges = [12, 12]
            stat, xe, ye, _ = binned_statistic_2d(x, y, z, "mean", bins=edges)
            mesh = ax.pcolormesh(xe, ye, stat.T, shading="flat")
            fig.colorbar(mesh, ax=ax, label=f"{metric} [{METRICS[metric][0]}]")
            ax.set_xlabel(x_name)
            ax.set_ylabel(y_name)
            ax.set_title(label, fontsize=9)
        fig.tight_layout()
        path = out / f"{metric}_heatmap.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def _edges(values: np.ndarray) -> np.ndarray:
    """Cell edges halfway between a grid's values."""
    if len(values) == 1:
        return np.array([values[0] - 0.5, values[0] + 0.5])
    mid = (values[1:] + values[:-1]) / 2
    return np.concatenate([[2 * values[0] - mid[0]], mid, [2 * values[-1] - mid[-1]]])

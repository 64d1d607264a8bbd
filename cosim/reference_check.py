"""Before a run: the whole reference of every controller and trajectory instance is feasible.

An instance whose FMU declares `reference_kind` gets its path checked from its parameter
values (the FMU's start values, overridden by the scenario's) by
fmu_src.model.feasibility: reachable, clear of the parallel singularity by a margin, within
the torque limit. A trajectory instance has no tau_max of its own: the limit is that of the
instances its outputs drive. A failing path is a ScenarioError (exit 2), nothing runs.

The check walks 721 points of the path in scalar Python (8-9 ms, and fmu_src.model imports
numpy): a path found feasible is recorded in the per-user cache, an empty file named by the
hash of its exact inputs (every parameter value, typed) and of the model's sources
(fmu_src/model/*.py), so the same reference with the same code is checked once per user. An
infeasible one is checked, and refused, every time; a cache that cannot be written only
costs the check.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from .errors import ScenarioError
from .markers import touch_marker
from .system import SystemPlan


def instance_values(plan: SystemPlan, name: str) -> dict[str, Any]:
    """Every parameter and input of the instance: start values, then the scenario's."""
    inst = plan.instances[name]
    values: dict[str, Any] = {}
    for var in inst.archive.variables.values():
        if var.causality in ("parameter", "input") and var.start is not None:
            values[var.name] = float(var.start) if var.type == "Real" else var.start
    values.update(inst.parameters)
    return values


def check_references(plan: SystemPlan) -> None:
    for name, inst in plan.instances.items():
        if "reference_kind" not in inst.archive.variables:
            continue
        values = instance_values(plan, name)
        if "tau_max" not in values:  # a trajectory: the limit of the instances it drives
            driven = {target for target, other in plan.instances.items()
                      for src, _ in other.connected_inputs.values() if src == name}
            limits = [instance_values(plan, t).get("tau_max", 0.0) for t in sorted(driven)]
            values["tau_max"] = min((t for t in limits if t > 0.0), default=0.0)
        marker = _verdict_marker(values)
        if marker is not None and marker.is_file():
            continue
        from fmu_src.model.errors import ModelError
        from fmu_src.model.feasibility import check_fivebar_reference

        try:
            check_fivebar_reference(values)
        except ModelError as exc:
            raise ScenarioError(f"{name}: the reference is not feasible, nothing was run: "
                                f"{exc}") from None
        if marker is not None:
            touch_marker(marker, VERDICTS_KEPT)


VERDICTS_DIR = "feasible-references"
VERDICTS_KEPT = 256
MODEL_SOURCES = Path(__file__).resolve().parents[1] / "fmu_src" / "model"
_model_digest: list[str] = []


def _verdict_marker(values: dict[str, Any]) -> Path | None:
    """The cache file that says these exact inputs passed with this model code (None: no
    cache, or inputs that have no exact text)."""
    from .cache import cache_root

    try:
        if not _model_digest:
            h = hashlib.sha256()
            for source in sorted(MODEL_SOURCES.glob("*.py")):
                h.update(source.name.encode() + b"\0" + source.read_bytes() + b"\0")
            _model_digest.append(h.hexdigest())
        # typed: 1 and 1.0 and True are different inputs; floats by repr, exactly
        inputs = json.dumps(sorted((k, type(v).__name__, v) for k, v in values.items()),
                            allow_nan=True)
        key = hashlib.sha256(f"{_model_digest[0]}\n{inputs}".encode()).hexdigest()
        return cache_root() / VERDICTS_DIR / key
    except (OSError, RuntimeError, TypeError, ValueError):
        return None



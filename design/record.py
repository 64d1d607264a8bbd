"""The JSON design record: what was asked, what the solver did, what was verified.

Floats are written by `json` with `repr`, so they round-trip exactly; infinities (an
unbounded bracket) are written as null.
"""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .api import DesignResult

RECORD_FORMAT = "fivebar-design-record/1"


def _json(x: Any) -> Any:
    """numpy arrays and scalars to lists and floats; non-finite floats to None."""
    if isinstance(x, dict):
        return {str(k): _json(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json(v) for v in x]
    if isinstance(x, np.ndarray):
        return _json(x.tolist())
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, int | np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    return x


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def _certificate(result: DesignResult) -> dict[str, Any]:
    v = result.values
    if "P1" in v:
        n = v["N"]
        norms = [float(np.linalg.norm(nj)) for nj in n] if n.size else []
        return {
            "P1": v["P1"], "P2": v["P2"], "M1": v["M1"], "M2": v["M2"],
            "N": {"count": len(n), "shape": list(n.shape[1:]), "all_zero": not any(norms),
                  "max_frobenius_norm": max(norms, default=0.0),
                  "sum_frobenius_norm": sum(norms)},
            **({"rho": v["rho"], "sigma": v["sigma"]} if "rho" in v else {}),
        }
    if "lam" in v:  # robust (docs/robust.md R9-R14)
        return {"P": v["P"], "lam": v["lam"], "c0": v["c0"], "gamma": v["gamma"]}
    if "Q" in v:
        return {"Q": v["Q"], "Y": v["Y"], "gamma": v["gamma"], "P": np.linalg.inv(v["Q"])}
    return {"P": v["P"]}


def _restrictions(result: DesignResult) -> dict[str, Any] | None:
    r = result.restrictions
    if r is None:
        return None
    return {
        "kind": r.kind,
        "box": {"th11": list(r.box.th11), "th21": list(r.box.th21),
                "applies_to": "actual and desired active angles"},
        "terms": [{"name": t.name, "expression": t.expression, "bounds": list(b)}
                  for t, b in zip(r.terms, r.bounds, strict=True)],
        "n_terms": r.p,
    }


def design_record(result: DesignResult) -> dict[str, Any]:
    """The record of a (verified or rejected) design as JSON-ready data."""
    c, ver = result.config, result.verification
    eig = ver.eigenvalues
    bracket = result.decay_bracket
    record = {
        "format": RECORD_FORMAT,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "verdict": "accepted" if ver.passed else "rejected",
        "mode": result.mode,
        "method": c.method,
        "options": {
            "restrictions": c.restrictions if c.method == "theorem1" else None,
            "finsler": c.finsler if c.method == "theorem1" else None,
            "diagonal": c.diagonal,
            "decay_rate": None if (c.max_decay or result.mode != "design") else c.decay_rate,
            "max_decay": c.max_decay,
            "max_input": c.max_input,
            "max_torque": c.max_torque,
            "margin": c.margin,
            "initial_errors": result.initial_errors,
            "check_gains": c.check_gains,
            "check_certificate": c.check_certificate,
        },
        "restrictions": _restrictions(result),
        "n_vertices": result.n_vertices,
        "n_lmis": result.n_lmis,
        "solver": None if result.mode == "certificate" else {  # a given one: no solver ran
            "name": c.solver, "status": result.attempt.status,
            "iterations": result.attempt.iterations,
            "versions": {p: _version(p) for p in ("cvxpy", "clarabel", "scs")}},
        "timings": result.timings.as_dict(),
        "decay_rate": {
            "certified": result.decay_rate,
            "bisection_bracket": list(bracket) if bracket else None,
            "closed_loop": -float(np.max(eig.real)) if eig.size else None,
        },
        "input_bound": {"u_max": (result.robust or {}).get("max_input_used", c.max_input),
                        "certified_peak": result.input_bound,
                        "simulated_peak": ver.simulated_input_peak},
        "certificate": _certificate(result),
        "gains": {"Kp": result.Kp, "Kv": result.Kv,
                  **({"Ki": result.values["Ki"]} if "Ki" in result.values else {})},
        "eigenvalues": [[z.real, z.imag] for z in eig],
        "margins": ver.margins,
        "min_margin": ver.min_margin,
        "restriction_free_margin": ver.restriction_free_margin,
        "relies_on_restriction": ver.relies_on_restriction,
        "checks": [{"name": k.name, "passed": k.passed, "value": k.value, "detail": k.detail}
                   for k in ver.checks],
        "warnings": ver.warnings,
    }
    if result.robust is not None:  # docs/robust.md: the box, the bound, the measured worst
        record["robust"] = result.robust
    return _json(record)


def write_record(path: Path, record: dict[str, Any]) -> None:
    """Write the record atomically (a partial file, then a rename): never half a record."""
    from .output import write_bytes_atomically

    write_bytes_atomically(Path(path), (json.dumps(record, indent=2) + "\n").encode(),
                           "the design record")

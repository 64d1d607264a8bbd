"""Checking a given Theorem 1 certificate (P1, P2, M1, M2 and optionally N), no solver.

`fivebar design --check-certificate paper|FILE`: the gains are Kp = -P2^-1 M1,
Kv = -P2^-1 M2; (14) and every grouped (15) are evaluated at every vertex of the
restrictions' polytope, the largest decay rate they prove is computed in closed form
(verify.certified_decay_rate), and the independent verification runs at that rate.

The file is JSON: {"P1": [[a, b], [c, d]], "P2": ..., "M1": ..., "M2": ...} (2x2 matrices),
and optionally "N": a list of 2^p multipliers N_j (4 x m each, in the vertex order of
restrictions.py) for the chosen --restrictions; without "N", N = 0 (Remark 1).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .config import DesignConfig, default_initial_errors
from .errors import DesignRejected, SpecificationError
from .restrictions import N_ERROR, Restrictions, check_box_covers, five_bar_restrictions
from .solving import Attempt, Timings, floor_significant
from .verify import certified_decay_rate, verify_theorem1

# The paper's published solution (section IV). Its P1 is printed unsymmetric (-0.007 above,
# -0.004 below the diagonal); V = x' P x only sees the symmetric part, which is used.
PAPER_CERTIFICATE = {
    "P1": [[256.4, -0.007], [-0.004, 256.4]],
    "P2": [[47.48, 0.0], [0.0, 47.48]],
    "M1": [[-84.48, 168.96], [-168.96, -84.48]],
    "M2": [[-131.9, 168.9], [-168.9, -131.9]],
}
MATRICES = ("P1", "P2", "M1", "M2")


@dataclass(frozen=True)
class Certificate:
    name: str  # "paper" or the file's path
    P1: np.ndarray  # noqa: N815 - the paper's names
    P2: np.ndarray  # noqa: N815
    M1: np.ndarray  # noqa: N815
    M2: np.ndarray  # noqa: N815
    N: np.ndarray | None  # noqa: N815 - (2^p, 4, m), None: N = 0


def _matrix(source: str, key: str, value, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != shape or not np.all(np.isfinite(a)):
        raise SpecificationError(
            f"--check-certificate {source}: {key} must be a finite "
            f"{' x '.join(map(str, shape))} array of numbers, got {value!r}")
    return a


def parse_certificate(source: str, data: object) -> Certificate:
    if not isinstance(data, dict):
        raise SpecificationError(f"--check-certificate {source}: expected a JSON object with "
                                 f"{', '.join(MATRICES)} (and optionally N)")
    missing = [k for k in MATRICES if k not in data]
    unknown = sorted(set(data) - set(MATRICES) - {"N"})
    if missing or unknown:
        raise SpecificationError(
            f"--check-certificate {source}: "
            + (f"missing {', '.join(missing)}" if missing else "")
            + ("; " if missing and unknown else "")
            + (f"unknown keys {', '.join(unknown)}" if unknown else "")
            + f" (it takes {', '.join(MATRICES)} and optionally N)")
    mats = {k: _matrix(source, k, data[k], (N_ERROR, N_ERROR)) for k in MATRICES}
    n = data.get("N")
    if n is not None:
        try:
            n = np.asarray(n, dtype=float) if isinstance(n, list) else None
        except (TypeError, ValueError):
            n = None
        if n is None or n.ndim != 3 or not np.all(np.isfinite(n)):
            raise SpecificationError(f"--check-certificate {source}: N must be a list of "
                                     "finite 4 x m matrices, one per vertex")
    return Certificate(source, **mats, N=n)


def load_certificate(source: str) -> Certificate:
    """'paper' or a JSON file (format in the module docstring)."""
    if source == "paper":
        return parse_certificate("paper", PAPER_CERTIFICATE)
    path = Path(source)
    if path.is_dir():
        raise SpecificationError(f"--check-certificate {path} is a directory; give a JSON "
                                 "file or 'paper'")
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SpecificationError(f"--check-certificate {path} does not exist; give 'paper' "
                                 "or a JSON file with P1, P2, M1, M2 (and optionally N)") \
            from None
    except OSError as exc:
        raise SpecificationError(f"--check-certificate {path}: cannot read it "
                                 f"({exc.strerror or exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SpecificationError(f"--check-certificate {path} is not valid JSON ({exc})") \
            from None
    return parse_certificate(str(path), data)


def _values(cert: Certificate, restrictions: Restrictions) -> dict[str, np.ndarray]:
    p1, p2 = 0.5 * (cert.P1 + cert.P1.T), 0.5 * (cert.P2 + cert.P2.T)
    if not np.linalg.cond(p2) < 1e12:  # (14) needs P2 > 0; an indefinite one fails there
        raise SpecificationError(
            f"--check-certificate {cert.name}: P2 is singular (eigenvalues "
            f"{np.linalg.eigvalsh(p2).tolist()}), so the gains Kp = -P2^-1 M1, "
            "Kv = -P2^-1 M2 are not defined")
    shape = (restrictions.n_vertices, 2 * N_ERROR, restrictions.m)
    if cert.N is None:
        n = np.zeros(shape)
    elif cert.N.shape != shape:
        raise SpecificationError(
            f"--check-certificate {cert.name}: N has shape {list(cert.N.shape)}; with "
            f"--restrictions {restrictions.kind} it takes {shape[0]} multipliers of "
            f"{shape[1]} x {shape[2]} (one per vertex), or leave it out for N = 0")
    else:
        n = cert.N
    return {"P1": p1, "P2": p2, "M1": cert.M1, "M2": cert.M2, "N": n,
            "Kp": -np.linalg.solve(p2, cert.M1), "Kv": -np.linalg.solve(p2, cert.M2)}


def check_certificate(cert: Certificate, config: DesignConfig):
    """Evaluate the certificate on the restrictions of `config`; a DesignResult (mode
    'certificate') whose decay_rate is the largest alpha it proves, verified."""
    from .api import DesignResult

    config = replace(config, check_certificate=cert.name)
    timings = Timings()
    start = time.perf_counter()
    check_box_covers(config.box, config.params, config.reference, config.initial_active)
    restrictions = five_bar_restrictions(config.restrictions, config.params, config.box,
                                         config.term_bounds)
    values = _values(cert, restrictions)
    timings.build += time.perf_counter() - start
    start = time.perf_counter()
    # round down: the printed rate is proven, not one round-off above it
    alpha = max(floor_significant(certified_decay_rate(values, restrictions, config.margin)),
                0.0)
    relies = cert.N is not None and bool(np.any(values["N"]))
    initial_errors = default_initial_errors(config)
    verification = verify_theorem1(values, restrictions, alpha, None, config.margin, relies,
                                   initial_errors)
    timings.verify += time.perf_counter() - start
    result = DesignResult(config, "certificate", values["Kp"], values["Kv"], alpha, None,
                          Attempt(alpha, "given", values), verification, timings,
                          restrictions, restrictions.n_vertices, 3**restrictions.p,
                          initial_errors, None)
    if not verification.passed:
        raise DesignRejected(
            f"the certificate {cert.name} is rejected by the independent verification "
            f"(evaluated at decay rate {alpha:.6g}): {verification.explanation()}", result)
    return result

"""Gain checking: given Kp, Kv (e.g. the paper's), find a certificate and the largest decay
rate it proves, by bisection on alpha with the gains fixed (M1 = -P2 Kp, M2 = -P2 Kv in
Theorem 1; He(P A_cl) + 2 alpha P < 0 with a full P in the lyapunov method). Robust: the
certified error bound of Kp, Kv and, for integral action, Ki (design/robust.py)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from fmu_src.model.control import BASELINE_KP, BASELINE_KV, PAPER_KP, PAPER_KV

from .config import DesignConfig, Matrix
from .errors import SpecificationError

NAMED_GAINS: dict[str, tuple[Matrix, Matrix]] = {
    "paper": (PAPER_KP, PAPER_KV),  # the paper's LMI gains (section IV)
    "baseline": (BASELINE_KP, BASELINE_KV),  # its ordinary computed-torque gains
}


def parse_gains(tokens: Sequence[str]) -> tuple[Matrix, ...]:
    """'paper', 'baseline', eight numbers KP11 KP12 KP21 KP22 KV11 KV12 KV21 KV22, or
    twelve (the same, then KI11 KI12 KI21 KI22: an integral design, robust only)."""
    if len(tokens) == 1 and tokens[0] in NAMED_GAINS:
        return NAMED_GAINS[tokens[0]]
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        values = []
    if len(values) not in (8, 12) or not np.all(np.isfinite(values)):
        raise SpecificationError(
            f"--check-gains {' '.join(tokens)}: give {' or '.join(NAMED_GAINS)}, eight "
            "finite numbers KP11 KP12 KP21 KP22 KV11 KV12 KV21 KV22, or twelve (then KI11 "
            "KI12 KI21 KI22, for integral action)")
    return tuple(((values[k], values[k + 1]), (values[k + 2], values[k + 3]))
                 for k in range(0, len(values), 4))


def check_gains(kp: Matrix | np.ndarray, kv: Matrix | np.ndarray,
                config: DesignConfig | None = None, ki: Matrix | np.ndarray | None = None):
    """Certify the given gains with the method and options of `config`; returns a
    DesignResult whose decay_rate is the largest alpha the certificate proves (robust: the
    certified error bound; ki: integral action, robust only)."""
    from .api import design

    gains = tuple(tuple(map(tuple, np.asarray(g, dtype=float)))
                  for g in (kp, kv) + (() if ki is None else (ki,)))
    return design(replace(config or DesignConfig(), check_gains=gains))

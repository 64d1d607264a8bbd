"""Gain checking: given Kp, Kv (e.g. the paper's), find a certificate and the largest decay
rate it proves, by bisection on alpha with the gains fixed (M1 = -P2 Kp, M2 = -P2 Kv in
Theorem 1; He(P A_cl) + 2 alpha P < 0 with a full P in the lyapunov method)."""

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


def parse_gains(tokens: Sequence[str]) -> tuple[Matrix, Matrix]:
    """'paper', 'baseline', or eight numbers KP11 KP12 KP21 KP22 KV11 KV12 KV21 KV22."""
    if len(tokens) == 1 and tokens[0] in NAMED_GAINS:
        return NAMED_GAINS[tokens[0]]
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        values = []
    if len(values) != 8 or not np.all(np.isfinite(values)):
        raise SpecificationError(
            f"--check-gains {' '.join(tokens)}: give {' or '.join(NAMED_GAINS)}, or eight "
            "finite numbers KP11 KP12 KP21 KP22 KV11 KV12 KV21 KV22")
    kp = ((values[0], values[1]), (values[2], values[3]))
    kv = ((values[4], values[5]), (values[6], values[7]))
    return kp, kv


def check_gains(kp: Matrix | np.ndarray, kv: Matrix | np.ndarray,
                config: DesignConfig | None = None):
    """Certify the given gains with the method and options of `config`; returns a
    DesignResult whose decay_rate is the largest alpha the certificate proves."""
    from .api import design

    gains = (tuple(map(tuple, np.asarray(kp, dtype=float))),
             tuple(map(tuple, np.asarray(kv, dtype=float))))
    return design(replace(config or DesignConfig(), check_gains=gains))

"""A relative spread "±P %" of a physical parameter around its model value: the one rule that
`fivebar design --uncertainty plant.NAME=±P%` and a study's `"plant.NAME" = "±P%"` share.

A mass or an inertia is positive; at P >= 100 the spread reaches zero or below (a plant with a
negative mass), so P must lie in [0, 100). The sign may be written "±", "+-" or "+/-".
"""

from __future__ import annotations

import math
import re

PLUS_MINUS = r"(?:±|\+-|\+/-)"
PERCENT = re.compile(rf"^\s*{PLUS_MINUS}\s*(\d+\.?\d*(?:[eE][+-]?\d+)?|\.\d+)\s*%\s*$")
MAX_PERCENT = 100.0  # excluded


def parse_percent(text: str) -> float | None:
    """"±20%" (or "+-20%", "+/-20%") -> 0.2; None when the text is not of that form."""
    match = PERCENT.match(text)
    return float(match.group(1)) / 100.0 if match else None


def spread_problem(fraction: float) -> str | None:
    """Why a relative spread of `fraction` (0.2 for ±20 %) is refused, or None."""
    if not (math.isfinite(fraction) and 0.0 <= fraction < MAX_PERCENT / 100.0):
        return (f"±{100 * fraction:g} % must lie in [0, {MAX_PERCENT:g}) % (at "
                f"{MAX_PERCENT:g} % or more the parameter reaches zero or below)")
    return None

"""Physical parameters of the planar five-bar (docs/method.md section 1, paper section IV)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

from .errors import InvalidParameter

# Which rule each parameter obeys; the names are the FMU parameter names (a contract).
LENGTHS = ("l11", "l12", "l21", "l22")
MASSES = ("m11", "m12", "m21", "m22")
INERTIAS = ("Iz11", "Iz12", "Iz21", "Iz22")
COM_DISTANCES = ("r11", "r12", "r21", "r22")
FRICTIONS = ("friction11", "friction21", "friction12", "friction22")

UNITS = {
    **{n: "m" for n in LENGTHS + COM_DISTANCES},
    **{n: "kg" for n in MASSES},
    **{n: "kg.m2" for n in INERTIAS},
    **{n: "N.m.s/rad" for n in FRICTIONS},
    "base_distance": "m",
}

DESCRIPTIONS = {
    "l11": "Length of the proximal (actuated) link of chain 1",
    "l12": "Length of the distal (passive) link of chain 1",
    "l21": "Length of the proximal (actuated) link of chain 2",
    "l22": "Length of the distal (passive) link of chain 2",
    "m11": "Mass of link 11", "m12": "Mass of link 12",
    "m21": "Mass of link 21", "m22": "Mass of link 22",
    "Iz11": "Inertia of link 11 about its centre of mass (z axis)",
    "Iz12": "Inertia of link 12 about its centre of mass (z axis)",
    "Iz21": "Inertia of link 21 about its centre of mass (z axis)",
    "Iz22": "Inertia of link 22 about its centre of mass (z axis)",
    "r11": "Distance from joint 11 to the centre of mass of link 11",
    "r12": "Distance from joint 12 to the centre of mass of link 12",
    "r21": "Distance from joint 21 to the centre of mass of link 21",
    "r22": "Distance from joint 22 to the centre of mass of link 22",
    "base_distance": "Separation of the two base joints along x (b1 = (-d/2, 0), b2 = (d/2, 0))",
    "friction11": "Viscous friction coefficient of joint 11 (actuated)",
    "friction21": "Viscous friction coefficient of joint 21 (actuated)",
    "friction12": "Viscous friction coefficient of joint 12 (passive)",
    "friction22": "Viscous friction coefficient of joint 22 (passive)",
}


@dataclass(frozen=True)
class FiveBarParameters:
    """Link geometry and inertia; defaults are the paper's example (section IV)."""

    l11: float = 0.102
    l12: float = 0.18
    l21: float = 0.102
    l22: float = 0.18
    m11: float = 0.8
    m12: float = 1.2
    m21: float = 0.8
    m22: float = 1.2
    Iz11: float = 0.0027
    Iz12: float = 0.0013
    Iz21: float = 0.0027
    Iz22: float = 0.0013
    r11: float = 0.05
    r12: float = 0.09
    r21: float = 0.05
    r22: float = 0.09
    base_distance: float = 0.0
    friction11: float = 0.0
    friction21: float = 0.0
    friction12: float = 0.0
    friction22: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise InvalidParameter(f"parameter {f.name} = {value!r} is not a number") from None
            if not math.isfinite(value):
                raise InvalidParameter(
                    f"parameter {f.name} = {value} is not finite; give a finite value in "
                    f"{UNITS[f.name]}"
                )
            object.__setattr__(self, f.name, value)
        for name in LENGTHS + MASSES + INERTIAS:
            if getattr(self, name) <= 0.0:
                raise InvalidParameter(
                    f"parameter {name} = {getattr(self, name)} {UNITS[name]} must be positive"
                )
        for name in COM_DISTANCES + FRICTIONS + ("base_distance",):
            if getattr(self, name) < 0.0:
                raise InvalidParameter(
                    f"parameter {name} = {getattr(self, name)} {UNITS[name]} must not be negative"
                )

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


PARAMETER_NAMES: tuple[str, ...] = tuple(f.name for f in fields(FiveBarParameters))

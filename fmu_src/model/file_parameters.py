"""The five-bar's parameters (FiveBarParameters: today's FMU parameter names, a contract) as
the parameters of its robot file, `fmu_src/robots/fivebar.xml`, read by the generic
derivation (fmu_src/robot/model.py's `parameters`).

The file is the five-bar's one description; this table is data, not model code: it says
which of the file's parameters each contract name sets.
- Lengths are body and site positions: l11 is where link12 sits on link11 (its x), l12 where
  the tip and the end-effector sites sit on link12; likewise chain 2.
- base_distance d puts the two base bodies at (-d/2, 0) and (d/2, 0) (kinematics.base_points).
- r11 ... are the centres of mass along each link (com_x; com_y stays 0).
- friction11 ... are the hinges' `damping`. MJCF's hinge coordinates are relative to the
  parent body, so a passive hinge's damping acts on the relative rate (theta12' - theta11' in
  the paper's absolute angles): the torque a real joint's viscous friction exerts, with its
  reaction on the proximal link. The actuated hinges sit on the fixed base, where relative and
  absolute rates are the same.
Everything the table does not name (the y offsets, gravity) keeps the file's value.
"""

from __future__ import annotations

from pathlib import Path

from .parameters import FiveBarParameters

FIVEBAR_FILE = Path(__file__).resolve().parent.parent / "robots" / "fivebar.xml"

# contract name -> the file parameters it sets (each to the contract value, or to a function
# of it for base_distance)
_ONE_TO_ONE: dict[str, tuple[str, ...]] = {
    "l11": ("link12.pos_x",),
    "l12": ("tip1.pos_x", "end_effector.pos_x"),
    "l21": ("link22.pos_x",),
    "l22": ("tip2.pos_x",),
    "m11": ("link11.mass",), "m12": ("link12.mass",),
    "m21": ("link21.mass",), "m22": ("link22.mass",),
    "Iz11": ("link11.Izz",), "Iz12": ("link12.Izz",),
    "Iz21": ("link21.Izz",), "Iz22": ("link22.Izz",),
    "r11": ("link11.com_x",), "r12": ("link12.com_x",),
    "r21": ("link21.com_x",), "r22": ("link22.com_x",),
    "friction11": ("theta11.damping",), "friction21": ("theta21.damping",),
    "friction12": ("theta12.damping",), "friction22": ("theta22.damping",),
}


def file_parameters(p: FiveBarParameters) -> dict[str, float]:
    """The file parameters (`<body>.pos_x`, `<body>.mass`, ...) that `p` sets, by name."""
    out: dict[str, float] = {}
    for name, targets in _ONE_TO_ONE.items():
        for target in targets:
            out[target] = getattr(p, name)
    half = 0.5 * p.base_distance
    out["link11.pos_x"] = -half
    out["link21.pos_x"] = half
    return out


def contract_names() -> tuple[str, ...]:
    """Every FiveBarParameters name the table covers (all of them; a test holds it)."""
    return (*_ONE_TO_ONE, "base_distance")

"""Parameter validation: every bad value is refused with a message naming the parameter."""

import math

import pytest

from fmu_src.model.errors import InvalidParameter
from fmu_src.model.parameters import PARAMETER_NAMES, UNITS, FiveBarParameters


def test_defaults_are_the_papers_example() -> None:
    p = FiveBarParameters()
    assert (p.l11, p.l12, p.m11, p.m12, p.Iz11, p.Iz12, p.r11, p.r12) == (
        0.102, 0.18, 0.8, 1.2, 0.0027, 0.0013, 0.05, 0.09)
    assert p.base_distance == 0.0 and p.friction11 == 0.0
    assert set(UNITS) == set(PARAMETER_NAMES)


@pytest.mark.parametrize(
    "name, value",
    [("l12", 0.0), ("l21", -0.1), ("m22", 0.0), ("Iz11", -1e-3), ("friction21", -0.1),
     ("r11", math.nan), ("base_distance", math.inf), ("m11", math.nan)],
)
def test_bad_values_name_the_parameter(name: str, value: float) -> None:
    with pytest.raises(InvalidParameter, match=name):
        FiveBarParameters(**{name: value})

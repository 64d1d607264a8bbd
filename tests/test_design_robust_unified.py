"""The robust verification is one n-joint function (design/robust_verify.py's verify_robust,
taking the fresh samples as a sampler) for the five-bar and the robot files: the five-bar's
report and certified input are byte-identical to the former five-bar-only function's.

tests/data/robust_verify_fivebar.json was written by that former function (before the
unification) from fixed inputs: the designed values as exact doubles (float.hex), for four
cases (m12, m22 ±20 %; the same with integral action; m12 ±10 % without an input bound; no
uncertainty). The polytope and the fresh samples are recomputed here (deterministic numpy).

Since the design stage's reduced model is the generated one of fivebar.xml (issue 17) rather
than the hand-written one the file was written with, the two differ at round-off: the
report's words are held exactly, its numbers to 1e-9 relative (they agreed to the bit until
then)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from design.config import DesignConfig
from design.robust_verify import fivebar_sampler, verify_robust
from design.uncertainty import ParameterBox, mismatch_polytope

GOLDEN = json.loads((Path(__file__).parent / "data" / "robust_verify_fivebar.json").read_text())


def _array(d: dict) -> np.ndarray:
    return np.array([float.fromhex(x) for x in d["hex"]]).reshape(d["shape"])


@pytest.mark.parametrize("case", GOLDEN, ids=[c["name"] for c in GOLDEN])
def test_fivebar_report_and_certified_input_match_the_former_functions(case):
    config = DesignConfig()
    poly = mismatch_polytope(config.params, config.reference,
                             ParameterBox(tuple(tuple(f) for f in case["fractions"])))
    values = {k: _array(v) for k, v in case["values"].items()}
    x0 = _array(case["initial_errors"])
    v = verify_robust(values, poly, 0.5, "optimal", 1e-6, x0, case["u_max"],
                      fivebar_sampler(config.params, config.reference, poly))
    out = case["output"]
    got = [[c.name, c.passed, c.detail] for c in v.checks]
    assert got == [[name, passed, detail] for name, passed, _, detail in out["checks"]]
    for c, (*_, value, _) in zip(v.checks, out["checks"], strict=True):
        assert (c.value is None) == (value is None), c.name
        if value is not None:
            assert float(c.value) == pytest.approx(float.fromhex(value), rel=1e-9, abs=1e-15)
    assert v.explanation() == out["explanation"]
    eig = out["eigenvalues"]
    np.testing.assert_allclose(v.eigenvalues.real, _array(eig["re"]), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(v.eigenvalues.imag, _array(eig["im"]), rtol=1e-9, atol=1e-12)
    if out["certified_input"] is None:
        assert "certified_input" not in values
    else:
        assert float(values["certified_input"]) == pytest.approx(
            float.fromhex(out["certified_input"]), rel=1e-9)

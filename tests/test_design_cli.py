"""`fivebar design` (design/cli.py): flags, record, exit codes and messages."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
from test_design_fmu_writer import make_mini_fmu

from design.cli import add_design_arguments, main
from design.fmu_writer import GAIN_VARIABLES, read_design_record, read_start_values

UNSTABLE = ["-1", "0", "0", "-1", "2.5", "0", "0", "2.5"]  # Kp = -I: not Hurwitz
TIGHT = ["--box", "2.3", "3.0", "0.2", "1.2"]


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, out, err


def test_the_flags_of_the_issue_parse():
    parser = argparse.ArgumentParser()
    add_design_arguments(parser)
    args = parser.parse_args(["--method", "lyapunov", "--restrictions", "exact", "--max-decay",
                              "--max-input", "5", "--check-gains", "paper", "--controller",
                              "c.fmu", "--out", "d.json"])
    assert (args.method, args.restrictions, args.max_decay, args.max_input) == \
        ("lyapunov", "exact", True, 5.0)
    assert args.check_gains == ["paper"] and args.controller == Path("c.fmu")
    with pytest.raises(SystemExit):  # --decay-rate and --max-decay exclude each other
        parser.parse_args(["--decay-rate", "1", "--max-decay"])


def test_default_design_writes_a_complete_record(capsys, tmp_path: Path):
    out_path = tmp_path / "design.json"
    code, out, _ = run(capsys, "--out", str(out_path))
    assert code == 0 and "certified decay rate alpha = 0.5" in out
    rec = json.loads(out_path.read_text())
    assert rec["verdict"] == "accepted" and rec["method"] == "theorem1"
    assert rec["options"]["restrictions"] == "paper" and rec["options"]["finsler"]
    assert (rec["n_vertices"], rec["n_lmis"]) == (16, 81)
    assert len(rec["restrictions"]["terms"]) == 4
    assert rec["restrictions"]["terms"][0]["bounds"] == pytest.approx([-0.102 * np.pi, 0.0])
    assert rec["solver"]["name"] == "CLARABEL" and rec["solver"]["status"] == "optimal"
    assert {"build_s", "compile_s", "solve_s", "verify_s"} <= set(rec["timings"])
    cert = rec["certificate"]
    assert cert["N"]["count"] == 16 and cert["N"]["shape"] == [4, 2]
    p2, m1, m2 = (np.array(cert[k]) for k in ("P2", "M1", "M2"))
    np.testing.assert_allclose(rec["gains"]["Kp"], -np.linalg.solve(p2, m1), rtol=1e-12)
    np.testing.assert_allclose(rec["gains"]["Kv"], -np.linalg.solve(p2, m2), rtol=1e-12)
    assert len(rec["eigenvalues"]) == 4 and all(z[0] < -0.5 for z in rec["eigenvalues"])
    assert rec["min_margin"] > 0 and all(c["passed"] for c in rec["checks"])


def test_check_gains_syntax(capsys):
    code, out, _ = run(capsys, "--check-gains", "baseline", "--no-finsler")
    assert code == 0 and "checked given gains" in out and "alpha = 0.99" in out
    code, out, _ = run(capsys, "--method", "lyapunov", "--check-gains", "1.78", "-3.56", "3.56",
                       "1.78", "2.78", "-3.56", "3.56", "2.78")
    assert code == 0 and "alpha = 0.99" in out
    code, _, err = run(capsys, "--check-gains", "1", "2", "3")
    assert code == 2 and "eight finite numbers" in err


def test_infeasible_specification_names_it_and_the_best_value(capsys):
    code, _, err = run(capsys, "--decay-rate", "1.5")
    assert code == 2
    assert "infeasible specification --decay-rate = 1.5" in err
    assert "the largest value found that passes the independent verification is 0.99" in err


@pytest.mark.parametrize(("argv", "message"), [
    (["--box", "2.3", "2.8", "0.2", "1.2"], "does not contain the desired trajectory"),
    (["--box", "2.4", "3.0", "0.2", "1.2"], "does not contain the initial state"),
    (["--box", "nan", "3.0", "0.2", "1.2"], "th11 = [nan, 3.0] rad is not finite"),
    (["--term-bounds", "-1", "0", "0", "1", "-1", "1", "nan", "1"],
     "z4 = [nan, 1.0] are not finite"),
    (["--term-bounds", "-1", "0", "0"], "pairs LO HI"),
    (["--decay-rate", "nan"], "decay rate = nan is not finite"),
])
def test_bad_input_is_a_clear_error(capsys, argv, message):
    code, _, err = run(capsys, *argv)
    assert code == 2 and message in err


def test_missing_or_wrong_kind_fmu_is_a_clear_error(capsys, tmp_path: Path):
    code, _, err = run(capsys, "--controller", str(tmp_path / "nope.fmu"))
    assert code == 2 and "does not exist" in err
    text = tmp_path / "text.fmu"
    text.write_text("hello")
    code, _, err = run(capsys, "--controller", str(text))
    assert code == 2 and "not a zip archive" in err
    other = make_mini_fmu(tmp_path / "Other.fmu", gains=False)
    code, _, err = run(capsys, "--controller", str(other))
    assert code == 2 and "not a controller FMU" in err


@pytest.mark.parametrize("extra, cause", [
    (["--max-input", "0.001"], "does not check --max-input"),
    (["--decay-rate", "0.3"], "drop --decay-rate"),
])
def test_check_gains_refuses_specifications_it_does_not_check(capsys, tmp_path, extra, cause):
    """Given gains are certified for decay rate only: an input bound nobody checked must not
    come back as 'accepted' and be written into the FMU."""
    fmu = make_mini_fmu(tmp_path / "Mini.fmu")
    before = fmu.read_bytes()
    code, _, err = run(capsys, "--method", "lyapunov", "--check-gains", "paper", *extra,
                       "--controller", str(fmu))
    assert code == 2 and cause in err
    assert fmu.read_bytes() == before


def test_plant_fmu_is_refused_as_controller(capsys, plant_fmu: Path):
    before = plant_fmu.read_bytes()
    code, _, err = run(capsys, "--controller", str(plant_fmu))
    assert code == 2 and "FiveBarPlant" in err and "not a controller FMU" in err
    assert plant_fmu.read_bytes() == before


def test_design_is_written_into_the_fmu(capsys, tmp_path: Path):
    fmu = make_mini_fmu(tmp_path / "Mini.fmu")
    code, out, _ = run(capsys, "--method", "lyapunov", "--decay-rate", "3", "--max-input",
                       "20", "--controller", str(fmu))
    assert code == 0 and f"wrote the gains into {fmu}" in out
    record = read_design_record(fmu)
    flat = list(np.ravel(record["gains"]["Kp"])) + list(np.ravel(record["gains"]["Kv"]))
    assert read_start_values(fmu) == dict(zip(GAIN_VARIABLES, flat, strict=True))
    assert record["input_bound"]["certified_peak"] <= 20.0


def test_rejected_design_is_explained_and_not_written(capsys, tmp_path: Path):
    fmu = make_mini_fmu(tmp_path / "Mini.fmu")
    before = fmu.read_bytes()
    out_path = tmp_path / "design.json"
    code, _, err = run(capsys, *TIGHT, "--check-gains", *UNSTABLE, "--controller", str(fmu),
                       "--out", str(out_path))
    assert code == 3
    assert "rejected by the independent verification" in err
    assert "check 'closed-loop eigenvalues' failed" in err
    assert "restriction" in err and "may not hold for this error" in err
    assert f"{fmu} was not changed" in err
    assert fmu.read_bytes() == before and not out_path.exists()


def test_hurwitz_gains_whose_certificate_leans_on_the_restriction_are_refused(capsys, tmp_path):
    """On a tight box the Finsler certificate's P decreases only where R1 e = 0 holds; the
    gains may still be stable, but the certificate proves nothing: not written."""
    fmu = make_mini_fmu(tmp_path / "Mini.fmu")
    before = fmu.read_bytes()
    code, _, err = run(capsys, "--box", "2.3", "3.1", "0.1", "1.2", "--decay-rate", "0.2",
                       "--controller", str(fmu))
    assert code == 3
    assert "'Lyapunov decrease without the restriction' failed" in err
    assert "may not hold for this error" in err
    assert fmu.read_bytes() == before

"""Issue 8 for `fivebar design`: every bad input a clear error, every message true, nothing
stale left behind."""

from __future__ import annotations

import argparse
import errno
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import eigh
from test_design_cli import TIGHT, run
from test_design_fmu_writer import make_mini_fmu

from design.check_gains import NAMED_GAINS, check_gains
from design.cli import add_design_arguments, config_from_args
from design.config import DesignConfig, default_initial_errors
from design.errors import SpecificationError
from design.fmu_writer import read_design_record
from design.verify import closed_loop, verify_lyapunov

X0 = default_initial_errors(DesignConfig())
LYAPUNOV = ["--method", "lyapunov", "--decay-rate", "1"]  # a quick design
SUGGESTION = re.compile(r"passes the independent verification is ([0-9.e+-]+)")


def partials(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".partial" in p.name)


def dead_pid() -> int:
    """The pid of a process that has exited (what a killed write leaves in its file name)."""
    child = subprocess.Popen(["true"])
    child.wait()
    return child.pid


# ------------------------------------------------------------------ outputs: order, atomicity
def test_a_failed_fmu_write_names_the_file_and_leaves_no_record(capsys, tmp_path, monkeypatch):
    """The FMU is written first and the record last: when replacing the FMU fails, no record
    claims a design the FMU does not carry, and no partial file is left."""
    fmu = make_mini_fmu(tmp_path / "Mini.fmu")
    before = fmu.read_bytes()
    out = tmp_path / "design.json"
    real_replace = os.replace

    def refuse_fmu(src, dst):
        if Path(dst) == fmu:
            raise PermissionError(errno.EPERM, "Operation not permitted", str(src), None,
                                  str(dst))
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", refuse_fmu)
    code, _, err = run(capsys, *LYAPUNOV, "--controller", str(fmu), "--out", str(out))
    assert code == 2
    assert f"cannot write the controller FMU {fmu}: Operation not permitted" in err
    assert "it was not changed" in err and ".partial" not in err
    assert fmu.read_bytes() == before
    assert not out.exists()
    assert partials(tmp_path) == []


def test_an_unwritable_record_path_is_refused_before_solving(capsys, tmp_path):
    fmu = make_mini_fmu(tmp_path / "Mini.fmu")
    before = fmu.read_bytes()
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    out = blocker / "design.json"
    code, stdout, err = run(capsys, *LYAPUNOV, "--controller", str(fmu), "--out", str(out))
    assert code == 2
    assert f"cannot write the design record {out}: {blocker} is not a directory" in err
    assert "designed" not in stdout  # refused before the work, not after it
    assert fmu.read_bytes() == before


@pytest.fixture
def unwritable_fmu(tmp_path):
    """A controller FMU that cannot be replaced: read-only, or immutable when we are root."""
    fmu = make_mini_fmu(tmp_path / "Mini.fmu")
    fmu.chmod(0o444)
    immutable = False
    if os.access(fmu, os.W_OK):  # root ignores the mode bits
        chattr = shutil.which("chattr")
        if chattr is None or subprocess.run([chattr, "+i", str(fmu)],
                                            capture_output=True).returncode != 0:
            fmu.chmod(0o644)
            pytest.skip("cannot make a file unwritable here (root without chattr +i)")
        immutable = True
    yield fmu
    if immutable:
        subprocess.run([shutil.which("chattr"), "-i", str(fmu)], check=True)
    fmu.chmod(0o644)


def test_an_unwritable_controller_fmu_is_refused_before_solving(capsys, tmp_path,
                                                                unwritable_fmu):
    before = unwritable_fmu.read_bytes()
    out = tmp_path / "design.json"
    code, stdout, err = run(capsys, *LYAPUNOV, "--controller", str(unwritable_fmu),
                            "--out", str(out))
    assert code == 2
    assert f"cannot write the controller FMU {unwritable_fmu}:" in err
    assert "the file is not writable" in err
    assert "designed" not in stdout and not out.exists()
    assert unwritable_fmu.read_bytes() == before
    assert partials(tmp_path) == []


def test_a_killed_writes_leftover_partial_files_are_removed_by_the_next_write(capsys,
                                                                              tmp_path):
    fmu = make_mini_fmu(tmp_path / "Mini.fmu")
    before = fmu.read_bytes()
    # a real write, killed after its partial archive is complete and before the rename
    script = (
        "import sys, time\n"
        "import design.fmu_writer as w\n"
        "def hang(path):\n"
        "    print('validating', flush=True)\n"
        "    time.sleep(600)\n"
        "w._validate = hang\n"
        f"w.write_gains({str(fmu)!r}, [[1, 0], [0, 1]], [[2, 0], [0, 2]], {{}})\n")
    writer = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                              cwd=Path(__file__).resolve().parents[1], text=True)
    try:
        assert writer.stdout.readline() == "validating\n"
    finally:
        writer.kill()
        writer.wait()
        writer.stdout.close()
    assert partials(tmp_path) == [f".Mini.fmu.{writer.pid}.partial.fmu"]
    assert fmu.read_bytes() == before  # the kill left the old FMU whole
    out = tmp_path / "design.json"
    stale_record = tmp_path / f".design.json.{dead_pid()}.partial.json"
    stale_record.write_text('{"half a')
    running = tmp_path / f".Mini.fmu.{os.getppid()}.partial.fmu"  # a live writer's: kept
    running.write_bytes(b"in progress")
    code, _, _ = run(capsys, *LYAPUNOV, "--controller", str(fmu), "--out", str(out))
    assert code == 0
    assert partials(tmp_path) == [running.name]
    assert read_design_record(fmu) == json.loads(out.read_text())


# ------------------------------------------------------------------ flags that are not used
def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_design_arguments(parser)
    return parser.parse_args(list(argv))


@pytest.mark.parametrize(("argv", "refused"), [
    (["--method", "lyapunov", "--no-finsler", "--restrictions", "exact"],
     ["--no-finsler (--method lyapunov has no Finsler multipliers)",
      "--restrictions (--method lyapunov uses no restriction)"]),
    (["--method", "lyapunov", "--restrictions", "paper"], ["--restrictions"]),
    (["--method", "lyapunov", *TIGHT], ["--box (--method lyapunov certifies for all angles"]),
    (["--method", "lyapunov", "--term-bounds", "-1", "1"], ["--term-bounds"]),
    (["--check-gains", "paper", "--diagonal"],
     ["--diagonal (--check-gains certifies the given gains as they are"]),
    (["--restrictions", "none", "--no-finsler"],
     ["--no-finsler (--restrictions none leaves no Finsler multiplier"]),
    (["--restrictions", "none", "--term-bounds", "-1", "1"],
     ["--term-bounds (--restrictions none has no terms to bound)"]),
    (["--check-certificate", "paper", "--solver", "scs", "--max-decay"],
     ["--solver (--check-certificate", "no solver runs", "--max-decay"]),
    (["--check-certificate", "paper", "--controller", "c.fmu"], ["--controller"]),
])
def test_flags_the_run_does_not_use_are_refused_with_the_reason(argv, refused):
    with pytest.raises(SpecificationError) as info:
        config_from_args(parse(*argv))
    text = str(info.value)
    assert "not used by this run" in text
    for part in refused:
        assert part in text


@pytest.mark.parametrize("argv", [
    ["--restrictions", "exact", "--no-finsler", "--diagonal"],  # Remark 1
    ["--method", "lyapunov", "--diagonal", "--max-input", "5"],
    ["--check-gains", "paper", "--no-finsler", *TIGHT],
    ["--check-certificate", "paper", "--restrictions", "exact", *TIGHT],
])
def test_flags_the_run_uses_are_accepted(argv):
    config_from_args(parse(*argv))


def test_used_and_refused_flags_run_end_to_end(capsys):
    code, _, err = run(capsys, "--check-gains", "paper", "--diagonal")
    assert code == 2 and "--diagonal" in err and "checked given gains" not in err


# ------------------------------------------------------------------ suggestions that verify
@pytest.mark.parametrize("argv", [
    ["--method", "lyapunov", "--decay-rate", "1000"],  # solver: 133.9; verification: less
    ["--decay-rate", "1.5"],  # theorem1's structured P caps the rate below 1
    ["--method", "lyapunov", "--decay-rate", "1.5", "--max-input", "1"],
])
def test_the_suggested_decay_rate_passes_when_asked_for(capsys, argv):
    code, _, err = run(capsys, *argv)
    assert code == 2 and "infeasible specification --decay-rate" in err
    suggested = SUGGESTION.search(err).group(1)
    rest = argv[:argv.index("--decay-rate")] + argv[argv.index("--decay-rate") + 2:]
    code, out, err = run(capsys, *rest, "--decay-rate", suggested)
    assert code == 0, err
    assert f"certified decay rate alpha = {float(suggested):.6g} 1/s" in out


@pytest.mark.slow  # a bisection with a verification per step, a few seconds
def test_the_suggested_input_bound_passes_when_asked_for(capsys):
    code, _, err = run(capsys, "--decay-rate", "0.5", "--max-input", "0.5")
    assert code == 2 and "infeasible specification --max-input" in err
    suggested = SUGGESTION.search(err).group(1)
    assert float(suggested) > 0.5
    code, out, err = run(capsys, "--decay-rate", "0.5", "--max-input", suggested)
    assert code == 0, err


def test_a_suggestion_is_only_made_once_a_fresh_run_passes_with_it():
    """The rounded suggestion is confirmed by running it: a value no run certifies (here
    1000 1/s and the values just below, beyond the solver) is never suggested."""
    from design.api import _suggested_decay_rate

    config = DesignConfig(method="lyapunov")
    assert _suggested_decay_rate(config, 1.0) == 1.0
    assert _suggested_decay_rate(config, 1000.0) is None


# ------------------------------------------------------------------ one rule for term bounds
COMPUTED = [-0.102 * np.pi, 0.0, 0.0, 0.102 * np.pi]  # z1, z2 over [0, pi] (paper's Taylor R1)
Z34 = ["-0.4013498244555572", "0.10199999999999998", "-0.10199999999999998",
       "0.4013498244555572"]


def bounds(z1_lo: float) -> list[str]:
    return ["--term-bounds", repr(z1_lo), *(repr(b) for b in COMPUTED[1:]), *Z34]


def test_term_bounds_that_miss_the_range_are_refused_as_input(capsys):
    """5e-10 inside the range: before, accepted as input and then rejected (exit 3) by the
    verification's tighter rule; now one rule refuses it up front."""
    code, _, err = run(capsys, *bounds(COMPUTED[0] + 5e-10))
    assert code == 2
    assert "bounds of z1" in err and "do not contain its range" in err


def test_term_bounds_within_the_allowance_are_accepted_and_verified(capsys):
    code, out, err = run(capsys, *bounds(COMPUTED[0] + 5e-13))
    assert code == 0, err
    assert "verification passed" in out


# ------------------------------------------------------------------ the controller archive
@pytest.mark.parametrize("entry", ["../../x", "/tmp/absolute"])
def test_a_controller_fmu_with_unsafe_entries_is_not_touched(capsys, tmp_path, entry):
    fmu = make_mini_fmu(tmp_path / "Mini.fmu")
    with zipfile.ZipFile(fmu, "a") as z:
        z.writestr(entry, "outside")
    before = fmu.read_bytes()
    code, stdout, err = run(capsys, *LYAPUNOV, "--controller", str(fmu))
    assert code == 2
    assert "the master's archive check refuses it" in err and repr(entry) in err
    assert "designed" not in stdout
    assert fmu.read_bytes() == before


def test_a_directory_as_controller_is_named_a_directory(capsys, tmp_path):
    code, _, err = run(capsys, "--controller", str(tmp_path))
    assert code == 2
    assert f"controller FMU {tmp_path} is a directory" in err and "does not exist" not in err


# ------------------------------------------------------------------ --check-certificate
PAPER = {"P1": [[256.4, -0.007], [-0.004, 256.4]], "P2": [[47.48, 0], [0, 47.48]],
         "M1": [[-84.48, 168.96], [-168.96, -84.48]],
         "M2": [[-131.9, 168.9], [-168.9, -131.9]]}


def papers_rate() -> float:
    """Largest alpha with He(P A_cl) + 2 alpha P < 0 for the published P (N = 0)."""
    p1, p2 = 0.5 * (np.array(PAPER["P1"]) + np.array(PAPER["P1"]).T), np.array(PAPER["P2"])
    kp = -np.linalg.solve(p2, PAPER["M1"])
    kv = -np.linalg.solve(p2, PAPER["M2"])
    p = np.block([[p1, p2], [p2, p2]])
    q = p @ closed_loop(kp, kv)
    return float(eigh(-(q + q.T), 2 * p, eigvals_only=True)[0])


def test_the_papers_certificate_proves_decay_rate_027(capsys, tmp_path):
    out = tmp_path / "cert.json"
    code, stdout, err = run(capsys, "--check-certificate", "paper", "--out", str(out))
    assert code == 0, err
    rec = json.loads(out.read_text())
    assert rec["mode"] == "certificate" and rec["solver"] is None
    assert rec["options"]["check_certificate"] == "paper"
    assert rec["certificate"]["N"]["all_zero"] and rec["n_lmis"] == 81
    rate = rec["decay_rate"]["certified"]
    assert 0.27 < rate <= papers_rate() < 0.271
    assert papers_rate() - rate < 1.01e-6  # the largest (to 6 digits), not a safe guess
    assert f"certified decay rate alpha = {rate:.6g} 1/s" in stdout
    np.testing.assert_allclose(rec["gains"]["Kp"], NAMED_GAINS["paper"][0], atol=3e-3)


def test_a_certificate_file_with_n_and_its_errors(capsys, tmp_path):
    cert = tmp_path / "cert.json"
    cert.write_text(json.dumps(dict(PAPER, N=np.zeros((16, 4, 2)).tolist())))
    code, stdout, err = run(capsys, "--check-certificate", str(cert))
    assert code == 0, err
    assert "certified decay rate alpha = 0.2706" in stdout
    cert.write_text(json.dumps(dict(PAPER, N=np.zeros((4, 4, 2)).tolist())))
    code, _, err = run(capsys, "--check-certificate", str(cert))
    assert code == 2 and "N has shape [4, 4, 2]" in err and "16 multipliers of 4 x 2" in err
    cert.write_text(json.dumps({k: v for k, v in PAPER.items() if k != "M2"}))
    code, _, err = run(capsys, "--check-certificate", str(cert))
    assert code == 2 and "missing M2" in err
    code, _, err = run(capsys, "--check-certificate", str(tmp_path / "none.json"))
    assert code == 2 and "does not exist" in err


def test_a_certificate_that_proves_nothing_is_rejected(capsys, tmp_path):
    cert = tmp_path / "cert.json"
    flipped = dict(PAPER, M1=(-np.array(PAPER["M1"])).tolist())  # Kp -> -Kp: unstable
    cert.write_text(json.dumps(flipped))
    code, _, err = run(capsys, "--check-certificate", str(cert))
    assert code == 3
    assert "check 'grouped LMIs (15) at every vertex' failed" in err
    assert "not Hurwitz" in err


def test_help_documents_the_certificate_file():
    parser = argparse.ArgumentParser()
    add_design_arguments(parser)
    text = " ".join(parser.format_help().split())
    assert "--check-certificate CERT" in text
    for key in ('"P1"', '"M2"', '"N"', "absent means N = 0"):
        assert key in text


# ------------------------------------------------------------------ --check-gains' rate
@pytest.mark.slow  # a bisection with a verification per step, a few seconds
def test_check_gains_on_the_tight_box_reports_the_largest_verified_rate(capsys):
    """Kp = 0.5 I, Kv = 2.5 I decay at 0.219; the Finsler LMIs on the tight box accept 1.499
    (unsound), which the verification rejects: the answer is the largest rate it passes."""
    gains = ["0.5", "0", "0", "0.5", "2.5", "0", "0", "2.5"]
    true_rate = -float(np.max(np.linalg.eigvals(closed_loop(0.5 * np.eye(2),
                                                            2.5 * np.eye(2))).real))
    code, out, err = run(capsys, *TIGHT, "--check-gains", *gains)
    assert code == 0, err
    rate = float(re.search(r"certified decay rate alpha = ([0-9.]+)", out).group(1))
    assert 0.999 * true_rate <= rate <= true_rate
    assert "verification passed" in out


# ------------------------------------------------------------------ the simulated envelope
def test_a_design_whose_simulated_error_leaves_the_envelope_is_rejected():
    """With the gains' true certificate the simulation stays in sqrt(cond P) e^-at |x0|;
    with P = I the envelope is e^-at |x0|, which the error leaves (by 1.8x here): the
    'simulated decay' check must say so, not tolerate it."""
    kp, kv = (np.array(g) for g in NAMED_GAINS["paper"])
    checked = check_gains(kp, kv, DesignConfig(method="lyapunov"))
    alpha = 0.9  # below the true rate 1: the eigenvalue check passes
    good = verify_lyapunov(checked.values, alpha, "optimal", 1e-6, X0)
    assert good.passed, good.explanation()
    bad = verify_lyapunov(dict(checked.values, P=np.eye(4)), alpha, "optimal", 1e-6, X0)
    failed = {c.name: c for c in bad.failures()}
    assert "simulated decay" in failed and not bad.passed
    assert 1.0 < failed["simulated decay"].value < 10.0


def test_a_failed_eigenvalue_check_prints_numbers_that_differ():
    """'max Re = -133.9 > -alpha = -133.9' was printed for a real (small) shortfall: the
    message carries enough digits to show the comparison it made."""
    from design.verify import Verification, check_eigenvalues

    v = Verification()
    check_eigenvalues(v, 2.0 * np.eye(2), 3.0 * np.eye(2), 1.0 + 1e-6)  # eigenvalues -1, -2
    assert not v.passed
    shown = re.search(r"max Re = (\S+) > -alpha = (\S+) ", v.checks[0].detail).groups()
    assert shown[0] != shown[1]
    assert float(shown[0]) > float(shown[1])

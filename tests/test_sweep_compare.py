"""`fivebar sweep --compare A.fmu B.fmu`: the same samples with each controller FMU, side by
side; two FMUs of different contents on one worker run in separate child processes."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import pytest
from sweep_helpers import new_mark, read_rows, run_sweep, same, wait_until_gone

from cosim.study import METRICS
from fmu_src.model.control import PAPER_KP, PAPER_KV

pytestmark = pytest.mark.slow


def with_gains(source: Path, target: Path, kp, kv) -> Path:
    """A copy of the controller FMU that runs these gains by default (resources/gains.json,
    what `fivebar design` writes)."""
    with zipfile.ZipFile(source) as old, zipfile.ZipFile(target, "w") as new:
        for info in old.infolist():
            if info.filename != "resources/gains.json":
                new.writestr(info, old.read(info))
        new.writestr("resources/gains.json", json.dumps({"Kp": kp, "Kv": kv}))
    return target


def test_compare_runs_the_same_samples_with_each_controller(tmp_path, fmu_dir) -> None:
    plain = fmu_dir / "FiveBarController.fmu"
    paper = with_gains(plain, tmp_path / "PaperGains.fmu", PAPER_KP, PAPER_KV)
    study = tmp_path / "s.toml"
    study.write_text('stop_time = 0.5\nsamples = 2\nseed = 9\n[vary]\n"plant.m12" = "±20%"\n'
                     '[gains]\nown = {}\npaper = "paper"\n')
    out = tmp_path / "r.parquet"
    mark = new_mark()
    proc = run_sweep(study, "--out", out, "--fmu-dir", fmu_dir, "--workers", "1",
                     "--compare", plain, paper, mark=mark)
    assert proc.returncode == 0, proc.stderr
    assert wait_until_gone(mark) == []
    rows = {(r["sample"], r["gains"]): r for r in read_rows(out)}
    assert set(rows) == {(s, g) for s in (0, 1) for g in (
        "FiveBarController:own", "FiveBarController:paper", "PaperGains:own",
        "PaperGains:paper")}
    header = proc.stdout.splitlines()[0].split()
    assert header == ["FiveBarController:own", "FiveBarController:paper", "PaperGains:own",
                      "PaperGains:paper"]
    for s in (0, 1):
        assert rows[s, "FiveBarController:own"]["status"] == "ok"
        # the paper's gains, from the FMU's resources or set by [gains]: the same run
        for m in METRICS:
            for other in ("FiveBarController:paper", "PaperGains:paper"):
                assert same(rows[s, "PaperGains:own"][m], rows[s, other][m]), (s, m, other)
        # and not the plain FMU's built-in baseline
        assert abs(rows[s, "PaperGains:own"]["peak_torque"]
                   - rows[s, "FiveBarController:own"]["peak_torque"]) > 1e-3
        assert rows[s, "PaperGains:own"]["plant.m12"] == rows[s, "FiveBarController:own"][
            "plant.m12"]

"""`fivebar sweep --native`: the same study on the native (C) FMUs gives the same rows as on
the pythonfmu FMUs (the two back-ends agree to round-off, 1e-12, on the paper's closed loop)."""

from __future__ import annotations

import pytest
from sweep_helpers import environment, new_mark, read_rows, same, sweep_command, wait_until_gone

from cosim.cli import main
from cosim.study import METRICS

STUDY = """stop_time = 0.5
settle_time = 0.25
samples = 3
seed = 7
[vary]
"plant.m12" = "±20%"
"plant.Iz22" = "±20%"
[gains]
baseline = "baseline"
designed = {}
"""


@pytest.mark.slow
def test_native_sweep_gives_the_rows_of_the_pythonfmu_sweep(tmp_path) -> None:
    import subprocess

    from sweep_helpers import PROJECT

    study = tmp_path / "s.toml"
    study.write_text(STUDY)
    mark = new_mark()
    env = environment(mark, cache=tmp_path / "cache")
    rows = {}
    for kind, extra in (("python", []), ("native", ["--native"])):
        out = tmp_path / f"{kind}.parquet"
        proc = subprocess.run(sweep_command(study, "--out", out, "--workers", "2", *extra),
                              capture_output=True, text=True, env=env, cwd=PROJECT,
                              timeout=900)
        assert proc.returncode == 0, proc.stderr
        assert ("native FMUs in" in proc.stderr) == (kind == "native")
        rows[kind] = {(r["sample"], r["gains"]): r for r in read_rows(out)}
    assert wait_until_gone(mark) == []
    assert rows["python"].keys() == rows["native"].keys() and len(rows["python"]) == 6
    for key, a in rows["python"].items():
        b = rows["native"][key]
        assert a["status"] == b["status"] == "ok", (a["message"], b["message"])
        assert a["run_key"] != b["run_key"]  # other FMUs, other runs (--resume keeps both)
        assert (a["plant.m12"], a["plant.Iz22"]) == (b["plant.m12"], b["plant.Iz22"])
        for m in METRICS:
            assert same(a[m], b[m]), (key, m, a[m], b[m])


def test_native_refuses_another_scenario(tmp_path, fmu_dir, capsys) -> None:
    study = tmp_path / "s.toml"
    study.write_text(STUDY)
    assert main(["sweep", str(study), "--native", "--fmu-dir", str(fmu_dir), "--out",
                 str(tmp_path / "r.parquet")]) == 2
    assert "--native runs the study on the shipped paper scenario" in capsys.readouterr().err

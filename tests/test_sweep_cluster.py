"""`fivebar sweep` end to end on Dask: a local cluster and a `dask scheduler` + `dask worker`
started here on 127.0.0.1 give the rows of the same runs done one by one with `fivebar run`;
failing samples become rows; a killed worker's runs are retried; --resume runs only what an
interrupted study left; nothing started is left running."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest
from sweep_helpers import (
    PROJECT,
    DaskCluster,
    environment,
    new_mark,
    processes_marked,
    read_rows,
    run_sweep,
    same,
    sweep_command,
    wait_for_rows,
    wait_until_gone,
)

from cosim.runlog import read_run
from cosim.study import METRICS
from cosim.summary import SummarySpec, metric_values
from fmu_src.model.control import BASELINE_KP, BASELINE_KV, PAPER_KP, PAPER_KV

pytestmark = pytest.mark.slow

SMALL = """scenario = "paper"
stop_time = 1.0
settle_time = 0.5
samples = 6
seed = 4
[vary]
"plant.m12" = "±20%"
"plant.m22" = [1.0, 1.4]
[gains]
baseline = "baseline"
paper = "paper"
"""  # 6 samples x 2 gain sets = 12 runs of 1 s
GAINS = {"baseline": (BASELINE_KP, BASELINE_KV), "paper": (PAPER_KP, PAPER_KV)}
KEYS = ("sample", "gains", "plant.m12", "plant.m22", "status", "message", *METRICS, "run_key")


@pytest.fixture(scope="module")
def small(tmp_path_factory, fmu_dir):
    root = tmp_path_factory.mktemp("sweep")
    study = root / "small.toml"
    study.write_text(SMALL)
    mark = new_mark()
    out = root / "local.parquet"
    proc = run_sweep(study, "--out", out, "--fmu-dir", fmu_dir, "--workers", "2", mark=mark)
    assert proc.returncode == 0, proc.stderr
    left = wait_until_gone(mark)
    assert left == [], f"left running after the study: {left}"
    return root, study, read_rows(out), proc


@pytest.fixture
def cluster(tmp_path):
    mark = new_mark()
    c = DaskCluster(tmp_path, workers=2, mark=mark)
    try:
        yield c
    finally:
        c.close()
        left = wait_until_gone(mark)
        assert left == [], f"left running after the cluster was stopped: {left}"


def by_run(rows):
    return {(r["sample"], r["gains"]): r for r in rows}


def assert_same_rows(a, b) -> None:
    a, b = by_run(a), by_run(b)
    assert a.keys() == b.keys()
    for key in a:
        for column in KEYS:
            x, y = a[key][column], b[key][column]
            assert same(x, y) if isinstance(x, float) else x == y, (key, column, x, y)


def test_local_cluster_rows_equal_runs_one_by_one(small, fmu_dir) -> None:
    root, _, rows, proc = small
    assert len(rows) == 12 and {r["status"] for r in rows} == {"ok"}
    assert {r["gains"] for r in rows} == {"baseline", "paper"}
    spec = SummarySpec.from_dict({**_paper_summary(), "settle_time": 0.5})
    for row in rows:
        assignments = [f"plant.m12={row['plant.m12']!r}", f"plant.m22={row['plant.m22']!r}"]
        kp, kv = GAINS[row["gains"]]
        assignments = [f"controller.{m}[{i},{j}]={g[i - 1][j - 1]!r}" for m, g in
                       (("Kp", kp), ("Kv", kv)) for i in (1, 2) for j in (1, 2)] + assignments
        log = root / f"run-{row['sample']}-{row['gains']}.mcap"
        done = subprocess.run(
            [sys.executable, "-m", "cosim.cli", "run", "--fmu-dir", str(fmu_dir),
             "--stop-time", "1", "--out", str(log), "--quiet", "--set", *assignments],
            capture_output=True, text=True, cwd=PROJECT)
        assert done.returncode == 0, done.stderr
        alone = metric_values(spec, read_run(log).column)
        for metric in METRICS:
            assert same(row[metric], alone[metric]), (row["sample"], metric)
        assert row["wall_time"] > 0
    # the summary names every gain set and the worst run comes as a fivebar run line
    assert "baseline" in proc.stdout and "paper" in proc.stdout
    # (the study's own settle_time: the line runs a scenario file written beside the results)
    assert f"fivebar run {root / 'local-scenarios'}/" in proc.stdout and "--set" in proc.stdout


def _paper_summary():
    import tomllib

    return tomllib.loads((PROJECT / "cosim/scenarios/paper.toml").read_text())["summary"]


def test_remote_scheduler_gives_the_same_table(small, cluster, fmu_dir, tmp_path) -> None:
    _, study, rows, _ = small
    out = tmp_path / "remote.parquet"
    proc = run_sweep(study, "--out", out, "--fmu-dir", fmu_dir, "--scheduler",
                     cluster.address, mark=cluster.mark)
    assert proc.returncode == 0, proc.stderr
    assert "starting a local Dask cluster" not in proc.stderr
    assert_same_rows(read_rows(out), rows)
    # the FMUs reached the workers by the plugin, not by a shared folder
    for i in range(2):
        assert len(list((tmp_path / f"worker{i}-cache" / "sweep-fmus").glob("*.fmu"))) == 2


def test_failing_samples_become_rows_with_their_message(tmp_path, fmu_dir) -> None:
    study = tmp_path / "fail.toml"
    # theta21_start = theta11_start = 2.3 rad: both elbows at one point, no assembly
    study.write_text('stop_time = 0.5\n[vary]\n"plant.theta21_start" = [1.1, 2.3]\n'
                     '"plant.m12" = [1.0, 1.3]\n')
    out = tmp_path / "r.parquet"
    mark = new_mark()
    logs = tmp_path / "logs"
    proc = run_sweep(study, "--out", out, "--fmu-dir", fmu_dir, "--workers", "1",
                     "--log-runs", logs, mark=mark)
    assert proc.returncode == 0, proc.stderr
    rows = read_rows(out)
    assert len(rows) == 4
    spec = SummarySpec.from_dict(_paper_summary())
    for row in rows:
        log = logs / f"run-{row['sample']:05d}.mcap"
        if row["plant.theta21_start"] == 2.3:
            assert row["status"] == "failed"
            assert "the two points coincide" in row["message"]
            assert row["message"].startswith("plant: cannot initialise the plant")
            assert not log.exists()  # failed at set-up: no log, as with fivebar run
        else:
            assert row["status"] == "ok" and row["message"] == "", row["message"]
            assert row["rms_error"] > 0
            # --log-runs kept the run's log, and it holds this very run
            assert same(metric_values(spec, read_run(log).column)["rms_error"],
                        row["rms_error"])
    assert "2 run(s) failed" in proc.stdout
    assert wait_until_gone(mark) == []


LONGER = """stop_time = 1.5
samples = 10
seed = 2
[vary]
"plant.m12" = "±20%"
"""


def test_a_killed_worker_does_not_end_the_study(cluster, fmu_dir, tmp_path) -> None:
    study = tmp_path / "longer.toml"
    study.write_text(LONGER)
    out = tmp_path / "r.parquet"
    proc = subprocess.Popen(sweep_command(study, "--out", out, "--fmu-dir", fmu_dir,
                                          "--scheduler", cluster.address),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=environment(cluster.mark), cwd=PROJECT)
    try:
        wait_for_rows(out, 2, proc)
        victim = cluster.workers[1]
        victim.send_signal(signal.SIGKILL)  # mid-study: it holds a run (one thread, busy)
        victim.wait()
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    rows = read_rows(out)
    assert sorted(r["sample"] for r in rows) == list(range(10))
    assert {r["status"] for r in rows} == {"ok"}, [r["message"] for r in rows]


def test_resume_runs_only_what_an_interrupted_study_left(fmu_dir, tmp_path) -> None:
    study = tmp_path / "longer.toml"
    study.write_text(LONGER)
    out = tmp_path / "r.parquet"
    mark = new_mark()
    proc = subprocess.Popen(sweep_command(study, "--out", out, "--fmu-dir", fmu_dir,
                                          "--workers", "1"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=environment(mark), cwd=PROJECT)
    try:
        wait_for_rows(out, 3, proc)
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, stderr
    assert "--resume" in stderr
    assert wait_until_gone(mark) == []
    first = {r["run_key"]: r for r in read_rows(out)}
    assert 3 <= len(first) < 10
    again = run_sweep(study, "--out", out, "--fmu-dir", fmu_dir, "--workers", "2", "--resume",
                      mark=mark)
    assert again.returncode == 0, again.stderr
    assert f"{len(first)} already in {out}, {10 - len(first)} to run" in again.stderr
    rows = read_rows(out)
    assert sorted(r["sample"] for r in rows) == list(range(10))
    for r in rows:  # the earlier rows are kept as they were (their wall time too)
        if r["run_key"] in first:
            assert json.dumps(r, default=str) == json.dumps(first[r["run_key"]], default=str)
    assert f"({10 - len(first)} run now" in again.stderr
    assert wait_until_gone(mark) == []
    assert processes_marked(mark) == []

"""Issue 20, the study part: what a hostile new user still broke in `fivebar sweep`, each
case with the command line (or study file) that showed it."""

from __future__ import annotations

from pathlib import Path

import pytest
from sweep_helpers import (
    PROJECT,
    DaskCluster,
    environment,
    new_mark,
    read_rows,
    sweep_command,
    wait_for_rows,
    wait_until_gone,
)

from cosim import sweep
from cosim.cli import main
from cosim.study import load_study, resolve
from cosim.system import open_archives


def write(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture
def no_cluster(monkeypatch):
    """A refused study must not start a cluster (nor build a plan's tasks)."""
    def refuse(*args, **kwargs):
        raise AssertionError("a cluster was started for a study that should be refused")

    monkeypatch.setattr(sweep, "connect", refuse)


def refused(tmp_path: Path, fmu_dir: Path, capsys, text: str, *options: str) -> str:
    out = tmp_path / "r.parquet"
    code = main(["sweep", str(write(tmp_path, text)), "--out", str(out), "--fmu-dir",
                 str(fmu_dir), *options])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1, err
    assert not out.exists()
    return err


# ---------------------------------------------------------------------------- messages
def test_a_relative_range_on_an_unknown_parameter_blames_that_parameter(
        tmp_path, fmu_dir, capsys, no_cluster) -> None:
    err = refused(tmp_path, fmu_dir, capsys, 'samples = 2\n[vary]\n"plant.m99" = "±20%"\n')
    assert "FiveBarPlant.fmu (instance plant) has no parameter 'm99'" in err
    # not the controller's model, and no advice to use { min, max } (which fails the same way)
    assert "controller.m99" not in err and "min, max" not in err


def test_a_string_parameter_is_refused_as_a_string(tmp_path, fmu_dir, capsys,
                                                   no_cluster) -> None:
    err = refused(tmp_path, fmu_dir, capsys,
                  '[vary]\n"controller.assembly_mode" = ["up", "down"]\n')
    assert "controller.assembly_mode is a String; only Real and Integer parameters" in err
    assert "finite number" not in err
    # a string given for a Real parameter is still a wrong value, named as such
    err = refused(tmp_path, fmu_dir, capsys, '[vary]\n"plant.m12" = ["1.0"]\n')
    assert "must be a finite number" in err


@pytest.mark.parametrize("spread", ["±150%", "±100%", "+-100%"])
def test_a_relative_range_obeys_the_rule_of_design(spread, tmp_path, fmu_dir, capsys,
                                                   no_cluster) -> None:
    from design.errors import SpecificationError
    from design.uncertainty import ParameterBox, parse_uncertainty

    err = refused(tmp_path, fmu_dir, capsys, f'samples = 2\n[vary]\n"plant.m12" = "{spread}"\n')
    assert "must lie in [0, 100) %" in err
    # the very same rule, and the same words, as `fivebar design --uncertainty`
    with pytest.raises(SpecificationError) as design:
        ParameterBox(parse_uncertainty([f"plant.m12={spread}"]))
    assert str(design.value).partition(" = ")[2] in err


def test_plus_minus_written_as_plus_hyphen_is_the_same_range(tmp_path, fmu_dir) -> None:
    ranges = []
    for i, sign in enumerate(("±", "+-", "+/-")):
        study = load_study(write(tmp_path, f'samples = 2\n[vary]\n"plant.m12" = "{sign}20%"\n',
                                 f"s{i}.toml"), fmu_dir=fmu_dir)
        v = resolve(study, open_archives(study.scenario)).vary[0]
        ranges.append((v.low, v.high))
    assert ranges[0] == ranges[1] == ranges[2] == pytest.approx((0.96, 1.44))


def test_a_directory_as_the_study_file_is_said_to_be_one(tmp_path, capsys) -> None:
    assert main(["sweep", str(tmp_path), "--out", str(tmp_path / "r.parquet")]) == 2
    err = capsys.readouterr().err
    assert f"study file {tmp_path} is a directory" in err and "does not exist" not in err


# ---------------------------------------------------------------------------- the worker's rows
PAPER = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"


def paper(fmu_dir: Path, stop_time: float, step: float):
    from cosim.scenario import load_scenario, with_overrides

    return with_overrides(load_scenario(PAPER, fmu_dir=fmu_dir), [], stop_time, step)


@pytest.mark.parametrize("assignments, needle", [
    (("plant.m13=1.0",), "m13"),  # a name the plant does not have
    (("plant.m12=heavy",), "heavy"),  # a value that is not a number
])
def test_a_run_refused_at_set_up_is_a_failed_row(assignments, needle, fmu_dir) -> None:
    """The child's answer for a run that `fivebar run` refuses before its first step."""
    from cosim.sweep_worker import execute

    answer = execute(paper(fmu_dir, 0.1, 1e-3), assignments, None)
    assert answer["status"] == "failed" and needle in answer["message"]
    assert answer["metrics"] == {}


def test_a_rows_wall_time_is_the_runs_own_as_the_child_measured_it(fmu_dir, monkeypatch) -> None:
    """run_task takes the time the child measured around the run, not its own around the task
    (which also holds the pipe and a child's start), nor the simulated time."""
    from cosim import sweep_worker
    from cosim.sweep_worker import RunTask, run_task

    class Child:
        def request(self, payload):
            return {"status": "ok", "message": "", "metrics": {"rms_error": 0.5},
                    "wall_time": 0.25}

    monkeypatch.setattr(sweep_worker, "_child", lambda key: Child())
    monkeypatch.setattr(sweep_worker, "delivered_fmu", lambda sha: Path(f"/nowhere/{sha}.fmu"))
    scenario = paper(fmu_dir, 2.0, 1e-3)
    task = RunTask(3, "", "k" * 32, {"plant.m12": 1.1}, ("plant.m12=1.1",), scenario,
                   {spec.name: spec.name * 8 for spec in scenario.instances})
    row = run_task(task)
    assert row["wall_time"] == 0.25 and row["status"] == "ok" and row["rms_error"] == 0.5


def test_the_childs_wall_time_spans_the_runs_set_up_and_steps(fmu_dir, monkeypatch) -> None:
    """At least the master's own timing of the steps (RunResult.wall_time) and of the whole
    runner.run call, at most the child's execute() call: so never the simulated 20 s."""
    import time

    from cosim import runner
    from cosim.sweep_worker import execute

    seen = {}
    real_run = runner.run

    def timed_run(*args, **kwargs):
        started = time.perf_counter()
        outcome = real_run(*args, **kwargs)
        seen["span"] = time.perf_counter() - started
        seen["steps"] = outcome.result.wall_time
        return outcome

    monkeypatch.setattr(runner, "run", timed_run)
    scenario = paper(fmu_dir, 20.0, 1e-2)
    started = time.perf_counter()
    answer = execute(scenario, ("plant.m12=1.1",), None)
    whole = time.perf_counter() - started
    assert answer["status"] == "ok", answer["message"]
    assert 0 < seen["steps"] <= seen["span"] <= answer["wall_time"] <= whole


# ---------------------------------------------------------------------------- size guards
@pytest.fixture
def no_plan(monkeypatch, no_cluster):
    """A study refused for its size draws no sample and builds no task."""
    def refuse(*args, **kwargs):
        raise AssertionError("the samples were drawn for a study too large to start")

    monkeypatch.setattr(sweep, "make_plan", refuse)


@pytest.mark.parametrize("text, runs", [
    ('samples = 10000000\n[vary]\n"plant.m12" = "±20%"\n', "10,000,000 runs"),
    ('[vary]\n' + "".join(f'"plant.{m}" = {{ min = 0.5, max = 1.5, num = 1000 }}\n'
                          for m in ("m11", "m12", "m21", "m22")), "1,000,000,000,000 runs"),
])
def test_a_huge_study_is_refused_with_its_figures(text, runs, tmp_path, fmu_dir, capsys,
                                                  no_plan) -> None:
    err = refused(tmp_path, fmu_dir, capsys, "stop_time = 1.0\n" + text, "--workers", "1")
    assert "this study is too large to start unasked" in err and runs in err
    assert "of tasks in memory" in err and "on 1 worker" in err
    assert "`samples`" in err and "--allow-large-run" in err


def test_a_large_but_allowed_study_is_planned(tmp_path, fmu_dir, monkeypatch) -> None:
    study = load_study(write(tmp_path, 'samples = 200000\n[vary]\n"plant.m12" = "±20%"\n'),
                       fmu_dir=fmu_dir)
    with pytest.raises(Exception, match="too large to start unasked"):
        sweep.check_study_size(study, sweep.count_runs(study), 2, log=False, allow_large=False)
    sweep.check_study_size(study, sweep.count_runs(study), 2, log=False, allow_large=True)


def test_a_studys_horizon_is_checked_by_the_runs_rule(tmp_path, fmu_dir, capsys, no_plan,
                                                      monkeypatch) -> None:
    err = refused(tmp_path, fmu_dir, capsys,
                  'stop_time = 1e6\nsamples = 2\n[vary]\n"plant.m12" = "±20%"\n')
    assert "every run of this study is too large to start unasked" in err
    assert "1,000,000,000 steps" in err and "`stop_time`" in err and "--allow-large-run" in err
    # one rule with `fivebar run`: lowered there, it refuses a small study too
    from cosim import runner

    monkeypatch.setattr(runner, "MAX_RUN_SECONDS", 1e-3)
    err = refused(tmp_path, fmu_dir, capsys,
                  'stop_time = 1.0\nsamples = 2\n[vary]\n"plant.m12" = "±20%"\n')
    assert "every run of this study is too large" in err


def test_allow_large_run_reaches_every_run(tmp_path, fmu_dir, monkeypatch) -> None:
    from cosim import runner
    from cosim.sweep_worker import execute

    study = load_study(write(tmp_path, 'stop_time = 0.1\nsamples = 2\n[vary]\n'
                                       '"plant.m12" = "±20%"\n'), fmu_dir=fmu_dir)
    plan = sweep.make_plan(study, allow_large=True)
    assert all(t.allow_large for t in plan.tasks)
    assert not any(t.allow_large for t in sweep.make_plan(study).tasks)
    monkeypatch.setattr(runner, "MAX_RUN_SECONDS", 1e-3)
    task = plan.tasks[0]
    refused_run = execute(task.scenario, task.assignments, None)
    assert refused_run["status"] == "failed" and "too large" in refused_run["message"]
    assert execute(task.scenario, task.assignments, None, task.allow_large)["status"] == "ok"


class Stop(Exception):
    pass


@pytest.mark.parametrize("options, started", [
    (["--workers", "1000"], 2), (["--workers", "1000", "--oversubscribe"], 1000),
    (["--workers", "2"], 2), ([], 2)])
def test_workers_are_capped_at_the_cores_unless_asked(options, started, tmp_path, fmu_dir,
                                                      monkeypatch, capsys) -> None:
    from cosim import runner

    monkeypatch.setattr(runner, "cores_available", lambda: 2)
    asked = {}

    def connect(scheduler, workers, say, *args, **kwargs):
        asked["workers"] = workers
        raise Stop

    monkeypatch.setattr(sweep, "connect", connect)
    study = write(tmp_path, 'stop_time = 0.1\n[vary]\n"plant.m12" = [1.0]\n')
    with pytest.raises(Stop):
        main(["sweep", str(study), "--out", str(tmp_path / "r.parquet"), "--fmu-dir",
              str(fmu_dir), *options])
    assert asked["workers"] == started
    err = capsys.readouterr().err
    capped = "--workers 1000: this machine has 2 cores; starting 2 workers (pass " \
             "--oversubscribe to start 1000)"
    assert (capped in err) == (options == ["--workers", "1000"])


# ---------------------------------------------------------------------------- one writer, one study
def test_a_second_writer_of_the_same_results_file_is_refused(tmp_path, fmu_dir, capsys,
                                                              no_cluster) -> None:
    """`fivebar sweep s.toml --out same.parquet` twice at once: the second one is refused at
    once, naming the first; once the first is done, the file is free again."""
    import subprocess
    import sys

    out = tmp_path / "sub" / "same.parquet"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from pathlib import Path; from cosim.sweep import "
         "OutputLock; lock = OutputLock(Path(sys.argv[1])); lock.acquire(); print('locked', "
         "flush=True); sys.stdin.read(); lock.release()", str(out)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        study = write(tmp_path, 'stop_time = 0.1\n[vary]\n"plant.m12" = [1.0]\n')
        for extra in ([], ["--resume"]):
            code = main(["sweep", str(study), "--out", str(out), "--fmu-dir", str(fmu_dir),
                         *extra])
            err = capsys.readouterr().err
            assert code == 2, err
            assert (f"--out {out} is being written by another fivebar sweep (process "
                    f"{holder.pid})") in err
        assert not out.parent.exists()  # nothing made for the refused writer
    finally:
        holder.communicate("", timeout=30)
    from cosim.sweep import OutputLock

    lock = OutputLock(out)
    assert not lock.path.exists()  # removed by the writer that held it
    lock.acquire()
    lock.release()


def results_of(tmp_path: Path, fmu_dir: Path, text: str, name: str) -> tuple[Path, Path]:
    """A study file and a results file that this study wrote (one row, as a sweep would)."""
    from cosim.sweep import ResultsFile, make_plan, study_identity

    study_path = write(tmp_path, text, name)
    plan = make_plan(load_study(study_path, fmu_dir=fmu_dir))
    out = tmp_path / "r.parquet"
    task = plan.tasks[0]
    ResultsFile(out, plan.study.names, [{"sample": 0, "gains": "", **task.values,
                                         "status": "ok", "message": "", "run_key": task.key}],
                study_identity(plan.study)).write()
    return study_path, out


STUDY_OF_SEED = 'stop_time = 0.1\nsamples = 3\nseed = {}\n[vary]\n"plant.m12" = "±20%"\n'


def test_resume_refuses_the_results_of_another_study(tmp_path, fmu_dir, capsys,
                                                     no_cluster) -> None:
    _, out = results_of(tmp_path, fmu_dir, STUDY_OF_SEED.format(4), "seed4.toml")
    before = out.read_bytes()
    other = write(tmp_path, STUDY_OF_SEED.format(5) + '"plant.m22" = [1.0]\n', "seed5.toml")
    # another column: refused as before; the same columns, another seed: refused now
    same_columns = write(tmp_path, STUDY_OF_SEED.format(5), "seed5b.toml")
    for study, needle in ((other, "holds the results of another study (columns"),
                          (same_columns, "seed: 4 in the file, 5 now")):
        code = main(["sweep", str(study), "--out", str(out), "--fmu-dir", str(fmu_dir),
                     "--resume"])
        err = capsys.readouterr().err
        assert code == 2 and needle in err, err
    assert "pass --overwrite to discard them" in err
    assert out.read_bytes() == before


@pytest.mark.parametrize("options", [["--resume"], ["--overwrite"]])
def test_resume_of_the_same_study_and_overwrite_go_on(options, tmp_path, fmu_dir,
                                                      monkeypatch, capsys) -> None:
    study, out = results_of(tmp_path, fmu_dir, STUDY_OF_SEED.format(4), "seed4.toml")
    if options == ["--overwrite"]:
        study = write(tmp_path, STUDY_OF_SEED.format(5), "seed5.toml")

    def connect(*args, **kwargs):
        raise Stop

    monkeypatch.setattr(sweep, "connect", connect)
    with pytest.raises(Stop):
        main(["sweep", str(study), "--out", str(out), "--fmu-dir", str(fmu_dir), *options])
    err = capsys.readouterr().err
    if options == ["--resume"]:
        assert f"1 already in {out}, 2 to run" in err


# ---------------------------------------------------------------------------- the cluster
def test_a_closed_scheduler_port_is_said_before_any_client_retries(tmp_path, fmu_dir, capsys,
                                                                   monkeypatch) -> None:
    import socket

    import distributed

    def no_client(*args, **kwargs):
        raise AssertionError("a Dask client was made (and retried for 20 s) for a closed port")

    monkeypatch.setattr(distributed, "Client", no_client)
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    study = write(tmp_path, 'stop_time = 0.1\n[vary]\n"plant.m12" = [1.0]\n')
    code = main(["sweep", str(study), "--fmu-dir", str(fmu_dir), "--out",
                 str(tmp_path / "r.parquet"), "--scheduler", f"tcp://127.0.0.1:{port}"])
    err = capsys.readouterr().err
    assert code == 1
    assert (f"cannot reach a Dask scheduler there (127.0.0.1:{port}: Connection refused); "
            f"start one with `dask scheduler --port {port}`") in err


# long enough that the signal, sent once 2 rows are in the file, always lands among the runs
# (rows reach the file at most once a second: a short study could be over by then)
STUDY_OF_200 = 'stop_time = 1.5\nsamples = 200\nseed = 2\n[vary]\n"plant.m12" = "±20%"\n'


@pytest.mark.slow
@pytest.mark.parametrize("how", ["SIGTERM", "Ctrl-C"])
def test_a_stopped_sweep_keeps_its_rows_and_says_so_in_one_line(how, tmp_path,
                                                                fmu_dir) -> None:
    """SIGTERM as `fivebar run` handles it (exit 130, one line); Ctrl-C at a terminal reaches
    the whole process group, and the workers print no traceback of their own."""
    import os
    import signal
    import subprocess

    study = write(tmp_path, STUDY_OF_200)
    out = tmp_path / "r.parquet"
    mark = new_mark()
    proc = subprocess.Popen(sweep_command(study, "--out", out, "--fmu-dir", fmu_dir,
                                          "--workers", "2", "--quiet"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=environment(mark), cwd=PROJECT, start_new_session=True)
    try:
        wait_for_rows(out, 2, proc)
        if how == "SIGTERM":
            proc.send_signal(signal.SIGTERM)
        else:
            os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    last = stderr.strip().splitlines()[-1]
    rows = len(read_rows(out))
    word = "stopped by SIGTERM" if how == "SIGTERM" else "interrupted"
    assert last.startswith(f"error: {word} after ") and "--resume" in last, stderr
    assert 2 <= rows < 200 and f"after {rows} of 200 runs" in last
    assert stderr.count("error:") == 1
    assert wait_until_gone(mark) == []


@pytest.mark.slow
def test_a_scheduler_left_without_workers_ends_the_study_after_the_timeout(tmp_path,
                                                                           fmu_dir) -> None:
    import signal
    import subprocess

    mark = new_mark()
    cluster = DaskCluster(tmp_path, workers=1, mark=mark)
    try:
        study = write(tmp_path, STUDY_OF_200)
        out = tmp_path / "r.parquet"
        proc = subprocess.Popen(sweep_command(study, "--out", out, "--fmu-dir", fmu_dir,
                                              "--scheduler", cluster.address,
                                              "--worker-timeout", "3", "--quiet"),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=environment(mark), cwd=PROJECT)
        try:
            wait_for_rows(out, 2, proc)
            cluster.workers[0].send_signal(signal.SIGKILL)  # the only worker
            cluster.workers[0].wait()
            _, stderr = proc.communicate(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == 1, stderr
        rows = len(read_rows(out))
        assert (f"--scheduler {cluster.address}: no worker for 3 s (the last one left); "
                f"{rows} of 200 runs done") in stderr
        assert "--worker-timeout inf" in stderr and "--resume" in stderr
        assert 2 <= rows < 200
    finally:
        cluster.close()
    assert wait_until_gone(mark) == []


# ---------------------------------------------------------------------------- "run it alone with"
def test_a_written_scenario_reads_back_as_the_same_scenario(tmp_path, fmu_dir) -> None:
    from dataclasses import replace

    from cosim.scenario import load_scenario
    from cosim.sweep_report import scenario_toml

    study = load_study(write(tmp_path, 'stop_time = 0.5\nsettle_time = 0.25\nsamples = 2\n'
                                       '[vary]\n"plant.m12" = "±20%"\n'), fmu_dir=fmu_dir)
    scenario = replace(study.scenario, instances=tuple(
        replace(s, parameters={**s.parameters, "Kp[1,1]": 2.5, "label": 'a "b"\\c'})
        if s.name == "controller" else s for s in study.scenario.instances))
    path = write(tmp_path, scenario_toml(scenario, "a header\nof two lines"), "s.toml")
    again = load_scenario(path)
    for field in ("name", "connections", "start_time", "stop_time", "step", "scene", "summary"):
        assert getattr(again, field) == getattr(scenario, field), field
    assert again.summary["settle_time"] == 0.25
    for a, b in zip(again.instances, scenario.instances, strict=True):
        assert (a.name, a.fmu, a.parameters) == (b.name, Path(b.fmu).resolve(), b.parameters)


def test_the_printed_command_names_native_and_the_fmu_dir(tmp_path, fmu_dir) -> None:
    from cosim.sweep_report import run_command

    study = load_study(write(tmp_path, 'stop_time = 0.5\nsamples = 2\n[vary]\n'
                                       '"plant.m12" = "±20%"\n'), fmu_dir=fmu_dir)
    line = run_command(study, ("plant.m12=1.1",), native=True)
    assert line == "fivebar run --native --stop-time 0.5 --step 0.001 --set plant.m12=1.1"
    line = run_command(study, ("plant.m12=1.1",), fmu_dir=fmu_dir)
    assert line.startswith(f"fivebar run --fmu-dir {fmu_dir.resolve()} --stop-time 0.5")


def printed_runs(stdout: str) -> list[tuple[int, str, list[str]]]:
    """(sample, gains, command words) of each "run it alone" line the sweep printed."""
    import re
    import shlex

    lines = stdout.splitlines()
    found = []
    for i, line in enumerate(lines):
        match = re.match(r"worst \w+ \(.*\): sample (\d+)(?:, gains (\S+))?; run it alone with",
                         line) or re.match(r"\d+ run\(s\) failed; the first \(sample (\d+)"
                                           r"(?:, gains (\S+))?\)", line)
        if match:
            found.append((int(match.group(1)), match.group(2) or "",
                          shlex.split(lines[i + 1])))
    return found


def rerun(words: list[str], log: Path):
    import subprocess
    import sys

    assert words[:2] == ["fivebar", "run"]
    return subprocess.run([sys.executable, "-m", "cosim.cli", *words[1:], "--out", str(log),
                           "--quiet"], capture_output=True, text=True, cwd=PROJECT, timeout=300)


def rerun_metrics(words: list[str], log: Path) -> dict[str, float]:
    """Run a printed `fivebar run ...` line and take the metrics its own log gives, with the
    summary (settle time) that run recorded."""
    import json

    from cosim.runlog import read_run
    from cosim.summary import SummarySpec, metric_values

    done = rerun(words, log)
    assert done.returncode == 0, done.stderr
    run = read_run(log)
    summary = json.loads(run.metadata["fivebar.run"]["scenario"])["summary"]
    return metric_values(SummarySpec.from_dict(summary), run.column)


@pytest.mark.slow
def test_the_printed_command_reproduces_the_row(tmp_path, fmu_dir) -> None:
    """With the study's own settle_time, --fmu-dir and --compare (a controller FMU that
    `fivebar run` cannot take by option): the printed line gives the row's metrics again."""
    from sweep_helpers import same
    from test_sweep_compare import with_gains

    from cosim.study import METRICS
    from fmu_src.model.control import PAPER_KP, PAPER_KV

    paper = with_gains(fmu_dir / "FiveBarController.fmu", tmp_path / "PaperGains.fmu",
                       PAPER_KP, PAPER_KV)
    cases = {
        "compare": ('stop_time = 0.5\nsettle_time = 0.25\nsamples = 2\nseed = 3\n[vary]\n'
                    '"plant.m12" = "±20%"\n"plant.theta21_start" = [1.1, 2.3]\n',
                    ["--compare", str(fmu_dir / "FiveBarController.fmu"), str(paper)]),
        "options": ('stop_time = 0.5\nsamples = 2\nseed = 3\n[vary]\n"plant.m12" = "±20%"\n',
                    []),
    }
    for name, (text, extra) in cases.items():
        study = write(tmp_path, text, f"{name}.toml")
        out = tmp_path / f"{name}.parquet"
        mark = new_mark()
        proc = subprocess_sweep(study, out, fmu_dir, mark, *extra)
        rows = {(r["sample"], r["gains"]): r for r in read_rows(out)}
        printed = printed_runs(proc.stdout)
        assert printed, proc.stdout
        for sample, gains, words in printed:
            row = rows[sample, gains]
            assert ("-scenarios" in " ".join(words)) == (name == "compare"), words
            log = tmp_path / f"{name}-{sample}-{gains.replace(':', '-')}.mcap"
            if row["status"] != "ok":  # the failed run fails alike, with the same message
                done = rerun(words, log)
                assert done.returncode != 0
                assert row["message"].splitlines()[0] in done.stderr, done.stderr
                continue
            alone = rerun_metrics(words, log)
            for metric in METRICS:
                assert same(row[metric], alone[metric]), (name, sample, gains, metric)
        assert wait_until_gone(mark) == []


def subprocess_sweep(study: Path, out: Path, fmu_dir: Path, mark: str, *extra: str):
    import subprocess

    proc = subprocess.run(sweep_command(study, "--out", out, "--fmu-dir", fmu_dir,
                                        "--workers", "1", "--quiet", *extra),
                          capture_output=True, text=True, env=environment(mark), cwd=PROJECT,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    return proc


@pytest.mark.parametrize("signal_kind", ["SIGTERM", "Ctrl-C"])
def test_a_signal_outside_the_runs_is_said_in_one_line(tmp_path, monkeypatch,
                                                       signal_kind) -> None:
    """A signal while the study loads, the cluster starts or the report is written (outside
    the loop that counts the runs) is the same one-line refusal, exit 130, not a bare
    'interrupted' from the top level."""
    from cosim import cli, sweep
    from cosim.errors import Interrupted

    def stopped(*args, **kwargs):
        raise sweep.Terminated() if signal_kind == "SIGTERM" else KeyboardInterrupt()

    monkeypatch.setattr(sweep, "_sweep", stopped)
    study = write(tmp_path, STUDY_OF_200)
    args = cli.make_parser().parse_args(["sweep", str(study), "--out", str(tmp_path / "r.pq")])
    with pytest.raises(Interrupted) as caught:
        sweep.sweep_main(args, say=lambda line: None, ensure_fmus=lambda *a, **k: tmp_path)
    word = "stopped by SIGTERM" if signal_kind == "SIGTERM" else "interrupted"
    assert str(caught.value).startswith(f"{word} outside the runs") and "--resume" in str(
        caught.value)
    assert caught.value.exit_code == 130

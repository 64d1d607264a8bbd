"""Issue 8, `fivebar run` and the master: every bad input a clear error, every message true,
nothing stale left behind."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from cosim import runner
from cosim.errors import FmuArchiveError, ScenarioError
from cosim.execution import Execution
from cosim.fmu import FmuArchive
from cosim.plot import ends_early
from cosim.runlog import read_run
from cosim.scenario import load_scenario, parse_scenario, with_overrides
from cosim.system import build_system, open_archives, unused_inputs
from fmu_src.model.errors import ModelError
from fmu_src.model.parameters import FiveBarParameters
from fmu_src.model.simulation import FiveBarDAE

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "cosim" / "scenarios" / "paper.toml"


def fivebar(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})


def paper(fmu_dir: Path, *extra: str) -> tuple[str, ...]:
    return ("run", str(SHIPPED), "--fmu-dir", str(fmu_dir), "--quiet", *extra)


# ---------------------------------------------------------------------------- the log file
def test_a_setup_failure_leaves_an_existing_log_alone_and_says_so(tmp_path, fmu_dir,
                                                                  controller_fmu) -> None:
    earlier = b"the log of an earlier, good run"
    (tmp_path / "ex.mcap").write_bytes(earlier)
    proc = fivebar(*paper(fmu_dir, "--stop-time", "0.5", "--out", "ex.mcap",
                          "--set", "plant.l11=-1"), cwd=tmp_path)
    assert proc.returncode == 1
    assert "wrote" not in proc.stdout
    assert ("ex.mcap not written: the run failed during set-up, before the first "
            "communication point; the earlier ex.mcap is unchanged") in proc.stderr
    assert (tmp_path / "ex.mcap").read_bytes() == earlier
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ex.mcap"]  # nothing half-written


def test_a_run_failing_midway_replaces_the_log_and_says_so(tmp_path, fmu_dir,
                                                           controller_fmu) -> None:
    (tmp_path / "ex.mcap").write_bytes(b"the log of an earlier, good run")
    proc = fivebar(*paper(fmu_dir, "--stop-time", "0.2", "--out", "ex.mcap",
                          "--set", "controller.fault_time=0.05"), cwd=tmp_path)
    assert proc.returncode == 1
    assert ("wrote ex.mcap: the log of this failed run, communication points t = 0 .. 0.05 s "
            "(it replaced the earlier ex.mcap)") in proc.stdout
    log = read_run(tmp_path / "ex.mcap")
    assert log.complete and log.metadata["fivebar.summary"]["status"] == "failed"
    assert log.topics["/plant"].count == 51  # t = 0 .. 0.05 s, every point up to the failure
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ex.mcap"]
    fresh = fivebar(*paper(fmu_dir, "--stop-time", "0.01", "--out", "new.mcap"), cwd=tmp_path)
    assert fresh.returncode == 0 and fresh.stdout.strip() == "wrote new.mcap"


def test_out_naming_a_directory_is_refused(tmp_path, fmu_dir, controller_fmu) -> None:
    (tmp_path / "D").mkdir()
    proc = fivebar(*paper(fmu_dir, "--stop-time", "0.1", "--out", "D"), cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("error: --out D is a directory; give the log's file name, "
                                   "e.g. --out D/run.mcap")
    assert proc.stdout == "" and list((tmp_path / "D").iterdir()) == []


# ---------------------------------------------------------------------------- overrides
@pytest.mark.parametrize("option, value, message", [
    ("--stop-time", "inf", "stop_time = inf s (from --stop-time) must be a finite number"),
    ("--step", "inf", "step = inf s (from --step) must be a finite number"),
    ("--step", "nan", "step = nan s (from --step) must be a finite number"),
    ("--step", "1e7", "not a whole number of steps"),
    ("--stop-time", "1_0", "--stop-time '1_0' is not a plain decimal number"),
])
def test_bad_time_overrides_are_refused_before_anything_loads(tmp_path, option, value,
                                                              message) -> None:
    """The shipped scenario without --fmu-dir builds its FMUs into the cache: a bad override
    must be refused before that."""
    cache = tmp_path / "cache"
    proc = fivebar("run", option, value, "--out", "x.mcap",
                   cwd=tmp_path, env={"FIVEBAR_CACHE_DIR": str(cache)})
    assert proc.returncode == 2
    assert len(proc.stderr.splitlines()) == 1 and message in proc.stderr, proc.stderr
    assert not cache.exists() and not (tmp_path / "x.mcap").exists()


def test_the_file_and_the_command_line_share_one_time_grid_rule() -> None:
    data = tomllib.loads(SHIPPED.read_text())
    data["simulation"]["stop_time"] = math.inf
    with pytest.raises(ScenarioError, match=r"^stop_time = inf s must be a finite number$"):
        parse_scenario(data)
    scenario = load_scenario(SHIPPED)
    with pytest.raises(ScenarioError,
                       match=r"^stop_time = inf s \(from --stop-time\) must be a finite"):
        with_overrides(scenario, stop_time="inf")
    with pytest.raises(ScenarioError, match="longer than the horizon"):
        with_overrides(scenario, step="1e9")  # 20 s / 1e9 s rounds to 0 steps
    assert with_overrides(scenario, stop_time="2", step="2e-3").steps == 1000


def test_set_takes_plain_decimals_only_and_each_name_once(fmu_dir, controller_fmu) -> None:
    scenario = load_scenario(SHIPPED, fmu_dir=fmu_dir)
    archives = open_archives(scenario)

    def typed(*assignments: str) -> dict:
        plan = build_system(with_overrides(scenario, list(assignments)), archives)
        return {**plan.instances["plant"].parameters, **plan.instances["controller"].parameters}

    assert typed("plant.l11=0.1")["l11"] == 0.1
    assert typed("plant.l11=1e-1", "controller.Kp[1,1]=-.5")["Kp[1,1]"] == -0.5
    for bad in ("plant.l11=0_1", "plant.l11=1_0.0", "plant.l11=0x1p-3", "plant.l11=1,5"):
        with pytest.raises(ScenarioError, match="is not a plain decimal number"):
            typed(bad)
    with pytest.raises(ScenarioError, match=r"--set plant\.theta11_start is given twice "
                                            r"\('2\.3', then '2\.31'\)"):
        typed("plant.theta11_start=2.3", "plant.theta11_start=2.31")


# ---------------------------------------------------------------------------- run size
def test_a_run_far_too_large_is_refused_with_the_figures(tmp_path, fmu_dir,
                                                         controller_fmu) -> None:
    proc = fivebar(*paper(fmu_dir, "--stop-time", "1e6", "--out", "big.mcap"), cwd=tmp_path)
    assert proc.returncode == 2
    err = proc.stderr
    assert "1,000,000,000 steps" in err and "395 GB of log" in err and "22.2 h" in err
    assert "--no-log" in err and "--allow-large-run" in err and "larger --step" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no log, no partial file
    # the JSON log is estimated at its own size per value
    js = fivebar(*paper(fmu_dir, "--stop-time", "1e6", "--out", "big.mcap", "--log-encoding",
                        "json"), cwd=tmp_path)
    assert js.returncode == 2 and "669 GB of log" in js.stderr


def test_the_log_size_estimate_is_what_a_run_writes(tmp_path, fmu_dir, controller_fmu,
                                                    monkeypatch) -> None:
    scenario = with_overrides(load_scenario(SHIPPED, fmu_dir=fmu_dir), stop_time=1.0)
    plan, _ = runner.prepare(scenario)
    for encoding in ("json", "protobuf"):  # the protobuf default last: used below
        size, seconds = runner.estimate(scenario, plan, log=True, encoding=encoding)
        outcome = runner.run(scenario, tmp_path / "one.mcap", progress=False,
                             log_encoding=encoding)
        assert outcome.result.ok
        written = (tmp_path / "one.mcap").stat().st_size
        assert 0.8 < size / written < 1.25, (encoding, size, written)
    assert seconds == pytest.approx(1000 * 2 * 40e-6)
    # above the limit: refused unless allowed
    monkeypatch.setattr(runner, "MAX_LOG_BYTES", size / 2)
    with pytest.raises(ScenarioError, match="too large to start unasked"):
        runner.run(scenario, tmp_path / "two.mcap", progress=False)
    assert not (tmp_path / "two.mcap").exists()
    allowed = runner.run(scenario, tmp_path / "two.mcap", progress=False, allow_large=True)
    assert allowed.result.ok and allowed.log == tmp_path / "two.mcap"


# ---------------------------------------------------------------------------- FMU errors
def test_a_damaged_fmu_is_one_line_naming_the_entry(tmp_path, fmu_dir, controller_fmu) -> None:
    """A bad CRC inside the binary, with the zip directory intact."""
    bad = tmp_path / "fmus"
    bad.mkdir()
    for name in ("FiveBarPlant.fmu", "FiveBarController.fmu"):
        (bad / name).write_bytes((fmu_dir / name).read_bytes())
    entry = "binaries/linux64/FiveBarPlant.so"
    with zipfile.ZipFile(bad / "FiveBarPlant.fmu") as zf:
        info = zf.getinfo(entry)
        data_at = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    data = bytearray((bad / "FiveBarPlant.fmu").read_bytes())
    data[data_at + info.compress_size // 2] ^= 0xFF
    (bad / "FiveBarPlant.fmu").write_bytes(bytes(data))
    proc = fivebar("run", str(SHIPPED), "--fmu-dir", str(bad), "--stop-time", "0.1",
                   "--out", "c.mcap", cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    # the flipped byte fails zlib's inflate or the CRC, depending on the binary's bytes
    assert lines[0].startswith(f"error: {bad / 'FiveBarPlant.fmu'}: the FMU is damaged: entry "
                               f"'{entry}' cannot be read ("), proc.stderr
    assert "Bad CRC-32" in lines[0] or "while decompressing data" in lines[0], lines[0]


def test_an_fmu_path_naming_a_directory_is_called_one(tmp_path) -> None:
    (tmp_path / "X.fmu").mkdir()
    with pytest.raises(FmuArchiveError, match=r"X\.fmu is a directory; the master reads FMU "
                                              r"archives: give the \.fmu file"):
        FmuArchive.open(tmp_path / "X.fmu")


def test_a_setup_error_shows_its_cause_first_and_once(tmp_path, fmu_dir, controller_fmu) -> None:
    args = paper(fmu_dir, "--stop-time", "0.1", "--no-log", "--set", "controller.Kp[1,1]=nan")
    cause = ("controller: invalid controller set-up: gain Kp[1,1] = nan is not finite; set a "
             "finite gain or run `fivebar design`")
    proc = fivebar(*args, cwd=tmp_path)
    assert proc.returncode == 1
    lines = proc.stderr.splitlines()
    assert lines[0] == f"error: {cause}"
    assert lines[1].startswith("  (controller: fmi2GetReal returned fmi2Error at t = 0 s during "
                               "set-up, in initialisation mode; the run stops here")
    assert len(lines) == 2 and proc.stderr.count("is not finite") == 1
    verbose = fivebar(*args, "--verbose", cwd=tmp_path)
    assert verbose.stderr.count(cause) == 2  # the FMU's own line, as it logged it, too
    assert verbose.stderr.splitlines()[-2] == f"error: {cause}"


def test_a_refused_step_says_what_happened() -> None:
    """The plant's integrator gives up: a torque beyond any physical range, a step below its
    time resolution, accelerations beyond any physical range; "singularity" only near one."""
    def dae(params: FiveBarParameters | None = None) -> FiveBarDAE:
        d = FiveBarDAE(params or FiveBarParameters())
        d.initialise(2.3, 1.1, 0.0, 0.0, 0.7, 1.9)
        return d

    with pytest.raises(ModelError) as info:
        dae().step(1e306, -5e305, 1e-3)
    text = str(info.value)
    assert "input torque (tau1 = 1e+306 N.m, tau2 = -5e+305 N.m) is beyond any physical " \
           "range" in text and "singularity" not in text
    with pytest.raises(ModelError) as info:
        dae().step(0.0, 0.0, 1e-15)
    text = str(info.value)
    assert "communication step 1e-15 s at t = 0 s is below the integrator's time " \
           "resolution" in text and "singularity" not in text
    light = dae(FiveBarParameters(**{**FiveBarParameters().as_dict(),
                                     **{n: 1e-12 for n in ("m11", "m12", "m21", "m22",
                                                           "Iz11", "Iz12", "Iz21", "Iz22")}}))
    error = light._refused_step(light.state, 0.0, 1e3, 1e3, 1e-13, 14, 1e-3)
    text = str(error)
    assert "joint accelerations of" in text and "beyond any physical range (above 1e+09 " \
           "rad/s^2)" in text and "singularity" not in text
    # at a regular configuration with physical torques the cause is the tolerance, not a
    # singularity
    text = str(dae()._refused_step(dae().state, 0.0, 1.0, 1.0, 1e-13, 14, 1e-3))
    assert "clear of any singularity (|sin(theta12 - theta22)| = 0.606)" in text


# ---------------------------------------------------------------------------- free inputs
def test_every_undriven_input_is_warned_once(fmu_dir, controller_fmu) -> None:
    scenario = with_overrides(
        parse_scenario({**tomllib.loads(SHIPPED.read_text()), "connections": [
            "plant.theta11 -> controller.theta11", "controller.tau1 -> plant.tau1"]},
            path=SHIPPED, fmu_dir=fmu_dir),
        ["controller.omega21=0"], stop_time=0.01)
    lines: list[tuple[str, str]] = []
    plan = build_system(scenario, open_archives(scenario))
    result = Execution(scenario, plan,
                       log_printer=lambda i, s, m: lines.append((i, m))).run()
    assert result.ok, result.error
    warned = [(i, m.split()[2]) for i, m in lines if "is driven by no connection" in m]
    assert sorted(warned) == [("controller", "omega11"), ("controller", "theta21"),
                              ("plant", "tau2")]
    assert "it keeps its start value 0 N.m for the whole run" in next(
        m for i, m in lines if i == "plant" and "tau2" in m)


def test_the_documented_scenario_snippet_drives_every_input(fmu_dir, controller_fmu) -> None:
    text = (ROOT / "docs" / "running.md").read_text()
    section = text[text.index("## Scenario files"):text.index("## How the master steps")]
    snippet = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    data = tomllib.loads(snippet)
    for table in ("reference", "scene", "summary"):  # shown empty, with their keys named
        assert data.pop(table) == {}
    scenario = parse_scenario(data, fmu_dir=fmu_dir)
    plan = build_system(scenario, open_archives(scenario))
    for name, inst in plan.instances.items():
        # (the external reference's inputs are unused unless reference_kind = 'external')
        inputs = [v.name for v in inst.archive.model_description.modelVariables
                  if v.causality == "input" and v.name not in unused_inputs(inst)]
        assert inputs and set(inputs) <= set(inst.connected_inputs) | set(inst.parameters), name


# ---------------------------------------------------------------------------- plot and info
def test_plot_says_where_a_damaged_file_stops(tmp_path, fmu_dir, controller_fmu) -> None:
    scenario = with_overrides(load_scenario(SHIPPED, fmu_dir=fmu_dir), stop_time=1.0)
    assert runner.run(scenario, tmp_path / "good.mcap", progress=False).result.ok
    assert ends_early(read_run(tmp_path / "good.mcap")) == []
    data = (tmp_path / "good.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[:len(data) // 2])
    cut = read_run(tmp_path / "cut.mcap")
    t_last = cut.topics["/plant"].log_times[-1] / 1e9
    assert 0.0 < t_last < 1.0
    proc = fivebar("plot", "cut.mcap", "--out", "figs", cwd=tmp_path)
    assert proc.returncode == 0 and "wrote figs/fig2_tracking.png" in proc.stdout
    assert f"fivebar: the figures stop at t = {t_last:.9g} s: cut.mcap is damaged there (" \
           in proc.stderr


def test_info_on_a_directory_and_into_a_closed_pipe(tmp_path, fmu_dir, controller_fmu) -> None:
    (tmp_path / "D").mkdir()
    proc = fivebar("info", "D", cwd=tmp_path)
    assert proc.returncode == 1
    assert proc.stderr.strip() == ("error: D is a directory, not an MCAP file; give a run's log "
                                   "file, e.g. D/run.mcap")
    scenario = with_overrides(load_scenario(SHIPPED, fmu_dir=fmu_dir), stop_time=0.1)
    assert runner.run(scenario, tmp_path / "r.mcap", progress=False).result.ok
    reader = subprocess.Popen([sys.executable, "-m", "cosim.cli", "info", "r.mcap"],
                              cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    reader.stdout.close()  # like `| head` that has read what it wanted
    _, err = reader.communicate(timeout=120)
    assert err == b"" and reader.returncode == 141

"""Issue 20, the inputs and outputs of the commands: concurrent writers of one --out, outputs
checked before any work, binary or damaged inputs, the compiler rule, leftovers, and
messages that must say the truth. Every refusal is one line on stderr, exit code 2, no
traceback and no file left.

Tests run as root, where a read-only folder (chmod) does not stop a write: an output that
cannot be written is made here by putting it under a regular *file* (`F/out`), which fails
for every user (ENOTDIR)."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from cosim.runlog import read_run
from cosim.scenario import load_scenario
from cosim.ssp import NS, SSD_NAME
from cosim.ssp_export import export_ssp

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "cosim" / "scenarios" / "paper.toml"
STUDY = ROOT / "cosim" / "studies" / "mass_mismatch.toml"


def fivebar(*args: str, cwd: Path, env: dict | None = None,
            timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def refused(proc: subprocess.CompletedProcess, *wanted: str) -> str:
    """The one-line refusal the standards ask for; returns the line."""
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and len(lines) == 1, proc.stderr
    for text in wanted:
        assert text in lines[0], lines[0]
    return lines[0]


# ---------------------------------------------------------------------------- concurrent runs
@pytest.mark.parametrize("writer", ["process", "inline"])
def test_two_runs_with_one_out_each_write_their_own_finished_file(tmp_path, fmu_dir,
                                                                  controller_fmu,
                                                                  writer) -> None:
    """Two `fivebar run --out same.mcap` at once: each writes a file of its own and renames
    it, finished, to same.mcap; the file there is one run's complete log, never two runs
    written into one temporary file (which truncated it, and made the second run report
    `not written ... unchanged` about a file it had written into)."""
    common = ("run", str(SHIPPED), "--fmu-dir", str(fmu_dir), "--stop-time", "4", "--quiet",
              "--out", "same.mcap", *(["--inline-log"] if writer == "inline" else []))
    kp = {"a": "1", "b": "1.5"}
    procs = {}
    for name, value in kp.items():
        procs[name] = subprocess.Popen(
            [sys.executable, "-m", "cosim.cli", *common, "--set", f"controller.Kp[1,1]={value}"],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    outs = {name: p.communicate(timeout=300) for name, p in procs.items()}
    for name, p in procs.items():
        out, err = outs[name]
        assert p.returncode == 0, err
        assert out.startswith("wrote same.mcap") and "not written" not in err, (out, err)
    assert listing(tmp_path) == ["same.mcap"]  # no temporary file left behind
    log = read_run(tmp_path / "same.mcap")
    assert log.complete and log.topics["/plant"].count == 4001
    import json

    resolved = json.loads(log.metadata["fivebar.run"]["scenario"])
    written_by = [n for n, v in kp.items() if float(resolved["instances"]["controller"]
                                                    ["parameters"]["Kp[1,1]"]) == float(v)]
    assert len(written_by) == 1
    # the last to rename says it replaced the other's file; the other never says its log
    # is at same.mcap once it was replaced
    last = outs[written_by[0]][0]
    assert last.strip() == ("wrote same.mcap (it replaced a same.mcap another process wrote "
                            "meanwhile)")
    other = outs["b" if written_by == ["a"] else "a"][0]
    assert other.strip() == "wrote same.mcap" or "not this run's log" in other


def test_a_run_says_what_another_process_did_to_its_out(tmp_path) -> None:
    """describe_log tells the truth about --out when this run did not write it: unchanged
    only when it is the very file that was there before the run."""
    from cosim.execution import RunResult
    from cosim.runner import RunOutcome, describe_log, file_identity

    out = tmp_path / "ex.mcap"
    out.write_bytes(b"an earlier log")
    before = file_identity(out)
    failed = RunOutcome(RunResult(t_end=0.0, steps=0, wall_time=0.0, error=RuntimeError("x")),
                        before=before)
    assert describe_log(out, failed, 0.0).endswith(f"the earlier {out} is unchanged")
    (tmp_path / "other").write_bytes(b"another run's log")
    os.replace(tmp_path / "other", out)  # what another run with this --out does
    said = describe_log(out, failed, 0.0)
    assert "unchanged" not in said and "replaced meanwhile by another process" in said
    out.unlink()
    assert "removed meanwhile by another process" in describe_log(out, failed, 0.0)


# ---------------------------------------------------------------------------- output paths
OUTPUTS = {
    "sweep --out": ["sweep", str(STUDY), "--out", "F/r.parquet"],
    "sweep --figures under a file": ["sweep", str(STUDY), "--figures", "F/figs"],
    "sweep --figures a file": ["sweep", str(STUDY), "--figures", "small.toml"],
    "sweep --log-runs": ["sweep", str(STUDY), "--log-runs", "F/logs"],
    "export-ssp --out": ["export-ssp", "--out", "F/s.ssp"],
    "build --out": ["build", "--out", "F/fmus"],
    "build --native --out": ["build", "--native", "--out", "F"],
    "plot --out under a file": ["plot", "pb.mcap", "--out", "F/figs"],
    "plot --out the run itself": ["plot", "pb.mcap", "--out", "pb.mcap"],
    "run --out the scenario itself": ["run", "small.toml", "--out", "small.toml"],
}


@pytest.mark.parametrize("argv", OUTPUTS.values(), ids=OUTPUTS.keys())
def test_an_output_that_cannot_be_written_is_refused_before_any_work(tmp_path, argv) -> None:
    (tmp_path / "F").write_text("a regular file: nothing can be created under it\n")
    (tmp_path / "small.toml").write_text("[simulation]\n")
    (tmp_path / "pb.mcap").write_bytes(b"\x89MCAP0\r\n")
    before = {p: p.read_bytes() for p in tmp_path.iterdir()}
    proc = fivebar(*argv, cwd=tmp_path, env={"FIVEBAR_CACHE_DIR": str(tmp_path / "cache")})
    flag = next(a for a in argv if a.startswith("--") and a != "--native")
    line = refused(proc, f"error: {flag} ")
    assert "F is a file, not a directory" in line or "is the input file itself" in line or (
        "small.toml is a file, not a directory" in line)
    assert {p: p.read_bytes() for p in tmp_path.iterdir()} == before  # nothing built, no cache


# ---------------------------------------------------------------------------- binary inputs
@pytest.mark.parametrize("argv, name, what", [
    (["run", "pb.mcap"], "pb.mcap", "scenario file (TOML text): it is an MCAP log"),
    (["export-ssp", "bin.toml"], "bin.toml", "scenario file (TOML text): it is a binary file"),
    (["sweep", "system.ssp"], "system.ssp", "study file (TOML text): it is a zip archive"),
])
def test_a_binary_file_given_as_scenario_or_study_is_refused(tmp_path, argv, name,
                                                             what) -> None:
    (tmp_path / "pb.mcap").write_bytes(b"\x89MCAP0\r\n\xff\x00\x01")
    (tmp_path / "bin.toml").write_bytes(bytes(range(256)))
    with zipfile.ZipFile(tmp_path / "system.ssp", "w") as zf:
        zf.writestr("SystemStructure.ssd", "<x/>")
    files = listing(tmp_path)
    refused(fivebar(*argv, cwd=tmp_path), f"error: {name} is not a {what}")
    assert listing(tmp_path) == files


# ---------------------------------------------------------------------------- damaged SSPs
@pytest.fixture(scope="module")
def ssp(fmu_dir: Path, controller_fmu: Path, tmp_path_factory) -> Path:
    return export_ssp(load_scenario(SHIPPED, fmu_dir=fmu_dir),
                      tmp_path_factory.mktemp("ssp") / "system.ssp")


def rewrite(ssp: Path, out: Path, member: str, edit) -> Path:
    with zipfile.ZipFile(ssp) as zf:
        files = {n: zf.read(n) for n in zf.namelist()}
    files[member] = edit(files[member])
    with zipfile.ZipFile(out, "w") as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    return out


@pytest.mark.parametrize("member", [SSD_NAME, "resources/controller.ssv"])
def test_malformed_xml_inside_an_ssp_is_named_with_its_line(ssp, tmp_path, member) -> None:
    with zipfile.ZipFile(ssp) as zf:
        assert member in zf.namelist()
    cut = rewrite(ssp, tmp_path / "cut.ssp", member, lambda xml: xml[:len(xml) // 2])
    line = refused(fivebar("run", str(cut), "--no-log", cwd=tmp_path),
                   f"{cut}: {member} inside the archive is not well-formed XML (line ",
                   "fivebar export-ssp")
    assert "XMLSyntaxError" not in line
    assert listing(tmp_path) == ["cut.ssp"]


def test_a_connection_to_a_connector_the_component_does_not_declare_is_refused(
        ssp, tmp_path) -> None:
    """The controller's connector theta11 removed, the connection to it kept: the FMU has the
    variable, so only the SSD's own declarations can tell (SSP 1.0: a connection joins
    connectors of the elements)."""
    from lxml import etree

    def drop_connector(xml: bytes) -> bytes:
        root = etree.fromstring(xml)
        for connector in root.iterfind(".//ssd:Component[@name='controller']/ssd:Connectors/"
                                       "ssd:Connector[@name='theta11']", NS):
            connector.getparent().remove(connector)
            return etree.tostring(root)
        raise AssertionError("the export has no controller connector theta11")

    edited = rewrite(ssp, tmp_path / "edited.ssp", SSD_NAME, drop_connector)
    refused(fivebar("run", str(edited), "--no-log", cwd=tmp_path),
            "connection plant.theta11 -> controller.theta11: component controller declares "
            "no connector 'theta11'")


def test_a_damaged_ssp_names_export_ssp_as_the_fix(ssp, tmp_path) -> None:
    data = bytearray(ssp.read_bytes())
    with zipfile.ZipFile(ssp) as zf:
        info = zf.getinfo(SSD_NAME)
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    data[start + 10] ^= 0xFF  # inside the SSD's compressed data: its CRC fails
    (tmp_path / "bad.ssp").write_bytes(bytes(data))
    line = refused(fivebar("run", "bad.ssp", "--no-log", cwd=tmp_path), "the SSP is damaged",
                   "export it again (`fivebar export-ssp`)")
    assert "fivebar build" not in line


# ---------------------------------------------------------------------------- the compiler rule
@pytest.mark.parametrize("cc, wanted", [
    ("false", "compiling FiveBarPlant.so with "),
    ("/nonexistent/cc", "CC='/nonexistent/cc': /nonexistent/cc is not an executable file"),
    ("no-such-cc -O2", "CC='no-such-cc -O2': no-such-cc is not found on PATH"),
])
def test_a_compiler_that_is_missing_or_fails_is_one_line_exit_2(tmp_path, cc, wanted) -> None:
    proc = fivebar("build", "--native", "--out", "native", cwd=tmp_path, env={"CC": cc})
    line = refused(proc, f"error: {wanted}")
    assert "CC=gcc" in line  # how to fix
    assert listing(tmp_path) in ([], ["native"])


@pytest.mark.parametrize("argv", [
    ["run", "--native", "--no-log"],
    ["export-ssp", "--native", "--out", "s.ssp"],
    ["sweep", str(STUDY), "--native", "--out", "r.parquet"],
    ["design", "--method", "robust", "--mass-uncertainty", "0.2"],
], ids=["run", "export-ssp", "sweep", "design"])
def test_every_command_refuses_a_missing_compiler_alike(tmp_path, argv) -> None:
    """One rule: what `build --native` says (exit 2, one line), `run`, `export-ssp` and
    `sweep --native` and the robust design say too, before anything is built or solved."""
    proc = fivebar(*argv, cwd=tmp_path, env={"CC": "/nonexistent/cc",
                                              "FIVEBAR_CACHE_DIR": str(tmp_path / "cache")})
    refused(proc, "error: ", "CC='/nonexistent/cc': /nonexistent/cc is not an executable",
            "CC=gcc")
    assert not list((tmp_path / "cache").glob("*fmus-*"))


# ---------------------------------------------------------------------------- leftovers
def wait_for(condition, proc: subprocess.Popen, what: str, timeout: float = 120.0) -> None:
    import time

    deadline = time.monotonic() + timeout
    while not condition():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


@pytest.mark.parametrize("kind", ["toml", "ssp"])
def test_a_killed_runs_extractions_are_removed_by_the_next_run(tmp_path, fmu_dir, ssp,
                                                               kind) -> None:
    """SIGKILL leaves the run's folder (its FMUs' extractions) in the temporary directory;
    the next run removes it, and leaves the temporary directory as it found it."""
    import signal

    temp = tmp_path / "tmp"
    temp.mkdir()
    env = {**os.environ, "TMPDIR": str(temp)}
    source = [str(ssp)] if kind == "ssp" else [str(SHIPPED), "--fmu-dir", str(fmu_dir)]
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", *source, "--quiet",
                             "--no-log", "--stop-time", "600", "--allow-large-run"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    folder = temp / f"fivebar-run-{proc.pid}"
    # both instances extracted (and loaded): the run is stepping
    wait_for(lambda: len(list(folder.glob("fivebar_*"))) == 2, proc, "no extraction seen")
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    left = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
    assert left > 1e5  # what SIGKILL leaves: the FMUs' binaries and sources
    again = subprocess.run([sys.executable, "-m", "cosim.cli", "run", *source, "--quiet",
                            "--no-log", "--stop-time", "0.01"], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert listing(temp) == []


def test_the_sweep_fmu_cache_is_trimmed_when_a_new_fmu_arrives(tmp_path, monkeypatch) -> None:
    """sweep-fmus/ keeps the 32 most recently delivered FMUs and any delivered within a day;
    the rest, anything unused for 30 days and killed writes' temporary files go (README,
    "The cache")."""
    import hashlib
    import time

    from cosim import sweep_worker

    monkeypatch.setenv("FIVEBAR_CACHE_DIR", str(tmp_path))
    folder = tmp_path / "sweep-fmus"
    folder.mkdir()
    now = time.time()

    def put(data: bytes, age_days: float, name: str | None = None) -> Path:
        path = folder / (name or f"{hashlib.sha256(data).hexdigest()}.fmu")
        path.write_bytes(data)
        os.utime(path, (now - age_days * 86400, now - age_days * 86400))
        return path

    two_days = [put(b"fmu %d" % i, 2 + i / 1000) for i in range(34)]  # oldest last
    ancient = put(b"ancient", 40)
    recent = put(b"used an hour ago", 1 / 24)
    killed_write = put(b"half", 2 / 24, ".fmu-abc")
    writing_now = put(b"half", 0.0, ".fmu-def")
    # a study delivers one of the two-day-old FMUs again: it counts as just used
    sweep_worker.cached_fmu(two_days[-1].stem, b"fmu 33")
    new = sweep_worker.cached_fmu(hashlib.sha256(b"new").hexdigest(), b"new")
    kept = {p.name for p in folder.iterdir()}
    # ranks by last delivery: new, two_days[-1], recent, then two_days[0..]: 32 are kept
    expected = {new, two_days[-1], recent, *two_days[:29], writing_now}
    assert kept == {p.name for p in expected}
    assert ancient.name not in kept and killed_write.name not in kept


def readme_commands() -> list[str]:
    import re

    text = "\n".join(p.read_text() for p in [ROOT / "README.md",
                                              *sorted((ROOT / "docs").glob("*.md"))])
    found = []
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        for line in block.splitlines():
            command = re.match(r"\s*(fivebar (?:run|sweep|export-ssp|plot|build)\b[^#]*)", line)
            if command:
                found.append(command.group(1).rstrip(" \\"))
    return found


def test_readme_commands_write_only_where_git_ignores() -> None:
    """The commands of the README (and docs/), run from the repository root, leave nothing
    untracked: each
    output (the --out given, else the command's default, and a sweep's figures beside it) is
    ignored by .gitignore (out/, *.mcap)."""
    import re

    from cosim.cli import make_parser

    parser = make_parser()
    defaults = {name: sub.get_default("out") for name, sub in
                parser._subparsers._group_actions[0].choices.items()}  # noqa: SLF001
    outputs = []
    for command in readme_commands():
        verb = command.split()[1]
        given = re.search(r"--out (\S+)", command)
        out = given.group(1) if given else defaults[verb]
        outputs.append(out)
        if verb == "sweep":
            outputs.append(str(Path(out).with_name(Path(out).stem + "-figures")) + "/x.png")
            logs = re.search(r"--log-runs (\S+)", command)
            if logs:
                outputs.append(logs.group(1))
        if verb in ("plot", "build"):
            outputs[-1] = out.rstrip("/") + "/x"
    assert len(outputs) >= 10
    proc = subprocess.run(["git", "check-ignore", "--no-index", "--verbose",
                           "--non-matching", *outputs], cwd=ROOT, capture_output=True,
                          text=True)
    tracked = [line.split("\t")[1] for line in proc.stdout.splitlines()
               if line.startswith("::")]
    assert tracked == [], f"documented commands would leave untracked files: {tracked}"


# ---------------------------------------------------------------------------- messages
def test_json_log_schemas_give_each_unit_once(tmp_path, fmu_dir, controller_fmu) -> None:
    import json

    from mcap.reader import make_reader

    proc = fivebar("run", str(SHIPPED), "--fmu-dir", str(fmu_dir), "--stop-time", "0.01",
                   "--quiet", "--log-encoding", "json", "--out", "j.mcap", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "j.mcap", "rb") as f:
        schemas = make_reader(f).get_summary().schemas.values()
    plant = next(json.loads(s.data) for s in schemas if s.name == "FiveBarPlant")
    theta = plant["properties"]["theta11"]
    assert theta["unit"] == "rad"
    assert theta["description"] == "Angle of actuated joint 11 from the x axis [rad]"
    for schema in schemas:
        if s_is_instance(schema):
            for name, field in json.loads(schema.data)["properties"].items():
                unit = field["unit"]
                if unit:
                    assert field["description"].count(f"[{unit}]") == 1, (name, field)


def s_is_instance(schema) -> bool:
    return schema.encoding == "jsonschema" and schema.name.startswith("FiveBar")


def test_export_ssp_has_the_verbose_its_failures_point_to(tmp_path, fmu_dir,
                                                         controller_fmu) -> None:
    """A set-up the FMUs refuse: the message says `--verbose shows every line the FMUs
    logged`, and export-ssp --verbose does show them: every line of the quiet output and the
    FMU lines it held back (the FMUs log each refusal more than once)."""
    argv = ("export-ssp", str(SHIPPED), "--fmu-dir", str(fmu_dir), "--set", "plant.l11=-1",
            "--out", "s.ssp")
    quiet = fivebar(*argv, cwd=tmp_path)
    assert quiet.returncode == 1 and "--verbose shows every line" in quiet.stderr
    assert "Fatal py exception" not in quiet.stderr
    verbose = fivebar(*argv, "--verbose", cwd=tmp_path)
    assert verbose.returncode == 1 and "Traceback" not in verbose.stderr
    quiet_lines, verbose_lines = quiet.stderr.splitlines(), verbose.stderr.splitlines()
    assert set(quiet_lines) <= set(verbose_lines)
    held_back = [line for line in verbose_lines if line.startswith("error: plant: ")]
    assert len(held_back) > sum(line.startswith("error: plant: ") for line in quiet_lines)
    assert listing(tmp_path) == []


@pytest.mark.parametrize("argv, message", [
    (["--step", "-1e-3"], "step = -0.001 s (from --step) must be positive"),
    (["--stop-time", "-5"], "stop_time = -5.0 s (from --stop-time) must be after start_time"),
])
def test_a_negative_number_is_taken_as_an_options_value(tmp_path, fmu_dir, argv,
                                                        message) -> None:
    refused(fivebar("run", str(SHIPPED), "--fmu-dir", str(fmu_dir), "--no-log", *argv,
                    cwd=tmp_path), f"error: {message}")


def test_design_without_restrictions_says_what_it_evaluated(tmp_path) -> None:
    """--restrictions none has no bounded term: no polytope, not "1 vertices"."""
    proc = fivebar("design", "--restrictions", "none", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    first = proc.stdout.splitlines()[0]
    assert "no bounded term (a single point, no polytope), 1 grouped LMI (15)" in first
    assert "vertices" not in first
    default = fivebar("design", cwd=tmp_path)
    assert "16 vertices, 81 grouped LMIs (15)" in default.stdout.splitlines()[0]

"""End to end from a subprocess in a temporary directory: build, design, run, plot, info; the
MCAP file read back with the mcap reader."""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

STOP = 2.0
STEP = 1e-3
N = round(STOP / STEP)
SHIPPED = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"


def fivebar(*args: str, cwd: Path, env: dict | None = None, check: bool = True):
    script = Path(sys.executable).with_name("fivebar")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "cosim.cli"]
    proc = subprocess.run(command + list(args), cwd=cwd, capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(f"fivebar {' '.join(args)} exited {proc.returncode}:\n"
                             f"{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory: pytest.TempPathFactory, controller_fmu: Path):
    work = tmp_path_factory.mktemp("e2e")
    out = {"work": work}
    out["build"] = fivebar("build", "--out", ".", cwd=work)
    out["design"] = fivebar("design", "--controller", "FiveBarController.fmu", "--out",
                            "design.json", cwd=work)
    shutil.copy(SHIPPED, work / "paper.toml")
    # --log-encoding json: these tests hold the JSON log to its layout (test_cosim_binlog.py
    # checks the protobuf default against it)
    out["run"] = fivebar("run", "paper.toml", "--stop-time", str(STOP), "--out", "run.mcap",
                         "--log-encoding", "json",
                         cwd=work)
    out["plot"] = fivebar("plot", "run.mcap", "--out", "figures", cwd=work)
    out["info"] = fivebar("info", "run.mcap", cwd=work)
    return out


def read_mcap(path: Path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(channel.topic, schema, m) for schema, channel, m in reader.iter_messages()]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    return summary, messages, metadata, attachments


def test_commands_succeed(pipeline) -> None:
    work = pipeline["work"]
    assert {"FiveBarPlant.fmu", "FiveBarController.fmu"} <= {p.name for p in work.iterdir()}
    # the design stage wrote an accepted design and put its gains into the controller FMU
    import zipfile

    record = json.loads((work / "design.json").read_text())
    assert record["verdict"] == "accepted"
    with zipfile.ZipFile(work / "FiveBarController.fmu") as zf:
        gains = json.loads(zf.read("resources/gains.json"))
    assert gains["Kp"] == record["gains"]["Kp"] and gains["Kv"] == record["gains"]["Kv"]
    assert "Traceback" not in pipeline["run"].stderr
    assert "largest closure residual" in pipeline["run"].stdout
    assert "faster than real time" in pipeline["run"].stdout
    for name in ("fig2_tracking.png", "fig3_torques_closure.png", "tracking_error.png",
                 "end_effector.png"):
        png = work / "figures" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    info = pipeline["info"].stdout
    assert "state: complete" in info
    assert re.search(rf"/plant\s+{N + 1} messages", info)
    assert re.search(rf"/controller\s+{N + 1} messages", info)
    assert "largest closure residual" in info


def test_topics_schemas_and_counts(pipeline) -> None:
    summary, messages, _, _ = read_mcap(pipeline["work"] / "run.mcap")
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == {"/plant", "/controller", "/scene", "/log"}
    for topic in topics.values():
        assert topic.message_encoding == "json"
        assert summary.schemas[topic.schema_id].encoding == "jsonschema"
    names = {t: summary.schemas[c.schema_id].name for t, c in topics.items()}
    assert names == {"/plant": "FiveBarPlant", "/controller": "FiveBarController",
                     "/scene": "foxglove.SceneUpdate", "/log": "foxglove.Log"}
    counts = summary.statistics.channel_message_counts
    assert counts[topics["/plant"].id] == counts[topics["/controller"].id] == N + 1
    plant_schema = json.loads(summary.schemas[topics["/plant"].schema_id].data)
    props = plant_schema["properties"]
    assert props["theta11"]["unit"] == "rad" and props["tau1"]["unit"] == "N.m"
    assert props["tau1"]["causality"] == "input" and props["x_E"]["causality"] == "output"
    assert all(p["description"] for p in props.values())
    controller_schema = json.loads(summary.schemas[topics["/controller"].schema_id].data)
    assert {"tau1", "error1", "x_ref", "theta11", "omega21"} <= set(
        controller_schema["properties"])


def test_one_message_per_instance_per_point(pipeline) -> None:
    _, messages, _, _ = read_mcap(pipeline["work"] / "run.mcap")
    for topic in ("/plant", "/controller"):
        ms = [(schema, m) for t, schema, m in messages if t == topic]
        assert [m.sequence for _, m in ms] == list(range(N + 1))
        for _, m in ms:
            assert m.log_time == m.publish_time == round(m.sequence * STEP * 1e9)
        fields = set(json.loads(ms[0][0].data)["properties"])
        for _, m in ms[:: N // 7]:
            data = json.loads(m.data)
            assert set(data) == fields
            assert all(isinstance(v, float | int) and math.isfinite(v) for v in data.values())
    log_times = [m.log_time for t, _, m in messages if t in ("/plant", "/controller")]
    assert log_times == sorted(log_times)


def test_scene_draws_the_mechanism(pipeline) -> None:
    _, messages, _, _ = read_mcap(pipeline["work"] / "run.mcap")
    plant = {m.log_time: json.loads(m.data) for t, _, m in messages if t == "/plant"}
    scenes = [(m.log_time, json.loads(m.data)) for t, _, m in messages if t == "/scene"]
    assert scenes[0][0] == 0 and scenes[-1][0] == round(STOP * 1e9)
    assert len(scenes) == round(STOP * 25) + 1  # 25 Hz in the shipped scenario
    log_time, scene = scenes[len(scenes) // 2]
    entities = {e["id"]: e for e in scene["entities"]}
    assert set(entities) == {"mechanism", "trace", "reference"}
    chains = entities["mechanism"]["lines"]
    assert [line["type"] for line in chains] == [0, 0]  # LINE_STRIP
    tip1, tip2 = chains[0]["points"][-1], chains[1]["points"][-1]
    values = plant[log_time]
    assert math.isclose(tip1["x"], values["x_E"], abs_tol=1e-12)
    assert math.isclose(tip1["y"], values["y_E"], abs_tol=1e-12)
    assert math.hypot(tip1["x"] - tip2["x"], tip1["y"] - tip2["y"]) < 1e-12  # closed chain
    assert len(entities["mechanism"]["spheres"]) == 5
    circle = entities["reference"]["lines"][0]
    assert circle["type"] == 1  # LINE_LOOP
    radii = [math.hypot(p["x"] - 0.0, p["y"] - 0.19) for p in circle["points"]]
    assert max(abs(r - 0.01) for r in radii) < 1e-7  # drawn to 0.1 um
    assert len(entities["trace"]["lines"][0]["points"]) > 10
    for e in scene["entities"]:
        assert e["frame_id"] == "world" and e["timestamp"]["sec"] * 10**9 + e["timestamp"][
            "nsec"] == log_time


def test_metadata_and_attachments(pipeline) -> None:
    work = pipeline["work"]
    _, _, metadata, attachments = read_mcap(work / "run.mcap")
    run = metadata["fivebar.run"]
    assert float(run["step"]) == STEP and float(run["stop_time"]) == STOP
    scenario = json.loads(run["scenario"])
    plant_params = scenario["instances"]["plant"]["parameters"]
    controller_params = scenario["instances"]["controller"]["parameters"]
    assert float(plant_params["l11"]) == 0.102 and float(plant_params["theta11_start"]) == 2.3
    assert {"Kp[1,1]", "Kv[2,2]", "fault_time", "assembly_mode", "radius"} <= set(
        controller_params)
    fmus = json.loads(run["fmus"])
    for name, file in (("plant", "FiveBarPlant.fmu"), ("controller", "FiveBarController.fmu")):
        assert fmus[name]["sha256"] == hashlib.sha256((work / file).read_bytes()).hexdigest()
        assert len(fmus[name]["guid"]) >= 32
    versions = json.loads(run["versions"])
    assert {"python", "fmpy", "mcap", "pythonfmu", "fivebar-cosim"} <= set(versions)
    assert metadata["fivebar.summary"]["status"] == "ok"
    assert attachments["paper.toml"] == (work / "paper.toml").read_bytes()
    import zipfile

    with zipfile.ZipFile(work / "FiveBarController.fmu") as zf:
        assert attachments["controller/design.json"] == zf.read("resources/design.json")


def test_shipped_scenario_uses_the_cache(tmp_path, controller_fmu) -> None:
    env = {"FIVEBAR_CACHE_DIR": str(tmp_path / "cache")}
    first = fivebar("run", "--stop-time", "0.2", "--out", "a.mcap", "--quiet", cwd=tmp_path,
                    env=env)
    assert "building the FMUs for this checkout into the cache" in first.stderr
    assert "running the shipped paper scenario" in first.stderr
    second = fivebar("run", "--stop-time", "0.2", "--out", "b.mcap", "--quiet", cwd=tmp_path,
                     env=env)
    assert "building" not in second.stderr
    cached = list((tmp_path / "cache").glob("fmus-*/FiveBarPlant.fmu"))
    assert len(cached) == 1
    assert (tmp_path / "a.mcap").stat().st_size > 0 and (tmp_path / "b.mcap").exists()
    cached[0].unlink()  # a damaged entry is rebuilt, not trusted
    third = fivebar("run", "--stop-time", "0.2", "--out", "c.mcap", "--quiet", cwd=tmp_path,
                    env=env)
    assert "replacing the incomplete cache entry" in third.stderr
    assert cached[0].is_file()


def test_cache_key_follows_everything_the_cached_fmus_are_made_from(monkeypatch) -> None:
    import fmu_src.build
    from cosim import cache

    key = cache.cache_key()
    assert cache.cache_key() == key  # deterministic
    monkeypatch.setattr(cache, "DEMO_DESIGN", ("--method", "lyapunov", "--decay-rate", "0.3"))
    assert cache.cache_key() != key
    monkeypatch.undo()
    monkeypatch.setattr(fmu_src.build, "source_digest", lambda *a, **k: "changed sources")
    # a changed source changes a file's identity, which the key's stamp sees (a patched
    # digest does not; tests/test_start_caches.py tests the stamp): hash the contents here
    monkeypatch.setattr(cache, "stamped_digests", lambda _n, _i, compute, _c="": compute())
    assert cache.cache_key() != key
    monkeypatch.undo()
    monkeypatch.setattr(cache, "_tool_versions", lambda: "pythonfmu=9.9")
    assert cache.cache_key() != key


@pytest.mark.slow
def test_demo_runs_the_whole_chain(tmp_path, controller_fmu) -> None:
    proc = fivebar("demo", "--out", "out", "--stop-time", "1", cwd=tmp_path)
    out = tmp_path / "out"
    label = "designed gains"
    header = proc.stdout.splitlines()[0]
    assert label in header and "baseline" in header
    rows = {line[:28].strip(): line for line in proc.stdout.splitlines()[1:]}
    assert "largest closure residual" in rows and "faster than real time" in rows
    for name in ("designed", "baseline"):
        log_path = out / f"{name}.mcap"
        with open(log_path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary.statistics.message_count > 2000
        assert len(list((out / "figures" / name).glob("*.png"))) == 5
    assert (out / "figures" / "tracking_error_comparison.png").stat().st_size > 10_000
    assert (out / "summary.txt").read_text() == proc.stdout  # the side-by-side summary, kept
    # the baseline run really ran the baseline gains
    _, _, metadata, _ = read_mcap(out / "baseline.mcap")
    params = json.loads(metadata["fivebar.run"]["scenario"])["instances"]["controller"][
        "parameters"]
    assert float(params["Kp[1,1]"]) == 1.5 and float(params["Kv[2,2]"]) == 2.5
    assert float(params["Kp[1,2]"]) == 0.0
    # and the designed run ran the gains the design stage wrote (sound method, alpha = 1.5)
    record = json.loads((out / "design.json").read_text())
    assert record["method"] == "lyapunov" and record["verdict"] == "accepted"
    _, _, metadata, _ = read_mcap(out / "designed.mcap")
    params = json.loads(metadata["fivebar.run"]["scenario"])["instances"]["controller"][
        "parameters"]
    kp = [[float(params[f"Kp[{i},{j}]"]) for j in (1, 2)] for i in (1, 2)]
    assert kp == record["gains"]["Kp"]  # 17 significant digits survive the round trip

"""The log's two encodings (protobuf, the default, and JSON) (issue 10).

One run of the shipped scenario in each encoding, read back with the mcap package's reader
and its protobuf decoder (mcap-protobuf-support) or the json module: the same values at every
t_k, the same schema information, the same scene; the file's promises (metadata first and
last, attachments, chunks every 0.25 s). The live view: tests/test_live_view.py.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from mcap.reader import make_reader
from mcap.records import Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from cosim.observers.encodings import field_names, fields_metadata, file_descriptor_set
from cosim.observers.recorder import McapRecorder
from cosim.runlog import read_run

pytestmark = pytest.mark.slow  # subprocess runs of the master, a few seconds each

SHIPPED = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
STOP, STEP = 1.0, 1e-3
N = round(STOP / STEP)
INSTANCES = {"/plant": "FiveBarPlant", "/controller": "FiveBarController"}


def fivebar(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"fivebar {' '.join(args)}:\n{proc.stdout}\n{proc.stderr}"
    return proc


def paper(fmu_dir: Path, *extra: str) -> list[str]:
    return ["run", str(SHIPPED), "--fmu-dir", str(fmu_dir), "--stop-time", str(STOP),
            "--quiet", *extra]


def read_all(path: Path) -> dict:
    """Every message of every topic, decoded by the standard readers: per topic a list of
    (log_time, sequence, publish_time, value), value a protobuf message or a JSON object."""
    out: dict = {"topics": {}, "schemas": {}, "channels": {}}
    factory, decoders = DecoderFactory(), {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "not a finished file"
        out["summary"] = summary
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding == "json":
                value = json.loads(message.data)
            else:
                if channel.id not in decoders:
                    decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                value = decoders[channel.id](message.data)
            out["topics"].setdefault(channel.topic, []).append(
                (message.log_time, message.sequence, message.publish_time, value))
            out["schemas"][channel.topic] = schema
            out["channels"][channel.topic] = channel
        out["metadata"] = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        out["attachments"] = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory, fmu_dir: Path, controller_fmu: Path):
    work = tmp_path_factory.mktemp("encodings")
    fivebar(*paper(fmu_dir, "--out", "pb.mcap"), cwd=work)
    fivebar(*paper(fmu_dir, "--out", "js.mcap", "--log-encoding", "json"), cwd=work)
    return {"work": work, "protobuf": read_all(work / "pb.mcap"),
            "json": read_all(work / "js.mcap")}


def test_both_encodings_decode_to_identical_values(runs) -> None:
    """Every field at every t_k: the protobuf value is the JSON one, bit for bit (JSON writes
    repr(), which reads back exactly); log_time the same; sequence k (JSON), k + 1 (SDK)."""
    pb, js = runs["protobuf"], runs["json"]
    for topic in INSTANCES:
        assert pb["channels"][topic].message_encoding == "protobuf"
        assert pb["schemas"][topic].encoding == "protobuf"
        a, b = pb["topics"][topic], js["topics"][topic]
        assert len(a) == len(b) == N + 1
        times = [round(k * STEP * 1e9) for k in range(N + 1)]
        assert [m[0] for m in a] == [m[0] for m in b] == times
        assert [m[2] for m in a] == times  # publish_time = log_time
        assert [m[1] for m in b] == list(range(N + 1))
        assert [m[1] for m in a] == list(range(1, N + 2))
        names = list(b[0][3])
        fields = dict(zip(names, field_names(names), strict=True))
        for (_, _, _, message), (_, _, _, row) in zip(a, b, strict=True):
            assert set(row) == set(names)
            got = {n: getattr(message, f) for n, f in fields.items()}
            assert got == row  # float ==: exact; the paper's run has no non-finite value
    # and runlog (fivebar info / plot) reads both the same, keyed by FMI names
    logs = [read_run(runs["work"] / name) for name in ("pb.mcap", "js.mcap")]
    for topic in INSTANCES:
        t_pb, t_js = logs[0].topics[topic], logs[1].topics[topic]
        assert t_pb.fields == t_js.fields
        for name in t_js.fields:
            assert np.array_equal(t_pb.column(name), t_js.column(name))
            assert t_pb.unit(name) == t_js.unit(name)


def test_schemas_carry_every_fmi_name_unit_and_description(runs, fmu_dir) -> None:
    pb, js = runs["protobuf"], runs["json"]
    for topic, model in INSTANCES.items():
        variables = {v.name: v for v in read_model_description(
            str(fmu_dir / f"{model}.fmu")).modelVariables}
        props = json.loads(js["schemas"][topic].data)["properties"]
        fields = json.loads(pb["channels"][topic].metadata["fivebar.fields"])
        assert [f["name"] for f in fields] == list(props)  # same variables, same order
        for f in fields:
            var = variables[f["name"]]
            unit = var.unit or (var.declaredType.unit if var.declaredType else "") or ""
            assert f["unit"] == props[f["name"]]["unit"] == unit and unit
            assert f["description"] == var.description and f["description"]
            assert f["causality"] == var.causality == props[f["name"]]["causality"]
        assert pb["schemas"][topic].name == f"fivebar.{model}"
        message = pb["topics"][topic][0][3]
        descriptor = message.DESCRIPTOR
        assert [fd.json_name for fd in descriptor.fields] == [f["name"] for f in fields]
        assert [fd.name for fd in descriptor.fields] == [f["field"] for f in fields]
        assert all(fd.type == fd.TYPE_DOUBLE for fd in descriptor.fields)
        meta = pb["channels"][topic].metadata
        assert meta["instance"] == topic[1:] and meta["fmu"] == f"{model}.fmu"


def test_field_names_are_mangled_stably_and_decode() -> None:
    """FMI names that are not protobuf identifiers get a documented, collision-free field
    name; the FMI name stays the field's json_name; a standard decoder accepts the schema."""
    names = ["theta11", "x_E", "Kp[1,1]", "Kp_1_1_", "Kp(1,1)", "der(x)", "1st", "a.b"]
    mangled = field_names(names)
    assert mangled == ["theta11", "x_E", "Kp_1_1__2", "Kp_1_1_", "Kp_1_1__3", "der_x_",
                       "f_1st", "a_b"]
    assert field_names(names) == mangled  # stable
    fields = [{"name": n, "unit": "m", "causality": "output", "description": f"about {n}"}
              for n in names]
    schema = Schema(id=1, name="fivebar.Odd", encoding="protobuf",
                    data=file_descriptor_set("Odd", fields))
    decode = DecoderFactory().decoder_for("protobuf", schema)
    setup_values = np.array([[1.5, -2.0, math.nan, math.inf, -math.inf, 0.0, 1e-300, 7.0]])
    from cosim.observers.encodings import ProtoRows

    coder = ProtoRows(len(names), 4)
    message = decode(coder.encode(setup_values))
    got = [getattr(message, f) for f in mangled]
    assert np.array_equal(got, setup_values[0], equal_nan=True)
    from google.protobuf.json_format import MessageToDict

    assert list(MessageToDict(message)) == [n for n, v in zip(names, setup_values[0],
                                                              strict=True) if v != 0.0]
    meta = json.loads(fields_metadata(fields))
    assert [(m["name"], m["field"]) for m in meta] == list(zip(names, mangled, strict=True))


def test_schema_bytes_are_what_protobuf_serializes() -> None:
    """The hand-written FileDescriptorSet is google.protobuf's own, byte for byte."""
    from google.protobuf import descriptor_pb2

    names = ["theta11", "Kp[1,1]", *[f"v{i}" for i in range(20)]]
    fields = [{"name": n, "unit": "", "causality": "output", "description": ""} for n in names]
    fds = descriptor_pb2.FileDescriptorSet()
    f = fds.file.add(name="fivebar/Odd.proto", package="fivebar", syntax="proto3")
    message = f.message_type.add(name="Odd")
    for number, (fmi, name) in enumerate(zip(names, field_names(names), strict=True), 1):
        message.field.add(name=name, number=number, json_name=fmi,
                          type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
                          label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL)
    assert file_descriptor_set("Odd", fields) == fds.SerializeToString()
    with pytest.raises(ValueError, match="'fivebar.Odd' is not an identifier"):
        file_descriptor_set("fivebar.Odd", fields)


def test_non_finite_values_in_both_encodings(tmp_path: Path) -> None:
    """protobuf keeps NaN and infinities; JSON writes null (read back as NaN)."""
    fields = [{"name": n, "unit": "rad", "description": "d", "causality": "output"}
              for n in ("a", "b[1]")]
    rows = [1.0, 2.0, math.nan, 0.1, -math.inf, 3.0]
    logs = {}
    for encoding in ("protobuf", "json"):
        setup = {"path": str(tmp_path / f"{encoding}.mcap"), "start_time": 0.0, "step": 0.5,
                 "steps": 2, "encoding": encoding, "batch_steps": 3,
                 "topics": [{"topic": "/x", "instance": "x", "schema_name": "X",
                             "fields": fields, "offset": 0}]}
        recorder = McapRecorder(setup)
        recorder.rows(0, 3, np.array(rows))
        recorder.finish({"status": "ok"})
        logs[encoding] = read_run(tmp_path / f"{encoding}.mcap").topics["/x"]
    pb, js = logs["protobuf"], logs["json"]
    assert np.array_equal(pb.column("a"), [1.0, math.nan, -math.inf], equal_nan=True)
    assert np.array_equal(js.column("a"), [1.0, math.nan, math.nan], equal_nan=True)
    assert pb.column("b[1]").tolist() == js.column("b[1]").tolist() == [2.0, 0.1, 3.0]
    assert pb.log_times == js.log_times == [0, 500_000_000, 1_000_000_000]


def test_scene_is_the_same_drawing_in_both_encodings(runs) -> None:
    pb, js = runs["protobuf"], runs["json"]
    a, b = pb["topics"]["/scene"], js["topics"]["/scene"]
    assert pb["schemas"]["/scene"].name == "foxglove.SceneUpdate"
    assert pb["schemas"]["/scene"].encoding == "protobuf"
    assert [m[0] for m in a] == [m[0] for m in b] == [round(i * 0.04 * 1e9)
                                                      for i in range(round(STOP * 25) + 1)]
    for (t_ns, _, _, update), (_, _, _, scene) in zip(a[::7], b[::7], strict=True):
        entities = {e.id: e for e in update.entities}
        expected = {e["id"]: e for e in scene["entities"]}
        assert list(entities) == list(expected) == ["mechanism", "trace", "reference"]
        for name, entity in entities.items():
            want = expected[name]
            assert entity.frame_id == want["frame_id"] == "world"
            assert entity.timestamp.seconds * 10**9 + entity.timestamp.nanos == t_ns
            assert len(entity.lines) == len(want["lines"])
            for line, wline in zip(entity.lines, want["lines"], strict=True):
                assert line.type == wline["type"]
                assert line.thickness == wline["thickness"]
                assert (line.color.r, line.color.g, line.color.b, line.color.a) == tuple(
                    wline["color"][c] for c in "rgba")
                assert len(line.points) == len(wline["points"])
                for p, q in zip(line.points, wline["points"], strict=True):
                    # JSON rounds the polylines (trace, circle) to 0.1 um
                    assert abs(p.x - q["x"]) <= 5.1e-8 and abs(p.y - q["y"]) <= 5.1e-8
                    assert p.z == q["z"] == 0
            assert len(entity.spheres) == len(want["spheres"])
            for s, ws in zip(entity.spheres, want["spheres"], strict=True):
                assert s.pose.position.x == ws["pose"]["position"]["x"]
                assert s.pose.position.y == ws["pose"]["position"]["y"]
                assert s.size.x == ws["size"]["x"] > 0
                assert s.pose.orientation.w == 1.0


def test_protobuf_file_keeps_the_log_promises(runs) -> None:
    """Metadata first and last, attachments, /log lines, chunks every 0.25 s of simulation
    (the first one closed at t_0), and every chunk a unit of CRC-checked data."""
    path = runs["work"] / "pb.mcap"
    kinds = [type(r).__name__ for r in StreamReader(open(path, "rb"),  # noqa: SIM115
                                                    emit_chunks=True).records]
    assert kinds[:2] == ["Header", "Metadata"]
    data_end = kinds.index("DataEnd")
    assert kinds[data_end - 1] == "Metadata" and "Chunk" not in kinds[data_end:]
    pb = runs["protobuf"]
    assert set(pb["metadata"]) == {"fivebar.run", "fivebar.summary"}
    assert pb["metadata"]["fivebar.summary"]["status"] == "ok"
    assert {"foxglove-sdk", "protobuf"} <= set(json.loads(
        pb["metadata"]["fivebar.run"]["versions"]))
    assert pb["attachments"]["paper.toml"] == SHIPPED.read_bytes()
    chunks = sorted(pb["summary"].chunk_indexes, key=lambda c: c.message_start_time)
    assert chunks[0].message_end_time == 0  # the first chunk closes at t_0
    spans = [c.message_end_time - c.message_start_time for c in chunks[1:]]
    assert len(chunks) >= round(STOP / 0.25) + 1
    assert max(spans) <= round(0.25e9)
    assert pb["summary"].statistics.channel_message_counts[
        pb["channels"]["/plant"].id] == N + 1
    logs = pb["topics"]["/log"]
    assert logs and all(m[3].name in ("plant", "controller") for m in logs)
    assert pb["channels"]["/log"].message_encoding == "protobuf"


def test_info_and_plot_read_the_protobuf_log(runs) -> None:
    work = runs["work"]
    info = fivebar("info", "pb.mcap", cwd=work).stdout
    assert "state: complete" in info
    assert re.search(rf"/plant\s+{N + 1} messages\s+fivebar.FiveBarPlant \(protobuf\)", info)
    assert "largest closure residual" in info
    js_info = fivebar("info", "js.mcap", cwd=work).stdout
    figures = [line for line in info.splitlines() if line.startswith("  ") and "  " in
               line.strip() and ("error" in line or "tau" in line or "closure" in line)]
    assert figures and all(f in js_info for f in figures)  # the same summary figures
    fivebar("plot", "pb.mcap", "--out", "figures", cwd=work)
    assert len(list((work / "figures").glob("*.png"))) == 5  # task_and_joint_errors too

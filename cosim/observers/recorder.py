"""Writes the run's MCAP file: one topic per instance, /scene, /log, metadata, attachments.

`McapRecorder` does the encoding and the writing, from rows of float64 values (one row per
communication point, every instance's values side by side). It runs either in the master's
process or, by default, in a writer process of its own (see `mcap_logger.py`), so that the
encoding and the writer use the machine's second core. With `live` set it also serves the
messages over the Foxglove WebSocket protocol (the Foxglove SDK's server).

Layout (the contract that `fivebar plot` and `fivebar info` read), in the encoding `protobuf`
(the default, written by the Foxglove SDK's native MCAP writer):
- topic `/<instance>`, schema `fivebar.<model identifier>` (protobuf, see `encodings.py`):
  one double per logged FMI variable; channel metadata `fivebar.fields` gives each field's
  FMI name, unit, causality and description. log_time = publish_time = round(t_k * 1e9) ns;
  sequence = k + 1 (the SDK numbers a channel's messages from 1).
- `/scene`: foxglove.SceneUpdate, `/log`: foxglove.Log (protobuf) with the FMUs' log lines.
and in the encoding `json` (`--log-encoding json`, written by the mcap package's writer):
- topic `/<instance>`, message encoding `json`, schema encoding `jsonschema` named after the
  FMU's model identifier: a flat object keyed by FMI names, the instance's Real outputs and
  inputs at t_k (non-finite values as null); the schema gives each field's unit, causality and
  description. log_time = publish_time = round(t_k * 1e9) ns; sequence = k.
- `/scene`: foxglove.SceneUpdate (JSON), `/log`: foxglove.Log (JSON) with the FMUs' log lines.
- metadata `fivebar.run` (scenario, parameters, step, horizon, FMU hashes and GUIDs, tool
  versions) first, `fivebar.summary` last; attachments: the scenario file, design records.
- chunks are closed every `chunk_seconds` of simulated time (and at least every second of wall
  time), so a killed writer loses at most that much.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..scene import (
    LOG_SCHEMA,
    SCENE_UPDATE_SCHEMA,
    FiveBarScene,
    Geometry,
    RobotScene,
    schema_bytes,
)
from .encodings import ProtoRows, described, fields_metadata, file_descriptor_set, schema_name
from .mcap_chunks import ChunkWriter, RowLayout
from .outputs import FoxgloveOut, McapOut

LOG_LEVELS = {0: 2, 1: 3, 2: 3, 3: 4, 4: 5, 5: 3}  # FMI status -> foxglove.LogLevel
WALL_CHUNK_SECONDS = 1.0
ENCODINGS = ("protobuf", "json")
CHUNKED = True  # protobuf without a live view: mcap_chunks.ChunkWriter (False: the SDK's)


def instance_schema(title: str, fields: list[dict[str, str]]) -> dict[str, Any]:
    return {
        "title": title,
        "description": f"Values of an instance of {title} at a communication point t_k: "
                       "outputs at t_k and the inputs applied from t_k on (null: not finite)",
        "type": "object",
        "properties": {
            f["name"]: {"type": ["number", "null"], "unit": f["unit"],
                        "causality": f["causality"],
                        "description": described(f["description"], f["unit"])}
            for f in fields
        },
        "required": [f["name"] for f in fields],
    }


def encode_slow(names: list[str], values: list[float]) -> bytes:
    """JSON with non-finite values as null (JSON has no NaN or infinity)."""
    return json.dumps({n: (v if math.isfinite(v) else None) for n, v in zip(names, values,
                                                                            strict=True)},
                      separators=(",", ":")).encode()


def _log_payload_json(t_ns: int, level: int, instance: str, message: str) -> bytes:
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return json.dumps({"timestamp": {"sec": sec, "nsec": nsec}, "level": level,
                       "message": message, "name": instance, "file": "", "line": 0}).encode()


def _log_payload_protobuf(t_ns: int, level: int, instance: str, message: str) -> bytes:
    from foxglove.messages import Log, LogLevel, Timestamp

    sec, nsec = divmod(t_ns, 1_000_000_000)
    levels = (LogLevel.Unknown, LogLevel.Debug, LogLevel.Info, LogLevel.Warning,
              LogLevel.Error, LogLevel.Fatal)
    return Log(timestamp=Timestamp(sec=sec, nsec=nsec), level=levels[level], message=message,
               name=instance).encode()


class McapRecorder:
    """The MCAP side of the logger; `setup` describes topics, metadata and attachments,
    `setup["encoding"]` ("protobuf", the default, or "json") the messages, `setup["live"]`
    (None, or {"host", "port"}) the live view."""

    def __init__(self, setup: dict[str, Any]) -> None:
        self.setup = setup
        self.path = Path(setup["path"])
        # the file is written under this name and renamed to final_path once finished, so
        # that a file of the final name is always a finished log (see partial_path)
        self.final_path = Path(setup["final_path"]) if setup.get("final_path") else None
        self.start_time = float(setup["start_time"])
        self.step = float(setup["step"])
        self.chunk_seconds = float(setup.get("chunk_seconds", 0.25))
        self.encoding = setup.get("encoding", "protobuf")
        if self.encoding not in ENCODINGS:
            raise ValueError(f"log encoding {self.encoding!r}: expected one of "
                             f"{', '.join(ENCODINGS)}")
        binary = self.encoding == "protobuf"
        compression = setup.get("compression", "lz4")
        chunk_bytes = setup.get("chunk_bytes", 64 * 2**20)
        live = setup.get("live")
        self.chunked = binary and live is None and CHUNKED
        if self.chunked:  # blocks of messages in one call each (mcap_chunks.py)
            self.outs: list[Any] = [ChunkWriter(self.path, compression, chunk_bytes)]
        elif binary:  # one SDK context: the file and the live view from the same log call
            self.outs = [FoxgloveOut(self.path, compression, chunk_bytes, live)]
        else:  # the live view's server first: a port in use leaves no file behind
            server = [FoxgloveOut(None, compression, chunk_bytes, live)] if live else []
            self.outs = [McapOut(self.path, compression, chunk_bytes), *server]
        self.file_out = self.outs[0]
        # per instance topic: (channels (one per out), lo, hi, JSON template or protobuf
        # encoder, FMI names)
        self.topics: list[tuple[list[Any], int, int, Any, list[str]]] = []
        for topic in setup["topics"]:
            fields = topic["fields"]
            names = [f["name"] for f in fields]
            meta = {"instance": topic["instance"], "fmu": topic.get("fmu", "")}
            if binary:
                schema = (schema_name(topic["schema_name"]), "protobuf",
                          file_descriptor_set(topic["schema_name"], fields))
                meta["fivebar.fields"] = fields_metadata(fields)
                coder: Any = ProtoRows(len(names), int(setup.get("batch_steps", 1000)))
            else:
                schema = (topic["schema_name"], "jsonschema",
                          schema_bytes(instance_schema(topic["schema_name"], fields)))
                coder = "{" + ",".join(f'"{n}":%r' for n in names) + "}"
            channels = [out.channel(topic["topic"], schema, self.encoding, meta)
                        for out in self.outs]
            self.topics.append((channels, topic["offset"], topic["offset"] + len(names),
                                coder, names))
        if binary:
            from foxglove.messages import Log, SceneUpdate

            log_schema = _schema_of(Log)
            scene_schema = _schema_of(SceneUpdate)
            self._log_payload = _log_payload_protobuf
        else:
            log_schema = ("foxglove.Log", "jsonschema", schema_bytes(LOG_SCHEMA))
            scene_schema = ("foxglove.SceneUpdate", "jsonschema",
                            schema_bytes(SCENE_UPDATE_SCHEMA))
            self._log_payload = _log_payload_json
        self.log_channels = [out.channel("/log", log_schema, self.encoding) for out in self.outs]
        self.log_sequence = 0
        self.scene = None
        scene = setup.get("scene")
        if scene:
            self.scene_channels = [out.channel("/scene", scene_schema, self.encoding)
                                   for out in self.outs]
            if "robot" in scene:  # any robot: every joint coordinate, in the model's order
                self.scene = RobotScene(scene["robot"], int(scene.get("trace_points", 200)),
                                        self.encoding, scene.get("circle"))
                self.scene_angles = None
                self.scene_joints = scene["joints"]
            else:
                self.scene = FiveBarScene(Geometry(**scene["geometry"]),
                                          trace_points=int(scene.get("trace_points", 200)),
                                          encoding=self.encoding)
                self.scene_angles = scene["angles"]
            self.scene_every = max(1, int(scene["every"]))
            self.scene_ref = scene.get("ref")
            self.scene_sequence = 0
            self.last_step = int(setup.get("steps", -1))
        for name, data in setup.get("metadata", {}).items():
            self.file_out.metadata(name, data)
        for name, media_type, data in setup.get("attachments", []):
            self.file_out.attach(name, media_type, data)
        self.file_out.flush()
        if self.chunked:
            self.layout = RowLayout([channels[0] for channels, *_ in self.topics],
                                    [coder for *_, coder, _ in self.topics],
                                    [(lo, hi) for _, lo, hi, _, _ in self.topics])
        self._chunk_t0 = self.start_time
        self._chunk_wall = time.monotonic()
        self.rows_written = 0
        self.t_last: float | None = None

    # ------------------------------------------------------------------ data
    def rows(self, k0: int, count: int, data: Any) -> None:
        """`count` rows of values for k = k0 .. k0 + count - 1 (data: flat float64 buffer)."""
        if self.encoding == "json":
            self._rows_json(k0, count, data)
        elif self.chunked:
            self._rows_chunked(k0, count, data)
        else:
            self._rows_protobuf(k0, count, data)
        self.rows_written += count
        if count:
            self.t_last = self.start_time + (k0 + count - 1) * self.step
            t_ns = round(self.t_last * 1e9)
            for out in self.outs:
                out.tick(t_ns)
        if time.monotonic() - self._chunk_wall >= WALL_CHUNK_SECONDS and self.t_last is not None:
            self._close_chunk(self.t_last)

    def _rows_json(self, k0: int, count: int, data: Any) -> None:
        values = data.tolist() if hasattr(data, "tolist") else list(data)
        width = len(values) // count if count else 0
        start, h = self.start_time, self.step
        for r in range(count):
            k = k0 + r
            t = start + k * h
            t_ns = round(t * 1e9)
            row = values[r * width:(r + 1) * width]
            for channels, lo, hi, template, names in self.topics:
                vals = row[lo:hi]
                if math.isfinite(sum(vals)):
                    payload = (template % tuple(vals)).encode()
                else:
                    payload = encode_slow(names, vals)
                for out, channel in zip(self.outs, channels, strict=True):
                    out.add(channel, t_ns, payload, t_ns, k)
            self._after_row(k, t, t_ns, row)

    def _rows_protobuf(self, k0: int, count: int, data: Any) -> None:
        if not count:
            return
        values = np.asarray(data, dtype="<f8") if isinstance(data, list) else np.frombuffer(
            data, dtype="<f8")
        values = values.reshape(count, -1)
        # the whole batch encoded at once; then, per message, a slice handed straight to the
        # SDK channel's native log (log_time; the SDK sets publish_time and the sequence)
        encoded = [(channels[0].log, coder.encode(values[:, lo:hi]), coder.size)
                   for channels, lo, hi, coder, _ in self.topics]
        start, h = self.start_time, self.step
        every = self.scene_every if self.scene is not None else 0
        last = self.last_step if self.scene is not None else -1
        threshold = self.chunk_seconds - 0.5 * h
        for r in range(count):
            k = k0 + r
            t = start + k * h
            t_ns = round(t * 1e9)
            for log, blob, size in encoded:
                log(blob[r * size:(r + 1) * size], t_ns, None)
            # the checks of _after_row, inline: it is called for 1 row in 40 here
            if (every and (k % every == 0 or k == last)) or k == 0 or (
                    t - self._chunk_t0 >= threshold):
                self._after_row(k, t, t_ns, values[r])

    def _rows_chunked(self, k0: int, count: int, data: Any) -> None:
        """The protobuf rows as blocks of Message records (ChunkWriter.records), cut where
        _after_row has work (a scene, a chunk to close): the same messages in the same
        order as one SDK call each."""
        if not count:
            return
        values = np.asarray(data, dtype="<f8") if isinstance(data, list) else np.frombuffer(
            data, dtype="<f8")
        values = values.reshape(count, -1)
        k = np.arange(k0, k0 + count)
        t = self.start_time + k * self.step  # element by element as start + k * h
        t_ns = np.rint(t * 1e9).astype(np.uint64)  # = round(t * 1e9), ties to even
        out = self.file_out
        records = out.records(self.layout, t_ns, values)
        special = k == 0
        if self.scene is not None:
            special |= (k % self.scene_every == 0) | (k == self.last_step)
        marks = np.flatnonzero(special).tolist()  # rows with a scene (or t_0)
        threshold = self.chunk_seconds - 0.5 * self.step

        def next_close(r: int) -> int:
            """The first row from r at which a chunk closes, from the chunk's start as it is
            now (count: none in this batch)."""
            late = np.flatnonzero(t[r:] - self._chunk_t0 >= threshold)
            return r + int(late[0]) if late.size else count

        close, m, r = next_close(0), 0, 0
        while r < count:
            while m < len(marks) and marks[m] < r:
                m += 1
            end = min(close, marks[m] if m < len(marks) else count)
            if end >= count:
                out.add_records(self.layout, records[r:], t_ns[r:])
                break
            out.add_records(self.layout, records[r:end + 1], t_ns[r:end + 1])
            chunk_t0 = self._chunk_t0
            self._after_row(int(k[end]), float(t[end]), int(t_ns[end]), values[end])
            r = end + 1
            if end == close or self._chunk_t0 != chunk_t0:  # a chunk closed: from its end
                close = next_close(r)

    def _after_row(self, k: int, t: float, t_ns: int, row: Any) -> None:
        if self.scene is not None and (k % self.scene_every == 0 or k == self.last_step):
            self._scene(t_ns, row)
        if k == 0 or t - self._chunk_t0 >= self.chunk_seconds - 0.5 * self.step:
            # the first chunk closes at t_0: it carries the schemas and channels, so even
            # a file cut right after it tells what its topics are
            self._close_chunk(t)

    def _scene(self, t_ns: int, row: Any) -> None:
        a = self.scene_angles
        ref = ((float(row[self.scene_ref[0]]), float(row[self.scene_ref[1]]))
               if self.scene_ref else None)
        if a is None:
            payload = self.scene.update(t_ns, [float(row[i]) for i in self.scene_joints], ref)
        else:
            payload = self.scene.update(t_ns, float(row[a[0]]), float(row[a[1]]),
                                        float(row[a[2]]), float(row[a[3]]), ref)
        if payload:
            for out, channel in zip(self.outs, self.scene_channels, strict=True):
                out.add(channel, t_ns, payload, t_ns, self.scene_sequence)
            self.scene_sequence += 1

    def _close_chunk(self, t: float) -> None:
        self.file_out.flush()  # finishes the chunk and hands it to the OS
        self._chunk_t0 = t
        self._chunk_wall = time.monotonic()

    def log(self, t: float, instance: str, status: int, message: str) -> None:
        t_ns = max(0, round(t * 1e9))
        payload = self._log_payload(t_ns, LOG_LEVELS.get(status, 2), instance, message)
        for out, channel in zip(self.outs, self.log_channels, strict=True):
            out.add(channel, t_ns, payload, t_ns, self.log_sequence)
        self.log_sequence += 1

    def finish(self, summary: dict[str, str] | None) -> bool:
        """Finish the file and rename it to the final name; True if that replaced a file
        (which may be another run's, written meanwhile under the same --out)."""
        self.file_out.metadata("fivebar.summary", summary or {
            "status": "incomplete", "error": "the master stopped without finishing the run"})
        for out in self.outs:
            out.finish()
        replaced = False
        if self.final_path is not None:
            replaced = self.final_path.exists()
            os.replace(self.path, self.final_path)
        return replaced


def _schema_of(message_type: Any) -> tuple[str, str, bytes]:
    schema = message_type.get_schema()
    return schema.name, schema.encoding, bytes(schema.data)


def partial_path(path: Path, pid: int | None = None) -> Path:
    """Where the log of a run is written until it is finished: run.mcap -> run.PID.partial.mcap,
    PID the master's process id (default: this process), so that two runs given the same
    --out never write into one file; each renames its own, finished file to `path`. Only a
    killed writer leaves a file under this name (readable up to its last chunk)."""
    path = Path(path)
    pid = os.getpid() if pid is None else pid
    return path.with_name(f"{path.stem}.{pid}.partial{path.suffix}" if path.suffix
                          else f"{path.name}.{pid}.partial")

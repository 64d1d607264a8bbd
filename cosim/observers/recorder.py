"""Writes the run's MCAP file: one JSON topic per instance, /scene, /log, metadata, attachments.

`McapRecorder` does the encoding and the writing, from rows of float64 values (one row per
communication point, every instance's values side by side). It runs either in the master's
process or, by default, in a writer process of its own (see `mcap_logger.py`), so that the
JSON encoding and the mcap writer use the machine's second core.

Layout (the contract that `fivebar plot` and `fivebar info` read):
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

from mcap.writer import CompressionType, Writer

from ..scene import LOG_SCHEMA, SCENE_UPDATE_SCHEMA, FiveBarScene, Geometry, schema_bytes

COMPRESSION = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD,
               "none": CompressionType.NONE}
LOG_LEVELS = {0: 2, 1: 3, 2: 3, 3: 4, 4: 5, 5: 3}  # FMI status -> foxglove.LogLevel
WALL_CHUNK_SECONDS = 1.0


def instance_schema(title: str, fields: list[dict[str, str]]) -> dict[str, Any]:
    return {
        "title": title,
        "description": f"Values of an instance of {title} at a communication point t_k: "
                       "outputs at t_k and the inputs applied from t_k on (null: not finite)",
        "type": "object",
        "properties": {
            f["name"]: {"type": ["number", "null"], "unit": f["unit"],
                        "causality": f["causality"],
                        "description": f"{f['description']} [{f['unit']}]".strip()}
            for f in fields
        },
        "required": [f["name"] for f in fields],
    }


def encode_slow(names: list[str], values: list[float]) -> bytes:
    """JSON with non-finite values as null (JSON has no NaN or infinity)."""
    return json.dumps({n: (v if math.isfinite(v) else None) for n, v in zip(names, values,
                                                                            strict=True)},
                      separators=(",", ":")).encode()


class McapRecorder:
    """The MCAP side of the logger; `setup` describes topics, metadata and attachments."""

    def __init__(self, setup: dict[str, Any]) -> None:
        self.setup = setup
        self.path = Path(setup["path"])
        # the file is written under this name and renamed to final_path once finished, so
        # that a file of the final name is always a finished log (see partial_path)
        self.final_path = Path(setup["final_path"]) if setup.get("final_path") else None
        self.start_time = float(setup["start_time"])
        self.step = float(setup["step"])
        self.chunk_seconds = float(setup.get("chunk_seconds", 0.25))
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
        self.writer = Writer(self._file, chunk_size=setup.get("chunk_bytes", 64 * 2**20),
                             compression=COMPRESSION[setup.get("compression", "lz4")])
        self.writer.start(profile="", library="fivebar-cosim")
        self.topics: list[tuple[int, int, int, str, list[str]]] = []
        schema_ids: dict[str, int] = {}
        for topic in setup["topics"]:
            fields = topic["fields"]
            name = topic["schema_name"]
            if name not in schema_ids:
                schema_ids[name] = self.writer.register_schema(
                    name, "jsonschema", schema_bytes(instance_schema(name, fields)))
            channel = self.writer.register_channel(
                topic["topic"], "json", schema_ids[name],
                metadata={"instance": topic["instance"], "fmu": topic.get("fmu", "")})
            names = [f["name"] for f in fields]
            template = "{" + ",".join(f'"{n}":%r' for n in names) + "}"
            self.topics.append((channel, topic["offset"], topic["offset"] + len(names),
                                template, names))
        self.log_channel = self.writer.register_channel(
            "/log", "json", self.writer.register_schema("foxglove.Log", "jsonschema",
                                                        schema_bytes(LOG_SCHEMA)))
        self.log_sequence = 0
        self.scene = None
        scene = setup.get("scene")
        if scene:
            self.scene_channel = self.writer.register_channel(
                "/scene", "json", self.writer.register_schema(
                    "foxglove.SceneUpdate", "jsonschema", schema_bytes(SCENE_UPDATE_SCHEMA)))
            self.scene = FiveBarScene(Geometry(**scene["geometry"]),
                                      trace_points=int(scene.get("trace_points", 200)))
            self.scene_every = max(1, int(scene["every"]))
            self.scene_angles = scene["angles"]
            self.scene_ref = scene.get("ref")
            self.scene_sequence = 0
            self.last_step = int(setup.get("steps", -1))
        for name, data in setup.get("metadata", {}).items():
            self.writer.add_metadata(name, data)
        for name, media_type, data in setup.get("attachments", []):
            self.writer.add_attachment(create_time=time.time_ns(), log_time=0, name=name,
                                       media_type=media_type, data=data)
        self.writer.flush()
        self._chunk_t0 = self.start_time
        self._chunk_wall = time.monotonic()
        self.rows_written = 0
        self.t_last: float | None = None

    # ------------------------------------------------------------------ data
    def rows(self, k0: int, count: int, data: Any) -> None:
        """`count` rows of values for k = k0 .. k0 + count - 1 (data: flat float64 buffer)."""
        values = data.tolist() if hasattr(data, "tolist") else list(data)
        width = len(values) // count if count else 0
        add = self.writer.add_message
        start, h = self.start_time, self.step
        for r in range(count):
            k = k0 + r
            t = start + k * h
            t_ns = round(t * 1e9)
            row = values[r * width:(r + 1) * width]
            for channel, lo, hi, template, names in self.topics:
                vals = row[lo:hi]
                if math.isfinite(sum(vals)):
                    payload = (template % tuple(vals)).encode()
                else:
                    payload = encode_slow(names, vals)
                add(channel, t_ns, payload, t_ns, k)
            if self.scene is not None and (k % self.scene_every == 0 or k == self.last_step):
                self._scene(t_ns, row)
            if k == 0 or t - self._chunk_t0 >= self.chunk_seconds - 0.5 * h:
                # the first chunk closes at t_0: it carries the schemas and channels, so even
                # a file cut right after it tells what its topics are
                self._close_chunk(t)
        self.rows_written += count
        if count:
            self.t_last = start + (k0 + count - 1) * h
        if time.monotonic() - self._chunk_wall >= WALL_CHUNK_SECONDS and self.t_last is not None:
            self._close_chunk(self.t_last)

    def _scene(self, t_ns: int, row: list[float]) -> None:
        a = self.scene_angles
        ref = (row[self.scene_ref[0]], row[self.scene_ref[1]]) if self.scene_ref else None
        payload = self.scene.update(t_ns, row[a[0]], row[a[1]], row[a[2]], row[a[3]], ref)
        if payload:
            self.writer.add_message(self.scene_channel, t_ns, payload, t_ns,
                                    self.scene_sequence)
            self.scene_sequence += 1

    def _close_chunk(self, t: float) -> None:
        self.writer.flush()  # finishes the chunk and hands it to the OS
        self._chunk_t0 = t
        self._chunk_wall = time.monotonic()

    def log(self, t: float, instance: str, status: int, message: str) -> None:
        t_ns = max(0, round(t * 1e9))
        sec, nsec = divmod(t_ns, 1_000_000_000)
        payload = json.dumps({"timestamp": {"sec": sec, "nsec": nsec},
                              "level": LOG_LEVELS.get(status, 2), "message": message,
                              "name": instance, "file": "", "line": 0}).encode()
        self.writer.add_message(self.log_channel, t_ns, payload, t_ns, self.log_sequence)
        self.log_sequence += 1

    def finish(self, summary: dict[str, str] | None) -> None:
        self.writer.add_metadata("fivebar.summary", summary or {
            "status": "incomplete", "error": "the master stopped without finishing the run"})
        self.writer.finish()
        self._file.close()
        if self.final_path is not None:
            os.replace(self.path, self.final_path)


def partial_path(path: Path) -> Path:
    """Where the log of a run is written until it is finished: run.mcap -> run.partial.mcap.
    Only a killed writer leaves a file under this name (readable up to its last chunk)."""
    path = Path(path)
    return path.with_name(f"{path.stem}.partial{path.suffix}" if path.suffix
                          else f"{path.name}.partial")

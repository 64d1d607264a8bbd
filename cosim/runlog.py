"""Read a run's MCAP file back, finished or truncated (the writer killed).

Records are read one by one with their declared length; a record cut short by the end of the
file, or a chunk whose CRC does not match, ends the reading: everything before it (every
complete chunk) is kept and `complete` is False. Records come from the mcap package's own
record classes; protobuf messages are decoded by mcap-protobuf-support's decoder, JSON ones
by the json module.

A topic's `schema` is the JSON schema of the JSON encoding; for the protobuf encoding it is
built from the channel's `fivebar.fields` metadata (FMI name -> field, unit, causality,
description), so that both encodings read back the same way, keyed by FMI names.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import MAGIC_SIZE, breakup_chunk

from .errors import CosimError

MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))
HEAD = struct.Struct("<BQ")


@dataclass
class Topic:
    name: str
    schema_name: str
    schema: dict[str, Any]
    message_encoding: str
    log_times: list[int] = field(default_factory=list)
    publish_times: list[int] = field(default_factory=list)
    sequences: list[int] = field(default_factory=list)
    payloads: list[bytes] = field(default_factory=list, repr=False)
    decoder: Any = field(default=None, repr=False)  # protobuf: bytes -> message
    _rows: list[dict[str, Any]] | None = field(default=None, repr=False)

    @property
    def count(self) -> int:
        return len(self.log_times)

    @property
    def times(self) -> np.ndarray:
        """log times in seconds."""
        return np.asarray(self.log_times, dtype=np.int64) / 1e9

    @property
    def rows(self) -> list[dict[str, Any]]:
        """Each message as {FMI name: value} (JSON: as written, non-finite values null)."""
        if self._rows is None:
            if self.decoder is None:
                self._rows = [json.loads(p) for p in self.payloads]
            else:
                pairs = [(n, p["field"]) for n, p in self.schema.get("properties", {}).items()]
                self._rows = []
                for payload in self.payloads:
                    message = self.decoder(payload)
                    self._rows.append({n: getattr(message, f) for n, f in pairs})
        return self._rows

    @property
    def fields(self) -> list[str]:
        return list(self.schema.get("properties", {}))

    def unit(self, name: str) -> str:
        return self.schema.get("properties", {}).get(name, {}).get("unit", "")

    def column(self, name: str) -> np.ndarray:
        """A field as float array; null (non-finite when logged) becomes NaN."""
        if name not in self.schema.get("properties", {}):
            raise KeyError(f"{self.name} has no field {name!r}")
        return np.array([r.get(name) for r in self.rows], dtype=float)


@dataclass
class RunLog:
    path: Path
    size: int
    complete: bool = False  # footer reached
    problem: str | None = None  # why reading stopped early
    bytes_read: int = 0
    chunks: int = 0
    topics: dict[str, Topic] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, tuple[str, bytes]] = field(default_factory=dict)

    def find(self, name: str) -> tuple[Topic, str] | None:
        """The first instance topic (not /scene, /log) with a field of that FMI name."""
        for topic in self.topics.values():
            if topic.name in ("/scene", "/log"):
                continue
            if name in topic.schema.get("properties", {}):
                return topic, name
        return None

    def column(self, qualified: str) -> tuple[np.ndarray, np.ndarray, str]:
        """'instance.variable' -> (times [s], values, unit)."""
        instance, _, var = qualified.partition(".")
        topic = self.topics.get(f"/{instance}")
        if topic is None or var not in topic.fields:
            raise KeyError(qualified)
        return topic.times, topic.column(var), topic.unit(var)


def read_run(path: Path) -> RunLog:
    path = Path(path)
    if path.is_dir():
        raise CosimError(f"{path} is a directory, not an MCAP file; give a run's log file, "
                         f"e.g. {path / 'run.mcap'}")
    if not path.is_file():
        raise CosimError(f"{path} does not exist")
    log = RunLog(path=path, size=path.stat().st_size)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        if f.read(MAGIC_SIZE) != MAGIC:
            raise CosimError(f"{path} is not an MCAP file (bad magic bytes)")
        data_end = False
        while True:
            offset = f.tell()
            head = f.read(HEAD.size)
            if len(head) < HEAD.size:
                log.problem = (f"the file ends at byte {offset} inside a record header"
                               if head else f"the file ends at byte {offset} without a footer")
                break
            opcode, length = HEAD.unpack(head)
            if length > log.size:
                log.problem = f"record at byte {offset} declares {length} bytes: file damaged"
                break
            body = f.read(length)
            if len(body) < length:
                log.problem = (f"the file ends inside a {_opname(opcode)} record at byte "
                               f"{offset} ({len(body)} of {length} bytes)")
                break
            stream = ReadDataStream(BytesIO(body))
            if opcode == Opcode.FOOTER:
                log.complete = True
                log.bytes_read = f.tell() + MAGIC_SIZE
                break
            if data_end:
                continue  # summary section: repeats what the data section holds
            if opcode == Opcode.DATA_END:
                data_end = True
                continue
            if opcode == Opcode.CHUNK:
                try:
                    records = breakup_chunk(Chunk.read(stream), validate_crc=True)
                except Exception as exc:  # noqa: BLE001 - a damaged chunk ends the reading
                    log.problem = f"chunk at byte {offset} is damaged ({exc})"
                    break
                log.chunks += 1
            elif opcode == Opcode.SCHEMA:
                records = [Schema.read(stream)]
            elif opcode == Opcode.CHANNEL:
                records = [Channel.read(stream)]
            elif opcode == Opcode.MESSAGE:
                records = [Message.read(stream, length)]
            elif opcode == Opcode.METADATA:
                m = Metadata.read(stream)
                log.metadata[m.name] = dict(m.metadata)
                records = []
            elif opcode == Opcode.ATTACHMENT:
                a = Attachment.read(stream)
                log.attachments[a.name] = (a.media_type, bytes(a.data))
                records = []
            else:
                records = []
            for r in records:
                _add(log, r, schemas, channels)
            log.bytes_read = f.tell()
    return log


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower()
    except ValueError:
        return f"unknown (opcode {opcode})"


def _add(log: RunLog, record: Any, schemas: dict[int, Schema],
         channels: dict[int, Channel]) -> None:
    if isinstance(record, Schema):
        schemas[record.id] = record
    elif isinstance(record, Channel):
        channels[record.id] = record
        schema = schemas.get(record.schema_id)
        parsed: dict[str, Any] = {}
        decoder = None
        if schema is not None and schema.encoding == "jsonschema":
            parsed = json.loads(schema.data)
        elif schema is not None and "fivebar.fields" in record.metadata:
            parsed = {"title": schema.name, "properties": {
                f["name"]: {k: f[k] for k in ("field", "unit", "causality", "description")}
                for f in json.loads(record.metadata["fivebar.fields"])}}
            decoder = _protobuf_decoder(record.message_encoding, schema)
        log.topics.setdefault(record.topic, Topic(
            name=record.topic, schema_name=schema.name if schema else "", schema=parsed,
            message_encoding=record.message_encoding, decoder=decoder))
    elif isinstance(record, Message):
        channel = channels.get(record.channel_id)
        if channel is None:
            return
        topic = log.topics[channel.topic]
        topic.log_times.append(record.log_time)
        topic.publish_times.append(record.publish_time)
        topic.sequences.append(record.sequence)
        topic.payloads.append(bytes(record.data))


def _protobuf_decoder(message_encoding: str, schema: Schema):
    from mcap_protobuf.decoder import DecoderFactory

    decoder = DecoderFactory().decoder_for(message_encoding, schema)
    if decoder is None:
        raise CosimError(f"channel schema {schema.name!r} ({schema.encoding}) carries "
                         f"fivebar.fields but its messages are {message_encoding!r}: "
                         "not a fivebar protobuf log")
    return decoder

"""An MCAP writer that takes a block of fixed-size messages in one call (the protobuf log
without a live view).

Why: an instance topic's message has a fixed layout (every field present, in order; see
encodings.py), so the Message records of a block of communication points are a numpy
structured array: opcode, length, channel, sequence, log and publish time, then the encoded
bytes, one row per point with every instance's record side by side, in the order the
Foxglove SDK's writer got them one call at a time (point by point, instance by instance).
That one call per block replaces 0.5-1 us of SDK call per message, the writer process's
largest cost once the master steps in its compiled core.

The file is what the SDK's writer makes of the same calls: the same messages (log_time =
publish_time, every channel's sequence counted from 1), schemas and channels, metadata and
attachments, a chunk closed by each `flush` (LZ4 frames or Zstandard, CRC-checked), a
message index per channel and chunk, and a summary (schemas, channels, statistics, chunk,
metadata and attachment indexes, summary offsets) so that seeking readers work. A channel
and its schema go into the chunk of its first message, as the SDK's writer puts them.
"""

from __future__ import annotations

import struct
import time
import zlib
from pathlib import Path

import numpy as np

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 7, 8, 9, 10
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 11, 12, 13, 14, 15
MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish time
LZ4_LEVEL = -3


def _str(text: str) -> bytes:
    data = text.encode()
    return struct.pack("<I", len(data)) + data


def _map(entries: dict[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in sorted(entries.items()))
    return struct.pack("<I", len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


class ChunkWriter:
    """The out interface of outputs.py (channel, add, metadata, attach, flush, tick,
    finish), plus `add_rows` for a block of fixed-size messages."""

    def __init__(self, path: Path, compression: str, chunk_bytes: int) -> None:
        if compression not in ("lz4", "zstd", "none"):
            raise ValueError(f"compression {compression!r}: expected lz4, zstd or none")
        self.compression = "" if compression == "none" else compression
        if compression == "lz4":
            import lz4.frame

            # level -3 (LZ4's acceleration 4), a standard LZ4 frame: on the paper's native
            # log 8.2 ms for the run's chunks against 10.1 at level -1 and 25 at level 0,
            # for a file 3 % larger than at -1 (7.35 against 7.14 MB; level -4 is 10 %
            # larger for 0.5 ms less). The instance rows (doubles) are most of the cost:
            # they compress to 0.8 whatever the level, the scenes to 0.1
            def compress(data: bytes) -> bytes:
                return lz4.frame.compress(data, compression_level=LZ4_LEVEL)

            self._compress = compress
        elif compression == "zstd":
            import zstandard

            self._compress = zstandard.ZstdCompressor().compress
        self.chunk_bytes = chunk_bytes
        self._file = open(path, "wb")  # noqa: SIM115 - closed in finish()
        self._pos = 0
        self._write(MAGIC + _record(OP_HEADER, _str("") + _str("fivebar-cosim")))
        self._schemas: dict[tuple[str, str], tuple[int, bytes]] = {}
        self._pending: list[tuple[str, tuple[str, str, bytes], str, dict[str, str]]] = []
        self._cid: dict[int, int] = {}  # handle -> channel id, once announced
        self._channels: dict[int, bytes] = {}  # channel id -> its record
        self._sequence: dict[int, int] = {}
        self._counts: dict[int, int] = {}
        self._metadata_index: list[bytes] = []
        self._attachment_index: list[bytes] = []
        self._chunk_index: list[bytes] = []
        self._start_time: int | None = None
        self._end_time = 0
        self._new_chunk()

    # ------------------------------------------------------------------ the out interface
    def channel(self, topic: str, schema: tuple[str, str, bytes], message_encoding: str,
                metadata: dict[str, str] | None = None) -> int:
        """A handle; the channel (and its schema) get their ids and go into the file at
        the channel's first message, as the SDK's writer does."""
        self._pending.append((topic, schema, message_encoding, metadata or {}))
        return len(self._pending)

    def _announce(self, handle: int) -> None:
        """Before a channel's first message: its schema (once) and the channel, in the
        chunk (the file's first records stay its metadata)."""
        topic, (name, encoding, data), message_encoding, metadata = self._pending[handle - 1]
        if (name, encoding) not in self._schemas:
            sid = len(self._schemas) + 1
            self._schemas[(name, encoding)] = (sid, _record(
                OP_SCHEMA, struct.pack("<H", sid) + _str(name) + _str(encoding)
                + struct.pack("<I", len(data)) + data))
            self._in_chunk(self._schemas[(name, encoding)][1])
        sid = self._schemas[(name, encoding)][0]
        cid = len(self._channels) + 1
        self._channels[cid] = _record(OP_CHANNEL, struct.pack("<HH", cid, sid) + _str(topic)
                                      + _str(message_encoding) + _map(metadata))
        self._in_chunk(self._channels[cid])
        self._cid[handle] = cid
        self._sequence[cid] = 0
        self._counts[cid] = 0

    def _in_chunk(self, record: bytes) -> None:
        self._chunk.append(record)
        self._chunk_size += len(record)

    def add(self, channel: int, log_time: int, data: bytes, publish_time: int,
            sequence: int) -> None:
        """One message; like the SDK, publish_time = log_time and the channel's own
        sequence (from 1)."""
        if channel not in self._cid:
            self._announce(channel)
        channel = self._cid[channel]
        self._sequence[channel] += 1
        self._counts[channel] += 1
        head = MESSAGE_HEAD.pack(OP_MESSAGE, 22 + len(data), channel, self._sequence[channel],
                                 log_time, log_time)
        self._single.append((channel, log_time, self._chunk_size))
        self._chunk.append(head)
        self._chunk.append(data)
        self._chunk_size += len(head) + len(data)
        self._times(log_time, log_time)

    def records(self, layout: RowLayout, t_ns: np.ndarray, values: np.ndarray) -> np.ndarray:
        """The Message records of a block of points, one row of bytes per point (write them
        with `add_records`, in order, whole or in consecutive slices): values (n, width)
        float64 the points' rows, t_ns (n,) their log time. The block starts as copies of
        the layout's constant bytes (opcodes, lengths, channels, protobuf tags); then one
        strided copy per field kind: sequences, times, each run of values."""
        n = len(t_ns)
        if layout.cids is None:
            for handle in layout.channels:
                if handle not in self._cid:
                    self._announce(handle)
            layout.set_channels([self._cid[h] for h in layout.channels])
        size = layout.itemsize
        block = np.empty((n, size), np.uint8)
        block[:] = layout.template
        times = t_ns[:, None]
        for cid, base, groups in zip(layout.cids, layout.offsets, layout.groups, strict=True):
            first = self._sequence[cid] + 1
            np.ndarray((n,), "<u4", block, base + 11, (size,))[:] = np.arange(
                first, first + n, dtype=np.uint32)
            np.ndarray((n, 2), "<u8", block, base + 15, (size, 8))[:] = times  # log, publish
            for lo, hi, at, stride in groups:
                np.ndarray((n, hi - lo), "<f8", block, base + 31 + at, (size, stride))[:] = (
                    values[:, lo:hi])
            self._sequence[cid] += n
        return block

    def add_records(self, layout: RowLayout, records: np.ndarray, t_ns: np.ndarray) -> None:
        """Rows of `records` (their log times t_ns) into the chunk: one copy; the message
        index entries are made when the chunk closes."""
        n = len(t_ns)
        if not n:
            return
        self._blocks.append((layout, t_ns, self._chunk_size))
        for handle in layout.channels:
            self._counts[self._cid[handle]] += n
        # the rows themselves (a block of its own, never written to again): the chunk's
        # join copies them once
        self._chunk.append(records)
        self._chunk_size += records.nbytes
        self._times(int(t_ns[0]), int(t_ns[-1]))

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._close_chunk()
        record = _record(OP_METADATA, _str(name) + _map(data))
        self._metadata_index.append(_record(OP_METADATA_INDEX, struct.pack(
            "<QQ", self._pos, len(record)) + _str(name)))
        self._write(record)

    def attach(self, name: str, media_type: str, data: bytes) -> None:
        self._close_chunk()
        create = time.time_ns()
        body = (struct.pack("<QQ", 0, create) + _str(name) + _str(media_type)
                + struct.pack("<Q", len(data)) + data)
        record = _record(OP_ATTACHMENT, body + struct.pack("<I", zlib.crc32(body)))
        self._attachment_index.append(_record(OP_ATTACHMENT_INDEX, struct.pack(
            "<QQQQQ", self._pos, len(record), 0, create, len(data)) + _str(name)
            + _str(media_type)))
        self._write(record)

    def flush(self) -> None:
        """Finish the chunk and hand it to the OS."""
        self._close_chunk()
        self._file.flush()

    def tick(self, t_ns: int) -> None:
        pass

    def finish(self) -> None:
        self._close_chunk()
        # data_section_crc 0, "not available" (as the mcap package's writer leaves it): the
        # chunks carry their own CRCs, and a CRC over the whole file would cost the writer
        # a pass over every byte it writes
        self._write(_record(OP_DATA_END, struct.pack("<I", 0)))
        summary_start = self._pos
        groups: list[tuple[int, int, int]] = []

        def group(opcode: int, records: list[bytes]) -> None:
            if records:
                start = self._pos
                self._write(b"".join(records))
                groups.append((opcode, start, self._pos - start))

        group(OP_SCHEMA, [r for _, r in self._schemas.values()])
        group(OP_CHANNEL, list(self._channels.values()))
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in self._counts.items())
        group(OP_STATISTICS, [_record(OP_STATISTICS, struct.pack(
            "<QHIIIIQQ", sum(self._counts.values()), len(self._schemas), len(self._channels),
            len(self._attachment_index), len(self._metadata_index), len(self._chunk_index),
            self._start_time or 0, self._end_time) + struct.pack("<I", len(counts)) + counts)])
        group(OP_CHUNK_INDEX, self._chunk_index)
        group(OP_ATTACHMENT_INDEX, self._attachment_index)
        group(OP_METADATA_INDEX, self._metadata_index)
        offsets_start = self._pos
        self._write(b"".join(_record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", *g))
                             for g in groups))
        self._write(_record(OP_FOOTER, struct.pack("<QQI", summary_start, offsets_start, 0))
                    + MAGIC)
        self._file.close()

    # ------------------------------------------------------------------ internals
    def _write(self, data: bytes) -> None:
        self._file.write(data)
        self._pos += len(data)

    def _times(self, first: int, last: int) -> None:
        self._chunk_start = first if self._chunk_start is None else min(self._chunk_start,
                                                                         first)
        self._chunk_end = max(self._chunk_end, last)
        if self._chunk_size >= self.chunk_bytes:
            self._close_chunk()

    def _new_chunk(self) -> None:
        self._chunk: list[bytes] = []
        self._chunk_size = 0
        self._chunk_start: int | None = None
        self._chunk_end = 0
        self._index: dict[int, list[np.ndarray]] = {}
        self._blocks: list[tuple[RowLayout, np.ndarray, int]] = []  # (layout, t_ns, at)
        self._single: list[tuple[int, int, int]] = []  # (channel, log time, at) of `add`

    def _close_chunk(self) -> None:
        if not self._chunk_size:
            return
        records = b"".join(self._chunk)
        compressed = self._compress(records) if self.compression else records
        head = (struct.pack("<QQQI", self._chunk_start, self._chunk_end, len(records),
                            zlib.crc32(records)) + _str(self.compression)
                + struct.pack("<Q", len(compressed)))
        chunk_start = self._pos
        # the record's head and the compressed records written one after the other: no
        # copy of the chunk to put them together
        self._write(struct.pack("<BQ", OP_CHUNK, len(head) + len(compressed)) + head)
        self._write(compressed)
        chunk_length = self._pos - chunk_start
        if self._blocks:  # (log_time, offset) of every message, all blocks at once
            layout = self._blocks[0][0]
            lengths = np.array([len(t_ns) for _, t_ns, _ in self._blocks])
            t_all = np.concatenate([t_ns for _, t_ns, _ in self._blocks])
            # a row's offset: its block's offset plus whole rows from the block's start
            firsts = np.repeat(np.cumsum(lengths) - lengths, lengths)
            ats = np.repeat(np.array([at for _, _, at in self._blocks], np.uint64), lengths)
            rows_at = ats + (np.arange(len(t_all)) - firsts).astype(np.uint64) * np.uint64(
                layout.itemsize)
            for handle, offset in zip(layout.channels, layout.offsets, strict=True):
                index = np.empty((len(t_all), 2), np.uint64)
                index[:, 0] = t_all
                index[:, 1] = rows_at + np.uint64(offset)
                self._index.setdefault(self._cid[handle], []).append(index)
        single: dict[int, list[tuple[int, int]]] = {}  # the messages added one at a time
        for cid, log_time, at in self._single:
            single.setdefault(cid, []).append((log_time, at))
        for cid, entries in single.items():
            self._index.setdefault(cid, []).append(np.array(entries, np.uint64))
        index_offsets = {}
        index_start = self._pos
        for cid in self._channels:
            parts = self._index.get(cid)
            if not parts:
                continue
            entries = np.concatenate(parts).astype("<u8").tobytes()
            index_offsets[cid] = self._pos
            self._write(_record(OP_MESSAGE_INDEX, struct.pack("<HI", cid, len(entries))
                                + entries))
        offsets = b"".join(struct.pack("<HQ", c, o) for c, o in index_offsets.items())
        self._chunk_index.append(_record(OP_CHUNK_INDEX, struct.pack(
            "<QQQQ", self._chunk_start, self._chunk_end, chunk_start, chunk_length)
            + struct.pack("<I", len(offsets)) + offsets
            + struct.pack("<Q", self._pos - index_start) + _str(self.compression)
            + struct.pack("<QQ", len(compressed), len(records))))
        if self._start_time is None or self._chunk_start < self._start_time:
            self._start_time = self._chunk_start
        self._end_time = max(self._end_time, self._chunk_end)
        self._new_chunk()


class RowLayout:
    """The Message records of one communication point, every channel side by side: the
    constant bytes of a row (opcodes, record lengths, channel ids, the protobuf tags) and
    where its variable fields are (a record: opcode u8, length u64, channel u16, sequence
    u32, log time u64, publish time u64, then the message)."""

    def __init__(self, channels: list[int], coders: list, columns: list[tuple[int, int]]
                 ) -> None:
        """channels: the writer's channel handles, in the order of their records; coders:
        each channel's encodings.ProtoRows (its message's tags and where its values go);
        columns: each channel's (first, last + 1) column of the rows."""
        self.channels = list(channels)
        self.cids: list[int] | None = None  # the channel ids, once announced
        self.offsets, self.lengths, self.groups = [], [], []
        parts = []
        for coder, (lo, _) in zip(coders, columns, strict=True):
            self.offsets.append(sum(len(p) for p in parts))
            self.lengths.append(22 + coder.size)  # channel, sequence, two times, data
            # (first column of the rows, last + 1, offset in the message, bytes per field)
            self.groups.append([(lo + a, lo + b, at, stride)
                                for a, b, at, stride in coder.groups])
            parts.append(bytes([OP_MESSAGE]) + struct.pack("<Q", 22 + coder.size)
                         + bytes(22) + coder.buffer[0].tobytes())
        self.template = np.frombuffer(b"".join(parts), np.uint8).copy()
        self.itemsize = len(self.template)

    def set_channels(self, cids: list[int]) -> None:
        """The channel ids, written once into the constant bytes."""
        self.cids = list(cids)
        for cid, base in zip(self.cids, self.offsets, strict=True):
            self.template[base + 9:base + 11] = np.frombuffer(struct.pack("<H", cid), np.uint8)

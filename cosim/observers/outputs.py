"""Where the recorder's records go: the mcap package's writer, or the Foxglove SDK.

Both take the same calls: `channel` (topic, (schema name, encoding, data), message encoding,
metadata) -> a handle, `add(handle, log_time, data, publish_time, sequence)`, `metadata`,
`attach`, `flush` (close the chunk), `tick` (the simulated time, for a live view), `finish`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any


class McapOut:
    """The mcap package's writer (the JSON encoding: today's files, byte for byte)."""

    def __init__(self, path: Path, compression: str, chunk_bytes: int) -> None:
        # imported here: the default encoding never needs it, and it costs the writer
        # process 30-60 ms of start-up (mcap imports importlib.metadata)
        from mcap.writer import CompressionType, Writer

        codec = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD,
                 "none": CompressionType.NONE}[compression]
        self._file = open(path, "wb")  # noqa: SIM115 - closed in finish()
        self.writer = Writer(self._file, chunk_size=chunk_bytes,
                             compression=codec)
        self.writer.start(profile="", library="fivebar-cosim")
        self.add = self.writer.add_message  # (channel, log_time, data, publish_time, sequence)
        self._schemas: dict[tuple[str, str], int] = {}

    def channel(self, topic: str, schema: tuple[str, str, bytes], message_encoding: str,
                metadata: dict[str, str] | None = None) -> int:
        key = schema[:2]
        if key not in self._schemas:
            self._schemas[key] = self.writer.register_schema(*schema)
        return self.writer.register_channel(topic, message_encoding, self._schemas[key],
                                            metadata=metadata or {})

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self.writer.add_metadata(name, data)

    def attach(self, name: str, media_type: str, data: bytes) -> None:
        self.writer.add_attachment(create_time=time.time_ns(), log_time=0, name=name,
                                   media_type=media_type, data=data)

    def flush(self) -> None:
        self.writer.flush()  # finishes the chunk and hands it to the OS

    def tick(self, t_ns: int) -> None:
        pass

    def finish(self) -> None:
        self.writer.finish()
        self._file.close()


class FoxgloveOut:
    """The Foxglove SDK: one context, whose channels go to its native MCAP writer (`path`)
    and/or to its WebSocket server (`live`: {"host", "port"}), one `log` call for both."""

    def __init__(self, path: Path | None, compression: str, chunk_bytes: int,
                 live: dict[str, Any] | None = None) -> None:
        import foxglove
        from foxglove.mcap import MCAPCompression, MCAPWriteOptions

        self._fox = foxglove
        self.context = foxglove.Context()
        self.server = None
        if live is not None:  # first: a port in use leaves no file behind
            host, port = live.get("host", "127.0.0.1"), int(live["port"])  # numeric
            try:
                self.server = foxglove.start_server(
                    name="fivebar", host=host, port=port, context=self.context,
                    capabilities=[foxglove.Capability.Time])
            except RuntimeError as exc:
                where = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
                raise RuntimeError(f"the live view cannot listen on {where} ({exc}); "
                                   "pass another --port, or --port 0 for any free one"
                                   ) from None
            from .live import announcement

            print(announcement(host, self.server.port), file=sys.stderr, flush=True)
        self.mcap = None
        if path is not None:
            codec = {"lz4": MCAPCompression.Lz4, "zstd": MCAPCompression.Zstd,
                     "none": None}[compression]
            options = MCAPWriteOptions(compression=codec, chunk_size=chunk_bytes)
            self.mcap = foxglove.open_mcap(path, allow_overwrite=True, context=self.context,
                                           writer_options=options)
        self._channels: list[Any] = []  # kept alive: a channel closes when collected

    def channel(self, topic: str, schema: tuple[str, str, bytes], message_encoding: str,
                metadata: dict[str, str] | None = None) -> Any:
        name, encoding, data = schema
        channel = self._fox.Channel(
            topic, schema=self._fox.Schema(name=name, encoding=encoding, data=data),
            message_encoding=message_encoding, context=self.context, metadata=metadata or {})
        self._channels.append(channel)
        return channel.base

    @staticmethod
    def add(channel: Any, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        channel.log(data, log_time, None)  # the SDK sets publish_time = log_time, its sequence

    def metadata(self, name: str, data: dict[str, str]) -> None:
        if self.mcap is not None:
            self.mcap.write_metadata(name, data)

    def attach(self, name: str, media_type: str, data: bytes) -> None:
        if self.mcap is not None:
            self.mcap.attach(log_time=0, create_time=time.time_ns(), name=name,
                             media_type=media_type, data=data)

    def flush(self) -> None:
        if self.mcap is not None:
            self.mcap.flush()

    def tick(self, t_ns: int) -> None:
        """The viewer's clock follows the simulated time."""
        if self.server is not None:
            self.server.broadcast_time(t_ns)

    def finish(self) -> None:
        if self.mcap is not None:
            self.mcap.close()
        if self.server is not None:
            self.server.stop()

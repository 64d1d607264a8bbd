"""The log's block writer keeps today's messages (issue 19, "the log keeps up").

A whole logged run of the native pair, written as `fivebar run` writes it (the writer
process, the block writer, the scenes packed by hand), against the same run written by the
reference encoders: the Foxglove SDK's MCAP writer, one call per message, and /scene built
from the SDK's typed messages. Every message the same (topic, times, sequence, bytes, and
decoded by the standard protobuf reader); the file a valid MCAP that the mcap library reads
with its CRCs checked, seeking through its summary and streaming record by record.
"""

from __future__ import annotations

import random
import struct
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory
from native_helpers import native_dir  # noqa: F401  (fixture)

from cosim.execution import Execution
from cosim.observers.mcap_logger import McapLogger
from cosim.observers.summary import SummaryObserver
from cosim.runner import prepare
from cosim.scenario import load_scenario, with_overrides
from cosim.scene import FiveBarScene, Geometry

SHIPPED = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
STOP = 7.0  # past 6.5 s: the scene's trace is full and drops a point at every scene


def logged_run(fmu_dir: Path, out: Path, background: bool) -> int:
    scenario = with_overrides(load_scenario(SHIPPED, fmu_dir=fmu_dir), [], STOP)
    plan, spec = prepare(scenario, log=True)
    summary = SummaryObserver(spec)
    logger = McapLogger(out, background=background, summary_source=lambda: summary.result)
    result = Execution(scenario, plan, [summary, logger], log_printer=None).run()
    assert result.error is None
    return result.steps


def messages(path: Path) -> list[tuple]:
    """(topic, log_time, publish_time, sequence, bytes, decoded) of every message, in the
    file's order, read through the summary with the chunks' CRCs checked."""
    factory, decoders, out = DecoderFactory(), {}, []
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_summary() is not None
        for schema, channel, m in reader.iter_messages(log_time_order=False):
            if channel.id not in decoders:
                decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            out.append((channel.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data),
                        decoders[channel.id](m.data)))
    return out


def test_a_whole_logged_run_is_the_reference_encoders_messages(native_dir, tmp_path,  # noqa: F811
                                                                monkeypatch) -> None:
    from cosim.observers import recorder

    steps = logged_run(native_dir, tmp_path / "blocks.mcap", background=True)
    monkeypatch.setattr(recorder, "CHUNKED", False)  # the SDK's writer, inline
    monkeypatch.setattr(FiveBarScene, "sdk", True)  # /scene from the SDK's typed messages
    assert logged_run(native_dir, tmp_path / "sdk.mcap", background=False) == steps
    ours, reference = messages(tmp_path / "blocks.mcap"), messages(tmp_path / "sdk.mcap")
    assert len(ours) == len(reference)
    for a, b in zip(ours, reference, strict=True):
        assert a[:5] == b[:5], a[:4]
        assert str(a[5]) == str(b[5])  # decoded (the classes are each file's own)
    topics = [m[0] for m in ours]
    assert topics.count("/plant") == topics.count("/controller") == steps + 1
    assert topics.count("/scene") == 1 + steps // 40
    # every record of the file parses, chunk by chunk, CRCs checked, to its end
    with open(tmp_path / "blocks.mcap", "rb") as f:
        kinds = [type(r).__name__ for r in StreamReader(f, skip_magic=False, validate_crcs=True,
                                                         emit_chunks=False).records]
    assert kinds[0] == "Header" and kinds[-1] == "Footer"
    assert kinds.count("Chunk") == 0 and kinds.count("Message") == len(ours)
    assert_message_indexes(tmp_path / "blocks.mcap", len(ours))


def assert_message_indexes(path: Path, count: int) -> None:
    """Every message index entry (which the seeking reader above does not use, and
    Foxglove does) points at a Message record of its channel and log time in its chunk;
    every message has one."""
    import lz4.frame

    with open(path, "rb") as f:
        records = list(StreamReader(f, emit_chunks=True).records)
    entries, records_of_chunk = 0, b""
    for record in records:
        if type(record).__name__ == "Chunk":
            assert record.compression == "lz4"
            records_of_chunk = lz4.frame.decompress(record.data)
        elif type(record).__name__ == "MessageIndex":
            for log_time, offset in record.records:
                opcode, _, channel, _, stamp = struct.unpack_from("<BQHIQ", records_of_chunk,
                                                                  offset)
                assert (opcode, channel, stamp) == (5, record.channel_id, log_time)
                entries += 1
    assert entries == count


@pytest.mark.parametrize("trace_points", [5, 162])
def test_the_trace_kept_as_one_byte_string_is_the_sdks_trace(monkeypatch,
                                                              trace_points) -> None:
    """Scenes enough to cut the dropped points off the trace's bytes (64 kB) several
    times, moving points on and off the axes: the SDK's bytes, scene for scene."""
    geometry = Geometry(l11=0.2, l12=0.25, l21=0.2, l22=0.25, base_distance=0.12,
                        center_x=0.0, center_y=0.25, radius=0.05)
    rnd = random.Random(trace_points)
    poses = [(i * 40_000_000, rnd.choice([0.0, rnd.uniform(0.3, 2.8)]) if i % 7 == 0
              else rnd.uniform(0.3, 2.8), 1.2, rnd.uniform(-3.0, 3.0), rnd.uniform(0.5, 2.5),
              rnd.choice([None, (0.0, 0.2), (rnd.uniform(-0.1, 0.1), 0.25)]))
             for i in range(12_000)]
    encoded = {}
    for sdk in (False, True):
        monkeypatch.setattr(FiveBarScene, "sdk", sdk)
        scene = FiveBarScene(geometry, trace_points=trace_points, encoding="protobuf")
        encoded[sdk] = [scene.update(*pose) for pose in poses]
    assert encoded[False] == encoded[True]

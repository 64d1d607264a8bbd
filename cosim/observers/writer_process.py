"""The writer process: reads frames from stdin and drives a McapRecorder.

Frames are `kind (1 byte) | length (uint32) | payload`: S setup (pickle), R rows (k0 uint64,
count uint32, float64 values), L log line (pickle), F finish (pickle). At the end of the pipe
without F (the master died), the file is finished all the same, marked incomplete.

Start-up, then the handshake: the process imports everything it will need (the recorder,
numpy, the Foxglove SDK and its messages) as soon as it starts, before the set-up frame, so
that this 0.15-0.25 s of CPU overlaps the master's own start-up and the loading of the
FMUs. Once the set-up frame is done (the file is open, schemas and metadata written, the
live view listening) it writes one byte, READY, to its stdout: the master waits for it
before the first step, so that a writer still booting never stalls the run loop through a
full pipe, and a writer that cannot set up (a file it cannot create, a port in use) is
reported before the run starts.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import struct
import sys

FRAME = struct.Struct("<cI")  # kind, payload length
ROWS = struct.Struct("<QI")  # k0, count
READY = b"R"  # written to stdout once the set-up frame is done
# written once the file is finished and renamed: whether that replaced a file at the final
# name (the master's "it replaced the earlier ..." must be true when it says it)
REPLACED, CREATED = b"E", b"N"


def _read(stream, n: int) -> bytes | None:
    data = stream.read(n)
    return data if data is not None and len(data) == n else None


def warm_imports() -> None:
    """Everything the set-up frame and the first rows need, imported now."""
    import numpy  # noqa: F401

    from . import recorder  # noqa: F401  (mcap, the scene)
    try:
        import lz4.frame  # noqa: F401  (the block writer's chunks)
    except ImportError:
        pass
    try:
        import foxglove  # noqa: F401
        import foxglove.mcap  # noqa: F401
        import foxglove.messages  # noqa: F401
    except ImportError:  # reported by the recorder, if the encoding needs it
        pass


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the master decides when to stop
    warm_imports()
    from .recorder import McapRecorder

    stream = sys.stdin.buffer
    recorder: McapRecorder | None = None
    setup: dict | None = None
    try:
        while True:
            header = _read(stream, FRAME.size)
            if header is None:
                break
            kind, length = FRAME.unpack(header)
            payload = _read(stream, length)
            if payload is None:
                break
            if kind == b"S":
                setup = pickle.loads(payload)
                recorder = McapRecorder(setup)
                _say(READY)
            elif recorder is None:
                raise RuntimeError(f"frame {kind!r} before the set-up frame")
            elif kind == b"R":
                k0, count = ROWS.unpack_from(payload)
                recorder.rows(k0, count, memoryview(payload)[ROWS.size:].cast("d"))
            elif kind == b"L":
                recorder.log(*pickle.loads(payload))
            elif kind == b"F":
                replaced = recorder.finish(pickle.loads(payload))
                _say(REPLACED if replaced else CREATED)
                return 0
            else:
                raise RuntimeError(f"unknown frame kind {kind!r}")
        if recorder is not None:
            recorder.finish(None)
        return 0
    except Exception as exc:  # noqa: BLE001 - report, never a traceback to the user
        where = (f" writing {recorder.path}" if recorder is not None else
                 f" creating {setup['path']}" if setup is not None else "")
        print(f"error: the MCAP writer failed{where}: {type(exc).__name__}: {exc}",
              file=sys.stderr)
        if recorder is None and setup is not None:  # set-up failed: leave no half file
            with contextlib.suppress(OSError):
                os.remove(setup["path"])
        return 1


def _say(answer: bytes) -> None:
    try:
        os.write(sys.stdout.fileno(), answer)
    except OSError:  # the master is gone: the run's end of the pipe tells the rest
        pass


if __name__ == "__main__":
    code = main()
    # the file is finished (or the error reported): exit without the interpreter's
    # teardown (10-30 ms with numpy and the SDK loaded), which the master would wait for
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)

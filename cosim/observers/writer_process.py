"""The writer process: reads frames from stdin and drives a McapRecorder.

Frames are `kind (1 byte) | length (uint32) | payload`: S setup (pickle), R rows (k0 uint64,
count uint32, float64 values), L log line (pickle), F finish (pickle). At the end of the pipe
without F (the master died), the file is finished all the same, marked incomplete.
"""

from __future__ import annotations

import pickle
import signal
import sys

from .mcap_logger import FRAME, ROWS
from .recorder import McapRecorder


def _read(stream, n: int) -> bytes | None:
    data = stream.read(n)
    return data if data is not None and len(data) == n else None


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the master decides when to stop
    stream = sys.stdin.buffer
    recorder: McapRecorder | None = None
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
                recorder = McapRecorder(pickle.loads(payload))
            elif recorder is None:
                raise RuntimeError(f"frame {kind!r} before the set-up frame")
            elif kind == b"R":
                k0, count = ROWS.unpack_from(payload)
                recorder.rows(k0, count, memoryview(payload)[ROWS.size:].cast("d"))
            elif kind == b"L":
                recorder.log(*pickle.loads(payload))
            elif kind == b"F":
                recorder.finish(pickle.loads(payload))
                return 0
            else:
                raise RuntimeError(f"unknown frame kind {kind!r}")
        if recorder is not None:
            recorder.finish(None)
        return 0
    except Exception as exc:  # noqa: BLE001 - report, never a traceback to the user
        where = f" writing {recorder.path}" if recorder is not None else ""
        print(f"error: the MCAP writer failed{where}: {type(exc).__name__}: {exc}",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

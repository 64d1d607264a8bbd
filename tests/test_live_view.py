"""The live view (`fivebar run --live`, issues 10 and 20) with real WebSocket clients.

Two clients: the `websockets` package (Python) and Foxglove's own TypeScript client,
`@foxglove/ws-protocol` from npm (tests/js, installed by `make test` with `npm ci`; skipped,
saying so, without node and npm). Every run is started through tests/live_gate.py, which
stops the master (never the server) at the gates a test sets and waits for the test to let
it go: the viewers connect, subscribe or leave at points of the run that the test chose,
whatever the machine's load, and every wait is an event with a generous bound.
"""

from __future__ import annotations

import base64
import errno
import json
import queue
import re
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
from argparse import Namespace
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import pytest
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from cosim import cli
from cosim.observers.encodings import field_names
from cosim.observers.live import AHEAD_SECONDS, SUBPROTOCOL, announcement, viewer_urls
from cosim.observers.recorder import McapRecorder
from cosim.runlog import read_run

pytestmark = pytest.mark.slow  # subprocess runs of the master, a few seconds each

SHIPPED = Path(__file__).resolve().parents[1] / "cosim" / "scenarios" / "paper.toml"
GATE = Path(__file__).with_name("live_gate.py")
JS = Path(__file__).with_name("js")
STOP, STEP = 1.0, 1e-3
N = round(STOP / STEP)
WAIT = 120.0  # the bound of every wait on an event: generous, never reached by a good run
ANNOUNCED = re.compile(r"fivebar: live view on (?P<ws>ws://(?P<host>\[[^\]]+\]|[^\s:/\[]+):"
                       r"(?P<port>\d+)) \((?P<note>[^)]*)\); open (?P<link>\S+)$")


def paper(fmu_dir: Path, *extra: str) -> list[str]:
    return ["run", str(SHIPPED), "--fmu-dir", str(fmu_dir), "--stop-time", str(STOP),
            "--quiet", "--out", "live.mcap", "--live", *extra]


def _lines(stream, sink: queue.Queue, keep: list[str]) -> None:
    for line in stream:
        keep.append(line)
        sink.put(line)
    sink.put(None)


class LiveRun:
    """`fivebar ARGS` under the gate: its stderr lines as events, its gates released here.
    The gates are the pacer's: a gated run needs --live-rate > 0 (1000: hardly paced)."""

    def __init__(self, cwd: Path, args: list[str], gates: tuple[float, ...] = ()) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(GATE), ",".join(map(repr, gates)), *args], cwd=cwd,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.err: list[str] = []
        self.out: list[str] = []
        self._events: queue.Queue = queue.Queue()
        self._readers = [
            threading.Thread(target=_lines, args=(self.proc.stderr, self._events, self.err),
                             daemon=True),
            threading.Thread(target=_lines, args=(self.proc.stdout, queue.Queue(), self.out),
                             daemon=True)]
        for reader in self._readers:
            reader.start()

    def __enter__(self) -> LiveRun:
        return self

    def __exit__(self, *exc) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=WAIT)

    @property
    def stderr(self) -> str:
        return "".join(self.err)

    def expect(self, pattern: str) -> re.Match:
        """The next stderr line matching `pattern` (lines before it are passed over)."""
        deadline = time.monotonic() + WAIT
        while True:
            try:
                line = self._events.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f"no line matching {pattern!r} within {WAIT:g} s; "
                                     f"stderr so far:\n{self.stderr}") from None
            if line is None:
                raise AssertionError(f"the run ended (exit {self.proc.wait(timeout=WAIT)}) "
                                     f"before a line matching {pattern!r}:\n{self.stderr}")
            match = re.search(pattern, line.rstrip("\n"))
            if match:
                return match

    def announced(self) -> re.Match:
        """The line the live view prints once it listens: checked against Foxglove's
        documented deep link (https://app.foxglove.dev/~/view?ds=foxglove-websocket&ds.url=
        ws://HOST:PORT, its "shareable links" page), and naming the only subprotocol."""
        match = self.expect(ANNOUNCED.pattern)
        link = urlsplit(match["link"])
        assert (link.scheme, link.netloc, link.path) == ("https", "app.foxglove.dev", "/~/view")
        assert parse_qs(link.query) == {"ds": ["foxglove-websocket"], "ds.url": [match["ws"]]}
        assert f"subprotocol {SUBPROTOCOL} only" in match["note"]
        assert "foxglove.websocket.v1" in match["note"]
        return match

    def gate(self) -> tuple[float, float]:
        """Waits until the run stops at its next gate: (t, wall seconds paced so far)."""
        match = self.expect(r"^fivebar-test-gate: t=(\S+) paced=(\S+)$")
        return float(match[1]), float(match[2])

    def release(self) -> None:
        self.proc.stdin.write("\n")
        self.proc.stdin.flush()

    def finish(self) -> int:
        """Releases every later gate (end of input) and waits for the exit."""
        self.proc.stdin.close()
        code = self.proc.wait(timeout=300)
        for reader in self._readers:
            reader.join(timeout=WAIT)
        return code


def _subscribe(ws, topic: str) -> dict:
    """Read serverInfo/advertise until `topic` is advertised; subscribe to it (id 1). Returns
    once the server answered a ping sent after the subscription: it reads a connection's
    frames in order, so it has the subscription before the run is let go."""
    deadline = time.monotonic() + WAIT
    while time.monotonic() < deadline:
        frame = ws.recv(timeout=WAIT)
        if isinstance(frame, str):
            op = json.loads(frame)
            for channel in op.get("channels", []) if op["op"] == "advertise" else []:
                if channel["topic"] == topic:
                    ws.send(json.dumps({"op": "subscribe",
                                        "subscriptions": [{"id": 1, "channelId": channel["id"]}]}))
                    assert ws.ping().wait(WAIT), "no pong"
                    return channel
    raise AssertionError(f"{topic} was never advertised")


def _assert_file_values(path: Path, channel: dict, received: list[tuple[int, bytes]],
                        encoding: str) -> None:
    """Every message received is one of the file's /plant messages, t_k and values alike,
    decoded with the schema the server advertised; in order, none twice."""
    plant = read_run(path).topics["/plant"]
    assert plant.count == N + 1  # the file is still written, whole
    assert channel["encoding"] == plant.message_encoding == encoding
    assert channel["schemaName"] == plant.schema_name
    names = plant.fields
    if encoding == "protobuf":
        schema = Schema(id=1, name=channel["schemaName"], encoding=channel["schemaEncoding"],
                        data=base64.b64decode(channel["schema"]))
        message_of = DecoderFactory().decoder_for("protobuf", schema)
        fields = field_names(names)

        def decode(payload: bytes) -> list:
            message = message_of(payload)
            return [getattr(message, f) for f in fields]
    else:
        assert json.loads(channel["schema"])["properties"].keys() == set(names)

        def decode(payload: bytes) -> list:
            row = json.loads(payload)
            return [row[n] for n in names]
    index = {t: i for i, t in enumerate(plant.log_times)}
    for log_time, payload in received:
        k = index[log_time]  # every message is one of the file's t_k ...
        # ... with the file's values, field by field
        assert decode(payload) == [plant.rows[k][n] for n in names]
    times = [t for t, _ in received]
    assert times == sorted(times) and len(set(times)) == len(times)


# ----------------------------------------------------------------------------- the clients
@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_live_view_serves_the_values_of_the_file(tmp_path, fmu_dir, controller_fmu,
                                                 encoding) -> None:
    """The Python client subscribes to /plant before the first step, takes 200 messages of
    the run (paced to real time) and leaves while the run is stopped at its end: the file's
    values at the same t_k; the pacer had taken at least the simulated second."""
    from websockets.sync.client import connect

    with LiveRun(tmp_path, paper(fmu_dir, "--port", "0", "--log-encoding", encoding),
                 gates=(STOP,)) as run:
        ws_url = run.announced()["ws"]
        run.gate()  # before the first step
        received: list[tuple[int, bytes]] = []
        # max_queue=None: frames keep being read after the last recv, so that the close
        # handshake is not stuck behind unread messages (websockets pauses reading otherwise)
        with connect(ws_url, subprotocols=[SUBPROTOCOL], open_timeout=WAIT, max_size=None,
                     max_queue=None) as ws:
            channel = _subscribe(ws, "/plant")
            run.release()
            while len(received) < 200:  # the run waits at STOP: they all come
                frame = ws.recv(timeout=WAIT)
                if isinstance(frame, bytes) and frame[0] == 1:  # MessageData
                    subscription, log_time = struct.unpack_from("<IQ", frame, 1)
                    assert subscription == 1
                    received.append((log_time, frame[13:]))
        t, paced = run.gate()
        assert run.finish() == 0, run.stderr
    assert t == pytest.approx(STOP)
    # paced to real time: never more than AHEAD_SECONDS ahead of the wall clock
    assert paced >= STOP - 2 * AHEAD_SECONDS
    _assert_file_values(tmp_path / "live.mcap", channel, received, encoding)


def _node_client() -> Path:
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node and npm are needed for Foxglove's TypeScript client (tests/js)")
    if not (JS / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        pytest.skip("tests/js/node_modules is missing: `make test` installs it (npm ci in "
                    "tests/js)")
    return JS / "live_client.js"


class NodeClient:
    """tests/js/live_client.js in a child process, its JSON lines as events."""

    def __init__(self, url: str, subprotocol: str, topic: str, count: int) -> None:
        self.proc = subprocess.Popen(["node", str(_node_client()), url, subprotocol, topic,
                                      str(count)], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.events: queue.Queue = queue.Queue()
        self.lines: list[str] = []
        threading.Thread(target=_lines, args=(self.proc.stdout, self.events, self.lines),
                         daemon=True).start()

    def next(self) -> dict:
        line = self.events.get(timeout=WAIT + 10)  # the client stops itself after 120 s
        assert line is not None, f"node client ended: {self.proc.stderr.read()}"
        return json.loads(line)

    def close(self) -> int:
        try:
            return self.proc.wait(timeout=WAIT + 10)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            self.proc.wait(timeout=WAIT)


def test_foxgloves_typescript_client_receives_the_values_of_the_file(
        tmp_path, fmu_dir, controller_fmu) -> None:
    """@foxglove/ws-protocol's FoxgloveClient, given the foxglove.sdk.v1 subprotocol,
    subscribes to /plant and decodes 200 messages: the file's values at the same t_k."""
    _node_client()
    with LiveRun(tmp_path, paper(fmu_dir, "--port", "0"), gates=(STOP,)) as run:
        ws_url = run.announced()["ws"]
        run.gate()
        client = NodeClient(ws_url, SUBPROTOCOL, "/plant", 200)
        event = client.next()
        assert event["event"] == "subscribed", event
        run.release()
        done = client.next()
        assert client.close() == 0 and done["event"] == "messages", done
        run.gate()
        assert run.finish() == 0, run.stderr
    received = [(int(t), base64.b64decode(data)) for t, data in done["messages"]]
    assert len(received) == 200
    _assert_file_values(tmp_path / "live.mcap", event["channel"], received, "protobuf")


@pytest.mark.parametrize("client", ["python", "typescript"])
def test_a_client_asking_for_the_older_subprotocol_is_refused(tmp_path, fmu_dir,
                                                              controller_fmu, client) -> None:
    """What the README and the printed line say: foxglove.websocket.v1 alone (the TypeScript
    client's default, and older Foxglove and Lichtblick releases) gets HTTP 400."""
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    if client == "typescript":
        _node_client()
    with LiveRun(tmp_path, paper(fmu_dir, "--port", "0", "--live-rate", "1000")) as run:
        ws_url = run.announced()["ws"]
        run.gate()
        if client == "python":
            with pytest.raises(InvalidStatus) as refused:
                connect(ws_url, subprotocols=["foxglove.websocket.v1"], open_timeout=WAIT)
            assert refused.value.response.status_code == 400
        else:
            node = NodeClient(ws_url, "default", "/plant", 1)
            event = node.next()
            assert node.close() == 1
            assert event["event"] == "error" and "400" in event["message"], event
        run.release()
        assert run.finish() == 0, run.stderr


def test_viewers_that_leave_or_stall_never_break_the_run(tmp_path, fmu_dir,
                                                         controller_fmu) -> None:
    """One client subscribes before the first step and never reads again (the server's
    queue for it fills: half the run, 5000 /plant messages, 1 MB, comes while it sleeps);
    another connects, subscribes and leaves at once while the run is stopped half-way: the
    run goes on, finishes, and its file is whole. Paced to 4x real time, the live default's
    code path, 4000 /plant messages a second."""
    from websockets.sync.client import connect

    stop = 10.0
    with LiveRun(tmp_path, paper(fmu_dir, "--port", "0", "--live-rate", "4",
                                 "--stop-time", str(stop)), gates=(stop / 2,)) as run:
        ws_url = run.announced()["ws"]
        port = urlsplit(ws_url).port
        run.gate()
        # a 4 KiB receive buffer and a queue of one frame: the 1.9 MB of /plant this run
        # sends cannot go anywhere once the client stops reading (the run must not wait);
        # close_timeout: leaving, it does not wait for a close handshake stuck behind the
        # messages it never read
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", port))
        with connect(ws_url, sock=sock, subprotocols=[SUBPROTOCOL], open_timeout=WAIT,
                     max_size=None, max_queue=1, close_timeout=1) as stalled:
            _subscribe(stalled, "/plant")
            run.release()
            t, _ = run.gate()  # half-way: `stalled` has not read since it subscribed
            assert t == pytest.approx(stop / 2)
            with connect(ws_url, subprotocols=[SUBPROTOCOL], open_timeout=WAIT) as quick:
                _subscribe(quick, "/controller")
            run.release()
            code = run.finish()  # `stalled` is never read again
    assert code == 0, run.stderr
    assert "Traceback" not in run.stderr
    log = read_run(tmp_path / "live.mcap")
    assert log.complete and log.metadata["fivebar.summary"]["status"] == "ok"
    assert log.topics["/plant"].count == log.topics["/controller"].count == round(
        stop / STEP) + 1


# ----------------------------------------------------------------------------- the address
def test_a_port_a_viewer_just_left_is_taken_again_at_once(tmp_path, fmu_dir,
                                                          controller_fmu) -> None:
    """A viewer connects and leaves; the run ends. Its port stays in TIME_WAIT for a minute
    (a bind without SO_REUSEADDR is refused), yet the server would start on it: the next
    `--live --port P` starts at once, as the check before the run now agrees."""
    from websockets.sync.client import connect

    short = ["--stop-time", "0.2"]
    with LiveRun(tmp_path, paper(fmu_dir, "--port", "0", *short)) as first:
        ws_url = first.announced()["ws"]
        port = urlsplit(ws_url).port
        first.gate()
        with connect(ws_url, subprotocols=[SUBPROTOCOL], open_timeout=WAIT) as ws:
            _subscribe(ws, "/plant")
        first.release()
        assert first.finish() == 0, first.stderr
    with socket.socket() as plain, pytest.raises(OSError) as taken:
        plain.bind(("127.0.0.1", port))
    assert taken.value.errno == errno.EADDRINUSE  # TIME_WAIT: what the old check refused
    with LiveRun(tmp_path, paper(fmu_dir, "--port", str(port), "--live-rate", "0",
                                 *short)) as second:
        assert second.announced()["port"] == str(port)
        assert second.finish() == 0, second.stderr


def _ipv6_loopback() -> bool:
    try:
        with socket.socket(socket.AF_INET6) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


@pytest.mark.parametrize("host", [
    "127.0.0.2",
    pytest.param("::1", marks=pytest.mark.skipif(not _ipv6_loopback(),
                                                 reason="no IPv6 loopback (::1) here")),
])
def test_host_listens_on_that_address_only(tmp_path, fmu_dir, controller_fmu, host) -> None:
    """--host H: the viewer connects at H; not at 127.0.0.1; no warning for a loopback H.
    (Loopback only: this test sends nothing off the machine.)"""
    from websockets.sync.client import connect

    with LiveRun(tmp_path, paper(fmu_dir, "--host", host, "--port", "0", "--live-rate", "1000",
                                 "--stop-time", "0.2")) as run:
        match = run.announced()
        assert match["host"] == (f"[{host}]" if ":" in host else host)
        port = int(match["port"])
        run.gate()
        with connect(match["ws"], subprotocols=[SUBPROTOCOL], open_timeout=WAIT) as ws:
            assert json.loads(ws.recv(timeout=WAIT))["op"] == "serverInfo"
        with socket.socket() as other, pytest.raises(ConnectionRefusedError):
            other.connect(("127.0.0.1", port))
        run.release()
        assert run.finish() == 0, run.stderr
    assert "warning" not in run.stderr


@pytest.mark.parametrize("host, warned", [("0.0.0.0", True), ("::", True),
                                          ("127.0.0.1", False), ("127.0.0.2", False),
                                          ("::1", False)])
def test_a_host_off_the_loopback_is_warned_about(capsys, host, warned) -> None:
    """The check before the run only binds a probe (never listens): no traffic, no
    exposure. Off the loopback, it says the stream is unauthenticated."""
    if ":" in host and not _ipv6_loopback():
        pytest.skip("no IPv6 here")
    args = Namespace(live=True, host=host, port=0, live_rate=None, no_log=False)
    assert cli._live_options(args) == {"host": host, "port": 0}
    err = capsys.readouterr().err
    assert ("warning: --host" in err and "no authentication" in err) == warned, err


def test_the_link_is_foxgloves_documented_deep_link() -> None:
    """https://app.foxglove.dev/~/view?ds=foxglove-websocket&ds.url=ws://... (Foxglove's
    "shareable links" page; every run above checks the line it printed the same way); an
    IPv6 address in brackets, as a URL needs it."""
    for host, ws in (("127.0.0.1", "ws://127.0.0.1:8765"), ("::1", "ws://[::1]:8765")):
        assert viewer_urls(host, 8765)[0] == ws
        link = urlsplit(viewer_urls(host, 8765)[1])
        assert (link.scheme, link.netloc, link.path) == ("https", "app.foxglove.dev", "/~/view")
        assert parse_qs(link.query) == {"ds": ["foxglove-websocket"], "ds.url": [ws]}
    # listening on every address: the printed 0.0.0.0 is not where a viewer connects
    assert "this machine's address in place of 0.0.0.0" in announcement("0.0.0.0", 8765)
    assert "in place of" not in announcement("127.0.0.1", 8765)


def test_a_port_in_use_is_refused(tmp_path) -> None:
    """Before the run by the command line; and by the writer itself (the port taken in
    between), before it creates the file."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--out", "x.mcap",
                               "--live", "--port", str(port)], cwd=tmp_path,
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, proc.stderr
        assert (f"--port {port}: 127.0.0.1:{port} is not free" in proc.stderr
                and "--port 0 for any free one" in proc.stderr)
        for encoding in ("protobuf", "json"):
            setup = {"path": str(tmp_path / f"{encoding}.mcap"), "start_time": 0.0,
                     "step": 0.5, "steps": 2, "encoding": encoding, "topics": [],
                     "live": {"host": "127.0.0.1", "port": port}}
            with pytest.raises(RuntimeError, match=f"cannot listen on 127.0.0.1:{port}"):
                McapRecorder(setup)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, message", [
    (["--port", "9000"], "--port is for the live view only: add --live"),
    (["--host", "127.0.0.1"], "--host is for the live view only: add --live"),
    (["--live-rate", "2"], "--live-rate is for the live view only: add --live"),
    (["--live", "--no-log"], "drop --no-log"),
    (["--live", "--live-rate", "-1"], "--live-rate -1: give a multiple of real time >= 0"),
    (["--live", "--port", "70000"], "--port 70000: give a TCP port 0..65535"),
    # TEST-NET-1, never an address of this machine: the bind fails here, nothing is sent
    (["--live", "--host", "192.0.2.1"], "--host 192.0.2.1: cannot listen on 192.0.2.1:8765"),
])
def test_live_flags_are_checked_before_the_run(tmp_path, args, message) -> None:
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "run", "--out", "x.mcap", *args],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.mcap").exists()

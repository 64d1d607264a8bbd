"""The live view (`fivebar run --live`): where it listens, what it prints, and its pacing.

The live view itself is served by the recorder (the Foxglove SDK's WebSocket server, in the
writer process): a viewer that connects, disconnects or reads slowly only ever costs the
server's queue for that viewer, never a step of the run. Pacing only sleeps in the master,
between steps, when the simulated time is ahead of `rate` x the wall time since t_0.

The address is checked before anything runs (`check_address`), with the socket options the
server itself binds with, so that the check refuses exactly what the server would refuse.
"""

from __future__ import annotations

import errno
import ipaddress
import socket
import time
from typing import TYPE_CHECKING
from urllib.parse import urlencode

from ..errors import ScenarioError
from . import Observer

if TYPE_CHECKING:
    from ..execution import Execution

AHEAD_SECONDS = 0.002  # sleep only once the run is this far ahead (fewer, longer sleeps)
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
# The only WebSocket subprotocol the Foxglove SDK's server accepts; a client that asks only for
# the older name, foxglove.websocket.v1, gets HTTP 400 (the messages are the same).
SUBPROTOCOL = "foxglove.sdk.v1"
# Foxglove's documented deep link to a WebSocket data source (its "shareable links"; `~`
# stands for the user's own organisation)
APP_VIEW = "https://app.foxglove.dev/~/view"


def check_address(host: str, port: int) -> str:
    """The numeric address the live view will listen on, after checking that `host` is an
    address of this machine and `port` is free on it; ScenarioError (one line) otherwise.

    The probe binds with SO_REUSEADDR, as the server does (tokio's listener sets it on Unix):
    a port whose last connection is only in TIME_WAIT (for a minute after a viewer left) is
    free for the server, and so for the check; a port some process listens on is not."""
    try:
        family, _, _, _, sockaddr = socket.getaddrinfo(
            host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)[0]
    except (socket.gaierror, UnicodeError) as exc:
        raise ScenarioError(f"--host {host}: not an address or a known host name of this "
                            f"machine ({exc}); give e.g. 127.0.0.1 (this machine only) or "
                            "0.0.0.0 (all its addresses)") from None
    address = sockaddr[0]
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(sockaddr)
        except OSError as exc:
            where = f"[{address}]" if ":" in address else address
            where += f":{port}" if port else ""
            if port and exc.errno == errno.EADDRINUSE:
                raise ScenarioError(f"--port {port}: {where} is not free ({exc.strerror}); "
                                    "pass another --port, or --port 0 for any free one"
                                    ) from None
            raise ScenarioError(f"--host {host}: cannot listen on {where} ({exc.strerror}); "
                                "give an address of this machine, e.g. 127.0.0.1 (this "
                                "machine only) or 0.0.0.0 (all its addresses)") from None
    return address


def _ip(address: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        return ipaddress.ip_address(address.split("%")[0])  # without an IPv6 zone
    except ValueError:  # a host name (given to `runner.run` directly)
        return None


def is_loopback(address: str) -> bool:
    ip = _ip(address)
    return ip is not None and ip.is_loopback


def viewer_urls(host: str, port: int) -> tuple[str, str]:
    """(the WebSocket URL, the link that opens it in the Foxglove app)."""
    ws = f"ws://[{host}]:{port}" if ":" in host else f"ws://{host}:{port}"
    return ws, f"{APP_VIEW}?{urlencode({'ds': 'foxglove-websocket', 'ds.url': ws})}"


def announcement(host: str, port: int) -> str:
    """The line `fivebar run --live` prints once the server listens."""
    ws, link = viewer_urls(host, port)
    ip = _ip(host)
    anywhere = (f"; from another machine, this machine's address in place of {host}"
                if ip is not None and ip.is_unspecified else "")
    return (f"fivebar: live view on {ws} (Foxglove WebSocket, subprotocol {SUBPROTOCOL} only: "
            "Foxglove and Lichtblick releases before late 2025 ask for foxglove.websocket.v1 "
            f"and are refused{anywhere}); open {link}")


class LivePacer(Observer):
    def __init__(self, rate: float) -> None:
        if not rate > 0:
            raise ValueError(f"live rate {rate!r} must be > 0 (0: do not pace)")
        self.rate = float(rate)

    def simulation_initialized(self, execution: Execution) -> None:
        self.t0 = execution.scenario.start_time
        self.wall0 = time.perf_counter()
        # blocks of at most AHEAD_SECONDS of paced time: the sleeps stay as fine as before
        self.max_block_steps = max(1, int(AHEAD_SECONDS * self.rate / execution.scenario.step))

    def steps_complete(self, k0: int, t, rows) -> None:
        self.pace(float(t[-1]))

    def pace(self, t: float) -> None:
        """Sleep while the simulated time t is ahead of `rate` x the wall time since t_0."""
        ahead = (t - self.t0) / self.rate - (time.perf_counter() - self.wall0)
        if ahead > AHEAD_SECONDS:
            time.sleep(ahead)

    def step_complete(self, k: int, t: float) -> None:
        """Per step, for a subclass that acts at every step (it overrides this and calls
        it; the core then returns after every step)."""
        self.pace(t)

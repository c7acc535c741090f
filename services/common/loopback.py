"""Free ports on 127.0.0.1 for the listeners a run starts (a Zenoh router, a Rerun sink, a UDP
gateway), drawn below the kernel's ephemeral range.

Every outgoing connection takes its local port from that range (Linux's
net.ipv4.ip_local_port_range, 32768-60999 by default). A port found there by binding port 0
and released can be taken by a client's connection before the listener binds it: in CI a
run's Rerun sink was refused "Address already in use" three times while another run's
services connected around it. Below the range only another listener can hold a port.
"""

from __future__ import annotations

import random
import socket
from pathlib import Path

EPHEMERAL_RANGE = Path("/proc/sys/net/ipv4/ip_local_port_range")
SPAN = 12_000
"""How many ports below the ephemeral range are drawn from (20768-32767 by default)."""
TRIES = 200

_draw = random.SystemRandom()


def _ephemeral_low() -> int:
    """The lowest ephemeral port (32768 where the kernel does not say)."""
    try:
        return int(EPHEMERAL_RANGE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_port(kind: socket.SocketKind = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that nothing is bound to right now (TCP, or UDP with
    socket.SOCK_DGRAM), below the ephemeral range; OSError when none is found in TRIES
    draws."""
    high = _ephemeral_low()
    low = max(1024, high - SPAN)
    if high - low < 100:  # an ephemeral range that starts low: only the kernel can tell
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            return int(s.getsockname()[1])
    for _ in range(TRIES):
        port = _draw.randrange(low, high)
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise OSError(f"no free port on 127.0.0.1 in {TRIES} draws from {low}-{high - 1}")

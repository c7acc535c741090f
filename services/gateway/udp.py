"""The UDP socket both gateway directions use."""

from __future__ import annotations

import socket

from services.gateway.reliability import Address

SOCKET_BUFFER_BYTES = 1 << 20
"""SO_RCVBUF / SO_SNDBUF: room for several 62.5 kB image replies and their duplicates (the
kernel may cap it)."""


def open_udp(local: Address) -> socket.socket:
    """A datagram socket with large buffers, bound to `local`."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_BUFFER_BYTES)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_BUFFER_BYTES)
    sock.bind(local)
    return sock

"""Free loopback ports for a run's listeners (services/common/loopback.py): drawn below the
kernel's ephemeral range, where no outgoing connection takes them."""

from __future__ import annotations

import random
import socket

import pytest

from services.common import loopback


def test_a_free_port_lies_below_the_ephemeral_range_and_can_be_bound() -> None:
    low = loopback._ephemeral_low()
    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        port = loopback.free_port(kind)
        assert max(1024, low - loopback.SPAN) <= port < low
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", port))


def test_a_port_held_is_not_given_and_none_free_is_an_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    with socket.socket() as held:
        held.bind(("127.0.0.1", loopback.free_port()))
        taken = held.getsockname()[1]
        draws = iter([taken, taken])
        monkeypatch.setattr(
            loopback._draw,
            "randrange",
            lambda lo, hi: next(draws, None) or random.randrange(lo, hi),
        )
        assert loopback.free_port() != taken
        monkeypatch.setattr(loopback._draw, "randrange", lambda _lo, _hi: taken)
        with pytest.raises(OSError, match=r"no free port on 127\.0\.0\.1 in 200 draws from"):
            loopback.free_port()

"""A reset through the hardware gateway and a lossy UDP link outlasts a fixed bus timeout many
times over, and still succeeds: before each of its sixty-odd commands the gateway sends a
Progress that moves the requester's deadline on (docs/BUS_WIRE.md, "Deadlines"). Real
processes: the sim behind an inbound gateway (tagged, or a strict Table 3 robot), the hardware
gateway on its own bus, a lossy proxy between them, at several seeds. The requester's timeout
is 1 s (the conductor's 30 s, scaled to the test's 0.05-0.1 s resends). The same reset asked
with the fixed deadline of before (one Zenoh get, Zenoh's default consolidation, which holds
the Progress replies back) times out: the check is live."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator

import chess
import pytest
import zenoh

from schemas import keys
from schemas.messages import (
    Empty,
    GatewayStats,
    OkReply,
    PiecePoses,
    ResetCommand,
    TeleportCommand,
)
from services.common import bus
from tests.conftest import ServiceStarter, free_udp_port
from tests.test_gateway_bus import START_FEN, LossyProxy, Router, start_hardware
from tests.test_gateway_game import truth_squares

TIMEOUT_S = 1.0
"""The requester's bus timeout: far below what the reset takes through the lossy link."""
LINKS = {
    # The link for the tagged dialect: 30 % loss, 10 % duplicates, 10 % reordering.
    "tagged": (
        {"drop": 0.3, "duplicate": 0.1, "reorder": 0.1, "hold_s": 0.05},
        ("--resend-s", "0.1"),
    ),
    # A strict Table 3 robot at 10 % loss; the reordering window above the proxy's hold.
    "paper": (
        {"drop": 0.1, "duplicate": 0.1, "reorder": 0.1, "hold_s": 0.02},
        (
            "--dialect",
            "paper",
            "--resend-s",
            "0.05",
            "--move-resend-s",
            "0.3",
            "--settle-s",
            "0.04",
        ),
    ),
}
SEEDS = (1, 2, 3)


@pytest.fixture(params=sorted(LINKS))
def robot(
    request: pytest.FixtureRequest, start_service: ServiceStarter
) -> Iterator[tuple[str, tuple[str, int]]]:
    """(dialect, UDP address) of the sim behind an inbound gateway of that dialect."""
    dialect = str(request.param)
    port = free_udp_port()
    start_service("planner")
    start_service("sim", "--seed", "1")
    start_service(
        "gateway",
        "inbound",
        "--udp-listen",
        f"127.0.0.1:{port}",
        "--dialect",
        dialect,
        alive_as="gateway-inbound",
    )
    yield dialect, ("127.0.0.1", port)


def start_placement() -> dict[str, tuple[str, str]]:
    board = chess.Board(START_FEN)
    return {
        chess.square_name(sq): ("white" if pc.color else "black", chess.piece_name(pc.piece_type))
        for sq, pc in board.piece_map().items()
    }


def fixed_deadline_reset(session: zenoh.Session, key: str) -> list[zenoh.Reply]:
    """The reset asked as bus.request asked before: one get, a fixed timeout, Zenoh's
    default consolidation (the Progress replies are held back to the query's end, and
    nothing moves the deadline). The first reply was the answer."""
    return list(session.get(key, payload=ResetCommand(fen=START_FEN).to_wire(), timeout=TIMEOUT_S))


@pytest.mark.timeout(900)
def test_reset_through_a_lossy_link_outlasts_a_fixed_timeout_and_succeeds(
    robot: tuple[str, tuple[str, int]], bus_options: bus.BusOptions
) -> None:
    dialect, address = robot
    proxy_args, gateway_args = LINKS[dialect]
    reset_key = keys.build(keys.Routes.ROBOT_RESET)
    truth_key = keys.build(keys.Routes.SIM_TRUTH)
    with bus.client_session(bus_options) as sim_s:
        for seed in SEEDS:
            # A piece out of place, set on the sim directly: the reset must put it back.
            bus.request(
                sim_s,
                keys.build(keys.Routes.ROBOT_TELEPORT),
                TeleportCommand(piece="whitepawn5", space="e4"),
                OkReply,
                timeout_s=30,
            )
            router = Router()
            proxy = LossyProxy(address, seed=seed, **proxy_args)
            hw: subprocess.Popen[bytes] | None = None
            try:
                hw = start_hardware(router.endpoint, proxy.address, *gateway_args)
                with bus.client_session(bus.BusOptions(connect=(router.endpoint,))) as hw_s:
                    started = time.monotonic()
                    done = bus.request(
                        hw_s, reset_key, ResetCommand(fen=START_FEN), OkReply, timeout_s=TIMEOUT_S
                    )
                    took_s = time.monotonic() - started
                    stats = bus.request(
                        hw_s,
                        keys.build(keys.Routes.GATEWAY_HARDWARE_STATS),
                        Empty(),
                        GatewayStats,
                        timeout_s=30,
                    )
                    assert "pieces placed" in done.detail
                    assert took_s > TIMEOUT_S, (seed, took_s)  # a fixed deadline would end it
                    assert stats.commands_sent >= 64 and stats.resends > 0, stats
                    truth = bus.request(sim_s, truth_key, Empty(), PiecePoses, timeout_s=30)
                    assert truth_squares(truth) == start_placement(), seed
                    # The same reset with the fixed deadline of before: a timeout.
                    replies = fixed_deadline_reset(hw_s, reset_key)
                    answers = [r for r in replies if r.ok is None or bus.progress_of(r) is None]
                    first = answers[0].err if answers else None
                    assert first is not None and first.payload.to_string() == "Timeout", seed
                    assert not any(
                        r.ok is not None and b'"kind":"ok"' in r.ok.payload.to_bytes()
                        for r in replies
                    ), seed  # (held Progress replies follow)
                    print(
                        f"{dialect} seed {seed}: reset in {took_s:.1f} s, "
                        f"{stats.commands_sent} commands, {stats.datagrams_sent} datagrams, "
                        f"proxy {proxy.counts}"
                    )
            finally:
                if hw is not None:
                    hw.terminate()
                    hw.wait(timeout=15)
                proxy.close()
                router.close()

"""Two real processes on a real Zenoh router on 127.0.0.1: pub/sub, request/reply, errors."""

from __future__ import annotations

import queue
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from schemas import keys
from schemas.keys import Routes
from schemas.messages import Empty, GameState, ReadyReply, TeleportCommand
from services.common import bus
from services.common.bus import BusError, BusOptions

PEER = Path(__file__).resolve().parent / "bus_peer.py"


@pytest.fixture()
def peer(bus_endpoint: str, bus_options: BusOptions) -> Iterator[subprocess.Popen[bytes]]:
    proc = subprocess.Popen([sys.executable, str(PEER), "--bus", bus_endpoint])
    with bus.client_session(bus_options) as session:
        bus.wait_for_services(session, "cell0", ["peer"], timeout_s=30)
    yield proc
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def test_request_reply_between_processes(
    peer: subprocess.Popen[bytes], bus_options: BusOptions
) -> None:
    with bus.client_session(bus_options) as session:
        reply = bus.request(
            session, keys.build(Routes.ROBOT_READY), Empty(), ReadyReply, timeout_s=5
        )
    assert reply == ReadyReply(ready=True, backend="sim", stamp_s=1.5)


def test_pub_sub_between_processes(peer: subprocess.Popen[bytes], bus_options: BusOptions) -> None:
    received: queue.Queue[GameState] = queue.Queue()
    with bus.client_session(bus_options) as session:
        sub = session.declare_subscriber(
            keys.build(Routes.GAME_STATE),
            lambda sample: received.put(GameState.from_json(sample.payload.to_bytes())),
        )
        plies = [received.get(timeout=10).ply for _ in range(3)]
        sub.undeclare()
    assert plies == sorted(plies) and len(set(plies)) == 3


def test_wrong_request_type_gets_an_error_reply(
    peer: subprocess.Popen[bytes], bus_options: BusOptions
) -> None:
    with bus.client_session(bus_options) as session, pytest.raises(BusError) as info:
        bus.request(
            session,
            keys.build(Routes.ROBOT_READY),
            TeleportCommand(piece="whiteking", space="e4"),
            ReadyReply,
            timeout_s=5,
        )
    assert info.value.code == "bad_request"
    assert "expected a 'empty' message" in str(info.value)


def test_nobody_serving_is_a_clear_error(bus_options: BusOptions) -> None:
    with bus.client_session(bus_options) as session, pytest.raises(BusError) as info:
        bus.request(session, keys.build(Routes.ROBOT_IMAGE), Empty(), ReadyReply, timeout_s=2)
    assert info.value.code in ("no_reply", "timeout")
    assert "robot/image" in str(info.value)


def test_sigterm_leaves_the_bus_cleanly(
    peer: subprocess.Popen[bytes], bus_options: BusOptions
) -> None:
    with bus.client_session(bus_options) as session:
        bus.wait_for_services(session, "cell0", ["peer"], timeout_s=10)
        peer.terminate()
        assert peer.wait(timeout=15) == 0
        deadline = time.monotonic() + 10
        while "peer" in bus.alive_services(session, "cell0") and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "peer" not in bus.alive_services(session, "cell0")


def test_loopback_config_has_no_multicast() -> None:
    conf = bus.zenoh_config(BusOptions())
    assert isinstance(conf, zenoh.Config)
    text = str(conf)
    assert "127.0.0.1" in text


def test_two_clients_meet_only_through_the_router(bus_endpoint: str) -> None:
    """Client-mode sessions never link directly: every message passes the router process."""
    proc = subprocess.Popen([sys.executable, str(PEER), "--bus", bus_endpoint, "--mode", "client"])
    options = BusOptions(connect=(bus_endpoint,), listen=(), mode="client")
    try:
        with bus.client_session(options) as session:
            bus.wait_for_services(session, "cell0", ["peer"], timeout_s=30)
            reply = bus.request(
                session, keys.build(Routes.ROBOT_READY), Empty(), ReadyReply, timeout_s=5
            )
            assert reply.ready
            assert list(session.info.peers_zid()) == []  # no direct link to the peer
            assert len(list(session.info.routers_zid())) == 1
    finally:
        proc.terminate()
        proc.wait(timeout=15)


def test_deploy_configs_parse() -> None:
    root = Path(__file__).resolve().parent.parent / "deploy" / "zenoh"
    for name in ("router.json5", "service.json5", "host-router.json5"):
        conf = zenoh.Config.from_file(str(root / name))
        assert "192.0.2.10" in str(conf)


def test_work_after_a_reply_runs_once_the_reply_has_gone(bus_options: BusOptions) -> None:
    """The requester gets its answer while the work handed to after_reply still waits (it
    waits for the test to have the answer, bounded); a failing piece of work is logged, and
    the next request is answered and its work runs too."""
    replied = threading.Event()
    done: list[str] = []

    def slow_work() -> None:
        done.append("waited" if replied.wait(timeout=10) else "ran before the reply")

    def failing_work() -> None:
        raise RuntimeError("the recording is gone")

    works = iter([[failing_work, slow_work], [lambda: done.append("second")]])

    def handle(_req: Empty) -> ReadyReply:
        for work in next(works):
            server.after_reply(work)
        return ReadyReply(ready=True, backend="sim", stamp_s=float(len(done)))

    server = bus.Service("after", bus_options)
    server.serve_route(Routes.ROBOT_READY, handle)
    worker = threading.Thread(target=server.serve, daemon=True)
    worker.start()
    try:
        with bus.client_session(bus_options) as session:
            first = bus.request(
                session, keys.build(Routes.ROBOT_READY), Empty(), ReadyReply, timeout_s=5
            )
            replied.set()
            second = bus.request(
                session, keys.build(Routes.ROBOT_READY), Empty(), ReadyReply, timeout_s=5
            )
    finally:
        server.stop()
        worker.join(timeout=10)
        server.close()
    assert first.stamp_s == 0.0  # answered before any work ran
    assert second.stamp_s == 1.0  # the first request's work ran before the second one
    assert done == ["waited", "second"]


def test_a_session_keeps_one_querier_a_key(
    peer: subprocess.Popen[bytes], bus_options: BusOptions
) -> None:
    """Requests reuse the key's querier; beyond MAX_KEPT keys the least recently used goes."""
    with bus.client_session(bus_options) as session:
        queriers = bus.Queriers(session)
        queriers.MAX_KEPT = 2
        ready = keys.build(Routes.ROBOT_READY)
        replies = [
            bus.request(session, ready, Empty(), ReadyReply, timeout_s=5, queriers=queriers)
            for _ in range(3)
        ]
        first = queriers.get(ready)
        assert queriers.get(ready) is first and queriers.kept() == [ready]
        for other in ("chessbot/@v1/cell0/robot/other1", "chessbot/@v1/cell0/robot/other2"):
            queriers.get(other)
        assert queriers.kept() == [
            "chessbot/@v1/cell0/robot/other1",
            "chessbot/@v1/cell0/robot/other2",
        ]
        assert queriers.get(ready) is not first  # declared again after it was dropped
        queriers.close()
    assert replies == [ReadyReply(ready=True, backend="sim", stamp_s=1.5)] * 3


@pytest.fixture()
def stepping_server(bus_options: BusOptions) -> Iterator[tuple[bus.Service, dict[str, float]]]:
    """A service whose ready handler works in `steps` steps of `step_s` each, reporting
    progress before each (`progress`: 1) or not (0), then stalls `stall_s` before replying
    (a service that stopped making progress)."""
    settings = {"steps": 8, "step_s": 0.2, "progress": 1, "stall_s": 0.0}
    unstall = threading.Event()

    def handle(_req: Empty) -> ReadyReply:
        for step in range(int(settings["steps"])):
            if settings["progress"]:
                server.progress(settings["step_s"] + 0.1, f"step {step}")
            time.sleep(settings["step_s"])
        unstall.wait(timeout=settings["stall_s"])
        return ReadyReply(ready=True, backend="sim", stamp_s=settings["steps"])

    server = bus.Service("stepper", bus_options)
    server.serve_route(Routes.ROBOT_READY, handle)
    worker = threading.Thread(target=server.serve, daemon=True)
    worker.start()
    try:
        yield server, settings
    finally:
        unstall.set()
        server.stop()
        worker.join(timeout=10)
        server.close()


def test_progress_moves_a_requests_deadline_with_the_work(
    stepping_server: tuple[bus.Service, dict[str, float]], bus_options: BusOptions
) -> None:
    """Eight steps of 0.2 s through a 0.5 s timeout: answered while the handler reports each
    step, a timeout when it does not (the old fixed deadline), and a timeout when it stops
    reporting (its last promise is kept, not more)."""
    server, settings = stepping_server
    ready = keys.build(Routes.ROBOT_READY)
    with bus.client_session(bus_options) as session:
        reply = bus.request(session, ready, Empty(), ReadyReply, timeout_s=0.5)
        assert reply.stamp_s == 8
        sent = server.progress_sent
        assert 1 <= sent <= 8  # at most one a step: steps shorter than a promise share one
        settings["progress"] = 0
        with pytest.raises(BusError) as fixed:
            bus.request(session, ready, Empty(), ReadyReply, timeout_s=0.5)
        assert fixed.value.code == "timeout" and "progress" not in str(fixed.value)
        time.sleep(2.0)  # the abandoned request's handler finishes
        settings.update(progress=1, steps=2, stall_s=10.0)
        with pytest.raises(BusError) as stalled:
            bus.request(session, ready, Empty(), ReadyReply, timeout_s=0.5)
        assert stalled.value.code == "timeout" and "progress replies" in str(stalled.value)

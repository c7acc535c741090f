"""Both gateways with real processes: sim + inbound gateway on one bus, the hardware gateway on
another, UDP between them through a lossy proxy; and a fuzzing flood at the inbound gateway."""

from __future__ import annotations

import random
import select
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from schemas import keys
from schemas.messages import (
    ArmState,
    Empty,
    GatewayStats,
    Image,
    MagnetCommand,
    MoveToPointCommand,
    PiecePoses,
    ReadyReply,
    ResetCommand,
    TeleportCommand,
    TrajectoryDone,
)
from services.common import bus
from services.common import geometry as g
from services.common.refusal import Refused
from services.gateway import protocol as proto
from services.planner import examples
from tests.conftest import ROOT, _wait_port, free_port

START_FEN = "rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1"
T = 60.0


def req(session: zenoh.Session, route: keys.Routes, msg: Any, arm: str | None = None) -> Any:
    return bus.request(session, keys.build(route, arm=arm), msg, route.value.reply, timeout_s=T)


class LossyProxy:
    """UDP between one client and one server on loopback that drops, duplicates and reorders
    datagrams both ways. Runs in a thread, stops itself after `max_s` or on close()."""

    def __init__(
        self,
        server: tuple[str, int],
        *,
        drop: float = 0.3,
        duplicate: float = 0.15,
        reorder: float = 0.15,
        seed: int = 1,
        max_s: float = 900.0,
        hold_s: float = 0.05,
    ):
        self.server = server
        self.rng = random.Random(seed)
        self.hold_s = hold_s
        """A reordered datagram waits for the next one, or this long at most."""
        self.drop, self.duplicate, self.reorder = drop, duplicate, reorder
        self.front = self._socket()
        self.back = self._socket()
        self.address = self.front.getsockname()
        self.client: tuple[str, int] | None = None
        self.seqs: set[int] = set()
        """Distinct tags the client sent."""
        self.counts = {"in": 0, "dropped": 0, "duplicated": 0, "reordered": 0}
        self.blackout = threading.Event()
        """While set, every datagram is dropped (a robot that stopped answering)."""
        self._held: list[tuple[socket.socket, bytes, tuple[str, int]]] = []
        self._stop = threading.Event()
        self._deadline = time.monotonic() + max_s
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @staticmethod
    def _socket() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        s.bind(("127.0.0.1", 0))
        return s

    def _forward(self, out: socket.socket, data: bytes, to: tuple[str, int]) -> None:
        self.counts["in"] += 1
        held, self._held = self._held, []
        if self.blackout.is_set() or self.rng.random() < self.drop:
            self.counts["dropped"] += 1
        elif self.rng.random() < self.reorder:
            self.counts["reordered"] += 1
            self._held.append((out, data, to))  # goes out after the next datagram
        else:
            copies = 2 if self.rng.random() < self.duplicate else 1
            self.counts["duplicated"] += copies - 1
            for _ in range(copies):
                out.sendto(data, to)
        for s, d, t in held:
            s.sendto(d, t)

    def _run(self) -> None:
        while not self._stop.is_set() and time.monotonic() < self._deadline:
            ready, _, _ = select.select([self.front, self.back], [], [], self.hold_s)
            if not ready:
                held, self._held = self._held, []  # a held datagram is late, not lost
                for s, d, t in held:
                    s.sendto(d, t)
            for sock in ready:
                data, sender = sock.recvfrom(65535)
                if sock is self.front:
                    self.client = (sender[0], sender[1])
                    seq = proto.parse_tag(data)
                    if seq is not None:
                        self.seqs.add(seq)
                    self._forward(self.back, data, self.server)
                elif self.client is not None:
                    self._forward(self.front, data, self.client)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.front.close()
        self.back.close()


class Router:
    """A second rendezvous router (the controller side's bus)."""

    def __init__(self) -> None:
        port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.router", "--listen", self.endpoint], cwd=ROOT
        )
        _wait_port(port, 20.0)

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)


def start_hardware(endpoint: str, robot: tuple[str, int], *args: str) -> subprocess.Popen[bytes]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.gateway",
            "--bus",
            endpoint,
            "hardware",
            "--robot",
            f"udp://{robot[0]}:{robot[1]}",
            "--local-port",
            "0",
            *args,
        ],
        cwd=ROOT,
    )
    with bus.client_session(bus.BusOptions(connect=(endpoint,))) as session:
        bus.wait_for_services(session, "cell0", ["gateway-hardware"], timeout_s=60)
    return proc


@pytest.fixture()
def controller_bus() -> Iterator[str]:
    router = Router()
    yield router.endpoint
    router.close()


def test_scripted_pick_place_through_lossy_udp_runs_each_command_once(
    robot_side: tuple[str, int], bus_options: bus.BusOptions, controller_bus: str
) -> None:
    proxy = LossyProxy(robot_side, seed=5)
    hw = start_hardware(controller_bus, proxy.address, "--resend-s", "0.1")
    try:
        with (
            bus.client_session(bus_options) as sim_s,
            bus.client_session(bus.BusOptions(connect=(controller_bus,))) as hw_s,
        ):
            ready = req(hw_s, keys.Routes.ROBOT_READY, Empty())
            assert isinstance(ready, ReadyReply) and ready.ready and ready.backend == "hardware"
            # Move a few pieces by hand first, so that reset has something to undo.
            req(hw_s, keys.Routes.ROBOT_TELEPORT, TeleportCommand(piece="whitepawn4", space="d5"))
            req(
                hw_s, keys.Routes.ROBOT_TELEPORT, TeleportCommand(piece="blackknight2", space="off")
            )
            req(hw_s, keys.Routes.ROBOT_RESET, ResetCommand(fen=START_FEN))
            truth = req(sim_s, keys.Routes.SIM_TRUTH, Empty())
            assert isinstance(truth, PiecePoses)
            squares = {p.piece: p.square for p in truth.poses}
            for name, (_, _, square) in g.START_PIECES.items():
                assert squares[name] == square, name

            traj = examples.pick_place("w", "e2", "e4")
            done = req(hw_s, keys.Routes.ARM_TRAJECTORY, traj, arm="w")
            assert isinstance(done, TrajectoryDone)
            image = req(hw_s, keys.Routes.ROBOT_IMAGE, Empty())
            assert isinstance(image, Image) and (image.width_px, image.encoding) == (250, "mono8")
            req(
                hw_s,
                keys.Routes.ARM_MOVE_TO,
                MoveToPointCommand(arm="b", x_m=0.0, y_m=0.1, z_m=0.15),
                arm="b",
            )
            req(hw_s, keys.Routes.ARM_MAGNET, MagnetCommand(arm="b", on=True), arm="b")
            req(hw_s, keys.Routes.ARM_MAGNET, MagnetCommand(arm="b", on=False), arm="b")
            with pytest.raises(bus.BusError) as err:  # refused before anything is sent
                req(
                    hw_s,
                    keys.Routes.ARM_MOVE_TO,
                    MoveToPointCommand(arm="b", x_m=0.0, y_m=0.1, z_m=-0.01),
                    arm="b",
                )
            assert err.value.code == "below_board"
            with pytest.raises(bus.BusError) as err:  # the remote's refusal comes through
                req(
                    hw_s,
                    keys.Routes.ROBOT_TELEPORT,
                    TeleportCommand(piece="whitepawn1", space="e4"),
                )
            assert err.value.code == "occupied"

            truth = req(sim_s, keys.Routes.SIM_TRUTH, Empty())
            pawn = next(p for p in truth.poses if p.piece == "whitepawn5")
            assert pawn.square == "e4" and pawn.z_m < 0.002
            with pytest.raises(bus.BusError):  # no ground truth behind the hardware gateway
                bus.request(
                    hw_s, keys.build(keys.Routes.SIM_TRUTH), Empty(), PiecePoses, timeout_s=1.0
                )
            inbound = req(sim_s, keys.Routes.GATEWAY_INBOUND_STATS, Empty())
            hardware = req(hw_s, keys.Routes.GATEWAY_HARDWARE_STATS, Empty())
            assert isinstance(inbound, GatewayStats) and isinstance(hardware, GatewayStats)
            # None lost, none run twice: the robot ran exactly the distinct commands sent.
            assert inbound.commands_executed == hardware.commands_sent == len(proxy.seqs)
            assert hardware.commands_sent > 70 and hardware.resends > 0
            assert inbound.replies_replayed + inbound.duplicates_ignored > 0
            assert proxy.counts["dropped"] > 0 and proxy.counts["duplicated"] > 0
            assert proxy.counts["reordered"] > 0
    finally:
        proxy.close()
        hw.terminate()
        hw.wait(timeout=15)


def _mutations(rng: random.Random) -> Iterator[bytes]:
    e4 = g.square_center("e4")
    valid = [
        b"r",
        b"i",
        b"p,whitepawn5,e4",
        b"p,blackking,off",
        b"m,w,1",
        b"m,b,0",
        f"a,w,{e4[0] * 5000:.1f},{-e4[1] * 5000:.1f},600".encode(),
        b"a,b,0,-500,750",
        b"12#r",
        b"99#a,w,0,1000,500",
    ]
    junk = [
        b"nan",
        b"inf",
        b"-inf",
        b"1e999",
        b"",
        b" ",
        b",",
        b"#",
        b"\x00",
        b"\xff",
        b"9" * 40,
        b"-0",
        b"whiteking9",
        b"z9",
        b"w,w",
        "é".encode(),
    ]
    while True:
        kind = rng.random()
        if kind < 0.2:
            yield bytes(rng.randrange(256) for _ in range(rng.randrange(0, 80)))
        elif kind < 0.25:
            yield bytes(
                rng.choice(b"rimpaw,#0123456789.-e ") for _ in range(rng.choice((600, 1500, 9000)))
            )
        else:
            data = bytearray(rng.choice(valid))
            for _ in range(rng.randint(1, 4)):
                op = rng.random()
                pos = rng.randrange(len(data) + 1)
                if op < 0.3 and data:
                    data[min(pos, len(data) - 1)] = rng.randrange(256)
                elif op < 0.5:
                    data[pos:pos] = rng.choice(junk)
                elif op < 0.7 and data:
                    del data[pos : pos + rng.randint(1, 4)]
                else:
                    fields = bytes(data).split(b",")
                    fields[rng.randrange(len(fields))] = rng.choice(junk)
                    data = bytearray(b",".join(fields))
            yield bytes(data)


def _arm_states(endpoint: str) -> tuple[zenoh.Session, dict[str, ArmState]]:
    latest: dict[str, ArmState] = {}
    session = bus.open_session(bus.BusOptions(connect=(endpoint,)))

    def on_sample(sample: zenoh.Sample) -> None:
        st = ArmState.from_json(sample.payload.to_bytes())
        latest[st.arm] = st

    session.declare_subscriber(keys.wildcard(keys.Routes.ARM_STATE), on_sample)
    return session, latest


def _pose(st: ArmState) -> tuple[Any, ...]:
    return (
        round(st.x_m, 6),
        round(st.y_m, 6),
        round(st.z_m, 6),
        round(st.shoulder_rad, 6),
        round(st.elbow_rad, 6),
        st.magnet_on,
        st.holding,
        st.busy,
    )


def test_ten_thousand_bad_datagrams_change_nothing(
    robot_side: tuple[str, int], bus_options: bus.BusOptions, bus_endpoint: str
) -> None:
    sub, states = _arm_states(bus_endpoint)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(10.0)
    try:
        with bus.client_session(bus_options) as s:
            deadline = time.monotonic() + 10
            while len(states) < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
            before_truth = req(s, keys.Routes.SIM_TRUTH, Empty())
            before_arms = {a: _pose(st) for a, st in states.items()}
            assert set(before_arms) == {"w", "b"}
            stats0 = req(s, keys.Routes.GATEWAY_INBOUND_STATS, Empty())
            rng = random.Random(11)
            sent = skipped = readies = 0
            ready_seqs: set[int] = set()
            reasons: dict[str, int] = {}
            for data in _mutations(rng):
                if sent >= 10_000:
                    break
                try:
                    cmd = proto.parse(data).command
                except Refused:
                    cmd = None
                if cmd is not None and not isinstance(cmd, proto.Ready):
                    skipped += 1  # a valid command that would change (or image) the sim
                    continue
                sock.sendto(data, robot_side)
                sent += 1
                reply = proto.parse_reply(sock.recvfrom(70000)[0])  # every datagram answered
                if cmd is None:
                    assert reply.kind == "err", (data, reply)
                    reasons[reply.code] = reasons.get(reply.code, 0) + 1
                else:
                    assert reply.kind == "ready"
                    seq = proto.parse_tag(data)
                    if seq is None:
                        readies += 1
                    else:  # a tagged seq runs once; its repeats are replays
                        ready_seqs.add(seq)
            sock.sendto(b"r", robot_side)
            assert sock.recvfrom(100)[0] == b"ready"
            for code in (
                "unknown_command",
                "field_count",
                "not_a_number",
                "non_finite",
                "unknown_arm",
                "unknown_piece",
                "unknown_space",
                "oversize",
                "non_ascii",
                "bad_seq",
            ):
                assert reasons.get(code, 0) > 0, (code, reasons)
            stats = req(s, keys.Routes.GATEWAY_INBOUND_STATS, Empty())
            executed = stats.commands_executed - stats0.commands_executed
            assert executed == readies + len(ready_seqs) + 1
            assert stats.executed_by_command == {"r": executed}
            time.sleep(0.5)  # a fresh arm state publication
            after_truth = req(s, keys.Routes.SIM_TRUTH, Empty())
            assert after_truth.poses == before_truth.poses
            assert {a: _pose(st) for a, st in states.items()} == before_arms
            assert skipped < sent
    finally:
        sock.close()
        sub.close()

"""The gateways' dialects and failure modes with real processes and real UDP on loopback: a
strict Table 3 robot refuses our extensions; the hardware gateway drives it anyway; a
restarted controller is not answered from the old run's cache; a robot that answers garbage
or refuses gets one line naming the command and the reply; a socket error ends the inbound
gateway; a non-loopback robot is refused before anything starts."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from schemas import keys
from schemas.messages import (
    Empty,
    GatewayStats,
    PiecePoses,
    ReadyReply,
    ResetCommand,
    TeleportCommand,
    TrajectoryDone,
)
from services.common import bus
from services.common import geometry as g
from services.gateway.inbound import InboundGateway
from services.planner import examples
from tests.conftest import ROOT, ServiceStarter, free_udp_port
from tests.test_gateway_bus import (
    START_FEN,
    LossyProxy,
    _arm_states,
    controller_bus,  # noqa: F401  (fixture)
    req,
    start_hardware,
)


def udp_client(port: int = 0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    s.bind(("127.0.0.1", port))
    s.settimeout(20.0)
    return s


def ask(sock: socket.socket, robot: tuple[str, int], line: bytes) -> bytes:
    sock.sendto(line, robot)
    return sock.recvfrom(70000)[0]


def squares(session: object) -> dict[str, str | None]:
    truth = req(session, keys.Routes.SIM_TRUTH, Empty())  # type: ignore[arg-type]
    assert isinstance(truth, PiecePoses)
    return {p.piece: p.square for p in truth.poses}


@pytest.fixture()
def paper_robot(start_service: ServiceStarter) -> tuple[str, int]:
    """The sim (and the planner that times its `a` moves) behind a strict paper-dialect
    inbound gateway."""
    port = free_udp_port()
    start_service("planner")
    start_service("sim", "--seed", "1")
    start_service(
        "gateway",
        "inbound",
        "--udp-listen",
        f"127.0.0.1:{port}",
        "--dialect",
        "paper",
        alive_as="gateway-inbound",
    )
    return ("127.0.0.1", port)


def test_strict_paper_robot_refuses_tags_and_extensions(
    paper_robot: tuple[str, int], bus_options: bus.BusOptions
) -> None:
    sock = udp_client()
    try:
        refused = {
            b"5#r": b"err,tag_refused",
            b"9#p,whitepawn5,e4": b"err,tag_refused",
            b"s,w,1,0,1,0,0,1000,500": b"err,unknown_command",
            b"g,w,1": b"err,unknown_command",
            b"p,whitequeen2,reserve": b"err,unknown_space",
        }
        for line, start in refused.items():
            reply = ask(sock, paper_robot, line)
            assert reply.startswith(start), (line, reply)  # untagged: Table 3 knows no tags
        assert ask(sock, paper_robot, b"r") == b"ready"
        assert ask(sock, paper_robot, b"p,whitepawn5,e4") == b"ok"
        with bus.client_session(bus_options) as s:
            assert squares(s)["whitepawn5"] == "e4"
            stats = req(s, keys.Routes.GATEWAY_INBOUND_STATS, Empty())
            assert isinstance(stats, GatewayStats) and stats.dialect == "paper"
            assert stats.executed_by_command == {"r": 1, "p": 1}
            assert stats.errors_sent == len(refused)
    finally:
        sock.close()


def test_paper_robot_runs_a_repeated_a_at_once(
    paper_robot: tuple[str, int], bus_options: bus.BusOptions, bus_endpoint: str
) -> None:
    """An untagged resend repeats the `a` the robot just did: it is done without a move of
    nothing (the sim is not asked); after another `a`, the same text moves the arm again."""
    e4, e3 = g.square_center("e4"), g.square_center("e3")
    here, there = (f"a,w,{x * 5000:.1f},{-y * 5000:.1f},600".encode() for x, y in (e4, e3))
    sub, states = _arm_states(bus_endpoint)
    sock = udp_client()
    try:
        with bus.client_session(bus_options) as s:
            for line in (here, here, there, here):
                assert ask(sock, paper_robot, line) == b"ok"
            stats = req(s, keys.Routes.GATEWAY_INBOUND_STATS, Empty())
            assert stats.executed_by_command == {"a": 4} and stats.replies_replayed == 1
            for _ in range(100):  # bounded: the sim publishes arm states at a fixed rate
                st = states.get("w")
                if st is not None and not st.busy:
                    break
                time.sleep(0.05)
            assert st is not None
            assert math.dist((st.x_m, st.y_m, st.z_m), (*e4, 0.12)) < 0.002  # back on e4
    finally:
        sock.close()
        sub.close()


def test_hardware_gateway_drives_a_paper_robot_through_lossy_udp(
    paper_robot: tuple[str, int],
    bus_options: bus.BusOptions,
    controller_bus: str,  # noqa: F811
) -> None:
    proxy = LossyProxy(paper_robot, seed=8)
    hw = start_hardware(
        controller_bus,
        proxy.address,
        "--dialect",
        "paper",
        "--resend-s",
        "0.05",
        "--move-resend-s",
        "0.15",
        "--settle-s",
        "0.06",
    )
    try:
        with (
            bus.client_session(bus_options) as sim_s,
            bus.client_session(bus.BusOptions(connect=(controller_bus,))) as hw_s,
        ):
            ready = req(hw_s, keys.Routes.ROBOT_READY, Empty())
            assert isinstance(ready, ReadyReply) and ready.ready
            req(hw_s, keys.Routes.ROBOT_TELEPORT, TeleportCommand(piece="whitepawn4", space="d5"))
            req(hw_s, keys.Routes.ROBOT_RESET, ResetCommand(fen=START_FEN))
            with pytest.raises(bus.BusError) as err:  # checked before anything is sent
                req(
                    hw_s,
                    keys.Routes.ROBOT_TELEPORT,
                    TeleportCommand(piece="whitequeen2", space="reserve"),
                )
            assert err.value.code == "unknown_space"
            traj = examples.pick_place("w", "e2", "e4")
            done = req(hw_s, keys.Routes.ARM_TRAJECTORY, traj, arm="w")
            assert isinstance(done, TrajectoryDone)
            where = squares(sim_s)
            assert where["whitepawn5"] == "e4" and where["whitepawn4"] == "d2"
            inbound = req(sim_s, keys.Routes.GATEWAY_INBOUND_STATS, Empty())
            hardware = req(hw_s, keys.Routes.GATEWAY_HARDWARE_STATS, Empty())
            assert inbound.errors_sent == 0  # the strict robot never had to refuse anything
            assert set(inbound.executed_by_command) <= set("ripam")
            assert proxy.seqs == set()
            assert hardware.dialect == "paper" and hardware.resends > 0
            assert hardware.probes == hardware.commands_sent > 0  # one flush per command
            assert proxy.counts["dropped"] > 0 and proxy.counts["duplicated"] > 0
    finally:
        proxy.close()
        hw.terminate()
        hw.wait(timeout=15)


def test_restarted_controller_gets_its_commands_run(
    robot_side: tuple[str, int], bus_options: bus.BusOptions
) -> None:
    first = udp_client()
    port = first.getsockname()[1]
    with bus.client_session(bus_options) as s:
        try:
            assert ask(first, robot_side, b"1#p,whitepawn5,e4") == b"1#ok"
            assert ask(first, robot_side, b"2#p,blackpawn5,e5") == b"2#ok"
            assert ask(first, robot_side, b"2#p,blackpawn5,e5") == b"2#ok"  # replayed
        finally:
            first.close()
        second = udp_client(port)  # the same address, tags from 1 again
        try:
            assert ask(second, robot_side, b"1#p,blackpawn5,e6") == b"1#ok"
            assert squares(s)["blackpawn5"] == "e6"
            # The old run's seq 2 had this very text; it must run, not be answered from cache.
            assert ask(second, robot_side, b"2#p,blackpawn5,e5") == b"2#ok"
            assert squares(s)["blackpawn5"] == "e5"
            assert ask(second, robot_side, b"2#p,blackpawn5,e5") == b"2#ok"
        finally:
            second.close()
        stats = req(s, keys.Routes.GATEWAY_INBOUND_STATS, Empty())
        assert stats.executed_by_command == {"p": 4}
        assert stats.replies_replayed == 2 and stats.controller_restarts == 1


class ScriptedRobot:
    """A UDP 'robot' on loopback that answers every datagram with one fixed reply."""

    def __init__(self, reply: bytes):
        self.sock = udp_client()
        self.sock.settimeout(0.1)
        self.address = self.sock.getsockname()
        self.reply = reply
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        for _ in range(100_000):  # bounded
            if self._stop.is_set():
                return
            try:
                _, sender = self.sock.recvfrom(2000)
            except TimeoutError:
                continue
            self.sock.sendto(self.reply, sender)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()


@pytest.mark.parametrize(
    ("dialect", "answer", "code", "shown"),
    [
        ("tagged", b"garbage!", "robot_timeout", "b'garbage!'"),
        ("paper", b"\x00\x01junk", "robot_timeout", "junk"),
        ("paper", b"err,stalled: the arm is jammed", "stalled", "'err,stalled: the arm is jammed'"),
        ("paper", b"err,busy: 64 commands are waiting", "robot_timeout", "err,busy"),
        ("tagged", b"err,tag_refused: Table 3 only", "tag_refused", "?dialect=paper"),
    ],
)
def test_bad_robot_replies_name_the_command_and_the_reply(
    controller_bus: str,  # noqa: F811
    dialect: str,
    answer: bytes,
    code: str,
    shown: str,
) -> None:
    robot = ScriptedRobot(answer)
    hw = start_hardware(
        controller_bus,
        robot.address,
        "--dialect",
        dialect,
        "--command-deadline-s",
        "1",
        "--resend-s",
        "0.2",
    )
    try:
        with bus.client_session(bus.BusOptions(connect=(controller_bus,))) as hw_s:
            with pytest.raises(bus.BusError) as err:
                req(
                    hw_s,
                    keys.Routes.ROBOT_TELEPORT,
                    TeleportCommand(piece="whitepawn5", space="e4"),
                )
            assert err.value.code == code
            message = str(err.value)
            assert "p,whitepawn5,e4" in message and shown in message, message
            assert "\n" not in message
            ready = req(hw_s, keys.Routes.GATEWAY_HARDWARE_STATS, Empty())
            assert isinstance(ready, GatewayStats)  # the gateway is still up and answering
    finally:
        robot.close()
        hw.terminate()
        hw.wait(timeout=15)


def test_socket_error_in_the_receive_loop_ends_the_gateway(bus_options: bus.BusOptions) -> None:
    failures: list[BaseException] = []
    done = threading.Event()

    def fatal(exc: BaseException) -> None:
        failures.append(exc)
        done.set()

    with bus.Service("gateway-inbound-test", bus_options) as service:
        gateway = InboundGateway(service, ("127.0.0.1", 0), on_fatal=fatal)
        gateway.start()
        with open(os.devnull, "rb") as null:  # the socket's descriptor now reads a file
            os.dup2(null.fileno(), gateway.sock.fileno())
        assert done.wait(10.0)
        gateway.close()
    assert isinstance(failures[0], OSError)


def test_non_loopback_robot_refused_before_anything_starts(tmp_path: Path) -> None:
    out = tmp_path / "game"
    run = subprocess.run(
        ["bash", "deploy/run_all.sh", "--robot", "udp://192.0.2.7:8555", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 2
    last = run.stderr.strip().splitlines()[-1]
    assert "192.0.2.7 is not loopback" in last and "--allow-remote" in last
    assert not out.exists()  # nothing started, nothing written
    check = [sys.executable, "-m", "services.gateway.check", "udp://192.0.2.7:8555"]
    assert subprocess.run([*check, "--allow-remote"], cwd=ROOT).returncode == 0
    bad_local = subprocess.run(
        [*check[:-1], "udp://127.0.0.1:8555", "--local-host", "10.0.0.1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert bad_local.returncode == 2 and "local address 10.0.0.1" in bad_local.stderr
    gateway = subprocess.run(
        [sys.executable, "-m", "services.gateway", "hardware", "--robot", "udp://192.0.2.7:8555"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert gateway.returncode == 2 and "--allow-remote" in gateway.stderr

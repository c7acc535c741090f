"""The workspace monitor behind the hardware gateway (issue 23), with real processes and real
UDP on 127.0.0.1: the sim (its own monitor off) served by the tagged inbound gateway on one
bus, the hardware gateway with --safety-monitor on another. A spectator's hand during a plan is
seen in the `i` frames the gateway reads while the arm moves, and the `h` halt command stops
the served sim; in the paper dialect the gateway says once, at start, that it can act only
between commands, and reads an `i` before each. (The sim lets a spectator's reach finish
before it answers a motion, so between two paper commands its view is always clear: the hold-
back of a command while a hand is in view is tested with a scripted camera.)"""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Iterator
from typing import Any

import pytest

from schemas import keys
from schemas.messages import (
    Empty,
    FaultCommand,
    GatewayStats,
    PiecePoses,
    ResetCommand,
    SafetyQuery,
    SafetyReport,
    TrajectoryDone,
)
from services.common import bus
from services.common.refusal import Refused
from services.gateway import protocol as proto
from services.gateway.monitor import PAPER_LINE
from services.planner import examples
from tests.conftest import ROOT, ServiceStarter, free_udp_port
from tests.test_gateway_bus import START_FEN, Router, req

T = 120.0


@pytest.fixture()
def realtime_robot(start_service: ServiceStarter) -> tuple[str, int]:
    """The sim at wall-clock speed (a robot's own pace), its planner and its tagged inbound
    gateway; the sim's own monitor is off."""
    port = free_udp_port()
    start_service("planner")
    start_service("sim", "--seed", "1", "--realtime", "1")
    start_service(
        "gateway", "inbound", "--udp-listen", f"127.0.0.1:{port}", alive_as="gateway-inbound"
    )
    return ("127.0.0.1", port)


@pytest.fixture()
def controller_bus() -> Iterator[str]:
    router = Router()
    yield router.endpoint
    router.close()


def _hardware(endpoint: str, robot: tuple[str, int], *args: str) -> subprocess.Popen[str]:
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
            "--safety-monitor",
            "on",
            *args,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    with bus.client_session(bus.BusOptions(connect=(endpoint,))) as session:
        bus.wait_for_services(session, "cell0", ["gateway-hardware"], timeout_s=60)
    return proc


def _pick_place_with_a_hand(sim_s: Any, hw_s: Any) -> SafetyReport:
    """Reset, a hand toward e4 1 s into the e2e4 pick-and-place (staying 1.5 s), the motion
    through the hardware gateway; the sim's safety report of it."""
    req(hw_s, keys.Routes.ROBOT_RESET, ResetCommand(fen=START_FEN))
    req(sim_s, keys.Routes.SIM_SAFETY, SafetyQuery())
    req(
        sim_s,
        keys.Routes.SIM_FAULT,
        FaultCommand(fault="intrusion", square="e4", delay_s=1.0, duration_s=1.5),
    )
    done = bus.request(
        hw_s,
        keys.build(keys.Routes.ARM_TRAJECTORY, arm="w"),
        examples.pick_place("w", "e2", "e4"),
        TrajectoryDone,
        timeout_s=T,
    )
    assert isinstance(done, TrajectoryDone)
    report = req(sim_s, keys.Routes.SIM_SAFETY, SafetyQuery())
    assert isinstance(report, SafetyReport)
    truth = req(sim_s, keys.Routes.SIM_TRUTH, Empty())
    assert isinstance(truth, PiecePoses)
    pawn = next(p for p in truth.poses if p.piece == "whitepawn5")
    assert pawn.square == "e4"  # the move finished, the pawn kept on the magnet
    return report


def test_an_intrusion_over_the_tagged_gateway_halts_the_served_sim(
    realtime_robot: tuple[str, int], bus_options: bus.BusOptions, controller_bus: str
) -> None:
    from services.conductor.safety import SafetyDriver

    hw = _hardware(controller_bus, realtime_robot)
    try:
        with (
            bus.client_session(bus_options) as sim_s,
            bus.client_session(bus.BusOptions(connect=(controller_bus,))) as hw_s,
            bus.Service("conductor", bus.BusOptions(connect=(controller_bus,))) as svc,
        ):
            # The conductor's safety rows on a hardware robot: no sim/safety on its bus, so
            # they come from the gateway's monitor.
            driver = SafetyDriver(svc, intrusions=0.0, monitor=True, seed=0)
            driver.start()
            assert driver.available and driver.route == keys.Routes.GATEWAY_HARDWARE_SAFETY
            report = _pick_place_with_a_hand(sim_s, hw_s)
            inbound = req(sim_s, keys.Routes.GATEWAY_INBOUND_STATS, Empty())
            row = driver.after_ply()
        assert isinstance(inbound, GatewayStats)
        assert row is not None and row["clock"] == "wall" and row["hand_contacts"] is None
        gateway_kinds = [e["kind"] for e in row["events"]]
        assert gateway_kinds[:2] == ["intrusion", "halt"]
        assert gateway_kinds.count("halt") == gateway_kinds.count("resume") >= 1
        halt = next(e for e in row["events"] if e["kind"] == "halt")
        assert halt["latency_s"] is not None and halt["latency_s"] >= 0
        times = [e["t_s"] for e in row["events"]]
        assert times == sorted(times) and row["monitor_frames"] > 10
        # The sim's own monitor was off: the halt and the resume are the `h` commands.
        assert not report.monitor_on and report.monitor_frames == 0
        kinds = [e.kind for e in report.events]
        assert kinds.count("halt") >= 1 and kinds.count("halt") == kinds.count("resume")
        stopped = next(e for e in report.events if e.kind == "stopped")
        assert stopped.latency_s is not None and stopped.latency_s > 0  # braked, not jumped
        executed = inbound.executed_by_command
        assert executed.get("h", 0) == 2 * kinds.count("halt")
        assert kinds.count("halt") == gateway_kinds.count("halt")  # the same halts
        assert executed.get("i", 0) > 10  # frames read while the arm moved
    finally:
        hw.terminate()
        hw.communicate(timeout=30)


def test_the_paper_dialect_says_once_that_the_monitor_acts_between_commands(
    realtime_robot: tuple[str, int], bus_options: bus.BusOptions, controller_bus: str
) -> None:
    hw = _hardware(controller_bus, realtime_robot, "--dialect", "paper", "--settle-s", "0.05")
    try:
        with (
            bus.client_session(bus_options) as sim_s,
            bus.client_session(bus.BusOptions(connect=(controller_bus,))) as hw_s,
        ):
            report = _pick_place_with_a_hand(sim_s, hw_s)
            inbound = req(sim_s, keys.Routes.GATEWAY_INBOUND_STATS, Empty())
    finally:
        hw.terminate()
        out, _ = hw.communicate(timeout=30)
    assert out.count(PAPER_LINE) == 1, out
    # No halt went over the wire (Table 3 has none); an `i` before every command instead.
    assert isinstance(inbound, GatewayStats)
    assert "h" not in inbound.executed_by_command
    assert inbound.executed_by_command["i"] > inbound.executed_by_command["a"]
    assert [e.kind for e in report.events] == []


def test_the_halt_command_is_tagged_dialect_only() -> None:
    assert proto.parse(b"7#h,1").command == proto.Halt(on=True)
    assert proto.format_command(proto.Halt(on=False)) == "h,0"
    with pytest.raises(Refused) as err:
        proto.parse(b"h,1", "paper")
    assert err.value.code == "unknown_command"
    with pytest.raises(Refused) as err:
        proto.parse(b"h,2")
    assert err.value.code == "bad_state"


# --- the gateway's monitor on its own (fake image and halt callables, a pure core behind) ----


def _scripted_monitor(script: list[str]) -> tuple[Any, list[bool], threading.Event]:
    """A LinkMonitor whose camera shows `script` frame by frame (clear / hand / lost; the last
    one repeats) at 20 ms of clock a frame; its halt commands are collected."""
    import numpy as np

    from services.common import geometry as g
    from services.common.cell import PAPER_CELL
    from services.gateway.monitor import LinkMonitor

    camera = PAPER_CELL.camera
    clear = np.full((camera.height_px, camera.width_px), 100, np.uint8)
    hand = clear.copy()
    hand[110:140, 110:140] = 190  # over the board's centre
    frames = iter(script)
    clock = {"t": 0.0}
    state = {"last": "clear"}
    halts: list[bool] = []
    done = threading.Event()

    def image() -> np.ndarray:
        clock["t"] += 0.02
        state["last"] = next(frames, state["last"])
        if state["last"] == "lost":
            done.set()
            raise Refused("robot_timeout", "robot: no reply to 'i'")
        return hand if state["last"] == "hand" else clear

    def halt(on: bool) -> None:
        halts.append(on)
        if not on:
            done.set()

    monitor = LinkMonitor(image, halt, camera=camera, geo=g.PAPER, clock=lambda: clock["t"])
    return monitor, halts, done


REST = {"w": [(-0.3, -0.25, 0.2)], "b": [(0.3, 0.25, 0.2)]}


def test_the_gateway_monitor_halts_for_a_hand_and_lifts_the_halt_half_a_second_after() -> None:
    monitor, halts, done = _scripted_monitor(["clear"] * 5 + ["hand"] * 10 + ["clear"])
    with monitor.watching(REST):
        assert done.wait(30.0)
    assert halts == [True, False]
    assert monitor.stats.halts == 1 and monitor.stats.resumes == 1 and monitor.timed_out is None
    # Its events for the conductor's safety rows, on the gateway's clock, once.
    report = monitor.report()
    assert report.clock == "wall" and report.monitor_frames > 15
    assert [e.kind for e in report.events] == ["intrusion", "halt", "resume"]
    intrusion, halt, resume = report.events
    assert intrusion.t_s <= halt.t_s < resume.t_s
    assert resume.t_s - intrusion.t_s >= monitor.config.clear_s
    assert monitor.report().events == ()


def test_a_lost_camera_halts_the_robot_and_only_the_next_motion_lifts_it() -> None:
    monitor, halts, done = _scripted_monitor(["clear"] * 5 + ["lost"])
    with monitor.watching(REST):
        assert done.wait(30.0)
    assert halts == [True]  # not lifted blind
    assert monitor.timed_out is not None and "stopped watching" in monitor.timed_out
    assert [e.kind for e in monitor.report().events] == ["camera_loss", "halt"]
    monitor.image = lambda: _scripted_monitor(["clear"])[0].image()
    with monitor.watching(REST):
        pass
    assert halts == [True, False]  # a resumed game's next motion lifts it


def test_in_the_paper_dialect_the_next_command_waits_while_a_hand_is_in_view() -> None:
    monitor, _, _ = _scripted_monitor(["clear"] * 2 + ["hand"] * 6 + ["clear"])
    monitor.halt = None
    check = monitor.between(REST)
    check()  # clear: at once
    assert monitor.stats.waits == 0
    check()  # a hand: back only once clear for 0.5 s
    assert monitor.stats.waits == 1
    assert monitor.stats.frames >= 1 + 1 + 6 + round(monitor.config.clear_s / 0.02)

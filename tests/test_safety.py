"""Workspace safety: the sim's watchdog stops a stalled arm, and commands
outside the workspace, below the board or past joint/velocity limits are refused everywhere with
the reason.

Refusals already covered elsewhere (not repeated here):
- sim over the bus: `tests/test_sim_bus.py::test_error_replies_name_the_fault_and_change_nothing`
  (move_to below_board, outside the reach, trajectory joint_limit, joint speed, bad_start);
- UDP protocol: `tests/test_gateway_protocol.py::test_transcript_errors` (`err,below_board`,
  `err,outside_workspace` for x, z and y too far), `test_tagged_errors_keep_their_tag`;
- hardware gateway: `tests/test_gateway_bus.py::
  test_scripted_pick_place_through_lossy_udp_runs_each_command_once` (below_board refused
  before anything is sent);
- planner: `tests/test_planner_service.py::test_unreachable_plan_is_refused` (carry height
  above the quill's reach, over the bus), `tests/test_planner_trajectory.py::
  test_unreachable_point_is_refused` and `test_clearance_refuses_a_too_low_carry_height`.
Here: the planner's below-board and joint-velocity refusals, its repositions outside the
workspace (core and bus), the same refusals as real UDP datagrams to the sim's inbound gateway,
and the watchdog in the sim, over the bus, over UDP and behind the hardware gateway.
"""

from __future__ import annotations

import dataclasses
import socket
import time

import chess
import pytest

from schemas import keys
from schemas.messages import (
    FaultCommand,
    MoveToPointCommand,
    OkReply,
    PlanRequest,
    Reposition,
    TrajectoryDone,
)
from services.common import bus
from services.common import geometry as g
from services.common.refusal import Refused
from services.gateway import protocol as proto
from services.gateway.hardware import UdpChannel, UdpRobot
from services.gateway.reliability import Link
from services.planner import examples
from services.planner.actions import parse_position, plan_actions, standing_pieces
from services.planner.config import MotionLimits, PlannerConfig
from services.planner.core import build_plan, plan_move
from services.sim.world import World
from tests.conftest import ServiceStarter, free_udp_port

CONFIG = PlannerConfig()


def _e2e4_actions() -> tuple[list, list]:  # type: ignore[type-arg]
    board, _, facts = parse_position(chess.STARTING_FEN, "e2e4")
    acts = plan_actions(board, facts, discard_slot=0, reserve_piece=None, config=CONFIG)
    return acts, standing_pieces(board, "w", 0)


def test_planner_refuses_below_board_and_too_fast_plans() -> None:
    acts, standing = _e2e4_actions()
    low = [dataclasses.replace(a, grip_height_m=-0.01) for a in acts]
    with pytest.raises(Refused) as info:
        build_plan(low, "w", standing, CONFIG)
    assert info.value.code == "unreachable" and "below the board" in info.value.message
    fast = dataclasses.replace(
        CONFIG,
        velocity_retries=0,
        free=MotionLimits(max_velocity_m_s=5.0, max_acceleration_m_s2=100.0, max_jerk_m_s3=5000.0),
    )
    with pytest.raises(Refused) as info:
        build_plan(acts, "w", standing, fast)
    assert info.value.code == "joint_velocity" and "joint speed limit" in info.value.message


def test_planner_repositions_pick_where_measured_and_refuse_off_the_board() -> None:
    x, y = g.square_center("g1")
    plan, _ = plan_move(
        PlanRequest(
            fen=chess.STARTING_FEN,
            move_uci="",
            discard_slot=0,
            repositions=(Reposition(square="g1", x_m=x + 0.006, y_m=y),),
        ),
        CONFIG,
    )
    (act,) = plan.actions
    assert (act.pick_space, act.place_space, act.pick_xy_m) == ("g1", "g1", (x + 0.006, y))
    grips = [w.xyz_m for w in plan.path.waypoints if w.kind == "grip"]
    assert grips[0][:2] == (x + 0.006, y) and grips[1][:2] == (x, y)
    world = World()
    world.reset(chess.STARTING_FEN)
    world.nudge("whiteknight2", 0.006, 0.0)
    world.run_trajectory(plan.trajectory)
    pose = world.piece_pose("whiteknight2")
    assert pose.square == "g1" and abs(pose.x_m - x) < 0.002 and abs(pose.y_m - y) < 0.002
    bad = [
        (Reposition(square="e1", x_m=0.6, y_m=0.0), "outside_workspace"),
        (Reposition(square="e4", x_m=0.0, y_m=0.0), "bad_reposition"),
    ]
    for fix, code in bad:
        with pytest.raises(Refused) as info:
            plan_move(
                PlanRequest(
                    fen=chess.STARTING_FEN, move_uci="", discard_slot=0, repositions=(fix,)
                ),
                CONFIG,
            )
        assert info.value.code == code


def test_watchdog_stops_a_jammed_arm_where_it_is() -> None:
    world = World()
    world.reset(chess.STARTING_FEN)
    spec = g.ARMS["w"]
    traj = examples.pick_place("w", "e2", "e4")
    world.jam("w")
    with pytest.raises(Refused) as info:
        world.run_trajectory(traj)
    assert info.value.code == "stalled" and "shoulder" in info.value.message
    assert not world.busy("w") and world.magnet_on("w") is False
    held = world.joints("w")
    world.step(250)  # half a second: the arm holds where it stopped
    now = world.joints("w")
    assert abs(now.elbow_rad - held.elbow_rad) < 1e-3 and abs(now.quill_m - held.quill_m) < 1e-3
    world.clear_faults()
    back = examples.straight("w", world.tip_xyz("w"), spec.rest_xyz_m)
    done = world.run_trajectory(back)
    assert abs(done.final_z_m - spec.rest_xyz_m[2]) < 0.005
    world.reset(chess.STARTING_FEN)  # an unjammed arm tracks its trajectory: no stall
    world.run_trajectory(traj)
    assert world.piece_on("e4") == "whitepawn5"


def _udp(sock: socket.socket, address: tuple[str, int], line: bytes) -> bytes:
    sock.sendto(line, address)
    return bytes(sock.recvfrom(70000)[0])


def test_refusals_and_watchdog_on_the_bus_over_udp_and_behind_the_hardware_gateway(
    start_service: ServiceStarter, bus_options: bus.BusOptions
) -> None:
    port = free_udp_port()
    start_service("sim")
    start_service("planner")
    start_service(
        "gateway", "inbound", "--udp-listen", f"127.0.0.1:{port}", alive_as="gateway-inbound"
    )
    address = ("127.0.0.1", port)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(60.0)
    try:
        with bus.client_session(bus_options) as s:

            def ask(route: keys.Routes, msg: object, **kw: str) -> object:
                return bus.request(
                    s,
                    keys.build(route, **kw),
                    msg,  # type: ignore[arg-type]
                    route.value.reply,
                    timeout_s=60.0,
                )

            # Planner: a reposition off the board, over the bus.
            with pytest.raises(bus.BusError) as err:
                ask(
                    keys.Routes.PLANNER_PLAN,
                    PlanRequest(
                        fen=chess.STARTING_FEN,
                        move_uci="",
                        discard_slot=0,
                        repositions=(Reposition(square="e1", x_m=0.0, y_m=-0.5),),
                    ),
                )
            assert err.value.code == "outside_workspace" and "off the board" in str(err.value)
            # UDP datagrams: below the board, outside the workspace (sim frame: uu).
            assert _udp(sock, address, b"1#a,w,0,0,-10").startswith(b"1#err,below_board")
            assert _udp(sock, address, b"2#a,w,0,-99999,500").startswith(b"2#err,outside_workspace")
            # Watchdog: a jammed shoulder stalls the next motion, on the bus and over UDP.
            ok = ask(keys.Routes.SIM_FAULT, FaultCommand(fault="jam", arm="w"))
            assert isinstance(ok, OkReply) and "jammed" in ok.detail
            with pytest.raises(bus.BusError) as err:
                ask(
                    keys.Routes.ARM_MOVE_TO,
                    MoveToPointCommand(arm="w", x_m=0.0, y_m=0.0, z_m=0.15),
                    arm="w",
                )
            assert err.value.code == "stalled" and "stopped where it is" in str(err.value)
            x_uu, y_uu = round(5000 * 0.1), round(-5000 * -0.1)
            assert _udp(sock, address, f"3#a,w,{x_uu},{y_uu},750".encode()).startswith(
                b"3#err,stalled"
            )
            # Behind the hardware gateway the robot's refusal comes through with its code.
            channel = UdpChannel(address, ("127.0.0.1", 0))
            robot = UdpRobot(
                Link(channel.send, channel.receive, time.monotonic, first_seq=100),
                move_deadline_s=60.0,
            )
            with pytest.raises(Refused) as refused:
                robot.move("w", (0.05, -0.05, 0.15))
            assert refused.value.code == "stalled"
            channel.close()
            ask(keys.Routes.SIM_FAULT, FaultCommand(fault="clear"))
            done = ask(
                keys.Routes.ARM_MOVE_TO,
                MoveToPointCommand(arm="w", x_m=0.0, y_m=-0.1, z_m=0.15),
                arm="w",
            )
            assert isinstance(done, TrajectoryDone)
            assert proto.parse_reply(_udp(sock, address, b"4#r")).kind == "ready"
    finally:
        sock.close()


def test_hardware_gateway_reports_a_silent_robot_as_robot_timeout() -> None:
    """A real robot that stalls never answers its `a`: the hardware gateway gives up after
    its move deadline with `robot_timeout` (MOVE_DEADLINE_S, 120 s by default)."""
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))  # receives, never answers
    channel = UdpChannel(silent.getsockname(), ("127.0.0.1", 0))
    try:
        robot = UdpRobot(
            Link(channel.send, channel.receive, time.monotonic, first_seq=1, resend_s=0.1),
            move_deadline_s=0.5,
        )
        with pytest.raises(Refused) as refused:
            robot.move("w", (0.0, -0.1, 0.15))
        assert refused.value.code == "robot_timeout"
    finally:
        channel.close()
        silent.close()

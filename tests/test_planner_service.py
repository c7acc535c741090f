"""The planner service over the real bus, in its own process."""

from __future__ import annotations

import pytest

from schemas.keys import Routes, build
from schemas.messages import ArmTrajectory, PlanReply, PlanRequest, StraightMoveRequest
from services.common.bus import BusError, BusOptions, client_session, request
from services.planner.examples import CASES
from tests.conftest import ServiceStarter


def test_plan_over_the_bus(start_service: ServiceStarter, bus_options: BusOptions) -> None:
    start_service("planner")
    key = build(Routes.PLANNER_PLAN)
    with client_session(bus_options) as session:
        reply = request(session, key, CASES["capture"], PlanReply, timeout_s=30.0)
        assert [(a.pick_space, a.place_space) for a in reply.actions] == [
            ("d5", "tray:w:2"),
            ("e4", "d5"),
        ]
        assert reply.trajectory.arm == "w"
        assert len(reply.trajectory.magnet_events) == 4
        assert reply.plan_ms > 0
        bad = [
            (PlanRequest(fen=CASES["quiet"].fen, move_uci="e2e5", discard_slot=0), "illegal_move"),
            (
                PlanRequest(fen="rnbqkbnr/pppppppp/8/8 w", move_uci="e2e4", discard_slot=0),
                "invalid_fen",
            ),
            (PlanRequest(fen=CASES["capture"].fen, move_uci="e4d5", discard_slot=99), "tray_full"),
        ]
        for req, code in bad:
            with pytest.raises(BusError) as info:
                request(session, key, req, PlanReply, timeout_s=30.0)
            assert info.value.code == code, info.value


def _straight(x0: float, x1: float, y: float) -> StraightMoveRequest:
    return StraightMoveRequest(
        arm="w", start_x_m=x0, start_y_m=y, start_z_m=0.1, end_x_m=x1, end_y_m=y, end_z_m=0.1
    )


def test_straight_move_over_the_bus(start_service: ServiceStarter, bus_options: BusOptions) -> None:
    """A robot's point move: the planner's point-move timing (2 ms samples, 0.4 m/s), or its
    refusal for a line that passes the shoulder."""
    start_service("planner")
    key = build(Routes.PLANNER_STRAIGHT_MOVE)
    with client_session(bus_options) as session:
        traj = request(session, key, _straight(-0.15, 0.15, -0.15), ArmTrajectory, timeout_s=30.0)
        first, last = traj.points[0], traj.points[-1]
        assert traj.arm == "w" and traj.sample_period_s == 0.002 and not traj.magnet_events
        assert (first.x_m, first.y_m, first.z_m) == pytest.approx((-0.15, -0.15, 0.1), abs=1e-9)
        assert (last.x_m, last.y_m, last.z_m) == pytest.approx((0.15, -0.15, 0.1), abs=1e-9)
        speeds = [
            abs(b.x_m - a.x_m) / (b.t_s - a.t_s)
            for a, b in zip(traj.points, traj.points[1:], strict=False)
        ]
        assert 0.3 < max(speeds) <= 0.4 + 1e-6
        with pytest.raises(BusError) as info:
            request(session, key, _straight(-0.15, 0.15, -0.25), ArmTrajectory, timeout_s=30.0)
        assert info.value.code == "unreachable" and "elbow" in str(info.value), info.value


def test_unreachable_plan_is_refused(
    start_service: ServiceStarter, bus_options: BusOptions
) -> None:
    # A clearance this large puts the carry height above the quill's 0.26 m reach.
    start_service("planner", "--clearance", "0.2")
    with client_session(bus_options) as session, pytest.raises(BusError) as info:
        request(session, build(Routes.PLANNER_PLAN), CASES["quiet"], PlanReply, timeout_s=30.0)
    assert info.value.code == "unreachable"

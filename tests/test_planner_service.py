"""The planner service over the real bus, in its own process."""

from __future__ import annotations

import pytest

from schemas.keys import Routes, build
from schemas.messages import PlanReply, PlanRequest
from services.common.bus import BusError, BusOptions, client_session, request
from services.planner.examples import CASES
from tests.conftest import ServiceStarter


def test_plan_over_the_bus(start_service: ServiceStarter, bus_options: BusOptions) -> None:
    start_service("planner")
    key = build(Routes.PLANNER_PLAN)
    with client_session(bus_options) as session:
        reply = request(session, key, CASES["capture"], PlanReply, timeout_s=30.0)
        assert [(a.pick_space, a.place_space) for a in reply.actions] == [
            ("d5", "tray:w:2"), ("e4", "d5")]
        assert reply.trajectory.arm == "w"
        assert len(reply.trajectory.magnet_events) == 4
        assert reply.plan_ms > 0
        bad = [
            (PlanRequest(fen=CASES["quiet"].fen, move_uci="e2e5", discard_slot=0),
             "illegal_move"),
            (PlanRequest(fen="rnbqkbnr/pppppppp/8/8 w", move_uci="e2e4", discard_slot=0),
             "invalid_fen"),
            (PlanRequest(fen=CASES["capture"].fen, move_uci="e4d5", discard_slot=99),
             "tray_full"),
        ]
        for req, code in bad:
            with pytest.raises(BusError) as info:
                request(session, key, req, PlanReply, timeout_s=30.0)
            assert info.value.code == code, info.value


def test_unreachable_plan_is_refused(start_service: ServiceStarter,
                                     bus_options: BusOptions) -> None:
    # A clearance this large puts the carry height above the quill's 0.26 m reach.
    start_service("planner", "--clearance", "0.2")
    with client_session(bus_options) as session, pytest.raises(BusError) as info:
        request(session, build(Routes.PLANNER_PLAN), CASES["quiet"], PlanReply, timeout_s=30.0)
    assert info.value.code == "unreachable"

"""The conductor's bus ports: a request made off the game's thread (work prepared ahead) fails
at once instead of retrying, and leaves no retry note for the ply's faults; a motion's reply
says which robot moved."""

from __future__ import annotations

import threading

import chess
import pytest

from schemas.keys import Routes
from schemas.messages import (
    ArmTrajectory,
    Empty,
    PlanRequest,
    ReadyReply,
    TrajectoryDone,
    TrajectoryPoint,
)
from services.common.bus import BusOptions, Service
from services.conductor.adapter import BusPorts, EngineSettings
from services.conductor.ports import GameFault, ServiceLost


def test_a_request_off_the_game_thread_is_not_retried(bus_endpoint: str) -> None:
    with Service("conductor", BusOptions(connect=(bus_endpoint,))) as service:
        slept: list[float] = []
        ports = BusPorts(service, EngineSettings(), retry_window_s=60.0, sleep=slept.append)
        request = PlanRequest(fen=chess.STARTING_FEN, move_uci="e2e4", discard_slot=0)
        errors: list[str] = []

        def ahead() -> None:
            try:
                ports.plan(request)
            except GameFault as exc:
                errors.append(str(exc))

        helper = threading.Thread(target=ahead)
        helper.start()
        helper.join(timeout=30.0)
        assert not helper.is_alive()
        # No planner on this bus: one try, no backoff, nothing noted.
        assert len(errors) == 1 and "no service answers" in errors[0], errors
        assert slept == [] and ports.notes() == []


def test_a_motion_reply_names_the_robot_that_moved(bus_endpoint: str) -> None:
    """A trajectory's reply carries the robot's boot id: the same robot needs no ready round
    trip after it; another boot id is a restart (ServiceLost); a reply that does not say
    (a robot of its own making) is checked by asking ready."""
    options = BusOptions(connect=(bus_endpoint,))
    boots = iter(["boot-1", "boot-2", ""])
    asked: list[str] = []

    def ready(_req: Empty) -> ReadyReply:
        asked.append("ready")
        return ReadyReply(ready=True, backend="sim", stamp_s=0.0, boot_id="boot-1")

    def trajectory(msg: ArmTrajectory) -> TrajectoryDone:
        return TrajectoryDone(
            arm=msg.arm,
            duration_s=0.1,
            stamp_s=0.1,
            final_x_m=0.0,
            final_y_m=0.0,
            final_z_m=0.1,
            boot_id=next(boots),
        )

    with Service("robot", options) as robot, Service("conductor", options) as service:
        robot.serve_route(Routes.ROBOT_READY, ready)
        robot.serve_route(Routes.ARM_TRAJECTORY, trajectory, arm="w")
        worker = threading.Thread(target=robot.serve, daemon=True)
        worker.start()
        ports = BusPorts(service, EngineSettings(), retry_window_s=5.0)
        ports.wait_ready(10.0)
        traj = ArmTrajectory(
            arm="w",
            sample_period_s=0.1,
            points=(
                TrajectoryPoint(
                    t_s=0.0, x_m=0.2, y_m=0.0, z_m=0.1, shoulder_rad=0.0, elbow_rad=0.0, quill_m=0.1
                ),
            ),
        )
        asked.clear()
        assert ports.execute(traj) == 0.1 and asked == []
        with pytest.raises(ServiceLost, match="boot-1 -> boot-2"):
            ports.execute(traj)
        assert ports.execute(traj) == 0.1 and asked == ["ready"]
        robot.stop()
        worker.join(timeout=10)

"""The planner on the bus: PLANNER_PLAN -> PlanReply, PLANNER_STRAIGHT_MOVE (a robot's own
point move) -> ArmTrajectory, refusals as ErrorReply; Rerun logs.

Rerun: each plan's path goes into the 3D scene (`scene/plan/<arm>`, carrying legs orange, free
legs blue) and each plan or refusal into the text log, at the request's sim time (`stamp_s`).
The planned tip speed and joint curves are logged by the robot at the sim times the trajectory
runs (`motion/<arm>/...`), beside the executed ones.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import rerun as rr

from schemas.keys import Routes
from schemas.messages import ArmTrajectory, PlanReply, PlanRequest, StraightMoveRequest
from services.common import recording
from services.common.bus import BusOptions, Service
from services.common.refusal import Refused
from services.planner.config import PlannerConfig
from services.planner.core import Plan, plan_move, straight_move

SERVICE_NAME = "planner"
PATH_STEP = 10
"""Every 10th trajectory sample draws the path (20 ms at the planner's 2 ms period)."""
log = logging.getLogger("chessbot.planner")


def plan_reply(request: PlanRequest, config: PlannerConfig) -> tuple[PlanReply, Plan]:
    """The core's answer as a message (the core's Refused reaches the bus as it is)."""
    plan, ms = plan_move(request, config)
    return PlanReply(actions=plan.actions, trajectory=plan.trajectory, plan_ms=ms), plan


def straight_move_reply(request: StraightMoveRequest, config: PlannerConfig) -> ArmTrajectory:
    """The point move's trajectory with config.point_move's limits, sampling and slow-downs."""
    pm = config.point_move
    timing = replace(
        config,
        sample_period_s=pm.sample_period_s,
        velocity_retry_factor=pm.velocity_retry_factor,
        velocity_retries=pm.velocity_retries,
    )
    start = (request.start_x_m, request.start_y_m, request.start_z_m)
    end = (request.end_x_m, request.end_y_m, request.end_z_m)
    return straight_move(request.arm, start, end, pm.limits, timing)


def log_plan(plan: Plan, request: PlanRequest) -> None:
    """The path as line strips in the scene, at the request's sim time."""
    if not recording.enabled():
        return
    recording.set_sim_time(request.stamp_s)
    samples = plan.samples
    carrying = np.array([plan.segments[int(s)].leg.carrying is not None for s in samples.segment])
    strips, colors = [], []
    start = 0
    for i in range(1, len(carrying) + 1):
        if i == len(carrying) or carrying[i] != carrying[start]:
            strips.append(samples.xyz_m[start : i + 1 : PATH_STEP])
            colors.append((230, 120, 30) if carrying[start] else (60, 140, 230))
            start = i
    rr.log(f"scene/plan/{plan.trajectory.arm}", rr.LineStrips3D(strips, colors=colors, radii=0.002))
    recording.note(
        SERVICE_NAME,
        f"{request.move_uci or 'repair'}{_part_said(request)}: {len(plan.actions)} actions, "
        f"{plan.motion_s:.2f} s motion",
    )


def _part_said(request: PlanRequest) -> str:
    """A capture's part in the log line (nothing for a whole move)."""
    return "" if request.part == "whole" else f" ({request.part})"


class PlannerService:
    """Binds the planner core to the bus."""

    def __init__(
        self,
        config: PlannerConfig,
        options: BusOptions,
        on_plan: Callable[[Plan, PlanRequest], None] = log_plan,
    ):
        self.config = config
        self._on_plan = on_plan
        self.service = Service(SERVICE_NAME, options)
        self.service.serve_route_per_cell(Routes.PLANNER_PLAN, self.handle_plan)
        self.service.serve_route_per_cell(
            Routes.PLANNER_STRAIGHT_MOVE, recording.per_cell(self.handle_straight_move)
        )

    def handle_plan(self, request: PlanRequest, cell: str) -> PlanReply:
        """One plan request from a cell; the path is drawn into that cell's recording after
        the reply has gone, so that drawing it is no part of the round trip."""
        try:
            reply, plan = plan_reply(request, self.config)
        except Refused as exc:
            log.info(
                "refused %s in %s: %s (%s)", request.move_uci, request.fen, exc.message, exc.code
            )
            with recording.for_cell(cell):
                recording.set_sim_time(request.stamp_s)
                recording.note(
                    SERVICE_NAME,
                    f"refused {request.move_uci or 'repair'}: {exc.message} ({exc.code})",
                    level="WARN",
                )
            raise
        self.service.after_reply(lambda: self._record(cell, plan, request))
        log.info(
            "%s: %d actions, %.2f s motion, %d samples, planned in %.0f ms",
            request.move_uci,
            len(reply.actions),
            plan.motion_s,
            len(reply.trajectory.points),
            reply.plan_ms,
        )
        return reply

    def _record(self, cell: str, plan: Plan, request: PlanRequest) -> None:
        with recording.for_cell(cell):
            self._on_plan(plan, request)

    def handle_straight_move(self, request: StraightMoveRequest) -> ArmTrajectory:
        """One point move; a refusal goes back to the robot, which reports it."""
        try:
            traj = straight_move_reply(request, self.config)
        except Refused as exc:
            log.info("refused point move of arm %s: %s (%s)", request.arm, exc.message, exc.code)
            raise
        log.debug("point move of arm %s: %d samples", request.arm, len(traj.points))
        return traj

    def run(self) -> None:
        """Serve until SIGINT/SIGTERM, then leave the bus."""
        try:
            self.service.run()
        finally:
            self.service.close()

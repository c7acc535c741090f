"""The planner on the bus: PLANNER_PLAN -> PlanReply, refusals as ErrorReply; Rerun logs.

Rerun: each plan's path goes into the 3D scene (`scene/plan/<arm>`, carrying legs orange, free
legs blue) and each plan or refusal into the text log, at the request's sim time (`stamp_s`).
The planned tip speed and joint curves are logged by the robot at the sim times the trajectory
runs (`motion/<arm>/...`), beside the executed ones.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
import rerun as rr

from schemas.keys import Routes
from schemas.messages import PlanReply, PlanRequest
from services.common import recording
from services.common.bus import BusOptions, RequestRefused, Service
from services.planner.config import PlannerConfig
from services.planner.core import Plan, plan_move
from services.planner.errors import PlanError

SERVICE_NAME = "planner"
PATH_STEP = 10
"""Every 10th trajectory sample draws the path (20 ms at the planner's 2 ms period)."""
log = logging.getLogger("chessbot.planner")


def plan_reply(request: PlanRequest, config: PlannerConfig) -> tuple[PlanReply, Plan]:
    """The core's answer as a message; PlanError becomes RequestRefused with its code."""
    try:
        plan, ms = plan_move(request, config)
    except PlanError as exc:
        raise RequestRefused(exc.code, exc.message) from None
    return PlanReply(actions=plan.actions, trajectory=plan.trajectory, plan_ms=ms), plan


def log_plan(plan: Plan, request: PlanRequest) -> None:
    """The path as line strips in the scene, at the request's sim time."""
    if not recording.enabled():
        return
    recording.set_sim_time(request.stamp_s)
    samples = plan.samples
    carrying = np.array([plan.segments[int(s)].leg.carrying is not None
                         for s in samples.segment])
    strips, colors = [], []
    start = 0
    for i in range(1, len(carrying) + 1):
        if i == len(carrying) or carrying[i] != carrying[start]:
            strips.append(samples.xyz_m[start:i + 1:PATH_STEP])
            colors.append((230, 120, 30) if carrying[start] else (60, 140, 230))
            start = i
    rr.log(f"scene/plan/{plan.trajectory.arm}", rr.LineStrips3D(strips, colors=colors,
                                                                 radii=0.002))
    recording.note(SERVICE_NAME, f"{request.move_uci or 'repair'}: {len(plan.actions)} actions, "
                                 f"{plan.motion_s:.2f} s motion")


class PlannerService:
    """Binds the planner core to the bus."""

    def __init__(self, config: PlannerConfig, options: BusOptions,
                 on_plan: Callable[[Plan, PlanRequest], None] = log_plan):
        self.config = config
        self._on_plan = on_plan
        self.service = Service(SERVICE_NAME, options)
        self.service.serve_route_per_cell(Routes.PLANNER_PLAN, recording.per_cell(self.handle_plan))

    def handle_plan(self, request: PlanRequest) -> PlanReply:
        """One plan request."""
        try:
            reply, plan = plan_reply(request, self.config)
        except RequestRefused as exc:
            log.info("refused %s in %s: %s (%s)", request.move_uci, request.fen, exc.message,
                     exc.code)
            recording.set_sim_time(request.stamp_s)
            recording.note(SERVICE_NAME, f"refused {request.move_uci or 'repair'}: "
                                         f"{exc.message} ({exc.code})", level="WARN")
            raise
        self._on_plan(plan, request)
        log.info("%s: %d actions, %.2f s motion, %d samples, planned in %.0f ms",
                 request.move_uci, len(reply.actions), plan.motion_s,
                 len(reply.trajectory.points), reply.plan_ms)
        return reply

    def run(self) -> None:
        """Serve until SIGINT/SIGTERM, then leave the bus."""
        try:
            self.service.run()
        finally:
            self.service.close()

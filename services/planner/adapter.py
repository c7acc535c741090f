"""The planner on the bus: PLANNER_PLAN -> PlanReply, refusals as ErrorReply; Rerun logs.

Rerun: plans are not sim events, so the path (one line strip per action, carrying legs and
free legs apart) and the x/y/z velocity, acceleration and jerk go on a `plan_time` duration
timeline that starts at 0 for each plan, with a `plan` sequence number to tell plans apart.
Entity paths mirror the route key: `planner/plan/<arm>/...`.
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
from services.planner.trajectory import finite_differences

SERVICE_NAME = "planner"
PLAN_TIMELINE = "plan_time"
log = logging.getLogger("chessbot.planner")


def plan_reply(request: PlanRequest, config: PlannerConfig) -> tuple[PlanReply, Plan]:
    """The core's answer as a message; PlanError becomes RequestRefused with its code."""
    try:
        plan, ms = plan_move(request, config)
    except PlanError as exc:
        raise RequestRefused(exc.code, exc.message) from None
    return PlanReply(actions=plan.actions, trajectory=plan.trajectory, plan_ms=ms), plan


def log_plan(plan: Plan, index: int) -> None:
    """Path as line strips, derivatives as scalar columns on the plan_time timeline."""
    if not recording.enabled():
        return
    arm = plan.trajectory.arm
    base = f"planner/plan/{arm}"
    samples = plan.samples
    rr.set_time("plan", sequence=index)
    carrying = np.array([plan.segments[int(s)].leg.carrying is not None
                         for s in samples.segment])
    strips, colors = [], []
    start = 0
    for i in range(1, len(carrying) + 1):
        if i == len(carrying) or carrying[i] != carrying[start]:
            strips.append(samples.xyz_m[start:i + 1])
            colors.append((230, 120, 30) if carrying[start] else (60, 140, 230))
            start = i
    rr.log(f"{base}/path", rr.LineStrips3D(strips, colors=colors, radii=0.002))
    v, a, j = finite_differences(samples.xyz_m, samples.period_s)
    for name, values in (("velocity", v), ("acceleration", a), ("jerk", j)):
        times = samples.t_s[1:1 + len(values)]
        for axis, label in enumerate("xyz"):
            rr.send_columns(f"{base}/{name}/{label}",
                            indexes=[rr.TimeColumn(PLAN_TIMELINE, duration=times)],
                            columns=rr.Scalars.columns(scalars=values[:, axis]))


class PlannerService:
    """Binds the planner core to the bus."""

    def __init__(self, config: PlannerConfig, options: BusOptions,
                 on_plan: Callable[[Plan, int], None] = log_plan):
        self.config = config
        self._on_plan = on_plan
        self._count = 0
        self.service = Service(SERVICE_NAME, options)
        self.service.serve_route(Routes.PLANNER_PLAN, self.handle_plan)

    def handle_plan(self, request: PlanRequest) -> PlanReply:
        """One plan request."""
        try:
            reply, plan = plan_reply(request, self.config)
        except RequestRefused as exc:
            log.info("refused %s in %s: %s (%s)", request.move_uci, request.fen, exc.message,
                     exc.code)
            raise
        self._count += 1
        self._on_plan(plan, self._count)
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

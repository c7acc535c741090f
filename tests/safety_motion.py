"""One arm motion under the workspace monitor, in process (the sim's World and WorkspaceSafety,
no bus), as the sim's motion loop runs it: shared by the safety tests and benches."""

from __future__ import annotations

from collections.abc import Callable

import chess

from schemas.messages import ArmId, ArmTrajectory, SafetyReport, TrajectoryDone
from services.planner.actions import parse_position, plan_actions, standing_pieces
from services.planner.config import PlannerConfig
from services.planner.core import build_plan
from services.sim.adapter import MAX_MOTION_S, STEPS_PER_CHUNK
from services.sim.hand import Reach
from services.sim.safety import WorkspaceSafety
from services.sim.world import World


def move_trajectory(fen: str, uci: str, planner: PlannerConfig | None = None) -> ArmTrajectory:
    """The planner's real trajectory for the side to move's `uci` (captures to tray slot 0)."""
    planner = planner or PlannerConfig()
    board, _, facts = parse_position(fen, uci)
    side: ArmId = "w" if chess.Board(fen).turn == chess.WHITE else "b"
    actions = plan_actions(board, facts, discard_slot=0, reserve_piece=None, config=planner)
    return build_plan(actions, side, standing_pieces(board, side, 0), planner).trajectory


def follow(
    world: World,
    safety: WorkspaceSafety,
    traj: ArmTrajectory,
    *,
    reach: Reach | None = None,
    on_step: Callable[[], None] | None = None,
) -> tuple[SafetyReport, TrajectoryDone | None]:
    """Run `traj` (with a person's `reach` starting with it) until its arm is done, bounded by
    the sim's own motion limit; `on_step` after every tick. The safety is closed after: its
    report and the arm's done (None if the motion did not finish)."""
    world.start_trajectory(traj)
    safety.begin_motion()
    if reach is not None:
        world.hand.start(reach)
    chunks = int(MAX_MOTION_S / (STEPS_PER_CHUNK * world.model.opt.timestep))
    try:
        for _ in range(chunks):
            if not world.busy(traj.arm):
                break
            world.step(STEPS_PER_CHUNK)
            safety.tick()
            if on_step is not None:
                on_step()
        done = world.take_done(traj.arm)
    finally:
        safety.end_motion()
    report = safety.report()
    safety.close()
    return report, done

"""Plans executed in the MuJoCo sim: moved pieces land on target, nothing else is disturbed."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from typing import Any

import pytest

from schemas.messages import PlanPart
from services.common import geometry
from services.common.physical_moves import space_xy
from services.planner.core import plan_move
from services.planner.examples import CASES, CONFIG
from services.sim import world as world_mod  # no MuJoCo: this fails, it never skips


@pytest.fixture(scope="module")
def world() -> Iterator[Any]:
    w = world_mod.World()
    yield w
    w.close()


@pytest.mark.parametrize(
    ("name", "parts"),
    [
        ("capture", ("whole",)),
        ("castle_w_king", ("whole",)),
        ("castle_b_queen", ("whole",)),
        ("en_passant", ("whole",)),
        ("promotion", ("whole",)),
        ("capture", ("victim", "rest")),
        ("en_passant", ("victim", "rest")),
    ],
    ids=lambda v: v if isinstance(v, str) else "+".join(v),
)
def test_plan_executes_in_sim(world: Any, name: str, parts: tuple[PlanPart, ...]) -> None:
    """Each plan (a capture's two parts one after the other) lands its pieces on target and
    disturbs nothing else."""
    w = world
    req = CASES[name]
    board_before = w.reset(req.fen)
    color = "white" if " w " in req.fen else "black"
    arm = geometry.ARM_OF_COLOR[color]
    slot = w.free_tray_slot(arm)
    before = {p.piece: p for p in w.piece_poses()}
    targets: dict[str, tuple[float, float]] = {}
    for part in parts:
        plan, _ = plan_move(dataclasses.replace(req, discard_slot=slot, part=part), CONFIG)
        for action in plan.actions:
            if action.pick_space.startswith("reserve:"):
                piece = action.pick_space.split(":", 1)[1]
            else:
                piece = board_before[action.pick_space]
            targets[piece] = space_xy(action.place_space)
        w.run_trajectory(plan.trajectory)
    after = {p.piece: p for p in w.piece_poses()}
    for piece, (x, y) in targets.items():
        err = math.hypot(after[piece].x_m - x, after[piece].y_m - y)
        assert err < 0.002, f"{name}: {piece} landed {err * 1000:.1f} mm from its target"
        assert after[piece].z_m < 0.002 and after[piece].tilt_rad < 0.05
    for piece, pose in before.items():
        if piece in targets:
            continue
        moved = math.dist(
            (pose.x_m, pose.y_m, pose.z_m), (after[piece].x_m, after[piece].y_m, after[piece].z_m)
        )
        assert moved < 0.001, f"{name}: {piece} was displaced {moved * 1000:.1f} mm"

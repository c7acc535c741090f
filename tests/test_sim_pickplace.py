"""Real pick, carry and place with the magnet weld, driven by seven-point trajectories."""

from __future__ import annotations

import math
import typing

import numpy as np
import pytest

from schemas.messages import ArmId, PieceType
from services.common import geometry as g
from services.planner import examples
from services.sim.world import World

START_FEN = "rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1"
# One piece of every type, white and black arms, to free squares.
MOVES: list[tuple[ArmId, str, str, str]] = [
    ("w", "whitepawn5", "e2", "e4"),
    ("w", "whiteknight2", "g1", "f3"),
    ("b", "blackbishop1", "c8", "c5"),
    ("b", "blackrook1", "a8", "a5"),
    ("w", "whitequeen1", "d1", "d3"),
    ("b", "blackking1", "e8", "e6"),
]


def _carry(world: World, arm: ArmId, piece: str, src: str, dst: str) -> float:
    """Pick piece on src, place it on dst, back to rest; return the worst carry slip (m)."""
    _, kind = g.piece_color_type(piece)
    traj = examples.pick_place(arm, src, dst, typing.cast(PieceType, kind))
    world.start_trajectory(traj)
    slip = 0.0
    offset = None
    for _ in range(int((traj.points[-1].t_s + 2.0) / world.model.opt.timestep)):
        if not world.busy(arm):
            break
        world.step()
        if world.holding(arm) == piece:
            p = world.piece_pose(piece)
            rel = np.array(world.tip_xyz(arm)) - (p.x_m, p.y_m, p.z_m)
            offset = rel if offset is None else offset
            slip = max(slip, float(np.linalg.norm(rel - offset)))
    assert world.take_done(arm) is not None
    assert world.holding(arm) is None and not world.magnet_on(arm)
    return slip


@pytest.mark.parametrize("move", MOVES, ids=[m[1] for m in MOVES])
def test_pick_carry_place_each_type(move: tuple[ArmId, str, str, str]) -> None:
    arm, piece, src, dst = move
    world = World()
    world.reset(START_FEN)
    world.step(100)
    before = {p.piece: p for p in world.piece_poses()}
    slip = _carry(world, arm, piece, src, dst)
    after = {p.piece: p for p in world.piece_poses()}
    p = after[piece]
    assert p.square == dst
    assert math.dist((p.x_m, p.y_m), g.square_center(dst)) < 0.002
    assert p.tilt_rad < math.radians(2) and abs(p.z_m) < 0.001
    assert slip < 0.002
    for name, b in before.items():
        if name != piece:
            a = after[name]
            assert math.dist((a.x_m, a.y_m, a.z_m), (b.x_m, b.y_m, b.z_m)) < 0.001, name
    assert [int(w.number) for w in world.data.warning] == [0] * len(world.data.warning)
    world.close()


def test_magnet_grips_only_the_piece_under_and_touching_it() -> None:
    world = World()
    world.reset(START_FEN)
    h = g.PIECES["pawn"].height_m
    x, y = g.square_center("e2")
    for target, expect in [
        ((x + 0.012, y, h), None),  # beside the axis
        ((x, y, h + 0.01), None),  # 1 cm above the top
        ((x, y + g.SQUARE_M / 2, h), None),  # between e2 and e3
        ((x + 0.002, y, h + 0.001), "whitepawn5"),
    ]:
        world.run_trajectory(examples.straight("w", world.tip_xyz("w"), target))
        assert world.set_magnet("w", True) == expect, target
        assert world.holding("w") == expect
        world.set_magnet("w", False)
    world.close()

"""The per-square difference heat map (what Rerun shows): the changed squares light up."""

from __future__ import annotations

import chess
import numpy as np

from services.sim.world import World
from services.vision.core import VisionCore


def test_square_heat_lights_the_moved_squares() -> None:
    world = World()
    try:
        world.reset(chess.STARTING_FEN)
        before = world.render()
        world.teleport("blackknight2", "f6")
        after = world.render()
    finally:
        world.close()
    core = VisionCore()
    result = core.detect_move(chess.STARTING_FEN.replace(" w ", " b "), before, after)
    assert result.move_uci == "g8f6"
    heat = core.square_heat(result.change_map)
    hot = {(int(r), int(f)) for r, f in np.argwhere(heat > 0.5 * heat.max())}
    assert hot == {(0, 6), (2, 5)}  # g8 and f6 (row 0 = rank 8, column 0 = file a)
    assert core.last_after is not None

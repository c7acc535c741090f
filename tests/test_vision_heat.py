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
    top_two = {divmod(int(i), 8) for i in np.argsort(heat, axis=None)[-2:]}
    assert top_two == {(0, 6), (2, 5)}  # g8 and f6 (row 0 = rank 8, column 0 = file a)
    assert np.sort(heat, axis=None)[-3] < 0.2 * np.sort(heat, axis=None)[-2]
    assert core.last_after is not None

"""What a game's placements and faults may show with the default cell's magnet, which lands a
released piece with scatter (docs/CELL.md `[magnet] release_scatter_mm`)."""

from __future__ import annotations

import math
from collections.abc import Iterable

from services.common.cell import PAPER_CELL
from services.conductor.persistence import RECENTRED_MARK
from services.sim.world import SCATTER_CLIP_SIGMAS

PIPELINE_PLACEMENT_MM = 1.0
"""The plan and the sim's tracking put a piece within this of where it was meant to go."""
PLACEMENT_BOUND_MM = (
    SCATTER_CLIP_SIGMAS * math.sqrt(2.0) * PAPER_CELL.magnet.release_scatter_mm
    + PIPELINE_PLACEMENT_MM
)
"""The farthest a moved piece may stand from its square's centre: the scatter's clip on both
axes, plus the pipeline's own error."""


def physics_faults(faults: Iterable[str]) -> list[str]:
    """The faults other than a re-centring repair, which the scattering magnet makes happen in
    ordinary games (a piece seen more than 4 mm off centre is put back on it; the re-placed piece
    scatters too, so it may still be a little off)."""
    return [f for f in faults if RECENTRED_MARK not in f]

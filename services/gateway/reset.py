"""ROBOT_RESET for a robot that only knows `p` teleports. Pure.

The sim resets itself in one step; a UDP robot gets a teleport sequence that ends in the same
arrangement as the sim's own reset, as far as the conductor can tell: the position's pieces on
their squares (named per services.common.pieces.assign_pieces), the other start pieces in
their captor's tray at slots 0..k-1 (the conductor counts `tray_used` from that), unused
reserve pieces in their reserve slots.

0. (tagged dialect) Every reserve piece the position does not use `reserve`: home to its own
   reserve slot, wherever a promotion left it. Table 3 has no such space: a paper-dialect
   robot's reserve pieces stay where they are (a person puts them back).

1. Every start piece, and every reserve piece the position uses, `off`: the board is empty,
   whatever stood where, so no later teleport meets an occupied square.
2. Each piece of the position onto its square.
3. The start pieces left over `off` again, in order: each moves to the lowest free slot, which
   closes the gaps that step 2 left, so the trays are packed from slot 0.

On real hardware a teleport is a person's hand: a person sets the board up (the same sequence
is a checklist), and the robot's `p` answers `ok` once it is done.
"""

from __future__ import annotations

from services.common import geometry as g
from services.common.pieces import assign_pieces, placement_of


def reset_teleports(fen: str, *, reserve_home: bool = False) -> list[tuple[str, str]]:
    """(piece, space) teleports that set up a FEN's placement; ValueError for a bad FEN,
    pieces.PieceSetError when the start set and reserve cannot make the position."""
    assignment = assign_pieces(placement_of(fen))
    used = set(assignment.values())
    home = [(n, "reserve") for n in g.RESERVE_PIECES if n not in used] if reserve_home else []
    clear = [n for n in g.START_PIECES] + [n for n in g.RESERVE_PIECES if n in used]
    place = [(piece, square) for square, piece in sorted(assignment.items())]
    pack = [n for n in g.START_PIECES if n not in used]
    return home + [(n, "off") for n in clear] + place + [(n, "off") for n in pack]

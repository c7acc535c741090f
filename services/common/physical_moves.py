"""What a chess move physically moves on the board: the one rule for every service. Pure.

A move becomes an ordered list of carries (piece, from-space, to-space): a capture first takes
the victim to a tray (en passant: from the pawn's own square); castling moves the king, then the
rook; a promotion takes the pawn to a tray and brings the reserve piece to the promotion square
(paper section VIII). The planner turns the carries into pick/place actions, the conductor into
a human hand's teleports, its bookkeeping and its placement-error targets.

Spaces, all on the board-surface plane z = 0:
  `e4`                   a square
  `tray:<arm>:<slot>`    a discard tray slot of arm `w` or `b`
  `reserve:<piece>`      the slot a reserve piece waits in
The bus and UDP teleports also take `off` (the next free slot of the captor's tray, chosen by
the robot) and `reserve` (the piece's own reserve slot); see docs/PROTOCOL.md.

Whose tray: a robot puts everything it removes into its own arm's tray; a human hand's removed
piece goes to the tray of the arm that captures it (the piece's opponent, `off`), so a pawn a
human promotes goes to the other side's tray.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, MutableMapping
from dataclasses import dataclass

from schemas.messages import Color, MoveAnatomy, PieceType
from services.common import geometry as g

OFF = "off"
"""Teleport space: the next free slot of the captor's tray."""
RESERVE = "reserve"
"""Teleport space: a reserve piece's own slot."""


def tray_space(arm: str, slot: int) -> str:
    """Space name of a discard tray slot."""
    return f"tray:{arm}:{slot}"


def reserve_space(piece: str) -> str:
    """Space name of a reserve piece's slot."""
    return f"reserve:{g.canonical_piece(piece)}"


def parse_tray_space(space: str) -> tuple[str, int] | None:
    """(arm, slot) of a `tray:<arm>:<slot>` space, None for any other space."""
    parts = space.split(":")
    if len(parts) == 3 and parts[0] == "tray" and parts[2].isdigit():
        return parts[1], int(parts[2])
    return None


def space_xy(space: str, geo: g.Geometry = g.PAPER) -> tuple[float, float]:
    """Centre (x, y) of a square, tray slot or reserve slot of a cell's geometry; ValueError
    for anything else."""
    if g.is_square(space):
        return geo.square_center(space)
    tray = parse_tray_space(space)
    if tray is not None:
        return geo.tray_slot_xy(*tray)
    parts = space.split(":")
    if len(parts) == 2 and parts[0] == "reserve":
        return geo.reserve_slot_xy(parts[1])
    raise ValueError(
        f"unknown space {space!r}: want a square, tray:<arm>:<slot> or reserve:<piece>"
    )


@dataclass(frozen=True, kw_only=True)
class Carry:
    """One piece carried from one space to another."""

    piece: str | None
    """Physical piece name (`whitepawn5`), None where the caller does not track names."""
    kind: PieceType
    """Its type."""
    color: Color
    """Its colour."""
    from_space: str
    """Where it stands before."""
    to_space: str
    """Where it stands after."""


def carries(
    facts: MoveAnatomy,
    *,
    pieces: Mapping[str, str] | None,
    tray_used: Mapping[str, int],
    reserve_piece: str | None,
    by_robot: bool,
) -> list[Carry]:
    """The carries a move means, in order. `facts` is the move's anatomy (chess_moves.anatomy),
    `pieces` square -> piece name (None: names unknown, `piece` left None), `tray_used` arm ->
    filled slots, `reserve_piece` the piece a promotion fetches (required when it promotes),
    `by_robot` whether the mover's arm makes the move (whose tray, see the module text)."""
    mover: Color = facts.color
    victim: Color = "black" if mover == "white" else "white"
    mover_arm = g.arm_of(mover)
    tray = dict(tray_used)
    out: list[Carry] = []

    def name(square: str) -> str | None:
        return None if pieces is None else pieces[square]

    def to_tray(color: Color, kind: PieceType, square: str) -> None:
        arm = mover_arm if by_robot else g.captor_arm(color)
        out.append(
            Carry(
                piece=name(square),
                kind=kind,
                color=color,
                from_space=square,
                to_space=tray_space(arm, tray[arm]),
            )
        )
        tray[arm] += 1

    if facts.captured_piece is not None:
        assert facts.captured_square is not None
        to_tray(victim, facts.captured_piece, facts.captured_square)
    if facts.promotion is not None:
        if reserve_piece is None:
            raise ValueError(f"{facts.uci} promotes: name the reserve piece it fetches")
        to_tray(mover, facts.piece, facts.from_square)
    out.extend(_board_carries(facts, name, reserve_piece))
    return out


def _board_carries(
    facts: MoveAnatomy, name: Callable[[str], str | None], reserve_piece: str | None
) -> list[Carry]:
    """The carries onto the board, after any to a tray: the mover's piece (a promotion: the
    reserve piece it fetches), then a castling rook. `name` maps a square to its piece name."""
    out: list[Carry] = []
    if facts.promotion is not None:
        assert reserve_piece is not None
        out.append(
            Carry(
                piece=g.canonical_piece(reserve_piece),
                kind=facts.promotion,
                color=facts.color,
                from_space=reserve_space(reserve_piece),
                to_space=facts.to_square,
            )
        )
    else:
        out.append(
            Carry(
                piece=name(facts.from_square),
                kind=facts.piece,
                color=facts.color,
                from_space=facts.from_square,
                to_space=facts.to_square,
            )
        )
    if facts.rook_from_square is not None:
        assert facts.rook_to_square is not None
        out.append(
            Carry(
                piece=name(facts.rook_from_square),
                kind="rook",
                color=facts.color,
                from_space=facts.rook_from_square,
                to_space=facts.rook_to_square,
            )
        )
    return out


def apply_carries(
    moves: list[Carry],
    *,
    pieces: MutableMapping[str, str],
    tray_used: MutableMapping[str, int],
    reserve_used: list[str],
) -> None:
    """Book the carries, in order: the square -> name map, tray counts, reserve pieces used."""
    for c in moves:
        assert c.piece is not None, "apply_carries needs named pieces"
        if g.is_square(c.from_space):
            pieces.pop(c.from_space)
        else:
            reserve_used.append(c.piece)
        tray = parse_tray_space(c.to_space)
        if tray is not None:
            tray_used[tray[0]] += 1
        else:
            pieces[c.to_space] = c.piece


def teleport_space(c: Carry) -> str:
    """The space a hand teleport names for a carry: `off` for a tray (the robot picks the free
    slot), the square otherwise."""
    return OFF if parse_tray_space(c.to_space) is not None else c.to_space


def targets_xy(moves: list[Carry], geo: g.Geometry = g.PAPER) -> dict[str, tuple[float, float]]:
    """Piece name -> centre (x, y) of the space each carry should leave it on."""
    return {c.piece: space_xy(c.to_space, geo) for c in moves if c.piece is not None}

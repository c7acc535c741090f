"""Chess move + board -> ordered pick/place actions for the side to move's arm (pure).

Paper section VIII: a capture first takes the victim to the discard tray; castling moves the
king, then the rook; en passant removes the pawn from its own square; promotion takes the pawn
to the tray and fetches the reserve piece to the promotion square (capture + promotion: victim
and pawn go to two consecutive tray slots).

Which pieces a move carries where is services.common.physical_moves' rule (its spaces too);
this module adds what the arm needs to carry them: grip and carry heights, the obstacles.
"""

from __future__ import annotations

from dataclasses import dataclass

import chess

from schemas.messages import MoveAnatomy, PickPlaceAction, PieceType
from services.common import geometry
from services.common.chess_moves import PIECE_TYPE_NAMES, anatomy
from services.common.physical_moves import carries, reserve_space, tray_space
from services.common.refusal import Refused
from services.planner.config import PlannerConfig

UNKNOWN_TRAY_PIECE: PieceType = "queen"
"""Stand-in for a tray slot that is taken by a piece we cannot name: the tallest and widest
piece that can be discarded (kings never are)."""


@dataclass(frozen=True, kw_only=True)
class Standing:
    """A piece standing still somewhere: an obstacle for every motion that does not carry it."""

    space: str
    """Where it stands."""
    x_m: float
    """Base centre x."""
    y_m: float
    """Base centre y."""
    piece: PieceType
    """Its type."""
    height_m: float
    """Top above the surface."""
    radius_m: float
    """Footprint radius."""


def standing_piece(
    space: str, x_m: float, y_m: float, piece: PieceType, geo: geometry.Geometry
) -> Standing:
    """A Standing of a piece type sized as the cell says."""
    spec = geo.pieces[piece]
    return Standing(
        space=space,
        x_m=x_m,
        y_m=y_m,
        piece=piece,
        height_m=spec.height_m,
        radius_m=spec.base_diameter_m / 2,
    )


def parse_position(fen: str, move_uci: str) -> tuple[chess.Board, chess.Move, MoveAnatomy]:
    """The board, the move and its anatomy; Refused invalid_fen / illegal_move otherwise."""
    try:
        board = chess.Board(fen)
    except ValueError as exc:
        raise Refused("invalid_fen", f"bad FEN {fen!r}: {exc}") from None
    status = board.status()
    if status != chess.STATUS_VALID:
        raise Refused("invalid_fen", f"FEN {fen!r} is not a valid position ({status!r})")
    try:
        move = chess.Move.from_uci(move_uci)
    except ValueError:
        raise Refused("illegal_move", f"{move_uci!r} is not a UCI move") from None
    try:
        facts = anatomy(board, move)
    except ValueError as exc:
        raise Refused("illegal_move", str(exc)) from None
    return board, move, facts


def standing_pieces(
    board: chess.Board, arm: str, discard_slot: int, geo: geometry.Geometry = geometry.PAPER
) -> list[Standing]:
    """Every piece the arm may meet: the board's, the arm's taken tray slots (below
    discard_slot, as UNKNOWN_TRAY_PIECE) and every reserve slot of both colours."""
    out: list[Standing] = []
    for sq, piece in board.piece_map().items():
        name = chess.square_name(sq)
        x, y = geo.square_center(name)
        out.append(standing_piece(name, x, y, PIECE_TYPE_NAMES[piece.piece_type], geo))
    for slot in range(min(discard_slot, geo.trays.slots)):
        x, y = geo.tray_slot_xy(arm, slot)
        out.append(standing_piece(tray_space(arm, slot), x, y, UNKNOWN_TRAY_PIECE, geo))
    for name, (_, kind) in geometry.RESERVE_PIECES.items():
        x, y = geo.reserve_slot_xy(name)
        out.append(standing_piece(reserve_space(name), x, y, kind, geo))  # type: ignore[arg-type]
    return out


def carry_height_m(board: chess.Board, carried: PieceType, config: PlannerConfig) -> float:
    """Tip height while carrying: tallest piece on the board + the carried piece + clearance,
    so the carried piece's bottom clears every piece top by the clearance."""
    sizes = config.geometry.pieces
    tallest = max(
        (sizes[PIECE_TYPE_NAMES[p.piece_type]].height_m for p in board.piece_map().values()),
        default=0.0,
    )
    # Tray and reserve pieces are never taller than a king, which is always on the board.
    tallest = max(tallest, sizes[UNKNOWN_TRAY_PIECE].height_m)
    return tallest + sizes[carried].height_m + config.clearance_m


def _check_reserve(facts: MoveAnatomy, reserve_piece: str | None) -> str:
    if reserve_piece is None:
        raise Refused(
            "bad_reserve", f"{facts.uci} promotes: the request names no reserve_piece to fetch"
        )
    try:
        full = geometry.canonical_piece(reserve_piece)
    except ValueError as exc:
        raise Refused("bad_reserve", str(exc)) from None
    if full not in geometry.RESERVE_PIECES:
        raise Refused("bad_reserve", f"{reserve_piece!r} is not a reserve piece")
    color, kind = geometry.RESERVE_PIECES[full]
    if color != facts.color or kind != facts.promotion:
        raise Refused(
            "bad_reserve",
            f"{facts.uci} promotes to a {facts.color} "
            f"{facts.promotion}, but {full} is a {color} {kind}",
        )
    return full


def plan_actions(
    board: chess.Board,
    facts: MoveAnatomy,
    *,
    discard_slot: int,
    reserve_piece: str | None,
    config: PlannerConfig,
) -> list[PickPlaceAction]:
    """Ordered pick/place actions for the move described by `facts` in `board`."""
    slots_needed = int(facts.captured_piece is not None) + int(facts.promotion is not None)
    slots = config.geometry.trays.slots
    if slots_needed and not 0 <= discard_slot <= slots - slots_needed:
        raise Refused(
            "tray_full",
            f"{facts.uci} needs {slots_needed} tray slot(s) from "
            f"{discard_slot}, the tray has 0..{slots - 1}",
        )
    reserve = _check_reserve(facts, reserve_piece) if facts.promotion else None
    arm = geometry.arm_of(facts.color)
    return [
        PickPlaceAction(
            piece=c.kind,
            color=c.color,
            pick_space=c.from_space,
            place_space=c.to_space,
            grip_height_m=config.geometry.pieces[c.kind].height_m,
            carry_height_m=carry_height_m(board, c.kind, config),
        )
        for c in carries(
            facts, pieces=None, tray_used={arm: discard_slot}, reserve_piece=reserve, by_robot=True
        )
    ]

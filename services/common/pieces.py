"""Which physical piece stands where: the bookkeeping a robot needs beyond the FEN.

A FEN says "a white queen on d1"; a teleport or a pick needs `whitequeen1` or `whitequeen2`.
`assign_pieces` fixes the rule (start pieces on their own squares first, then other start pieces
of that type, then the reserve in order) so that the sim's reset and the conductor agree.
"""

from __future__ import annotations

import chess

from schemas.messages import ArmId
from services.common import geometry as g
from services.common.chess_moves import PIECE_TYPE_NAMES, color_name


class PieceSetError(ValueError):
    """A position that needs more pieces of a type than the start set and reserve hold."""


def placement_of(fen: str) -> dict[str, tuple[str, str]]:
    """Square -> (colour, type) from a FEN or its placement field; ValueError when invalid."""
    board = chess.Board(None)
    board.set_board_fen(fen.strip().split(" ")[0])
    return {
        chess.square_name(sq): (color_name(p.color), PIECE_TYPE_NAMES[p.piece_type])
        for sq, p in board.piece_map().items()
    }


def placement_fen(placement: dict[str, tuple[str, str]]) -> str:
    """FEN placement field of a square -> (colour, type) map (the inverse of placement_of)."""
    board = chess.Board(None)
    types = {v: k for k, v in PIECE_TYPE_NAMES.items()}
    for sq, (c, t) in placement.items():
        board.set_piece_at(chess.parse_square(sq), chess.Piece(types[t], c == "white"))  # type: ignore[index]
    return board.board_fen()


def assign_pieces(placement: dict[str, tuple[str, str]]) -> dict[str, str]:
    """Square -> piece name: a start piece on its own start square first, then other start
    pieces of that colour and type, then the reserve in order. Raises when one runs out."""
    free = {n: (c, k) for n, (c, k, _) in g.START_PIECES.items()}
    out: dict[str, str] = {}
    for sq, (c, k) in placement.items():
        for n, (c0, k0, s0) in g.START_PIECES.items():
            if (c0, k0, s0) == (c, k, sq):
                out[sq] = n
                free.pop(n)
    reserve = dict(g.RESERVE_PIECES)
    for sq in sorted(placement):
        if sq in out:
            continue
        c, k = placement[sq]
        pick = next((n for n, ck in free.items() if ck == (c, k)), None)
        if pick is not None:
            free.pop(pick)
        else:
            pick = next((n for n, ck in reserve.items() if ck == (c, k)), None)
            if pick is None:
                have = sum(1 for ck in g.START_PIECES.values() if ck[:2] == (c, k))
                have += sum(1 for ck in g.RESERVE_PIECES.values() if ck == (c, k))
                need = sum(1 for v in placement.values() if v == (c, k))
                raise PieceSetError(
                    f"position needs {need} {c} {k}(s); the start set and reserve hold {have}"
                )
            reserve.pop(pick)
        out[sq] = pick
    return out


def tray_arm_for(piece: str) -> ArmId:
    """The arm whose tray a removed piece goes to: the opponent of the piece's colour (its
    captor). This is where the UDP/bus `off` teleport puts it."""
    color, _ = g.piece_color_type(piece)
    return g.captor_arm(color)


def start_trays(assignment: dict[str, str]) -> dict[str, list[str]]:
    """Arm -> the start pieces a position lacks, in slot order of that arm's tray: each lies in
    its captor's tray from slot 0 up (how a reset sets the trays)."""
    used = set(assignment.values())
    trays: dict[str, list[str]] = {"w": [], "b": []}
    for name in g.START_PIECES:
        if name not in used:
            trays[tray_arm_for(name)].append(name)
    return trays

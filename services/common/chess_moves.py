"""What a physical board needs to know about a chess move, from python-chess alone."""

from __future__ import annotations

import chess

from schemas.messages import Color, MoveAnatomy, PieceType

PIECE_TYPE_NAMES: dict[int, PieceType] = {
    chess.PAWN: "pawn",
    chess.KNIGHT: "knight",
    chess.BISHOP: "bishop",
    chess.ROOK: "rook",
    chess.QUEEN: "queen",
    chess.KING: "king",
}
"""python-chess piece type -> its name in messages and piece names."""


def color_name(color: chess.Color) -> Color:
    """`white` or `black` for a python-chess colour."""
    return "white" if color == chess.WHITE else "black"


def anatomy(board: chess.Board, move: chess.Move) -> MoveAnatomy:
    """Describe a legal move in `board`: moving piece, capture (en passant: the pawn's own
    square), the castling rook's move, the promotion piece. Raises ValueError if illegal."""
    if move not in board.legal_moves:
        raise ValueError(f"{move.uci()} is not legal in {board.fen()}")
    piece = board.piece_at(move.from_square)
    assert piece is not None
    captured_piece: PieceType | None = None
    captured_square: str | None = None
    if board.is_en_passant(move):
        sq = chess.square(chess.square_file(move.to_square), chess.square_rank(move.from_square))
        captured_piece, captured_square = "pawn", chess.square_name(sq)
    elif board.is_capture(move):
        victim = board.piece_at(move.to_square)
        assert victim is not None
        captured_piece = PIECE_TYPE_NAMES[victim.piece_type]
        captured_square = chess.square_name(move.to_square)
    rook_from = rook_to = None
    if board.is_castling(move):
        rank = chess.square_rank(move.from_square)
        kingside = board.is_kingside_castling(move)
        rook_from = chess.square_name(chess.square(7 if kingside else 0, rank))
        rook_to = chess.square_name(chess.square(5 if kingside else 3, rank))
    return MoveAnatomy(
        uci=move.uci(),
        san=board.san(move),
        color=color_name(piece.color),
        piece=PIECE_TYPE_NAMES[piece.piece_type],
        from_square=chess.square_name(move.from_square),
        to_square=chess.square_name(move.to_square),
        captured_piece=captured_piece,
        captured_square=captured_square,
        rook_from_square=rook_from,
        rook_to_square=rook_to,
        promotion=PIECE_TYPE_NAMES[move.promotion] if move.promotion else None,
    )


def victim_gone(board: chess.Board, move: chess.Move) -> tuple[str, chess.Board]:
    """A capture's victim square, and the position with only the victim taken off the board
    (the capture's first part done: the planner's `rest`, the conductor's check between the
    two); ValueError for a move that captures nothing."""
    square = anatomy(board, move).captured_square
    if square is None:
        raise ValueError(f"{move.uci()} captures nothing")
    gone = board.copy(stack=False)
    gone.remove_piece_at(chess.parse_square(square))
    return square, gone

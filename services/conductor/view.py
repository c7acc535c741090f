"""The game as a player's page shows it (GameView), built from the confirmed game: pure.

Only confirmed positions go in: a move being carried out shows as the activity (`moving`,
`verifying`), never as a position, so a page cannot show what vision has not seen.
"""

from __future__ import annotations

import chess

from schemas.messages import COLORS, Activity, Color, GameView
from services.common.chess_moves import color_name
from services.conductor.clock import Clocks
from services.conductor.game import Game
from services.conductor.options import actor_of, time_control_of


def san_moves(game: Game) -> tuple[str, ...]:
    """The game's confirmed moves in SAN, from its start."""
    board = chess.Board(game.record.start_fen)
    out = []
    for uci in game.record.moves_uci:
        move = chess.Move.from_uci(uci)
        out.append(board.san(move))
        board.push(move)
    return tuple(out)


def game_view(
    game: Game,
    *,
    game_id: str,
    seq: int,
    activity: Activity,
    detail: str,
    engines: dict[str, str],
    clocks: Clocks | None,
    elapsed_s: float,
    draw_offer: str,
    wall_time_s: float,
) -> GameView:
    """The view of `game` now: `elapsed_s` into the side to move's turn (its clock runs
    while the game is on); legal moves only while a human is to move and asked for one."""
    board = game.board
    opts = game.record.options
    mover = color_name(board.turn)
    sides = {c: actor_of(opts, c) for c in COLORS}
    king = board.king(board.turn)
    check = chess.square_name(king) if board.is_check() and king is not None else None
    legal = (
        tuple(m.uci() for m in board.legal_moves)
        if activity == "waiting_for_you" and sides[mover] == "human"
        else ()
    )
    clocks_s, running = _clock_view(clocks, activity, mover, elapsed_s)
    controls: dict[str, str] = {
        c: str(time_control_of(opts, c)) for c in COLORS if time_control_of(opts, c)
    }
    return GameView(
        game_id=game_id,
        seq=seq,
        fen=game.fen,
        ply=game.ply,
        white=sides["white"],
        black=sides["black"],
        start_fen=game.record.start_fen,
        san_moves=san_moves(game),
        last_move_uci=game.record.moves_uci[-1] if game.record.moves_uci else None,
        check_square=check,
        legal_moves_uci=legal,
        activity=activity,
        detail=detail,
        engines=engines,
        time_control=controls,
        clocks_s=clocks_s,
        clock_running=running,
        draw_offer=draw_offer,
        result=game.record.result or "*",
        termination_text=game.record.termination_text,
        wall_time_s=wall_time_s,
    )


def _clock_view(
    clocks: Clocks | None, activity: Activity, mover: Color, elapsed_s: float
) -> tuple[dict[str, float], Color | None]:
    """Each side's time left, `elapsed_s` taken off the mover's while the game is on, and
    the side whose clock runs (None: no clocks, or none running)."""
    clocks_s: dict[str, float] = {}
    running: Color | None = None
    if clocks is not None:
        on = activity not in ("over", "halted")
        for color in clocks.remaining_s:
            spent = elapsed_s if on and color == mover else 0.0
            clocks_s[color] = round(max(0.0, clocks.left_s(color, spent)), 3)
        if on and clocks.runs(mover):
            running = mover
    return clocks_s, running

"""The solver core with real Stockfish."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator

import chess
import chess.engine
import pytest

from schemas.messages import BestMoveRequest
from services.common.chess_moves import anatomy
from services.common.refusal import Refused
from services.solver.core import Solver, SolverConfig, find_engine


@pytest.fixture(scope="module")
def solver() -> Iterator[Solver]:
    with Solver(SolverConfig(engine_path=find_engine(), command_timeout_s=2.0)) as s:
        yield s


@pytest.mark.parametrize(
    ("fen", "mate"),
    [
        ("6k1/5ppp/8/8/8/8/8/R5K1 w - - 0 1", "a1a8"),  # back-rank mate
        ("rnbqkbnr/ppppp2p/5p2/6p1/4P3/8/PPPP1PPP/RNBQKBNR w KQkq - 0 3", "d1h5"),  # fool's mate
        ("k7/8/1K6/8/8/8/8/6Q1 w - - 0 1", "g1g8"),  # queen to the back rank
        ("6rk/6pp/8/6N1/8/8/8/6K1 w - - 0 1", "g5f7"),  # smothered mate
    ],
)
def test_mate_in_one_is_found(solver: Solver, fen: str, mate: str) -> None:
    reply = solver.best_move(BestMoveRequest(fen=fen, depth=6))
    board = chess.Board(fen)
    board.push_uci(reply.move.uci)
    assert board.is_checkmate()
    assert reply.mate_in == 1
    assert reply.pv_uci[0] == reply.move.uci
    if mate != reply.move.uci:  # several mates exist in some positions; any mate is right
        assert chess.Move.from_uci(mate) in chess.Board(fen).legal_moves


def test_special_move_fields_castling_en_passant_promotion() -> None:
    castle = chess.Board("r3k2r/8/8/8/8/8/8/R3K2R w KQkq - 0 1")
    short = anatomy(castle, chess.Move.from_uci("e1g1"))
    assert (short.san, short.rook_from_square, short.rook_to_square) == ("O-O", "h1", "f1")
    long = anatomy(chess.Board("r3k2r/8/8/8/8/8/8/R3K2R b KQkq - 0 1"), chess.Move.from_uci("e8c8"))
    assert (long.san, long.rook_from_square, long.rook_to_square) == ("O-O-O", "a8", "d8")
    ep = anatomy(chess.Board("4k3/8/8/3pP3/8/8/8/4K3 w - d6 0 2"), chess.Move.from_uci("e5d6"))
    assert (ep.captured_piece, ep.captured_square, ep.to_square) == ("pawn", "d5", "d6")
    promo = anatomy(chess.Board("1r2k3/P7/8/8/8/8/8/4K3 w - - 0 1"), chess.Move.from_uci("a7b8n"))
    assert (promo.promotion, promo.captured_piece, promo.captured_square, promo.piece) == (
        "knight",
        "rook",
        "b8",
        "pawn",
    )


def test_engine_reply_carries_the_anatomy(solver: Solver) -> None:
    # The only legal move is the en passant capture (the king is in check from the pawn).
    fen = "8/8/8/2k5/3Pp3/8/8/4K3 b - d3 0 1"
    reply = solver.best_move(BestMoveRequest(fen=fen, depth=4))
    legal = {m.uci() for m in chess.Board(fen).legal_moves}
    assert reply.move.uci in legal
    assert reply.move == anatomy(chess.Board(fen), chess.Move.from_uci(reply.move.uci))


@pytest.mark.parametrize(
    ("fen", "code"),
    [
        ("not a fen", "invalid_fen"),
        ("8/8/8/8/8/8/8/8 w - - 0 1", "impossible_position"),
        ("4k3/8/8/8/8/8/8/3QK2q b - - 0 1", "impossible_position"),  # side not to move in check
        ("7k/5Q2/6K1/8/8/8/8/8 b - - 0 1", "game_over"),  # stalemate
        ("7k/6Q1/6K1/8/8/8/8/8 b - - 0 1", "game_over"),  # checkmate
    ],
)
def test_bad_positions_are_refused_by_name(solver: Solver, fen: str, code: str) -> None:
    with pytest.raises(Refused) as info:
        solver.best_move(BestMoveRequest(fen=fen, movetime_s=0.05))
    assert info.value.code == code
    assert fen in info.value.message


def test_bad_limits_and_strength_are_refused(solver: Solver) -> None:
    start = chess.STARTING_FEN
    for request, code in (
        (BestMoveRequest(fen=start, movetime_s=-1.0), "bad_limit"),
        (BestMoveRequest(fen=start, depth=0), "bad_limit"),
        (BestMoveRequest(fen=start, skill_level=21), "bad_strength"),
        (BestMoveRequest(fen=start, elo=100), "bad_strength"),
    ):
        with pytest.raises(Refused) as info:
            solver.best_move(request)
        assert info.value.code == code


def test_strength_settings_still_give_legal_moves(solver: Solver) -> None:
    for request in (
        BestMoveRequest(fen=chess.STARTING_FEN, movetime_s=0.05, skill_level=0),
        BestMoveRequest(fen=chess.STARTING_FEN, movetime_s=0.05, elo=1400),
    ):
        reply = solver.best_move(request)
        assert chess.Move.from_uci(reply.move.uci) in chess.Board().legal_moves


def test_killed_and_hung_engines_are_restarted(solver: Solver) -> None:
    fen = "6k1/5ppp/8/8/8/8/8/R5K1 w - - 0 1"
    solver.best_move(BestMoveRequest(fen=fen, depth=3))
    before = solver.restarts
    for sig in (signal.SIGKILL, signal.SIGSTOP):
        pid = solver.engine_pid
        assert pid is not None
        os.kill(pid, sig)
        reply = solver.best_move(BestMoveRequest(fen=fen, movetime_s=0.05))
        assert reply.move.uci == "a1a8"
        assert solver.engine_pid != pid
    assert solver.restarts == before + 2


def test_a_missing_engine_is_a_clear_error() -> None:
    with pytest.raises(Refused, match="not an executable"):
        find_engine("/nonexistent/stockfish")


def test_skill_pick_follows_stockfish_rule() -> None:
    from services.solver.core import skill_pick

    scores = [50, 40, -20, -300]  # Stockfish's internal units
    assert skill_pick(scores, 20, [0, 0, 0, 0]) == 0  # full strength: the best move
    # Level 0: weakness 120, delta capped at PawnValueMg (126); a big draw on a close second
    # move wins.
    assert skill_pick(scores, 0, [0, 119, 0, 0]) == 1
    # Without a random push the best move wins: the deterministic push (weakness/128 of the
    # gap) never closes a gap.
    assert skill_pick(scores, 0, [0, 0, 0, 0]) == 0
    # A blunder 350 cp worse: a top draw lifts it at level 0 (weakness 120), not at level 19.
    assert skill_pick(scores, 0, [0, 0, 0, 119]) == 3
    assert skill_pick(scores, 19, [0, 0, 0, 81]) == 0
    assert skill_pick([10], 5, [7]) == 0


def test_skill_searches_to_the_depth_stockfish_picks_at() -> None:
    from services.solver.core import internal_value, skill_limit

    limit = chess.engine.Limit(time=0.5)
    assert (skill_limit(limit, 0).depth, skill_limit(limit, 0).time) == (1, 0.5)
    assert skill_limit(limit, 19).depth == 20
    assert skill_limit(chess.engine.Limit(depth=3, time=60), 10).depth == 3
    # Reported centipawns back to Stockfish 15.1's internal scale (cp = v * 100 / 361).
    assert internal_value(chess.engine.Cp(100)) == 361
    assert internal_value(chess.engine.Mate(1)) == 31999
    assert internal_value(chess.engine.Mate(-2)) == -31996


def test_a_seeded_stockfish_skill_says_it_is_emulated(solver: Solver) -> None:
    weak = solver.best_move(BestMoveRequest(fen=chess.STARTING_FEN, depth=6, skill_level=3, seed=1))
    assert weak.skill_emulated
    assert not solver.best_move(BestMoveRequest(fen=chess.STARTING_FEN, depth=6)).skill_emulated


def test_seeded_skill_is_reproducible(solver: Solver) -> None:
    def move(seed: int) -> str:
        return solver.best_move(
            BestMoveRequest(fen=chess.STARTING_FEN, depth=6, skill_level=0, seed=seed)
        ).move.uci

    first = [move(seed) for seed in range(6)]
    assert [move(seed) for seed in range(6)] == first
    assert len(set(first)) > 1  # the seed really changes the draw
    assert all(chess.Move.from_uci(m) in chess.Board().legal_moves for m in first)

"""Any UCI engine: Toga II (no Skill Level, no Threads, no UCI_Elo) next to Stockfish, with the
game's history, one engine per side on the bus."""

from __future__ import annotations

from collections.abc import Iterator

import chess
import pytest

from schemas import keys
from schemas.keys import Routes
from schemas.messages import BestMoveReply, BestMoveRequest
from services.common import bus
from services.common.bus import BusOptions
from services.common.refusal import Refused
from services.solver.core import Solver, SolverConfig, find_engine, strength_options
from tests.conftest import ServiceStarter

# Black can repeat the position a third time (Ng8) in a lost game: a draw, if the engine sees
# the history; without it the engine sees only a lost position.
REPEAT_START = "4k1n1/8/8/8/8/8/8/3QK3 w - - 0 1"
REPEAT_MOVES = ("d1d2", "g8f6", "d2d1", "f6g8", "d1d2", "g8f6", "d2d1")


def _after(start: str, moves: tuple[str, ...]) -> str:
    board = chess.Board(start)
    for uci in moves:
        board.push_uci(uci)
    return board.fen()


@pytest.fixture(scope="module")
def toga() -> Iterator[Solver]:
    with Solver(SolverConfig(engine_path=find_engine("toga2"))) as s:
        yield s


def test_toga_skill_is_emulated_seeded_and_its_missing_options_are_never_set(toga: Solver) -> None:
    def move(seed: int) -> BestMoveReply:
        return toga.best_move(
            BestMoveRequest(fen=chess.STARTING_FEN, depth=4, skill_level=0, seed=seed)
        )

    first = [move(seed) for seed in range(6)]
    assert all(r.skill_emulated and r.engine_name == "Toga II 3.0" for r in first)
    assert [move(seed).move.uci for seed in range(6)] == [r.move.uci for r in first]
    assert len({r.move.uci for r in first}) > 1
    full = toga.best_move(BestMoveRequest(fen=chess.STARTING_FEN, depth=4))
    assert not full.skill_emulated
    with pytest.raises(Refused, match=r"Toga II 3\.0 has no UCI_Elo option"):
        toga.best_move(BestMoveRequest(fen=chess.STARTING_FEN, depth=4, elo=1500))


def test_an_engine_that_cannot_be_weakened_is_refused_in_one_line() -> None:
    request = BestMoveRequest(fen=chess.STARTING_FEN, skill_level=3)
    with pytest.raises(Refused, match="engine X has neither a Skill Level nor a MultiPV"):
        strength_options(request, {"Hash": object()}, "X")
    assert strength_options(request, {"Skill Level": object()}, "X") == {"Skill Level": 3}


@pytest.mark.parametrize("engine", ["toga2", "stockfish"])
def test_the_engine_sees_the_repetition_in_the_game_history(engine: str) -> None:
    fen = _after(REPEAT_START, REPEAT_MOVES)
    with Solver(SolverConfig(engine_path=find_engine(engine))) as solver:
        with_history = solver.best_move(
            BestMoveRequest(fen=fen, start_fen=REPEAT_START, moves_uci=REPEAT_MOVES, depth=8)
        )
        fen_only = solver.best_move(BestMoveRequest(fen=fen, depth=8))
    assert (with_history.move.uci, with_history.score_cp) == ("f6g8", 0)
    assert fen_only.score_cp is not None and fen_only.score_cp < -200


def test_a_history_that_does_not_lead_to_the_fen_is_refused(toga: Solver) -> None:
    with pytest.raises(Refused, match=r"moves_uci\[1\] 'e2e4' is not legal"):
        toga.best_move(
            BestMoveRequest(
                fen=chess.STARTING_FEN, start_fen=chess.STARTING_FEN, moves_uci=("e2e4", "e2e4")
            )
        )
    with pytest.raises(Refused, match="lead to"):
        toga.best_move(
            BestMoveRequest(
                fen=chess.STARTING_FEN, start_fen=chess.STARTING_FEN, moves_uci=("e2e4",)
            )
        )


def test_each_side_gets_its_own_engine_on_the_bus(
    start_service: ServiceStarter, bus_options: BusOptions
) -> None:
    start_service("solver", "--engine-white", "toga2")
    names = {}
    with bus.client_session(bus_options) as session:
        for side in ("white", "black", None):
            reply = bus.request(
                session,
                keys.build(Routes.SOLVER_BEST_MOVE),
                BestMoveRequest(fen=chess.STARTING_FEN, depth=3, side_engine=side),
                BestMoveReply,
                timeout_s=20,
            )
            names[side] = reply.engine_name
    assert names["white"] == "Toga II 3.0"
    assert names["black"].startswith("Stockfish") and names[None] == names["black"]

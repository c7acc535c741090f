"""The match's pure core: its layout (cells, seeds, directories, command lines, refusals) and
its outputs (figures per board, crosstable, match.pgn) from game directories' contents."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import chess.pgn
import pytest

from schemas.messages import MatchSummary
from services.match import summary as s
from services.match.plan import (
    MatchError,
    ServiceOptions,
    board_services,
    check_count,
    conductor_argv,
    plan_match,
    pool_services,
)


def _plan(*args: str, boards: int = 3) -> Any:
    return plan_match(
        match_dir=Path("/m"),
        bus="tcp/127.0.0.1:7447",
        boards=boards,
        replicas=2,
        seed=10,
        conductor_args=list(args),
    )


def test_boards_get_their_cell_seed_and_directory() -> None:
    plan = _plan("--out", "/m", "--seed", "10", "--max-plies", "4")
    assert [(b.cell, b.seed, b.game_dir) for b in plan.boards] == [
        ("board1", 10, Path("/m/board1")),
        ("board2", 11, Path("/m/board2")),
        ("board3", 12, Path("/m/board3")),
    ]
    assert plan.conductor_args == ("--max-plies", "4")


def test_conductor_command_replaces_the_options_a_board_owns() -> None:
    plan = _plan("--out=/elsewhere", "--seed", "3", "--cell", "x", "--movetime", "0.05")
    argv = conductor_argv(plan, plan.boards[1], "py", resume=False)
    assert argv[:5] == ["py", "-m", "services.conductor", "--bus", "tcp/127.0.0.1:7447"]
    assert argv.count("--out") == 1 and argv[argv.index("--out") + 1] == "/m/board2"
    assert argv[argv.index("--seed") + 1] == "11" and argv[argv.index("--cell") + 1] == "board2"
    assert "/elsewhere" not in argv and "x" not in argv and "0.05" in argv
    resumed = conductor_argv(plan, plan.boards[1], "py", resume=True)
    assert resumed[resumed.index("--resume") + 1] == "/m/board2"
    assert "--out" not in resumed and "--movetime" not in resumed


def test_the_pool_holds_k_replicas_and_each_board_its_sink_and_sim() -> None:
    plan = _plan()
    options = ServiceOptions(engine="/usr/games/toga2", clean_camera=True)
    pool = {spec.name: spec.argv for spec in pool_services(plan, "py", options)}
    assert sorted(pool) == [
        "planner-r1",
        "planner-r2",
        "router",
        "solver-r1",
        "solver-r2",
        "vision-r1",
        "vision-r2",
    ]
    assert pool["vision-r2"][2:] == ("services.vision", "--bus", plan.bus, "--replica", "r2")
    assert pool["solver-r1"][-2:] == ("--engine", "/usr/games/toga2")
    recorder, sim = board_services(plan, plan.boards[2], "py", options, sink_port=5)
    assert recorder.stop_last and str(plan.boards[2].game_dir / "recording.rrd") in recorder.argv
    assert sim.argv[2:8] == ("services.sim", "--bus", plan.bus, "--cell", "board3", "--seed")
    assert sim.argv[8] == "12" and "--noise-std" in sim.argv


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("--white", "human"), "--white human"),
        (("--black=human",), "--black human"),
        (("--resume", "/g"), "--resume"),
    ],
)
def test_options_a_match_cannot_honour_are_refused(args: tuple[str, ...], words: str) -> None:
    with pytest.raises(MatchError, match=words):
        _plan(*args)


@pytest.mark.parametrize("value", ["0", "33", "-1", "two", ""])
def test_board_count_out_of_range_is_refused(value: str) -> None:
    with pytest.raises(MatchError, match="--boards"):
        check_count("--boards", value, 32)


def _ply(
    n: int, move: str, detected: str | None, error_mm: float = 0.5, detection_ok: bool | None = None
) -> dict[str, Any]:
    return {
        "ply": n,
        "move_uci": move,
        "detected_uci": detected,
        "detection_ok": detected == move if detection_ok is None else detection_ok,
        "timing": {"motion_s": 2.0, "wall_s": 0.5},
        "placement_error_mm": {"p": error_mm},
    }


def _pgn(white: str, black: str, result: str, moves: str) -> str:
    return (
        f'[Event "ChessBot game"]\n[Site "sim"]\n[Date "2026.12.14"]\n[Round "-"]\n'
        f'[White "{white}"]\n[Black "{black}"]\n[Result "{result}"]\n\n{moves} {result}\n'
    )


def _outcome(
    board: int, result: str, white: str, black: str, plies: list[dict[str, Any]], **kw: Any
) -> s.BoardOutcome:
    return s.BoardOutcome(
        board=board,
        cell=f"board{board}",
        game_dir=f"board{board}",
        seed=board,
        report={
            "result": result,
            "termination": "checkmate",
            "termination_text": "mate",
            "plies": plies,
        },
        pgn=_pgn(white, black, result, "1. e4 e5"),
        restarts=kw.get("restarts", []),
        wall_s=10.0,
        conductor_exit=kw.get("exit", 0),
        conductor_resumes=kw.get("resumes", 0),
    )


def test_detection_counts_compare_vision_with_the_executed_move() -> None:
    # Ply 3 was completed on --resume (no detection ran); vision could not explain ply 4's
    # images (no move read), a full read confirmed it: unread, not a board read after a resume.
    plies = [
        _ply(1, "e2e4", "e2e4"),
        _ply(2, "e7e5", "e7e6", 1.5),
        {**_ply(3, "g1f3", None), "detection_ok": None},
        _ply(4, "b8c6", None),
    ]
    board = s.board_summary(
        _outcome(
            1,
            "*",
            "A",
            "B",
            plies,
            resumes=1,
            restarts=[{"service": "sim", "exit": -9, "backoff_s": 0.5, "wall_time": 5.0}],
        )
    )
    assert (
        board.plies,
        board.plies_read_right,
        board.plies_misread,
        board.plies_board_read,
        board.plies_unread,
    ) == (4, 1, (2,), 1, 1)
    assert (board.motion_s, board.ply_wall_s, board.max_placement_error_mm) == (8.0, 2.0, 1.5)
    assert board.conductor_resumes == 1 and board.service_restarts[0].service == "sim"
    assert board.service_restarts[0].exit == -9


def test_crosstable_scores_each_player_against_each_opponent() -> None:
    outcomes = [
        _outcome(1, "1-0", "A", "B", []),
        _outcome(2, "1/2-1/2", "B", "A", []),
        _outcome(3, "*", "A", "B", []),
    ]
    summary = s.summarize(outcomes, replicas=1, seed=0, wall_s=2.0, pool_restarts=[])
    rows = {r.player: r for r in summary.crosstable}
    assert [r.player for r in summary.crosstable] == ["A", "B"]
    assert (rows["A"].score, rows["A"].wins, rows["A"].draws, rows["A"].unfinished) == (
        1.5,
        1,
        1,
        1,
    )
    assert rows["A"].against == {"B": "1 = *"} and rows["B"].against == {"A": "0 = *"}
    text = s.crosstable_text(summary)
    assert "1 = *" in text and "0 = *" in text


def test_an_engine_playing_itself_is_told_apart_by_colour() -> None:
    summary = s.summarize(
        [_outcome(1, "0-1", "X", "X", [])], replicas=1, seed=0, wall_s=1.0, pool_restarts=[]
    )
    assert {r.player: r.score for r in summary.crosstable} == {
        "X (as black)": 1.0,
        "X (as white)": 0.0,
    }


def test_match_pgn_holds_every_game_with_round_and_board() -> None:
    outcomes = [_outcome(i, "*", "A", "B", []) for i in (1, 2)]
    text = s.match_pgn(outcomes)
    stream = io.StringIO(text)
    games = [chess.pgn.read_game(stream) for _ in range(3)]
    assert games[2] is None
    for i, game in enumerate(games[:2], start=1):
        assert game is not None
        assert (game.headers["Event"], game.headers["Round"], game.headers["Board"]) == (
            "ChessBot match",
            "1",
            str(i),
        )
        assert [m.uci() for m in game.mainline_moves()] == ["e2e4", "e7e5"]


def test_summary_round_trips_through_its_schema_and_says_when_a_board_failed() -> None:
    outcomes = [
        _outcome(1, "*", "A", "B", [_ply(1, "e2e4", "e2e4")]),
        _outcome(2, "*", "A", "B", [], exit=1),
    ]
    summary = s.summarize(
        outcomes,
        replicas=2,
        seed=0,
        wall_s=4.0,
        pool_restarts=[{"service": "vision-r1", "exit": -9, "backoff_s": 0.5, "wall_time": 1.0}],
    )
    assert not summary.complete and summary.plies == 1 and summary.plies_per_wall_s == 0.25
    assert MatchSummary.from_json(summary.to_json()) == summary
    assert "NOT every game ended" in s.summary_table(summary)

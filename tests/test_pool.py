"""Pooled services over the real bus: replicas answer every cell, requests spread over them,
and a replica killed (even while it works) costs no request."""

from __future__ import annotations

import threading
import time

import chess
import pytest

from schemas.keys import Routes, build
from schemas.messages import BestMoveReply, BestMoveRequest, PlanReply, PlanRequest
from services.common.bus import BusError, BusOptions, ReplicaPool, Service, request
from services.planner.examples import CASES
from tests.conftest import ServiceStarter


def wait_live(pool: ReplicaPool, want: list[str], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while pool.live() != want and time.monotonic() < deadline:
        time.sleep(0.05)
    assert pool.live() == want


def test_replicas_share_the_requests_of_every_cell_and_outlive_a_dead_one(
    start_service: ServiceStarter, bus_endpoint: str
) -> None:
    procs = {r: start_service("planner", "--replica", r) for r in ("1", "2")}
    boards = [
        Service("probe", BusOptions(connect=(bus_endpoint,), cell=c)) for c in ("board1", "board2")
    ]
    try:
        for board in boards:
            wait_live(board.pool("planner"), ["1", "2"])
            for _ in range(4):
                reply = board.request(
                    Routes.PLANNER_PLAN, CASES["capture"], PlanReply, timeout_s=30.0
                )
                assert reply.actions
            assert board.pool("planner").answered == {"1": 2, "2": 2}
        # A refusal is the request's answer: it is not retried on the other replica.
        with pytest.raises(BusError) as info:
            boards[0].request(
                Routes.PLANNER_PLAN,
                PlanRequest(fen=CASES["quiet"].fen, move_uci="e2e5", discard_slot=0),
                PlanReply,
                timeout_s=30.0,
            )
        assert info.value.code == "illegal_move"
        # A client that knows nothing of pools asks the plain key: one replica answers.
        plain = request(
            boards[1].session,
            build(Routes.PLANNER_PLAN, "board9"),
            CASES["quiet"],
            PlanReply,
            timeout_s=30.0,
        )
        assert plain.actions
        procs["1"].kill()
        procs["1"].wait()
        before = boards[0].pool("planner").answered["2"]
        for _ in range(3):
            boards[0].request(Routes.PLANNER_PLAN, CASES["capture"], PlanReply, timeout_s=30.0)
        assert boards[0].pool("planner").answered["2"] == before + 3
        wait_live(boards[0].pool("planner"), ["2"])
    finally:
        for board in boards:
            board.close()


def test_a_replica_killed_while_it_works_hands_the_request_to_another(
    start_service: ServiceStarter, bus_endpoint: str
) -> None:
    procs = {r: start_service("solver", "--replica", r) for r in ("1", "2")}
    slow = BestMoveRequest(fen=chess.STARTING_FEN, movetime_s=2.0)
    with Service("probe", BusOptions(connect=(bus_endpoint,), cell="board1")) as board:
        pool = board.pool("solver")
        wait_live(pool, ["1", "2"])
        quick = BestMoveRequest(fen=chess.STARTING_FEN, movetime_s=0.05)
        board.request(Routes.SOLVER_BEST_MOVE, quick, BestMoveReply, timeout_s=30.0)
        (first,) = pool.answered
        board.request(Routes.SOLVER_BEST_MOVE, quick, BestMoveReply, timeout_s=30.0)
        # Round robin: the third request goes to the replica that answered the first.
        killer = threading.Timer(0.7, procs[first].kill)
        killer.start()
        try:
            reply = board.request(Routes.SOLVER_BEST_MOVE, slow, BestMoveReply, timeout_s=30.0)
        finally:
            killer.cancel()
        assert chess.Move.from_uci(reply.move.uci) in chess.Board().legal_moves
        assert procs[first].poll() is not None, "the replica was not killed while it worked"
        other = "2" if first == "1" else "1"
        assert pool.answered == {first: 1, other: 2}


def test_the_match_recordings_a_replica_is_given_are_checked() -> None:
    from services.common.recording import cell_targets

    url = "rerun+http://127.0.0.1:9/proxy"
    assert cell_targets(f'{{"board1": {{"url": "{url}", "recording_id": "m-1"}}}}') == {
        "board1": (url, "m-1")
    }
    for text, fragment in [
        ("{", "not JSON"),
        ("[]", "must be an object"),
        ('{"board1": {"url": 3}}', "cell 'board1' wants"),
    ]:
        with pytest.raises(ValueError, match=fragment):
            cell_targets(text)

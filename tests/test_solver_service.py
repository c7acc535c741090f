"""`python -m services.solver` over the real bus, from this (another) process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import chess
import pytest

from schemas import keys
from schemas.keys import Routes
from schemas.messages import BestMoveReply, BestMoveRequest
from services.common import bus
from services.common.bus import BusError, BusOptions
from tests.conftest import ServiceStarter


def _ask(options: BusOptions, request: BestMoveRequest) -> BestMoveReply:
    with bus.client_session(options) as session:
        return bus.request(
            session, keys.build(Routes.SOLVER_BEST_MOVE), request, BestMoveReply, timeout_s=20
        )


def _engine_children(pid: int) -> list[int]:
    # The engine is spawned from python-chess's event-loop thread: look in every thread.
    return [
        int(c)
        for task in Path(f"/proc/{pid}/task").iterdir()
        for c in (task / "children").read_text().split()
    ]


def test_solver_service_answers_and_refuses(
    start_service: ServiceStarter, bus_options: BusOptions
) -> None:
    proc = start_service("solver")
    reply = _ask(bus_options, BestMoveRequest(fen="6k1/5ppp/8/8/8/8/8/R5K1 w - - 0 1", depth=5))
    assert (reply.move.uci, reply.move.san, reply.mate_in) == ("a1a8", "Ra8#", 1)

    for request, code in (
        (BestMoveRequest(fen="rnbqkbnr/pppppppp/8"), "invalid_fen"),
        (BestMoveRequest(fen="8/8/8/8/8/8/8/8 w - - 0 1"), "impossible_position"),
        (BestMoveRequest(fen="7k/6Q1/6K1/8/8/8/8/8 b - - 0 1"), "game_over"),
        (BestMoveRequest(fen=chess.STARTING_FEN, depth=-3), "bad_limit"),
    ):
        with pytest.raises(BusError) as info:
            _ask(bus_options, request)
        assert info.value.code == code
        assert info.value.reply is not None and info.value.reply.service == "solver"

    # A killed engine process: the service restarts it and the next request is answered.
    engines = _engine_children(proc.pid)
    assert engines, "the solver should have started its engine"
    for pid in engines:
        os.kill(pid, signal.SIGKILL)
    time.sleep(0.2)
    reply = _ask(bus_options, BestMoveRequest(fen=chess.STARTING_FEN, movetime_s=0.05))
    assert chess.Move.from_uci(reply.move.uci) in chess.Board().legal_moves
    assert set(_engine_children(proc.pid)).isdisjoint(engines)

    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=20) == 0


def test_missing_engine_exits_with_a_reason(bus_endpoint: str) -> None:
    result = subprocess.run(
        ["python", "-m", "services.solver", "--bus", bus_endpoint, "--engine", "/nope/sf"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=Path(__file__).resolve().parent.parent,
        env={**os.environ, "PATH": str(Path(sys.executable).parent) + ":" + os.environ["PATH"]},
    )
    assert result.returncode == 2
    assert "/nope/sf" in result.stderr

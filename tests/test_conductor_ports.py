"""The conductor's bus ports: a request made off the game's thread (work prepared ahead) fails
at once instead of retrying, and leaves no retry note for the ply's faults."""

from __future__ import annotations

import threading

import chess

from schemas.messages import PlanRequest
from services.common.bus import BusOptions, Service
from services.conductor.adapter import BusPorts, EngineSettings
from services.conductor.loop import GameFault


def test_a_request_off_the_game_thread_is_not_retried(bus_endpoint: str) -> None:
    with Service("conductor", BusOptions(connect=(bus_endpoint,))) as service:
        slept: list[float] = []
        ports = BusPorts(service, EngineSettings(), retry_window_s=60.0, sleep=slept.append)
        request = PlanRequest(fen=chess.STARTING_FEN, move_uci="e2e4", discard_slot=0)
        errors: list[str] = []

        def ahead() -> None:
            try:
                ports.plan(request)
            except GameFault as exc:
                errors.append(str(exc))

        helper = threading.Thread(target=ahead)
        helper.start()
        helper.join(timeout=30.0)
        assert not helper.is_alive()
        # No planner on this bus: one try, no backoff, nothing noted.
        assert len(errors) == 1 and "no service answers" in errors[0], errors
        assert slept == [] and ports.notes() == []

"""The page's rules without a server: token, Origin, message shape, floods, the seat, and
whether an action fits the game the page was shown (services/webplay/core.py)."""

from __future__ import annotations

import chess
import pytest

from schemas.messages import GameView
from services.common.refusal import Refused
from services.conductor.human_desk import action_line
from services.webplay import core


def view(**changes: object) -> GameView:
    base: dict[str, object] = {
        "game_id": "g1",
        "seq": 1,
        "fen": chess.STARTING_FEN,
        "ply": 0,
        "white": "human",
        "black": "robot",
        "start_fen": chess.STARTING_FEN,
        "activity": "waiting_for_you",
    }
    base.update(changes)
    return GameView(**base)  # type: ignore[arg-type]


def refused(code: str, fn: object, *args: object) -> str:
    with pytest.raises(Refused) as info:
        fn(*args)  # type: ignore[operator]
    assert info.value.code == code, info.value.message
    return info.value.message


def test_origin_and_token() -> None:
    allowed = core.allowed_origins("127.0.0.1", 8080)
    core.check_origin("http://localhost:8080", allowed)
    assert "evil.example" in refused(
        "bad_origin", core.check_origin, "http://evil.example", allowed
    )
    refused("bad_origin", core.check_origin, "http://127.0.0.1:8081", allowed)
    refused("no_origin", core.check_origin, None, allowed)
    core.check_token("s3cret", "s3cret")
    refused("no_token", core.check_token, None, "s3cret")
    refused("no_token", core.check_token, 7, "s3cret")
    refused("bad_token", core.check_token, "guess", "s3cret")


@pytest.mark.parametrize(
    ("text", "code"),
    [
        ("{oops", "bad_json"),
        ("[]", "bad_message"),
        ('{"type": "shout"}', "bad_message"),
        ('{"type": "action", "action": "castle", "game_id": "g1", "ply": 0}', "bad_message"),
        (
            '{"type": "action", "action": "move", "game_id": "", "ply": 0, "move": "e4"}',
            "bad_message",
        ),
        (
            '{"type": "action", "action": "move", "game_id": "g1", "ply": true, "move": "e4"}',
            "bad_message",
        ),
        ('{"type": "action", "action": "move", "game_id": "g1", "ply": 0}', "bad_message"),
        (
            '{"type": "action", "action": "move", "game_id": "g1", "ply": 0, "move": "<script>"}',
            "bad_message",
        ),
        ('{"type": "hello", "pad": "' + "x" * 3000 + '"}', "bad_message"),
    ],
)
def test_malformed_messages_are_refused(text: str, code: str) -> None:
    refused(code, core.parse_message, text)


def test_an_action_must_fit_the_game_shown() -> None:
    msg = core.parse_message(
        '{"type": "action", "action": "move", "game_id": "g1", "ply": 0, '
        '"move": "e7e8q", "token": "t"}'
    )
    assert core.check_action(msg, view()).move == "e7e8q"
    refused("no_game", core.check_action, msg, None)
    refused("stale_game", core.check_action, msg, view(game_id="g2"))
    refused("stale_ply", core.check_action, msg, view(ply=3))
    refused("not_your_turn", core.check_action, msg, view(activity="thinking"))
    black_to_move = chess.Board()
    black_to_move.push_san("e4")
    assert "robot's turn" in refused(
        "not_your_turn", core.check_action, msg, view(fen=black_to_move.fen())
    )
    refused("not_your_turn", core.check_action, msg, view(result="0-1", activity="over"))


def test_a_flood_is_cut_to_the_bucket_and_refills() -> None:
    limit = core.RateLimit(burst=5, per_s=2)
    assert [limit.allow(0.0) for _ in range(8)] == [True] * 5 + [False] * 3
    assert limit.allow(0.5) and not limit.allow(0.5)


def test_one_tab_holds_the_move_and_passes_it_on() -> None:
    seats = core.Seats(idle_release_s=3600)
    assert seats.join("a", 0.0) and not seats.join("b", 1.0)
    seats.may_move("a", 2.0)
    assert "another tab" in refused("watching", seats.may_move, "b", 3.0)
    refused("no_token", seats.may_move, "c", 3.0)
    assert seats.leave("a") == "b"
    seats.may_move("b", 4.0)


def test_an_idle_holder_gives_the_seat_to_another_tab_after_an_hour() -> None:
    seats = core.Seats(idle_release_s=3600)
    seats.join("a", 0.0)
    seats.join("b", 10.0)
    refused("watching", seats.may_move, "b", 3599.0)
    seats.may_move("b", 3601.0)
    assert seats.holder == "b"
    refused("watching", seats.may_move, "a", 3602.0)


def test_actions_are_the_typed_lines_the_loop_knows() -> None:
    from schemas.messages import HumanAction

    def line(action: str, move: str = "") -> str:
        return action_line(
            HumanAction(
                game_id="g",
                ply=0,
                action=action,  # type: ignore[arg-type]
                move=move,
            )
        )

    assert [
        line("move", "e4"),
        line("draw_claim"),
        line("draw_claim", "Nf3"),
        line("draw_offer", "e4"),
        line("resign"),
    ] == ["e4", "draw", "draw Nf3", "offer e4", "resign"]

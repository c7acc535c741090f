"""What the player's page may do, decided without the bus or the web server (pure, clock
injected): the token, the socket's Origin, the shape of a message, floods, which tab holds the
move, and whether an action fits the game the page was last shown.

A tab that gives the token printed at start may move; one tab at a time holds the move (the
first with the token), every other tab watches. The seat passes on when its tab closes, or
when it has sent nothing for `idle_release_s` and another tab with the token asks to move.
"""

from __future__ import annotations

import json
import re
import secrets
from dataclasses import dataclass, field
from typing import Any, Literal

from schemas.messages import GameView, HumanAction, HumanActionKind
from services.common.refusal import Refused

MAX_MESSAGE_BYTES = 2048
"""A page's message is a few dozen bytes; anything larger is refused unread."""
MOVE_TEXT = re.compile(r"^(?:[a-h][1-8][a-h][1-8][qrbn]?|[NBRQKa-hO1-8x=+#\-]{2,10})$")
"""UCI, or the characters SAN uses (the conductor parses it; this only bounds what is sent)."""
ACTIONS: tuple[HumanActionKind, ...] = ("move", "draw_claim", "draw_offer", "resign")
IDLE_RELEASE_S = 3600.0
"""A tab holding the move that sent nothing for this long gives it up to another tab."""


def new_token() -> str:
    """The secret the URL carries: 128 bits, URL-safe."""
    return secrets.token_urlsafe(16)


def allowed_origins(host: str, port: int) -> frozenset[str]:
    """The Origins of pages this server itself served (loopback has two names)."""
    names = {host}
    if host in ("127.0.0.1", "localhost"):
        names |= {"127.0.0.1", "localhost"}
    return frozenset(f"http://{name}:{port}" for name in names)


def check_origin(origin: str | None, allowed: frozenset[str]) -> None:
    """Refused unless the socket was opened by a page of this server (a browser always sends
    Origin with a WebSocket; another site's page sends its own)."""
    if not origin:
        raise Refused(
            "no_origin", "the socket has no Origin header: open the page this server printed"
        )
    if origin not in allowed:
        raise Refused(
            "bad_origin",
            f"a page from {origin} may not use this game (only {', '.join(sorted(allowed))})",
        )


def check_token(given: object, token: str) -> None:
    """Refused unless `given` is the token printed at start (compared in constant time)."""
    if not isinstance(given, str) or not given:
        raise Refused("no_token", "no token: open the URL with ?token= that chessbot printed")
    if not secrets.compare_digest(given.encode(), token.encode()):
        raise Refused("bad_token", "wrong token: open the URL that chessbot printed")


@dataclass(frozen=True)
class ClientMessage:
    """One message from a page: `hello` (which tab, with its token), or an `action`."""

    type: Literal["hello", "action"]
    token: object = None
    game_id: str = ""
    ply: int = -1
    action: HumanActionKind = "move"
    move: str = ""


def parse_message(text: str | bytes) -> ClientMessage:
    """A page's message; Refused `bad_json` / `bad_message` naming what is wrong."""
    if len(text) > MAX_MESSAGE_BYTES:
        raise Refused("bad_message", f"message of {len(text)} bytes; at most {MAX_MESSAGE_BYTES}")
    try:
        raw: Any = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise Refused("bad_json", f"not JSON: {exc}") from None
    if not isinstance(raw, dict):
        raise Refused("bad_message", 'a message is a JSON object with a "type"')
    kind = raw.get("type")
    if kind == "hello":
        return ClientMessage("hello", token=raw.get("token"))
    if kind != "action":
        raise Refused("bad_message", f"type {kind!r} is not hello or action")
    return _action(raw)


def _action(raw: dict[str, Any]) -> ClientMessage:
    """An `action` message's fields, checked."""
    action, game_id, ply, move = (
        raw.get("action"),
        raw.get("game_id"),
        raw.get("ply"),
        raw.get("move", ""),
    )
    if action not in ACTIONS:
        raise Refused("bad_message", f"action {action!r} is not one of {', '.join(ACTIONS)}")
    if not isinstance(game_id, str) or not game_id:
        raise Refused("bad_message", "game_id must be the id of the game the page shows")
    if isinstance(ply, bool) or not isinstance(ply, int) or ply < 0:
        raise Refused("bad_message", f"ply must be a whole number >= 0, got {ply!r}")
    if not isinstance(move, str):
        raise Refused("bad_message", f"move must be text, got {move!r}")
    move = move.strip()
    if move and not MOVE_TEXT.match(move):
        raise Refused("bad_message", f"move {move[:20]!r} is neither UCI (e2e4, e7e8q) nor SAN")
    if action == "move" and not move:
        raise Refused("bad_message", "a move action needs a move")
    return ClientMessage(
        "action", token=raw.get("token"), game_id=game_id, ply=ply, action=action, move=move
    )


def check_action(msg: ClientMessage, view: GameView | None) -> HumanAction:
    """The bus action for a page's action, if it fits the game as last shown: Refused
    `no_game`, `stale_game`, `stale_ply` or `not_your_turn` otherwise. The conductor checks
    it again (the game may have moved on meanwhile) and decides whether the move is legal."""
    if view is None:
        raise Refused("no_game", "no game is being played yet")
    if msg.game_id != view.game_id:
        raise Refused(
            "stale_game", f"game {msg.game_id!r} is over or was never played here: reload the page"
        )
    if msg.ply != view.ply:
        raise Refused("stale_ply", f"the page showed ply {msg.ply}, the game is at ply {view.ply}")
    mover = "white" if view.fen.split()[1] == "w" else "black"
    if view.result != "*" or view.activity == "over":
        raise Refused("not_your_turn", f"the game is over ({view.result})")
    if (view.white if mover == "white" else view.black) != "human":
        raise Refused("not_your_turn", f"it is the robot's turn ({mover} to move)")
    if view.activity != "waiting_for_you":
        raise Refused(
            "not_your_turn",
            f"your move is being made: the robot side is {view.activity.replace('_', ' ')}",
        )
    return HumanAction(game_id=msg.game_id, ply=msg.ply, action=msg.action, move=msg.move)


@dataclass
class RateLimit:
    """A token bucket per socket: `burst` messages at once, `per_s` a second after that."""

    burst: float = 10.0
    per_s: float = 2.0
    _level: float = -1.0
    _at: float = 0.0

    def allow(self, now_s: float) -> bool:
        """Whether a message arriving at `now_s` may be handled (False: refuse it)."""
        if self._level < 0:
            self._level, self._at = self.burst, now_s
        self._level = min(self.burst, self._level + (now_s - self._at) * self.per_s)
        self._at = now_s
        if self._level < 1.0:
            return False
        self._level -= 1.0
        return True


@dataclass
class Seats:
    """Which tab holds the move; every other tab watches."""

    idle_release_s: float = IDLE_RELEASE_S
    holder: str | None = None
    _authed: dict[str, float] = field(default_factory=dict)
    """Tab -> when it last sent something, for the tabs that gave the token (in join order)."""

    def join(self, tab: str, now_s: float) -> bool:
        """A tab gave the token; True when it holds the move."""
        self._authed.setdefault(tab, now_s)
        if self.holder is None:
            self.holder = tab
        return self.holder == tab

    def leave(self, tab: str) -> str | None:
        """A tab closed; the tab the seat passed to, if it passed."""
        self._authed.pop(tab, None)
        if self.holder != tab:
            return None
        self.holder = next(iter(self._authed), None)
        return self.holder

    def seen(self, tab: str, now_s: float) -> None:
        if tab in self._authed:
            self._authed[tab] = now_s

    def may_move(self, tab: str, now_s: float) -> None:
        """Refused `watching` unless `tab` holds the move (or takes it from an idle holder)."""
        if tab not in self._authed:
            raise Refused("no_token", "this tab has not given the token: it only watches")
        if self.holder is not None and self.holder != tab:
            idle = now_s - self._authed.get(self.holder, now_s)
            if idle < self.idle_release_s:
                raise Refused(
                    "watching",
                    "another tab holds the move; this one watches (close that tab to move here)",
                )
        self.holder = tab
        self._authed[tab] = now_s

"""The human's side of the game on the bus, for a page (services/webplay): the conductor
publishes the game's view (`game/view`) and the camera image it confirmed the last ply with
(`game/camera`), and answers the human's actions (`game/human_action`).

An action is exactly a typed line: it goes to the game loop's human input, which checks it as
it checks a typed move, and the query is answered with the loop's verdict: OkReply when the
move (or resignation, or claim) was taken, ErrorReply `refused` with the reason otherwise.
Actions that cannot be for the game as it stands (another game, an old ply, not the human's
turn) are refused here at once, without reaching the loop.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable

import chess
import zenoh

from schemas.codec import Message, MessageError
from schemas.keys import Routes
from schemas.messages import Activity, ErrorReply, GameView, HumanAction, Image, OkReply
from services.common.bus import Service

log = logging.getLogger(__name__)

WAIT_STEP_S = 0.25
"""How often a wait for the human's action looks at the clock (a flag falls while waiting)."""


def action_line(action: HumanAction) -> str:
    """The typed line an action stands for (the loop's grammar: MOVE, draw [MOVE], offer MOVE,
    resign)."""
    move = action.move.strip()
    if action.action == "move":
        return move
    if action.action == "draw_claim":
        return f"draw {move}".strip()
    if action.action == "draw_offer":
        return f"offer {move}".strip()
    return "resign"


class BusHumanDesk:
    """Human input from `game/human_action` and the game's view out on `game/view`."""

    def __init__(
        self, service: Service, game_id: str, *, view: Callable[[Activity, str, int], GameView]
    ):
        self.service = service
        self.game_id = game_id
        self._view = view
        """(activity, detail, seq) -> the view now (the session builds it from the game)."""
        self.out_of_time: Callable[[], bool] = lambda: False
        """True once the human to move has run out of time (the wait then ends)."""
        self._lock = threading.Lock()
        self._awaiting: int | None = None
        """The ply whose move the loop waits for (None: no human move is asked for now)."""
        self._actions: queue.Queue[tuple[HumanAction, zenoh.Query]] = queue.Queue()
        self._current: zenoh.Query | None = None
        """The query whose action the loop is checking now."""
        self._seq = time.time_ns() // 1_000_000
        """Views count up from the start's wall time in ms: a resumed conductor's views still
        come after the ones before its restart."""
        self._activity: Activity = "starting"
        self._detail = ""
        self._key = service.key(Routes.GAME_HUMAN_ACTION)
        self._queryable = service.session.declare_queryable(self._key, self._on_query)

    # --- the view -------------------------------------------------------------------------

    def show(self, activity: Activity | None = None, detail: str | None = None) -> None:
        """Publish the view (with a new activity, or the current one)."""
        with self._lock:
            if activity is not None:
                self._activity, self._detail = activity, detail or ""
            elif detail is not None:
                self._detail = detail
            self._seq += 1
            view = self._view(self._activity, self._detail, self._seq)
        self.service.publish(Routes.GAME_VIEW, view)

    def on_activity(self, activity: Activity, detail: str) -> None:
        """The loop's activity hook."""
        self.show(activity, detail)

    def camera(self, image: Image) -> None:
        """The image the last ply was confirmed with."""
        self.service.publish(Routes.GAME_CAMERA, image)

    # --- the human's actions --------------------------------------------------------------

    def _on_query(self, query: zenoh.Query) -> None:
        """Zenoh's thread: decode, refuse what cannot be for this move, queue the rest."""
        try:
            payload = query.payload
            action = HumanAction.from_wire(payload.to_bytes() if payload is not None else b"")
        except MessageError as exc:
            self._reply(
                query, ErrorReply(code="bad_request", message=str(exc), service="conductor")
            )
            return
        with self._lock:
            refusal = self._refusal(action)
            if refusal is None:
                self._actions.put((action, query))
                return
        self._reply(query, ErrorReply(code=refusal[0], message=refusal[1], service="conductor"))

    def _refusal(self, action: HumanAction) -> tuple[str, str] | None:
        if action.game_id != self.game_id:
            return "stale_game", (
                f"game {action.game_id!r} is not the game being played "
                f"({self.game_id}): reload the page"
            )
        if self._awaiting is None:
            return "not_your_turn", (
                "no human move is asked for now (the robot side is "
                f"{self._activity.replace('_', ' ')})"
            )
        if action.ply != self._awaiting:
            return "stale_ply", (
                f"the move was made at ply {action.ply}, the game is at ply "
                f"{self._awaiting}: reload the page"
            )
        return None

    def human_input(self, board: chess.Board, prompt: str) -> str:
        """The loop's HumanInput: wait for an action for this ply; its typed line. Returns ""
        once the human's clock has run out (the loop then sees the flag)."""
        ply = len(board.move_stack)
        with self._lock:
            self._awaiting = ply
        while True:
            if self.out_of_time():
                with self._lock:
                    self._awaiting = None
                return ""
            try:
                action, query = self._actions.get(timeout=WAIT_STEP_S)
            except queue.Empty:
                continue
            with self._lock:
                refusal = self._refusal(action)
                if refusal is None:
                    self._current = query
            if refusal is not None:
                self._reply(
                    query, ErrorReply(code=refusal[0], message=refusal[1], service="conductor")
                )
                continue
            return action_line(action)

    def fix_board(self, _board: chess.Board, prompt: str) -> str:
        """A board the human's move left wrong: the page has no pieces to put right, so the
        game stops there (resumable with --resume once the board is right)."""
        self.show("halted", prompt.split(": put the pieces right")[0])
        return "stop"

    def refused(self, text: str) -> None:
        """The loop refused the current action (its text starts `refused: `)."""
        query, self._current = self._current, None
        reason = text.removeprefix("refused: ")
        if query is not None:
            self._reply(query, ErrorReply(code="refused", message=reason, service="conductor"))
        self.show(detail=f"refused: {reason}")

    def accepted(self, text: str) -> None:
        """The loop took the current action: no further action until it asks again."""
        with self._lock:
            query, self._current, self._awaiting = self._current, None, None
        if query is not None:
            self._reply(query, OkReply(detail=text, stamp_s=time.time()))

    def close(self) -> None:
        """Refuse what still waits and stop answering."""
        with self._lock:
            self._awaiting = None
        while True:
            try:
                _, query = self._actions.get_nowait()
            except queue.Empty:
                break
            self._reply(
                query,
                ErrorReply(code="not_your_turn", message="the game is over", service="conductor"),
            )
        with contextlib.suppress(zenoh.ZError):
            self._queryable.undeclare()

    def _reply(self, query: zenoh.Query, message: Message) -> None:
        try:
            query.reply(self._key, message.to_wire(), express=True)
        except zenoh.ZError as exc:
            log.warning("conductor: could not answer a human action: %s", exc)
        finally:
            query.drop()

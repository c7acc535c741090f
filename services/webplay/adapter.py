"""The player's page on the bus: an aiohttp server for the page and its WebSocket, fed by the
conductor's `game/view` and `game/camera` and vision's `vision/overlay`; a page's action goes
to the conductor's `game/human_action` and its answer comes back to the page.

Each socket holds only itself, its rate limit and its seat: the game keeps no state for a page,
so a reload, a second tab, or a page closed and reopened later all show the same game.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import itertools
import json
import logging
import time
from pathlib import Path
from typing import Any

import cv2
import zenoh
from aiohttp import WSMsgType, web

from schemas.codec import Message, MessageError
from schemas.keys import Routes
from schemas.messages import GameView, HumanAction, Image, OkReply
from services.common import image_codec
from services.common.bus import BusError, Service
from services.common.refusal import Refused
from services.webplay import core

log = logging.getLogger(__name__)
STATIC = Path(__file__).resolve().parent / "static"
ACTION_TIMEOUT_S = 10.0
"""The conductor answers an action as soon as its loop has checked it."""


def png_b64(image: Image) -> str:
    """A camera frame as base64 PNG (the page shows it as is)."""
    pixels = image_codec.decode(image)
    if pixels.ndim == 3:
        pixels = cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR)
    ok, data = cv2.imencode(".png", pixels)
    if not ok:
        raise ValueError("PNG encoding failed")
    return base64.b64encode(data.tobytes()).decode("ascii")


class WebPlay:
    """The server: the latest view and images, the sockets, the seat."""

    def __init__(
        self,
        service: Service,
        *,
        token: str,
        host: str,
        port: int,
        rerun_url: str = "",
        idle_release_s: float = core.IDLE_RELEASE_S,
    ):
        self.service = service
        self.token = token
        self.origins = core.allowed_origins(host, port)
        self.rerun_url = rerun_url
        self.seats = core.Seats(idle_release_s=idle_release_s)
        self.view: GameView | None = None
        self.images: dict[str, str] = {}
        """`camera` / `overlay` -> its latest frame as base64 PNG."""
        self.sockets: dict[str, web.WebSocketResponse] = {}
        self._ids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._subscribers: list[Any] = []
        self._sending: set[asyncio.Future[None]] = set()

    # --- the bus --------------------------------------------------------------------------

    def subscribe(self, loop: asyncio.AbstractEventLoop) -> None:
        """Follow the game: each publication is handed to the event loop."""
        self._loop = loop
        for route, handler in (
            (Routes.GAME_VIEW, self._on_view),
            (Routes.GAME_CAMERA, self._on_camera),
            (Routes.VISION_OVERLAY, self._on_overlay),
        ):
            self._subscribers.append(
                self.service.session.declare_subscriber(
                    self.service.key(route), self._bridge(route, handler)
                )
            )

    def _bridge(self, route: Routes, handler: Any) -> Any:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                message = route.value.reply.from_wire(sample.payload.to_bytes())
            except MessageError as exc:
                log.warning("webplay: %s: %s", route.value.pattern, exc)
                return
            if self._loop is not None:
                self._loop.call_soon_threadsafe(handler, message)

        return on_sample

    def _on_view(self, view: Message) -> None:
        assert isinstance(view, GameView)
        old = self.view
        if old is not None and old.game_id == view.game_id and view.seq <= old.seq:
            return  # an older view overtaken on the way
        if old is not None and old.game_id != view.game_id:
            self.images.clear()
        self.view = view
        self._broadcast({"type": "view", "view": json.loads(view.to_json())})

    def _on_camera(self, image: Message) -> None:
        self._on_image("camera", image)

    def _on_overlay(self, image: Message) -> None:
        self._on_image("overlay", image)

    def _on_image(self, kind: str, image: Message) -> None:
        assert isinstance(image, Image)
        try:
            self.images[kind] = png_b64(image)
        except (Refused, ValueError) as exc:
            log.warning("webplay: %s image: %s", kind, getattr(exc, "message", exc))
            return
        self._broadcast({"type": "image", "kind": kind, "png_b64": self.images[kind]})

    def _broadcast(self, message: dict[str, Any]) -> None:
        text = json.dumps(message)
        for ws in list(self.sockets.values()):
            if not ws.closed:
                task = asyncio.ensure_future(self._send(ws, text))
                self._sending.add(task)
                task.add_done_callback(self._sending.discard)

    @staticmethod
    async def _send(ws: web.WebSocketResponse, text: str) -> None:
        with contextlib.suppress(ConnectionError, RuntimeError):
            await ws.send_str(text)  # a page gone meanwhile: its handler cleans up

    # --- the web --------------------------------------------------------------------------

    def app(self) -> web.Application:
        app = web.Application()
        app.router.add_get("/", self.index)
        app.router.add_get("/ws", self.socket)
        app.router.add_static("/static/", STATIC, follow_symlinks=False)
        return app

    async def index(self, _request: web.Request) -> web.StreamResponse:
        # The page reads its token from its own URL; it holds no secret of its own.
        return web.FileResponse(
            STATIC / "index.html",
            headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer"},
        )

    async def socket(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=30.0, max_msg_size=core.MAX_MESSAGE_BYTES * 4)
        await ws.prepare(request)
        try:
            core.check_origin(request.headers.get("Origin"), self.origins)
        except Refused as exc:
            await ws.send_json({"type": "refused", "code": exc.code, "reason": exc.message})
            await ws.close(code=4403, message=exc.code.encode())
            return ws
        tab = f"tab{next(self._ids)}"
        self.sockets[tab] = ws
        limit = core.RateLimit()
        try:
            await ws.send_json(
                {"type": "hello", "tab": tab, "role": "watcher", "rerun_url": self.rerun_url}
            )
            if self.view is not None:
                await ws.send_json({"type": "view", "view": json.loads(self.view.to_json())})
            for kind, data in list(self.images.items()):
                await ws.send_json({"type": "image", "kind": kind, "png_b64": data})
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    if msg.type == WSMsgType.BINARY:
                        await ws.send_json(
                            {
                                "type": "refused",
                                "code": "bad_message",
                                "reason": "binary frames are not understood",
                            }
                        )
                    continue
                if not limit.allow(time.monotonic()):
                    await ws.send_json(
                        {
                            "type": "refused",
                            "code": "rate_limited",
                            "reason": "too many messages: slow down",
                        }
                    )
                    continue
                await ws.send_json(await self.handle(tab, msg.data))
        finally:
            del self.sockets[tab]
            heir = self.seats.leave(tab)
            if heir is not None and heir in self.sockets:
                await self._send(
                    self.sockets[heir],
                    json.dumps(
                        {
                            "type": "role",
                            "role": "player",
                            "reason": "the tab that held the move closed",
                        }
                    ),
                )
        return ws

    async def handle(self, tab: str, text: str) -> dict[str, Any]:
        """One message from a tab; the answer to send it."""
        now = time.monotonic()
        try:
            msg = core.parse_message(text)
            core.check_token(msg.token, self.token)
            if msg.type == "hello":
                player = self.seats.join(tab, now)
                return {
                    "type": "role",
                    "role": "player" if player else "watcher",
                    "reason": "" if player else "another tab holds the move",
                }
            self.seats.may_move(tab, now)
            action = core.check_action(msg, self.view)
        except Refused as exc:
            return {"type": "refused", "code": exc.code, "reason": exc.message}
        return await self.forward(action)

    async def forward(self, action: HumanAction) -> dict[str, Any]:
        """The conductor's answer to an action."""
        try:
            reply = await asyncio.to_thread(
                self.service.request,
                Routes.GAME_HUMAN_ACTION,
                action,
                OkReply,
                timeout_s=ACTION_TIMEOUT_S,
            )
        except BusError as exc:
            reason = exc.reply.message if exc.reply is not None else str(exc)
            return {
                "type": "refused",
                "code": exc.code,
                "reason": reason,
                "action": action.action,
                "move": action.move,
            }
        return {
            "type": "accepted",
            "detail": reply.detail,
            "action": action.action,
            "move": action.move,
        }

    def close(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()
        self._subscribers.clear()

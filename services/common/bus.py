"""The Zenoh side of every service: config, liveliness, typed request/reply, clean shutdown.

Topology (FACTS.md): `run_all.sh` starts one rendezvous router (`python -m services.router`) on
the `--bus` endpoint; every service is a peer that connects to it and listens on an ephemeral
loopback port, with multicast scouting off, so nothing leaves 127.0.0.1 unless a config says so.

Queries are handed from Zenoh's callback threads to one queue that the service's own thread
drains (`Service.serve`), so handlers never run concurrently and may take as long as a motion.
"""

from __future__ import annotations

import argparse
import json
import logging
import queue
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, TypeVar

import zenoh

from schemas import keys
from schemas.codec import Message, MessageError, parse_wire
from schemas.messages import ErrorReply
from services.common.refusal import Refused

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
log = logging.getLogger("chessbot.bus")

R = TypeVar("R", bound=Message)


class BusError(RuntimeError):
    """A request got no valid reply: nobody answered, it timed out, or the reply was an error."""

    def __init__(self, message: str, *, code: str = "bus", reply: ErrorReply | None = None):
        super().__init__(message)
        self.code = code
        """`no_reply`, `timeout`, `bad_reply`, or the remote ErrorReply's code."""
        self.reply = reply
        """The remote ErrorReply, when there was one."""


@dataclass(frozen=True)
class BusOptions:
    """How a process joins the bus."""

    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    """Endpoints to connect to (the rendezvous router)."""
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    """Endpoints to listen on (ephemeral loopback by default)."""
    mode: str = "peer"
    """Zenoh mode: peer, client or router."""
    cell: str = keys.DEFAULT_CELL
    """Which board / arm pair this process serves."""
    config_file: str | None = None
    """A Zenoh JSON5 config that replaces the defaults (multi-machine set-ups)."""


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags every service takes to join the bus."""
    group = parser.add_argument_group("bus")
    group.add_argument("--bus", default=DEFAULT_ENDPOINT,
                       help="Zenoh endpoint of the rendezvous router (default %(default)s)")
    group.add_argument("--listen", action="append", default=None,
                       help="endpoint to listen on (repeatable; default tcp/127.0.0.1:0)")
    group.add_argument("--mode", choices=("peer", "client", "router"), default="peer")
    group.add_argument("--cell", default=keys.DEFAULT_CELL, help="cell id (board + arm pair)")
    group.add_argument("--zenoh-config", default=None,
                       help="Zenoh JSON5 config file; replaces the loopback defaults")


def options_from_args(args: argparse.Namespace) -> BusOptions:
    """BusOptions from the flags of add_bus_arguments."""
    return BusOptions(
        connect=(args.bus,) if args.bus else (),
        listen=tuple(args.listen) if args.listen else ("tcp/127.0.0.1:0",),
        mode=args.mode,
        cell=keys.check_cell(args.cell),
        config_file=args.zenoh_config,
    )


def zenoh_config(options: BusOptions) -> zenoh.Config:
    """A Zenoh config for loopback without multicast, or the given config file."""
    if options.config_file:
        return zenoh.Config.from_file(options.config_file)
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(options.mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(options.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(options.connect)))
    if options.mode != "router":
        # Keep retrying a router that is not up yet instead of failing at start-up.
        conf.insert_json5("connect/timeout_ms", "-1")
        conf.insert_json5("connect/exit_on_failure", "false")
    return conf


def open_session(options: BusOptions, *, connect_timeout_s: float = 10.0) -> zenoh.Session:
    """Open a Zenoh session; when it connects somewhere, wait (bounded) until it has.

    With `connect/timeout_ms -1` the connection is made in the background, and a session used
    before it is up sees an empty bus. A router that is not up within the timeout is not an
    error here: the session keeps retrying, and requests fail with a clear `no_reply`.
    """
    session = zenoh.open(zenoh_config(options))
    if options.connect and options.mode != "router" and not options.config_file:
        deadline = time.monotonic() + connect_timeout_s
        while time.monotonic() < deadline:
            info = session.info
            if list(info.routers_zid()) or list(info.peers_zid()):
                break
            time.sleep(0.01)
    return session


def request(session: zenoh.Session, key: str, payload: Message, reply_type: type[R], *,
            timeout_s: float) -> R:
    """Send a query and return the first reply, decoded; raise BusError on anything else.

    Waits (within timeout_s) until a queryable matches the key: a session that has just joined
    may not have heard the router's declarations yet, and a query sent then finds nobody.
    """
    started = time.monotonic()
    querier = session.declare_querier(key, timeout=timeout_s)
    try:
        while not _matching(querier):
            if time.monotonic() - started >= min(timeout_s, 5.0):
                raise BusError(f"{key}: no service answers (is it running?)", code="no_reply")
            time.sleep(0.01)
        replies = list(querier.get(payload=payload.to_wire()))
    finally:
        querier.undeclare()
    for reply in replies:
        ok = reply.ok
        if ok is None:
            err = reply.err
            text = err.payload.to_string() if err is not None else "unknown"
            raise BusError(f"{key}: the bus returned an error: {text}", code="bad_reply")
        try:
            # Parsed once: the kind says whether it is an error, the same object is decoded.
            raw, binary = parse_wire(ok.payload.to_bytes(), reply_type.KIND)
            if isinstance(raw, dict) and raw.get("kind") == ErrorReply.KIND:
                error = ErrorReply.from_dict(raw)
                raise BusError(f"{error.service or key}: {error.message}", code=error.code,
                               reply=error)
            return reply_type.from_dict(raw, binary=binary)
        except MessageError as exc:
            raise BusError(f"{key}: malformed reply: {exc}", code="bad_reply") from None
    raise BusError(f"{key}: no reply within {timeout_s:.1f} s", code="timeout")


def _matching(querier: zenoh.Querier) -> bool:
    status: Any = querier.matching_status
    return bool(getattr(status, "matching", status))


def wait_for_services(session: zenoh.Session, cell: str, names: list[str], *,
                      timeout_s: float) -> None:
    """Block until every named service has a liveliness token; raise BusError naming the absent."""
    deadline = time.monotonic() + timeout_s
    missing = set(names)
    while True:
        missing = set(names) - alive_services(session, cell)
        if not missing or time.monotonic() >= deadline:
            break
        time.sleep(0.1)
    if missing:
        raise BusError(f"services not alive after {timeout_s:.0f} s: {', '.join(sorted(missing))}",
                       code="timeout")


def alive_services(session: zenoh.Session, cell: str) -> set[str]:
    """Names of the services whose liveliness token is on the bus now."""
    names: set[str] = set()
    for reply in session.liveliness().get(keys.wildcard(keys.Routes.ALIVE, cell), timeout=1.0):
        if reply.ok is not None:
            parsed = keys.parse(str(reply.ok.key_expr))
            if parsed.service:
                names.add(parsed.service)
    return names


Handler = Callable[[Any], Message]


@dataclass
class _Pending:
    query: zenoh.Query
    handler: Handler
    request_type: type[Message]
    key: str
    received: float = field(default_factory=time.monotonic)


class Service:
    """A named bus participant: liveliness token, typed queryables, one worker thread.

    Use as a context manager; `serve()` runs handlers until `stop()` (or SIGINT/SIGTERM when
    `install_signal_handlers()` was called).
    """

    def __init__(self, name: str, options: BusOptions):
        self.name = name
        self.options = options
        self.cell = options.cell
        self.session = open_session(options)
        self._stopping = threading.Event()
        self._queue: queue.Queue[_Pending] = queue.Queue()
        self._declared: list[Any] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._token: zenoh.LivelinessToken | None = None

    def __enter__(self) -> Service:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def key(self, route: keys.Routes, *, arm: str | None = None) -> str:
        """The key of a route in this service's cell."""
        return keys.build(route, self.cell, arm=arm)

    def serve_route(self, route: keys.Routes, handler: Handler, *, arm: str | None = None) -> None:
        """Answer queries on a route; the handler gets the decoded request, returns the reply."""
        request_type = route.value.request
        if request_type is None:
            raise ValueError(f"{route.name} is a publication, not a query route")
        key = self.key(route, arm=arm)

        def enqueue(query: zenoh.Query) -> None:
            self._queue.put(_Pending(query, handler, request_type, key))

        self._declared.append(self.session.declare_queryable(key, enqueue))

    def publish(self, route: keys.Routes, message: Message, *, arm: str | None = None) -> None:
        """Publish a message on a publication route."""
        key = self.key(route, arm=arm)
        pub = self._publishers.get(key)
        if pub is None:
            pub = self.session.declare_publisher(key)
            self._publishers[key] = pub
        pub.put(message.to_wire())

    def request(self, route: keys.Routes, payload: Message, reply_type: type[R], *,
                timeout_s: float, arm: str | None = None) -> R:
        """Query another service on a route; returns its reply, typed by `reply_type` (the
        route's reply type: TypeError otherwise), or raises BusError."""
        if reply_type is not route.value.reply:
            raise TypeError(f"{route.name} replies {route.value.reply.__name__}, "
                            f"not {reply_type.__name__}")
        return request(self.session, self.key(route, arm=arm), payload, reply_type,
                       timeout_s=timeout_s)

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM stop serve() after the handler in progress."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self.stop())

    def run(self, *, tick: Callable[[], None] | None = None, tick_period_s: float = 0.1) -> None:
        """A service's main loop: serve() until SIGINT or SIGTERM."""
        self.install_signal_handlers()
        self.serve(tick=tick, tick_period_s=tick_period_s)

    def stop(self) -> None:
        """Ask serve() to return."""
        self._stopping.set()

    @property
    def stopping(self) -> bool:
        """True once stop() was called."""
        return self._stopping.is_set()

    def serve(self, *, tick: Callable[[], None] | None = None, tick_period_s: float = 0.1) -> None:
        """Announce liveliness, then run handlers in this thread until stop(); call `tick`
        about every tick_period_s. The token comes only now, once every route is declared, so
        a peer that sees it can use them."""
        self.announce()
        next_tick = time.monotonic()
        while not self._stopping.is_set():
            timeout = max(0.0, next_tick - time.monotonic()) if tick else 0.2
            try:
                pending = self._queue.get(timeout=min(timeout, 0.2))
            except queue.Empty:
                pending = None
            if pending is not None:
                self._answer(pending)
            if tick and time.monotonic() >= next_tick:
                tick()
                next_tick = time.monotonic() + tick_period_s

    def announce(self) -> None:
        """Declare this service's liveliness token (idempotent)."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(
                keys.build(keys.Routes.ALIVE, self.cell, service=self.name))

    def _answer(self, pending: _Pending) -> None:
        reply: Message
        try:
            payload = pending.query.payload
            data = payload.to_bytes() if payload is not None else b""
            request_msg = pending.request_type.from_wire(data)
            reply = pending.handler(request_msg)
        except MessageError as exc:
            reply = ErrorReply(code="bad_request", message=str(exc), service=self.name)
        except Refused as exc:
            reply = ErrorReply(code=exc.code, message=exc.message, service=self.name)
        except Exception as exc:
            log.exception("%s: handler for %s failed", self.name, pending.key)
            reply = ErrorReply(code="internal", message=f"{type(exc).__name__}: {exc}",
                               service=self.name)
        try:
            pending.query.reply(pending.key, reply.to_wire())
        except zenoh.ZError as exc:
            log.warning("%s: could not reply on %s: %s", self.name, pending.key, exc)
        finally:
            pending.query.drop()

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        self._stopping.set()
        if self.session.is_closed():
            return
        for entity in self._declared:
            entity.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()
        if self._token is not None:
            self._token.undeclare()
        self.session.close()


@contextmanager
def client_session(options: BusOptions) -> Iterator[zenoh.Session]:
    """A plain session for tools and tests that only send requests."""
    session = open_session(options)
    try:
        yield session
    finally:
        session.close()

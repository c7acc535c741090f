"""The Zenoh side of every service: config, liveliness, typed request/reply, clean shutdown.

Topology (docs/ARCHITECTURE.md, *Processes*): the orchestrator starts one rendezvous router
(`python -m services.router`) on the `--bus` endpoint; every service is a peer that connects
to it and listens on an ephemeral loopback port, with multicast scouting off, so nothing
leaves 127.0.0.1 unless a config says so.

Queries are handed from Zenoh's callback threads to one queue that the service's own thread
drains (`Service.serve`), so handlers never run concurrently and may take as long as a motion.
Work that the requester need not wait for (Rerun logging) is handed to `Service.after_reply`
and runs on that same thread once the reply has gone.

Deadlines (docs/BUS_WIRE.md): a request's `timeout_s` is the longest the requester waits for
its reply *or for the next progress*: a handler that works long (a reset through a lossy link,
command after command) calls `Service.progress(step_s)` as it starts each step, and the
requester's deadline moves to at least `next_reply_within_s` after each `Progress` it gets. So
the deadline follows the work that is really being done, and a service that stops working is
still given up on after `timeout_s` of silence.

Pools (schemas/keys.py): a vision, planner or solver started with `--replica ID` answers every
cell, and a client's requests on pooled routes go round-robin over the replicas whose liveliness
tokens it sees, the next one taking over when one is gone (`ReplicaPool`). Zenoh alone would
give every query to the same replica (a complete queryable) or to all of them (an incomplete
one), so the spreading is the client's.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
import signal
import threading
import time
import zlib
from collections import Counter, OrderedDict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import zenoh

from schemas import keys
from schemas.codec import Message, MessageError, kind_of
from schemas.messages import ErrorReply, Progress
from services.common import run_options
from services.common.refusal import Refused

DEFAULT_ENDPOINT = run_options.DEFAULT_ENDPOINT
log = logging.getLogger("chessbot.bus")

R = TypeVar("R", bound=Message)


QUERY_LIFETIME_S = 3600.0
"""The Zenoh-level timeout of every query: the most a request may last however often its
replier reports progress. The deadline that counts is the requester's own (`request`)."""
PROGRESS_MAX_BYTES = 4096
"""A Progress is short; a longer reply is an answer."""
PROGRESS_MARGIN_S = 1.0
"""Added to a step's bound when it is promised: the handler's own work between steps."""

LOST_CODES = ("no_reply", "timeout")
"""BusError codes that mean the service is gone (not that it refused the request)."""
POLL_S = 0.01
"""How often a wait for the router's connection, or for a service to match a query, looks."""
ALIVE_POLL_S = 0.1
"""How often `wait_for_services` asks again who is alive."""
LIVELINESS_TIMEOUT_S = 1.0
"""How long one liveliness query collects tokens."""
STOP_CHECK_S = 0.2
"""The longest a serving loop waits for work before it looks whether stop() was called."""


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
    replica: str | None = None
    """Pooled services: serve every cell as this replica (None: serve `cell` only)."""


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags every service takes to join the bus."""
    group = parser.add_argument_group("bus")
    run_options.add_bus_target_arguments(group, keys.DEFAULT_CELL)
    group.add_argument(
        "--listen",
        action="append",
        default=None,
        help="endpoint to listen on (repeatable; default tcp/127.0.0.1:0)",
    )
    group.add_argument("--mode", choices=("peer", "client", "router"), default="peer")


def add_replica_argument(parser: argparse.ArgumentParser) -> None:
    """The flag of the pooled services (vision, planner, solver): serve every cell."""
    parser.add_argument(
        "--replica",
        default=None,
        metavar="ID",
        help="serve every cell's requests as this replica of a pool (1-8 "
        "characters of a-z, 0-9); without it, serve --cell only",
    )


def options_from_args(args: argparse.Namespace) -> BusOptions:
    """BusOptions from the flags of add_bus_arguments (and add_replica_argument)."""
    replica = getattr(args, "replica", None)
    return BusOptions(
        connect=(args.bus,) if args.bus else (),
        listen=tuple(args.listen) if args.listen else ("tcp/127.0.0.1:0",),
        mode=args.mode,
        cell=keys.check_cell(args.cell),
        config_file=args.zenoh_config,
        replica=keys.check_replica(replica) if replica is not None else None,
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
            time.sleep(POLL_S)
    return session


class Queriers:
    """One querier per key for the life of a session, instead of one declared and
    undeclared per request (a declaration is a round of messages, slower under load). The
    least recently used are undeclared beyond MAX_KEPT (a pool's replica keys come and go)."""

    MAX_KEPT = 64

    def __init__(self, session: zenoh.Session):
        self.session = session
        self._lock = threading.Lock()
        self._kept: OrderedDict[str, zenoh.Querier] = OrderedDict()

    def get(self, key: str) -> zenoh.Querier:
        """The querier of a key (made on first use)."""
        with self._lock:
            querier = self._kept.pop(key, None)
            if querier is None:
                querier = _declare_querier(self.session, key)
            self._kept[key] = querier
            while len(self._kept) > self.MAX_KEPT:
                self._kept.popitem(last=False)[1].undeclare()
            return querier

    def kept(self) -> list[str]:
        """The keys with a querier now, least recently used first."""
        with self._lock:
            return list(self._kept)

    def close(self) -> None:
        """Undeclare them all (before the session closes)."""
        with self._lock:
            for querier in self._kept.values():
                querier.undeclare()
            self._kept.clear()


def _declare_querier(session: zenoh.Session, key: str) -> zenoh.Querier:
    # Express: a request and its reply are sent at once, never held back to fill a batch.
    # No consolidation: each Progress reaches the requester as it is sent (Zenoh's default
    # would hold every reply on the key back until the last).
    return session.declare_querier(
        key, timeout=QUERY_LIFETIME_S, express=True, consolidation=zenoh.ConsolidationMode.NONE
    )


def request(
    session: zenoh.Session,
    key: str,
    payload: Message,
    reply_type: type[R],
    *,
    timeout_s: float,
    match_wait_s: float = 5.0,
    queriers: Queriers | None = None,
) -> R:
    """Send a query and return its reply, decoded; raise BusError on anything else.

    The deadline is `timeout_s` after the query went out, moved on by each Progress reply to
    at least max(timeout_s, its next_reply_within_s) after it arrived (the module's
    "Deadlines"). Waits (within timeout_s and match_wait_s) until a queryable matches the key:
    a session that has just joined may not have heard the router's declarations yet, and a
    query sent then finds nobody. `queriers`: the session's kept queriers (else one is
    declared for this request alone).
    """
    started = time.monotonic()
    querier = queriers.get(key) if queriers is not None else _declare_querier(session, key)
    progress = 0
    try:
        while not _matching(querier):
            if time.monotonic() - started >= min(timeout_s, match_wait_s):
                raise BusError(f"{key}: no service answers (is it running?)", code="no_reply")
            time.sleep(POLL_S)
        replies: queue.SimpleQueue[zenoh.Reply | None] = queue.SimpleQueue()
        cancel = zenoh.CancellationToken()
        # Straight from Zenoh's thread into the queue (no Python thread between): as fast as
        # its channel, and unlike the channel it can be waited on with a deadline.
        querier.get(
            zenoh.handlers.Callback(replies.put, lambda: replies.put(None), indirect=False),
            payload=payload.to_wire(),
            cancellation_token=cancel,
        )
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                reply = replies.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                cancel.cancel()
                waited = f" ({progress} progress replies)" if progress else ""
                raise BusError(
                    f"{key}: no reply within {timeout_s:.1f} s{waited}", code="timeout"
                ) from None
            if reply is None:
                # The query ended without an answer: the replier left (killed, restarting).
                raise BusError(f"{key}: the service went away before it replied", code="no_reply")
            step = progress_of(reply)
            if step is None:
                return _decode_reply(key, reply, reply_type)
            progress += 1
            deadline = max(deadline, time.monotonic() + max(timeout_s, step.next_reply_within_s))
    finally:
        if queriers is None:
            querier.undeclare()


def progress_of(reply: zenoh.Reply) -> Progress | None:
    """The Progress a reply is, or None (an answer, an error). Cheap for an answer: a short
    scan of a short payload; only one that names the kind is parsed here."""
    ok = reply.ok
    if ok is None:
        return None
    data = ok.payload.to_bytes()
    if len(data) > PROGRESS_MAX_BYTES or b'"progress"' not in data:
        return None
    try:
        if kind_of(data) != Progress.KIND:
            return None
        return Progress.from_wire(data)
    except MessageError:
        return None


def _decode_reply(key: str, reply: zenoh.Reply, reply_type: type[R]) -> R:
    ok = reply.ok
    if ok is None:
        err = reply.err
        text = err.payload.to_string() if err is not None else "unknown"
        raise BusError(f"{key}: the bus returned an error: {text}", code="bad_reply")
    try:
        data = ok.payload.to_bytes()
        if reply_type is not ErrorReply and kind_of(data) == ErrorReply.KIND:
            error = ErrorReply.from_wire(data)
            raise BusError(f"{error.service or key}: {error.message}", code=error.code, reply=error)
        return reply_type.from_wire(data)
    except MessageError as exc:
        raise BusError(f"{key}: malformed reply: {exc}", code="bad_reply") from None


def _matching(querier: zenoh.Querier) -> bool:
    status: Any = querier.matching_status
    return bool(getattr(status, "matching", status))


def wait_for_services(
    session: zenoh.Session, cell: str, names: list[str], *, timeout_s: float
) -> None:
    """Block until every named service has a liveliness token; raise BusError naming the absent."""
    deadline = time.monotonic() + timeout_s
    missing = set(names)
    while True:
        missing = set(names) - alive_services(session, cell)
        if not missing or time.monotonic() >= deadline:
            break
        time.sleep(ALIVE_POLL_S)
    if missing:
        raise BusError(
            f"services not alive after {timeout_s:.0f} s: {', '.join(sorted(missing))}",
            code="timeout",
        )


def alive_services(session: zenoh.Session, cell: str) -> set[str]:
    """Names of the services that serve this cell now: the cell's own liveliness tokens, and
    the pooled services with at least one replica."""
    names: set[str] = set()
    for selector in (
        keys.wildcard(keys.Routes.ALIVE, cell),
        keys.wildcard(keys.Routes.REPLICA_ALIVE, keys.POOL_CELL),
    ):
        for reply in session.liveliness().get(selector, timeout=LIVELINESS_TIMEOUT_S):
            if reply.ok is not None:
                parsed = keys.parse(str(reply.ok.key_expr))
                if parsed.service:
                    names.add(parsed.service)
    return names


class ReplicaPool:
    """The live replicas of one pooled service, as its liveliness tokens come and go, and
    requests spread over them.

    Each request goes to the next replica in turn (the first one chosen by the cell, so that
    boards start spread). A replica that gives no reply (dead, or killed while it worked) is
    passed over for the next, each live replica at most once; a reply that is an error is the
    request's answer. With no replica on the bus, the request goes to the plain key (a
    service started for one cell, without --replica).
    """

    MATCH_WAIT_S = 0.5
    """A replica whose token is seen has declared its queryables before: no long wait."""

    def __init__(self, session: zenoh.Session, service: str, cell: str, queriers: Queriers):
        self.session = session
        self.queriers = queriers
        self.service = service
        self._lock = threading.Lock()
        self._live: set[str] = set()
        self._turn = zlib.crc32(cell.encode())
        self.answered: Counter[str] = Counter()
        """Replies per replica so far (the plain key counts as "")."""
        self._subscriber = session.liveliness().declare_subscriber(
            keys.replica_tokens(service), self._on_token, history=True
        )
        # The subscriber's history arrives in the background: the first request (a resumed
        # conductor's) must not see an empty or partial pool, so ask for the tokens once now.
        for reply in session.liveliness().get(
            keys.replica_tokens(service), timeout=self.MATCH_WAIT_S
        ):
            if reply.ok is not None:
                self._on_token(reply.ok)

    def _on_token(self, sample: zenoh.Sample) -> None:
        replica = keys.parse(str(sample.key_expr)).replica
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._live.add(str(replica))
            else:
                self._live.discard(str(replica))

    def live(self) -> list[str]:
        """The replicas seen alive now, in a fixed order."""
        with self._lock:
            return sorted(self._live)

    def order(self) -> list[str]:
        """The live replicas in the order this request tries them (advances the turn)."""
        live = self.live()
        if not live:
            return []
        with self._lock:
            start = self._turn % len(live)
            self._turn += 1
        return live[start:] + live[:start]

    def request(
        self,
        key: Callable[[str | None], str],
        payload: Message,
        reply_type: type[R],
        *,
        timeout_s: float,
    ) -> R:
        """Send to the replicas in turn until one replies; `key(replica)` is the request's key
        for a replica (None: the plain key)."""
        order = self.order()
        if not order:
            reply = request(
                self.session,
                key(None),
                payload,
                reply_type,
                timeout_s=timeout_s,
                queriers=self.queriers,
            )
            self.answered[""] += 1
            return reply
        lost: list[str] = []
        for replica in order:
            try:
                reply = request(
                    self.session,
                    key(replica),
                    payload,
                    reply_type,
                    timeout_s=timeout_s,
                    match_wait_s=self.MATCH_WAIT_S,
                    queriers=self.queriers,
                )
                self.answered[replica] += 1
                return reply
            except BusError as exc:
                if exc.code not in LOST_CODES:
                    raise
                log.warning(
                    "%s replica %s gave no reply (%s); trying the next", self.service, replica, exc
                )
                lost.append(f"{replica}: {exc}")
        raise BusError(f"{self.service}: no replica replied ({'; '.join(lost)})", code="no_reply")

    def close(self) -> None:
        """Stop following the tokens."""
        self._subscriber.undeclare()


Handler = Callable[[Any], Message]


CellHandler = Callable[[Any, str], Message]


@dataclass
class _Pending:
    query: zenoh.Query
    handler: Callable[[Any, str], Message]
    request_type: type[Message]
    key: str
    """The key the reply goes out on: the query's own key (a pool replica serves `*`)."""
    cell: str
    """The cell the request came from."""
    received: float = field(default_factory=time.monotonic)
    promised_until: float = float("-inf")
    """Until when the last Progress sent told the requester to wait (monotonic s)."""


class RequestCount:
    """A replica's answered requests, per cell, kept in `<dir>/<service>-<replica>.requests.json`
    after each one: a replica restarted by its supervisor goes on from its predecessor's
    count, and one killed loses only the request it was answering."""

    def __init__(self, path: Path):
        self.path = path
        try:
            raw = json.loads(path.read_text())
            self.by_cell: Counter[str] = Counter(
                {str(k): int(v) for k, v in dict(raw.get("by_cell", {})).items()}
            )
        except (OSError, ValueError, TypeError, AttributeError):
            self.by_cell = Counter()

    def add(self, cell: str) -> None:
        self.by_cell[cell] += 1
        body = {
            "requests": sum(self.by_cell.values()),
            "by_cell": dict(sorted(self.by_cell.items())),
        }
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            tmp.write_text(json.dumps(body) + "\n")
            os.replace(tmp, self.path)
        except OSError as exc:
            log.warning("request count %s: %s", self.path, exc)


class Service:
    """A named bus participant: liveliness token, typed queryables, one worker thread.

    Use as a context manager; `serve()` runs handlers until `stop()` (or SIGINT/SIGTERM when
    `install_signal_handlers()` was called). With `options.replica` it is a pool replica: its
    pooled routes answer every cell, and its token says which replica it is.
    """

    def __init__(self, name: str, options: BusOptions):
        self.name = name
        self.options = options
        self.cell = options.cell
        self.replica = options.replica
        self.session = open_session(options)
        self._queriers = Queriers(self.session)
        self._pools: dict[str, ReplicaPool] = {}
        self._stopping = threading.Event()
        self._queue: queue.Queue[_Pending] = queue.Queue()
        self._declared: list[Any] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._token: zenoh.LivelinessToken | None = None
        self._after: list[Callable[[], None]] = []
        self._answering = False
        counts = os.environ.get(run_options.REQUESTS_DIR_ENV)
        self._requests = (
            RequestCount(Path(counts) / f"{name}-{self.replica}.requests.json")
            if counts and self.replica is not None
            else None
        )
        self._current: _Pending | None = None
        """The request whose handler runs now (its Progress replies go to its query)."""
        self.progress_sent = 0
        """Progress replies sent so far (all requests)."""

    def __enter__(self) -> Service:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def key(self, route: keys.Routes, *, arm: str | None = None) -> str:
        """The key of a route in this service's cell."""
        return keys.build(route, self.cell, arm=arm)

    def serve_route(self, route: keys.Routes, handler: Handler, *, arm: str | None = None) -> None:
        """Answer queries on a route; the handler gets the decoded request, returns the reply."""
        self.serve_route_per_cell(route, lambda request, _cell: handler(request), arm=arm)

    def serve_route_per_cell(
        self, route: keys.Routes, handler: CellHandler, *, arm: str | None = None
    ) -> None:
        """Like serve_route, and the handler also gets the cell the request came from (a pool
        replica serves many: state kept per board, like vision's calibration, is per cell)."""
        request_type = route.value.request
        if request_type is None:
            raise ValueError(f"{route.name} is a publication, not a query route")
        if self.replica is None:
            key = self.key(route, arm=arm)
            cell = self.cell

            def enqueue(query: zenoh.Query) -> None:
                self._queue.put(_Pending(query, handler, request_type, key, cell))

            self._declared.append(self.session.declare_queryable(key, enqueue))
            return
        if route.value.pool is None:
            raise ValueError(f"{route.name} is not a pooled route: a replica cannot serve it")

        def enqueue_any(query: zenoh.Query) -> None:
            key = str(query.key_expr)
            try:
                cell = keys.parse(key).cell
            except keys.KeyGrammarError as exc:
                query.reply_err(
                    ErrorReply(code="bad_request", message=str(exc), service=self.name).to_wire()
                )
                query.drop()
                return
            self._queue.put(_Pending(query, handler, request_type, key, cell))

        # Complete: a plain query goes to one replica, not to all of them.
        for replica in (None, self.replica):
            self._declared.append(
                self.session.declare_queryable(
                    keys.build(route, keys.ANY_CELL, replica=replica), enqueue_any, complete=True
                )
            )

    def serve_route_at_once(self, route: keys.Routes, handler: Handler) -> None:
        """Answer a route on Zenoh's own thread, at once, even while this service's thread runs
        a long handler (a halt during a motion). The handler must be thread-safe and quick."""
        request_type = route.value.request
        if request_type is None:
            raise ValueError(f"{route.name} is a publication, not a query route")
        key = self.key(route)

        def answer(query: zenoh.Query) -> None:
            self._reply(
                _Pending(
                    query, lambda request, _cell: handler(request), request_type, key, self.cell
                )
            )

        self._declared.append(self.session.declare_queryable(key, answer))

    def publish(self, route: keys.Routes, message: Message, *, arm: str | None = None) -> None:
        """Publish a message on a publication route."""
        key = self.key(route, arm=arm)
        pub = self._publishers.get(key)
        if pub is None:
            pub = self.session.declare_publisher(key)
            self._publishers[key] = pub
        pub.put(message.to_wire())

    def request(
        self,
        route: keys.Routes,
        payload: Message,
        reply_type: type[R],
        *,
        timeout_s: float,
        arm: str | None = None,
    ) -> R:
        """Query another service on a route; returns its reply, typed by `reply_type` (the
        route's reply type: TypeError otherwise), or raises BusError. Pooled routes go to the
        service's replicas in turn (ReplicaPool)."""
        if reply_type is not route.value.reply:
            raise TypeError(
                f"{route.name} replies {route.value.reply.__name__}, not {reply_type.__name__}"
            )
        pool_name = route.value.pool
        if pool_name is None:
            return request(
                self.session,
                self.key(route, arm=arm),
                payload,
                reply_type,
                timeout_s=timeout_s,
                queriers=self._queriers,
            )
        return self.pool(pool_name).request(
            lambda replica: keys.build(route, self.cell, replica=replica),
            payload,
            reply_type,
            timeout_s=timeout_s,
        )

    def pool(self, service: str) -> ReplicaPool:
        """The replicas of a pooled service as this process sees them (made on first use)."""
        pool = self._pools.get(service)
        if pool is None:
            pool = self._pools[service] = ReplicaPool(
                self.session, service, self.cell, self._queriers
            )
        return pool

    def after_reply(self, work: Callable[[], None]) -> None:
        """Run `work` on the service thread once the reply of the request being handled has
        gone (or at once, outside a handler). It keeps the requester from waiting for what
        does not change the answer, and unlike a second thread it does not contend with the
        next reply for the interpreter. A failing `work` is logged; the reply stands."""
        self._after.append(work)
        if not self._answering:
            self._run_after()

    def _run_after(self) -> None:
        while self._after:
            work = self._after.pop(0)
            try:
                work()
            except Exception:
                log.exception("%s: work after a reply failed", self.name)

    def progress(self, step_s: float, detail: str = "") -> None:
        """Tell the requester of the request being handled that a step starts now and ends
        within `step_s`: a Progress goes out when the step could end after what the last one
        promised, and promises twice the step (so about one per step_s, however short the
        steps). Outside a handler, nothing."""
        pending = self._current
        now = time.monotonic()
        if pending is None or now + step_s + PROGRESS_MARGIN_S <= pending.promised_until:
            return
        within_s = 2 * step_s + PROGRESS_MARGIN_S
        try:
            pending.query.reply(
                pending.key,
                Progress(next_reply_within_s=within_s, detail=detail, service=self.name).to_wire(),
                express=True,
            )
        except zenoh.ZError as exc:
            log.warning("%s: could not send progress on %s: %s", self.name, pending.key, exc)
            return
        pending.promised_until = now + within_s
        self.progress_sent += 1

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
            timeout = max(0.0, next_tick - time.monotonic()) if tick else STOP_CHECK_S
            try:
                pending = self._queue.get(timeout=min(timeout, STOP_CHECK_S))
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
            key = (
                keys.build(keys.Routes.ALIVE, self.cell, service=self.name)
                if self.replica is None
                else keys.build(
                    keys.Routes.REPLICA_ALIVE,
                    keys.POOL_CELL,
                    service=self.name,
                    replica=self.replica,
                )
            )
            self._token = self.session.liveliness().declare_token(key)

    def _answer(self, pending: _Pending) -> None:
        self._answering = True
        self._current = pending
        try:
            self._reply(pending)
        finally:
            self._current = None
            self._answering = False
            if self._requests is not None:
                self._requests.add(pending.cell)
            self._run_after()

    def _reply(self, pending: _Pending) -> None:
        reply: Message
        try:
            payload = pending.query.payload
            data = payload.to_bytes() if payload is not None else b""
            request_msg = pending.request_type.from_wire(data)
            reply = pending.handler(request_msg, pending.cell)
        except MessageError as exc:
            reply = ErrorReply(code="bad_request", message=str(exc), service=self.name)
        except Refused as exc:
            reply = ErrorReply(code=exc.code, message=exc.message, service=self.name)
        except Exception as exc:
            log.exception("%s: handler for %s failed", self.name, pending.key)
            reply = ErrorReply(
                code="internal", message=f"{type(exc).__name__}: {exc}", service=self.name
            )
        try:
            pending.query.reply(pending.key, reply.to_wire(), express=True)
        except zenoh.ZError as exc:
            log.warning("%s: could not reply on %s: %s", self.name, pending.key, exc)
        finally:
            pending.query.drop()

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        self._stopping.set()
        if self.session.is_closed():
            return
        for pool in self._pools.values():
            pool.close()
        self._queriers.close()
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

"""The link layer, pure: the robot's duplicate filter for `<seq>#` tags, and the controller's
stop-and-wait links of both dialects. No sockets here: the links send and receive through
injected callables and read an injected clock, so loss, duplication and reordering are
unit-testable. docs/PROTOCOL.md explains the rules for people.

Robot side (SeqCache): per sender address, the command and reply of its recent seqs. A seq
seen before with the same command is not executed again: its stored reply is sent again, or
nothing while it still runs (its reply follows when done). A controller that restarted on
the same address and counts its tags from 1 again is recognised (`restart`): a known seq with
a different command, or a seq more than `restart_gap` below the highest one seen (a
stop-and-wait controller never has that many commands in flight, so it cannot be a late
duplicate); its log is then started afresh and the command runs. A seq forgotten within the
gap is refused (`err,stale_seq`) rather than risk running it twice. The cache is bounded in
senders, in seqs per sender and in reply bytes (images are 62.5 kB each).

Controller side: `Link` (tagged dialect) resends the same tagged datagram every `resend_s`
until a reply with that tag comes; replies with another tag are dropped. Seqs start at the
wall clock in ms, so a restarted controller never even needs the restart rule.
`PaperLink` (paper dialect: no tags) is explained on the class.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

from services.common.refusal import Refused
from services.gateway import protocol as proto

Address = tuple[str, int]


class Seen(Enum):
    """What the robot should do with a tagged command."""

    NEW = "new"
    """Not seen: execute it (it is now marked running)."""
    RUNNING = "running"
    """A duplicate of a command still executing: send nothing now."""
    DONE = "done"
    """Executed before: send the stored reply again."""
    STALE = "stale"
    """Forgotten although recent: refuse."""


@dataclass
class _SenderLog:
    entries: OrderedDict[int, tuple[bytes, bytes | None]] = field(default_factory=OrderedDict)
    """seq -> (command text, reply or None while running), oldest first."""
    highest: int = -1
    oldest_forgotten: int = -1
    bytes: int = 0


class SeqCache:
    """Commands and replies of recent tagged commands, per sender; bounded in senders, seqs
    per sender and bytes."""

    def __init__(
        self,
        *,
        window: int = 1024,
        max_senders: int = 64,
        max_bytes: int = 8 << 20,
        restart_gap: int = 64,
    ):
        self.window = window
        self.max_senders = max_senders
        self.max_bytes = max_bytes
        """Bound on the stored commands and replies of all senders together."""
        self.restart_gap = restart_gap
        self.restarts = 0
        """Controller restarts recognised."""
        self.bytes = 0
        self._senders: OrderedDict[Address, _SenderLog] = OrderedDict()

    def check(self, sender: Address, seq: int, command: bytes = b"") -> tuple[Seen, bytes | None]:
        """Classify a tagged command; NEW marks it running. Returns the stored reply for DONE."""
        log = self._senders.get(sender)
        if log is None:
            log = self._new_log(sender)
        self._senders.move_to_end(sender)
        entry = log.entries.get(seq)
        restarted = seq < log.highest - self.restart_gap or (
            entry is not None and entry[0] != command
        )
        if restarted:
            self.restarts += 1
            self._drop(sender)
            log = self._new_log(sender)
            entry = None
        if entry is not None:
            reply = entry[1]
            return (Seen.RUNNING, None) if reply is None else (Seen.DONE, reply)
        if seq <= log.oldest_forgotten:
            return Seen.STALE, None
        log.entries[seq] = (command, None)
        log.highest = max(log.highest, seq)
        self._account(log, len(command))
        while len(log.entries) > self.window:
            self._evict(log)
        self._bound()
        return Seen.NEW, None

    def forget(self, sender: Address, seq: int) -> None:
        """Drop a seq that was marked running but never executed (it may come again)."""
        log = self._senders.get(sender)
        if log is not None and seq in log.entries and log.entries[seq][1] is None:
            self._account(log, -len(log.entries.pop(seq)[0]))

    def done(self, sender: Address, seq: int, reply: bytes) -> None:
        """Store the reply of an executed command (a no-op if it was forgotten meanwhile)."""
        log = self._senders.get(sender)
        if log is not None and seq in log.entries:
            command, _ = log.entries[seq]
            log.entries[seq] = (command, reply)
            self._account(log, len(reply))
            self._bound()

    def _new_log(self, sender: Address) -> _SenderLog:
        log = _SenderLog()
        self._senders[sender] = log
        while len(self._senders) > self.max_senders:
            self._drop(next(iter(self._senders)))
        return log

    def _drop(self, sender: Address) -> None:
        log = self._senders.pop(sender, None)
        if log is not None:
            self.bytes -= log.bytes

    def _account(self, log: _SenderLog, n: int) -> None:
        log.bytes += n
        self.bytes += n

    def _evict(self, log: _SenderLog) -> None:
        old, (command, reply) = log.entries.popitem(last=False)
        log.oldest_forgotten = max(log.oldest_forgotten, old)
        self._account(log, -len(command) - len(reply or b""))

    def _bound(self) -> None:
        """Forget the oldest seqs of the least recently active senders until under max_bytes;
        a running entry is never forgotten."""
        for log in list(self._senders.values()):
            while self.bytes > self.max_bytes and log.entries:
                first = next(iter(log.entries.values()))
                if first[1] is None:
                    break
                self._evict(log)
            if self.bytes <= self.max_bytes:
                return


class LinkTimeout(RuntimeError):
    """No fitting reply before the deadline."""


@dataclass
class LinkStats:
    """Counters of a link, for the stats route and the logs."""

    commands: int = 0
    """Distinct commands sent (each with a new seq in the tagged dialect)."""
    datagrams: int = 0
    """Datagrams sent, resends and probes included."""
    resends: int = 0
    """Datagrams sent again after a silence."""
    stray_replies: int = 0
    """Replies dropped: another seq, another kind, left over, or unparsable."""
    timeouts: int = 0
    """Commands that got no reply before their deadline."""
    probes: int = 0
    """Paper dialect: `r` probes sent to flush the surplus replies of a command."""
    reply_wait_s: float = 0.0
    """Seconds from a command's first copy to its reply: execution, round trips, loss."""
    settle_wait_s: float = 0.0
    """Paper dialect: seconds spent waiting out the reordering window (both waits)."""
    probe_wait_s: float = 0.0
    """Paper dialect: seconds from a probe's first copy to its `ready`."""
    by_command: dict[str, int] = field(default_factory=dict)
    """Distinct commands sent, by letter (probes not included)."""

    def split(self) -> str:
        """Where the link's time went, for a log line."""
        kinds = " ".join(f"{k}={n}" for k, n in sorted(self.by_command.items()))
        return (
            f"{self.commands} commands ({kinds}), {self.datagrams} datagrams, "
            f"{self.resends} resends, {self.probes} probes; waited "
            f"{self.reply_wait_s:.1f} s for replies, {self.settle_wait_s:.1f} s settling, "
            f"{self.probe_wait_s:.1f} s for probes"
        )


def short(command: str) -> str:
    """A command for a one-line message: plan chunks can be 1400 bytes long."""
    return command if len(command) <= 48 else command[:45] + "..."


def _busy(reply: proto.Reply) -> bool:
    """`err,busy`: the robot's queue was full and the copy was not taken; the command is sent
    again after the resend interval, like a lost one (it is absolute, so that is safe)."""
    return reply.kind == "err" and reply.code == "busy"


def _show(data: bytes) -> str:
    """A received datagram for a one-line error: its size, and its start when it is short."""
    if len(data) > 60:
        return f"{len(data)} bytes"
    return repr(data)


class Verdict(Enum):
    """What a link makes of a reply while it waits for its command's."""

    TAKE = "take"
    """The command's reply."""
    STRAY = "stray"
    """A leftover (another tag, another kind): dropped."""
    NAME = "name"
    """Dropped too, but worth naming if the command times out (a robot that only says this)."""


@dataclass
class Attempt:
    """How one command's resends went."""

    reply: proto.Reply | None
    """The reply taken, or None when the deadline passed."""
    copies: int
    """Datagrams sent."""
    last_send_s: float
    """Clock time of the last copy."""
    last_stray: bytes | None
    """The last unusable reply worth naming in an error."""

    def timeout_detail(self) -> str:
        return f"; the last unusable reply was {_show(self.last_stray)}" if self.last_stray else ""


def send_until(
    send: Callable[[bytes], None],
    receive: Callable[[float], bytes | None],
    clock: Callable[[], float],
    stats: LinkStats,
    datagram: bytes,
    *,
    every_s: float,
    end_s: float,
    judge: Callable[[proto.Reply], Verdict],
    image_bytes: int = proto.IMAGE_BYTES,
) -> Attempt:
    """Send `datagram`, and again after every `every_s` of silence, until `judge` takes a
    reply or the clock passes `end_s` (the stop-and-wait loop both dialects share). An image
    reply is `image_bytes` long (the cell camera's image)."""
    copies = 0
    last_stray: bytes | None = None
    while True:
        send(datagram)
        copies += 1
        last_send = clock()
        stats.datagrams += 1
        resend_at = min(end_s, last_send + every_s)
        while (wait := resend_at - clock()) > 0:
            data = receive(wait)
            if data is None:
                continue
            try:
                reply = proto.parse_reply(data, image_bytes)
            except Refused:
                stats.stray_replies += 1
                last_stray = data
                continue
            verdict = judge(reply)
            if verdict is Verdict.TAKE:
                return Attempt(reply, copies, last_send, last_stray)
            stats.stray_replies += 1
            if verdict is Verdict.NAME:
                last_stray = data
        if clock() >= end_s:
            stats.timeouts += 1
            return Attempt(None, copies, last_send, last_stray)
        stats.resends += 1


class Link:
    """Tagged stop-and-wait over an unreliable datagram channel.

    `send(datagram)` transmits; `receive(timeout_s)` returns one datagram or None after the
    timeout; `clock()` is monotonic seconds.
    """

    def __init__(
        self,
        send: Callable[[bytes], None],
        receive: Callable[[float], bytes | None],
        clock: Callable[[], float],
        *,
        first_seq: int,
        resend_s: float = 0.2,
        image_bytes: int = proto.IMAGE_BYTES,
    ):
        self._send = send
        self.image_bytes = image_bytes
        """Length of an image reply (the cell camera's width x height x channels)."""
        self._receive = receive
        self._clock = clock
        self.next_seq = first_seq
        """Tag of the next command."""
        self.resend_s = resend_s
        """Silence after which the same datagram is sent again."""
        self.stats = LinkStats()

    @staticmethod
    def longest_exchange_s(_command: str, deadline_s: float) -> float:
        """The most an `exchange` with this deadline can take: the deadline."""
        return deadline_s

    def exchange(
        self, command: str, *, deadline_s: float, resend_s: float | None = None
    ) -> proto.Reply:
        """Send one command and return its reply; LinkTimeout after deadline_s without one.

        An untagged `err,tag_refused` is taken as the answer: a paper-dialect robot says so
        without echoing tags."""
        seq = self.next_seq
        self.next_seq += 1
        datagram = proto.tag(seq, command.encode("ascii"))
        self.stats.commands += 1
        self.stats.by_command[command[0]] = self.stats.by_command.get(command[0], 0) + 1
        start = self._clock()

        def judge(reply: proto.Reply) -> Verdict:
            if reply.seq is None and reply.kind == "err" and reply.code == "tag_refused":
                return Verdict.TAKE
            if reply.seq != seq or _busy(reply):
                return Verdict.NAME if reply.seq is None or _busy(reply) else Verdict.STRAY
            return Verdict.TAKE

        attempt = send_until(
            self._send,
            self._receive,
            self._clock,
            self.stats,
            datagram,
            every_s=self.resend_s if resend_s is None else resend_s,
            end_s=start + deadline_s,
            judge=judge,
            image_bytes=self.image_bytes,
        )
        if attempt.reply is None:
            raise LinkTimeout(
                f"no reply to {short(command)!r} (seq {seq}) within "
                f"{deadline_s:.1f} s{attempt.timeout_detail()}"
            )
        if attempt.reply.seq is not None:
            self.stats.reply_wait_s += self._clock() - start
        return attempt.reply


EXPECTED_REPLY = {"r": "ready", "i": "image", "p": "ok", "a": "ok", "m": "ok"}
"""The reply kind each Table 3 command gets when it succeeds."""


class PaperLink:
    """Untagged stop-and-wait for a robot that knows only Table 3 (the paper's send_commands).

    Every Table 3 command is absolute (a target point, a magnet state, a piece's place), so
    executing one twice in a row changes nothing: a lost command or reply is simply resent.
    The danger is a *late* reply: without tags, a surplus reply (to a resent copy, to a copy
    the network duplicated, or a duplicated reply) could be taken for the next command's,
    and then a lost next command would be skipped for good; a late copy of an earlier `a`
    could even run after a later command. The robot is assumed to execute datagrams one at
    a time in arrival order (as the paper's robot and our inbound gateway do), and the network
    to deliver or lose a datagram within `settle_s` (its reordering window: like TCP's
    maximum segment lifetime, a bound the link must assume because it cannot see it).

    1. Replies differ per kind (`ready`, image, `ok`): a reply of another kind than the
       command's is a leftover and is dropped, so an `ok` never passes for an image.
    2. Drain: whatever waits in the socket before a send is a leftover, read and dropped.
    3. Flush after every command: once it is answered, the link waits until `settle_s` after
       its last copy (every copy, resent or duplicated, has reached the robot or never
       will) and after its reply (every reply the robot sent before that one has arrived,
       even one it sent late because it was busy: so no surplus `ready` of an earlier probe
       is left to pass for the next one's), then sends an `r` probe until `ready` comes
       back. The robot answers in order, so every copy has run and had its `ok` sent before
       that `ready`; the link waits `settle_s` once more for replies the `ready` overtook
       (and surplus `ready`s) and drops them. Only then does the next command go out, so
       its reply is its own, and no copy of an earlier command can run after it.
    4. Except after an `i`, whose flush waits for the next command: a copy of `i` changes
       nothing when it runs late, and its surplus replies are images, which only a next `i`
       could take for its own; so the flush runs before a next `i` and is skipped before any
       other command (whose own flush, after its later copies, covers the `i`'s copies too).
       The game fetches an image, then thinks and plans before it moves: that time is not
       spent settling.
    The probes' own surplus `ready`s could only be taken for a later `r`, whose answer they
    are anyway. The price is two `settle_s` and a round trip per command: `--settle-s` should
    be the real network's window, no more (0.2 s by default; loopback needs ~0.05 s).
    """

    def __init__(
        self,
        send: Callable[[bytes], None],
        receive: Callable[[float], bytes | None],
        clock: Callable[[], float],
        *,
        resend_s: float = 0.2,
        settle_s: float = 0.2,
        image_bytes: int = proto.IMAGE_BYTES,
    ):
        self._send = send
        self.image_bytes = image_bytes
        """Length of an image reply (the cell camera's width x height x channels)."""
        self._receive = receive
        self._clock = clock
        self.resend_s = resend_s
        self.settle_s = settle_s
        """The network's reordering window: a copy older than this is delivered or lost."""
        self.stats = LinkStats()
        self._image_unflushed: float | None = None
        """The later of the last copy and the reply of an `i` whose flush was put off (rule
        4)."""

    def longest_exchange_s(self, _command: str, deadline_s: float) -> float:
        """The most an `exchange` with this deadline can take: the command's wait and one
        flush (an `i` flushes before, the others after), which waits two windows and for a
        probe's reply, each wait within the deadline."""
        return 2 * deadline_s + 2 * self.settle_s

    def exchange(
        self, command: str, *, deadline_s: float, resend_s: float | None = None
    ) -> proto.Reply:
        """Send one Table 3 command and return its reply; LinkTimeout after deadline_s."""
        if command[0] == "i" and self._image_unflushed is not None:
            self._flush(self._image_unflushed, deadline_s)
        self.stats.commands += 1
        self.stats.by_command[command[0]] = self.stats.by_command.get(command[0], 0) + 1
        start = self._clock()
        reply, _, last_send = self._until(
            command, deadline_s, self.resend_s if resend_s is None else resend_s
        )
        self.stats.reply_wait_s += self._clock() - start
        if command[0] == "i":
            self._image_unflushed = max(last_send, self._clock())
        else:
            self._flush(max(last_send, self._clock()), deadline_s)
        return reply

    def _drain(self) -> None:
        while self._receive(0.0) is not None:
            self.stats.stray_replies += 1

    def _until(
        self, command: str, deadline_s: float, every: float
    ) -> tuple[proto.Reply, int, float]:
        """(reply, copies sent, time of the last copy)."""
        want = EXPECTED_REPLY[command[0]]
        self._drain()

        def judge(reply: proto.Reply) -> Verdict:
            if _busy(reply):
                return Verdict.NAME
            if reply.seq is None and reply.kind in (want, "err"):
                return Verdict.TAKE
            return Verdict.STRAY

        attempt = send_until(
            self._send,
            self._receive,
            self._clock,
            self.stats,
            command.encode("ascii"),
            every_s=every,
            end_s=self._clock() + deadline_s,
            judge=judge,
            image_bytes=self.image_bytes,
        )
        if attempt.reply is None:
            raise LinkTimeout(
                f"no reply to {short(command)!r} within {deadline_s:.1f} s"
                f"{attempt.timeout_detail()}"
            )
        return attempt.reply, attempt.copies, attempt.last_send_s

    def _flush(self, since: float, deadline_s: float) -> None:
        """Rule 3: wait out the window after `since` (the later of the last copy and the
        reply), probe with `r` until `ready`, wait out the window again (late `ok`s of the
        copies, surplus `ready`s of the probe), then drain."""
        self._image_unflushed = None
        self._quiet_until(since + self.settle_s)
        self.stats.probes += 1
        start = self._clock()
        _, _, probe_sent = self._until("r", deadline_s, self.resend_s)
        self.stats.probe_wait_s += self._clock() - start
        self._quiet_until(max(self._clock(), probe_sent) + self.settle_s)
        self._drain()

    def _quiet_until(self, until: float) -> None:
        start = self._clock()
        while (left := until - self._clock()) > 0:
            if self._receive(left) is not None:
                self.stats.stray_replies += 1
        self.stats.settle_wait_s += max(0.0, self._clock() - start)

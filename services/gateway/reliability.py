"""The `<seq>#` extension's two halves, pure: the robot's duplicate filter and the controller's
stop-and-wait link. No sockets here: the link sends and receives through injected callables
and reads an injected clock, so loss, duplication and reordering are unit-testable.

Robot side (SeqCache): per sender address, the replies of the last `window` seqs. A seq seen
before is not executed again: its stored reply is sent again, or nothing while it still runs
(its reply follows when done). A seq older than everything remembered cannot be told apart
from an executed one, so it is refused (`err,stale_seq`) rather than risk running it twice.

Controller side (Link): one command in flight; resend the same tagged datagram every
`resend_s` until a reply with that tag arrives or `deadline_s` passes; replies with another tag
(late duplicates of earlier commands) are dropped. Seqs start at the wall clock in ms so that a
restarted controller never reuses a seq that the robot still remembers.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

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
    """Older than the remembered window: refuse."""


@dataclass
class _SenderLog:
    replies: OrderedDict[int, bytes | None] = field(default_factory=OrderedDict)
    oldest_forgotten: int = -1


class SeqCache:
    """Replies of recent tagged commands, per sender; bounded in senders and in seqs."""

    def __init__(self, *, window: int = 1024, max_senders: int = 64):
        self.window = window
        self.max_senders = max_senders
        self._senders: OrderedDict[Address, _SenderLog] = OrderedDict()

    def check(self, sender: Address, seq: int) -> tuple[Seen, bytes | None]:
        """Classify a tagged command; NEW marks it running. Returns the stored reply for DONE."""
        log = self._senders.get(sender)
        if log is None:
            log = _SenderLog()
            self._senders[sender] = log
            while len(self._senders) > self.max_senders:
                self._senders.popitem(last=False)
        self._senders.move_to_end(sender)
        if seq in log.replies:
            reply = log.replies[seq]
            return (Seen.RUNNING, None) if reply is None else (Seen.DONE, reply)
        if seq <= log.oldest_forgotten:
            return Seen.STALE, None
        log.replies[seq] = None
        while len(log.replies) > self.window:
            old, _ = log.replies.popitem(last=False)
            log.oldest_forgotten = max(log.oldest_forgotten, old)
        return Seen.NEW, None

    def forget(self, sender: Address, seq: int) -> None:
        """Drop a seq that was marked running but never executed (it may come again)."""
        log = self._senders.get(sender)
        if log is not None and log.replies.get(seq, b"") is None:
            del log.replies[seq]

    def done(self, sender: Address, seq: int, reply: bytes) -> None:
        """Store the reply of an executed command (a no-op if it was forgotten meanwhile)."""
        log = self._senders.get(sender)
        if log is not None and seq in log.replies:
            log.replies[seq] = reply


class LinkTimeout(RuntimeError):
    """No reply with the command's tag before the deadline."""


@dataclass
class LinkStats:
    """Counters of a Link, for the stats route and the logs."""

    commands: int = 0
    """Distinct commands sent (each with a new seq)."""
    datagrams: int = 0
    """Datagrams sent, resends included."""
    resends: int = 0
    """Datagrams sent again after a silence."""
    stray_replies: int = 0
    """Replies dropped: another seq (late duplicates) or unparsable."""
    timeouts: int = 0
    """Commands that got no reply before their deadline."""


class Link:
    """Stop-and-wait over an unreliable datagram channel.

    `send(datagram)` transmits; `receive(timeout_s)` returns one datagram or None after the
    timeout; `clock()` is monotonic seconds.
    """

    def __init__(self, send: Callable[[bytes], None],
                 receive: Callable[[float], bytes | None], clock: Callable[[], float], *,
                 first_seq: int, resend_s: float = 0.2):
        self._send = send
        self._receive = receive
        self._clock = clock
        self.next_seq = first_seq
        """Tag of the next command."""
        self.resend_s = resend_s
        """Silence after which the same datagram is sent again."""
        self.stats = LinkStats()

    def exchange(self, command: str, *, deadline_s: float) -> proto.Reply:
        """Send one command and return its reply; LinkTimeout after deadline_s of silence."""
        seq = self.next_seq
        self.next_seq += 1
        datagram = proto.tag(seq, command.encode("ascii"))
        self.stats.commands += 1
        start = self._clock()
        end = start + deadline_s
        while True:
            self._send(datagram)
            self.stats.datagrams += 1
            resend_at = min(end, self._clock() + self.resend_s)
            while True:
                wait = resend_at - self._clock()
                if wait <= 0:
                    break
                data = self._receive(wait)
                if data is None:
                    continue
                try:
                    reply = proto.parse_reply(data)
                except proto.ParseError:
                    self.stats.stray_replies += 1
                    continue
                if reply.seq != seq:
                    self.stats.stray_replies += 1
                    continue
                return reply
            if self._clock() >= end:
                self.stats.timeouts += 1
                raise LinkTimeout(f"no reply to {command!r} (seq {seq}) within "
                                  f"{deadline_s:.1f} s")
            self.stats.resends += 1

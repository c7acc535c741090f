"""Inbound gateway: a UDP controller (the paper's, or our hardware gateway) drives the sim.

Threads: one receives datagrams and answers at once everything that needs no robot (parse
errors, replays of executed seqs, stale seqs, a full queue); one worker executes the valid
commands in arrival order through the sim's bus routes and sends their replies. The bus
service thread (main) answers the stats route. So a long `a` move never stops the gateway
from answering, and the robot still does one command at a time, like the paper's.

Tagged dialect only, a second worker takes what must not wait for a motion: the halt `h`
(robot/halt, which the sim answers mid-motion) and an `i` received while a `g` or `a` is
queued or running (robot/live_image: a frame of the moving scene, for a workspace monitor on
the controller's side, which asks from a socket of its own). An `i` received with no motion
pending keeps its place in the queue, ahead of any motion received after it (so robot/image
answers it at once, never behind a motion).

Dialects: `tagged` (the default) answers Table 3 with or without `<seq>#` tags and the plan
extension; `paper` is a robot that knows nothing else: a tag or an extension gets an untagged
`err` and nothing runs (docs/PROTOCOL.md).

A socket error in the receive thread is logged and handed to `on_fatal` (the process then
exits non-zero and its supervisor restarts it) instead of ending the thread silently while
the service's liveliness token stays up.

An `a` to the point where this gateway's last `a` left that arm (no plan ran since) is done
at once, without the sim: a robot already at its target has nothing to move, and untagged
resends repeat the same `a`. This assumes the gateway is the arms' only driver, as the
robot's firmware would be (`run_all.sh --serve` starts nothing else that moves them).

Counting: `commands_executed` counts the commands the worker executed (whatever the sim
answered; a repeated `a` done at once also counts in `replies_replayed`); a tagged seq is
handed over at most once. It is served on Routes.GATEWAY_INBOUND_STATS, so tests can check
that no command was lost or run twice.
"""

from __future__ import annotations

import base64
import logging
import queue
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

from schemas import keys
from schemas.messages import (
    DIALECTS,
    Dialect,
    Empty,
    GatewayStats,
    HaltCommand,
    Image,
    MagnetCommand,
    MoveToPointCommand,
    OkReply,
    ReadyReply,
    TeleportCommand,
    TrajectoryDone,
)
from services.common import bus, image_codec, recording
from services.common.cell import PAPER_CELL, CameraSpec, Cell
from services.common.refusal import Refused
from services.gateway import plan as plans
from services.gateway import protocol as proto
from services.gateway.reliability import Address, Seen, SeqCache
from services.gateway.udp import open_udp

log = logging.getLogger("chessbot.gateway.inbound")

RECV_BYTES = 65535
"""Read whole datagrams of any size, so an oversize one is refused rather than truncated."""
QUEUE_LIMIT = 64
"""Valid commands waiting for the worker; beyond this a command gets `err,busy`."""
MOVE_TIMEOUT_S = 330.0
"""Bus timeout of an `a` move (the sim aborts a motion after 300 s of sim time)."""
REQUEST_TIMEOUT_S = 30.0
"""Bus timeout of every other command."""


@dataclass(frozen=True)
class _Job:
    sender: Address
    seq: int | None
    command: proto.Command
    live: bool = False
    """An `i` asked while a motion is pending: answered from robot/live_image."""


def image_bytes(image: Image, camera: CameraSpec = PAPER_CELL.camera) -> bytes:
    """A bus Image -> the image datagram of the cell's camera (the paper's: 62,500 bytes of
    gray), row-major, gray or RGB as the cell says; ValueError when it cannot be one."""
    if (image.width_px, image.height_px) != (camera.width_px, camera.height_px):
        raise ValueError(
            f"the camera gives {image.width_px}x{image.height_px} px; the cell's "
            f"UDP image is {camera.width_px}x{camera.height_px}"
        )
    try:
        if camera.color == "rgb":
            if image.encoding != "rgb8":
                raise ValueError(f"the camera gives {image.encoding}; the cell's UDP image is rgb8")
            return base64.b64decode(image.data_b64)
        return image_codec.decode_gray(image).tobytes()
    except Refused as exc:
        raise ValueError(exc.message) from None


class InboundGateway:
    """UDP server on `listen` translating the protocol to the robot routes of `service`."""

    def __init__(
        self,
        service: bus.Service,
        listen: Address,
        *,
        dialect: Dialect = "tagged",
        cell: Cell = PAPER_CELL,
        on_fatal: Callable[[BaseException], None] | None = None,
    ):
        if dialect not in DIALECTS:
            raise ValueError(f"dialect {dialect!r}: want {' or '.join(DIALECTS)}")
        proto.udp_image_bytes(cell.camera)
        self.cell = cell
        """Targets are checked against its arms; `i` returns what its camera sees."""
        self.service = service
        self.dialect = dialect
        self.on_fatal = on_fatal
        """Called (from the receive thread) with a socket error that ends the gateway."""
        self.plans = plans.PlanStore()
        self.sock = open_udp(listen)
        self.sock.settimeout(0.2)
        self.address: Address = self.sock.getsockname()
        """Where it listens (the real port when 0 was asked for)."""
        self.cache = SeqCache()
        self._jobs: queue.Queue[_Job] = queue.Queue(maxsize=QUEUE_LIMIT)
        self._urgent: queue.Queue[_Job] = queue.Queue(maxsize=QUEUE_LIMIT)
        """Halts, and images asked while a motion is pending (tagged): the second worker,
        which a motion does not hold up."""
        self._motions = 0
        """`g` and `a` jobs queued or running (counted by the receive thread when queued)."""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._received = 0
        self._executed: Counter[str] = Counter()
        self._errors = 0
        self._duplicates = 0
        self._replayed = 0
        self._at: dict[str, proto.MoveArm] = {}
        """arm -> the last `a` executed for it (worker thread only)."""
        self._threads = [
            threading.Thread(target=self._receive_loop, name="udp-receive", daemon=True),
            threading.Thread(
                target=self._work_loop, args=(self._jobs,), name="udp-worker", daemon=True
            ),
            threading.Thread(
                target=self._work_loop, args=(self._urgent,), name="udp-urgent", daemon=True
            ),
        ]
        service.serve_route(keys.Routes.GATEWAY_INBOUND_STATS, self.on_stats)

    def start(self) -> None:
        """Start the receive and worker threads."""
        for t in self._threads:
            t.start()

    def close(self) -> None:
        """Stop the threads (bounded wait) and close the socket."""
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(timeout=5.0)  # daemon threads: a move in progress is abandoned
        self.sock.close()

    def on_stats(self, _msg: Empty) -> GatewayStats:
        """Counters since start."""
        with self._lock:
            return GatewayStats(
                role="inbound",
                datagrams_received=self._received,
                commands_executed=sum(self._executed.values()),
                executed_by_command=dict(self._executed),
                errors_sent=self._errors,
                duplicates_ignored=self._duplicates,
                replies_replayed=self._replayed,
                dialect=self.dialect,
                controller_restarts=self.cache.restarts,
            )

    # --- receive thread --------------------------------------------------------------------------

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            try:
                data, sender = self.sock.recvfrom(RECV_BYTES)
            except TimeoutError:
                continue
            except OSError as exc:
                if self._stop.is_set():
                    return
                log.error("UDP receive on %s:%d failed: %s; the gateway stops", *self.address, exc)
                self._stop.set()
                if self.on_fatal is not None:
                    self.on_fatal(exc)
                return
            try:
                self.handle_datagram(data, (str(sender[0]), int(sender[1])))
            except Exception:
                log.exception("datagram from %s failed", sender)

    def handle_datagram(self, data: bytes, sender: Address) -> None:
        """Classify one datagram: answer it now, or queue it for the worker."""
        with self._lock:
            self._received += 1
        try:
            request = proto.parse(data, self.dialect, self.cell.geometry)
        except Refused as exc:
            seq = proto.parse_tag(data) if self.dialect == "tagged" else None
            self._send_error(sender, seq, exc.code, exc.message)
            return
        seq = request.seq
        if seq is not None:
            text = proto.format_command(request.command).encode("ascii")
            with self._lock:
                restarts = self.cache.restarts
                seen, stored = self.cache.check(sender, seq, text)
                if self.cache.restarts != restarts:
                    log.info(
                        "controller %s:%d restarted (seq %d); its old replies are forgotten",
                        sender[0],
                        sender[1],
                        seq,
                    )
            if seen is Seen.RUNNING:
                with self._lock:
                    self._duplicates += 1
                return
            if seen is Seen.DONE:
                with self._lock:
                    self._replayed += 1
                self._send(sender, proto.tag(seq, stored or b""))
                return
            if seen is Seen.STALE:
                self._send_error(
                    sender, seq, "stale_seq", f"seq {seq} was seen but is forgotten; not executed"
                )
                return
        command = request.command
        motion = isinstance(command, proto.RunPlan | proto.MoveArm)
        with self._lock:
            live = (
                isinstance(command, proto.GetImage)
                and self.dialect == "tagged"
                and self._motions > 0
            )
            self._motions += motion
        urgent = live or isinstance(command, proto.Halt)
        try:
            (self._urgent if urgent else self._jobs).put_nowait(
                _Job(sender, seq, command, live=live)
            )
        except queue.Full:
            with self._lock:
                self._motions -= motion
            if seq is not None:
                with self._lock:
                    self.cache.forget(sender, seq)
            self._send_error(sender, seq, "busy", f"{QUEUE_LIMIT} commands are waiting")

    # --- worker thread ---------------------------------------------------------------------------

    def _work_loop(self, jobs: queue.Queue[_Job]) -> None:
        while not self._stop.is_set():
            try:
                job = jobs.get(timeout=0.2)
            except queue.Empty:
                continue
            letter = proto.format_command(job.command)[0]
            with self._lock:
                self._executed[letter] += 1
            try:
                reply = self._execute_job(job)
            except Refused as exc:
                reply = proto.error_reply(exc.code, exc.message)
            except bus.BusError as exc:
                reply = proto.error_reply(exc.code, str(exc))
            except ValueError as exc:
                reply = proto.error_reply("image_format", str(exc))
            except Exception as exc:
                log.exception("command %s failed", job.command)
                reply = proto.error_reply("internal", f"{type(exc).__name__}: {exc}")
            if reply.startswith(b"err"):
                with self._lock:
                    self._errors += 1
            if job.seq is not None:
                with self._lock:
                    self.cache.done(job.sender, job.seq, reply)
            self._send(job.sender, proto.tag(job.seq, reply))

    def _execute_job(self, job: _Job) -> bytes:
        """One job: a live image, or the command (a motion leaves the pending count)."""
        if job.live:
            return image_bytes(self._live_image(), self.cell.camera)
        try:
            return self.execute(job.command, job.sender)
        finally:
            if isinstance(job.command, proto.RunPlan | proto.MoveArm):
                with self._lock:
                    self._motions -= 1

    def execute(self, command: proto.Command, sender: Address = ("", 0)) -> bytes:
        """Run one parsed command through the robot's bus routes; the reply datagram body."""
        s = self.service
        if isinstance(command, proto.PlanChunk):
            self.plans.add(sender, command)
            return proto.OK_REPLY
        if isinstance(command, proto.RunPlan):
            return self._run_plan(command, sender)
        if isinstance(command, proto.Halt):
            s.request(
                keys.Routes.ROBOT_HALT,
                HaltCommand(halt=command.on, reason=f"UDP h from {sender[0]}:{sender[1]}"),
                OkReply,
                timeout_s=REQUEST_TIMEOUT_S,
            )
            return proto.OK_REPLY
        if isinstance(command, proto.Ready):
            ready = s.request(
                keys.Routes.ROBOT_READY, Empty(), ReadyReply, timeout_s=REQUEST_TIMEOUT_S
            )
            return (
                proto.READY_REPLY
                if ready.ready
                else proto.error_reply("not_ready", "the robot does not accept commands now")
            )
        if isinstance(command, proto.GetImage):
            image = s.request(keys.Routes.ROBOT_IMAGE, Empty(), Image, timeout_s=REQUEST_TIMEOUT_S)
            return image_bytes(image, self.cell.camera)
        if isinstance(command, proto.Teleport):
            s.request(
                keys.Routes.ROBOT_TELEPORT,
                TeleportCommand(piece=command.piece, space=command.space),
                OkReply,
                timeout_s=REQUEST_TIMEOUT_S,
            )
            return proto.OK_REPLY
        if isinstance(command, proto.MoveArm):
            return self._move_arm(command)
        s.request(
            keys.Routes.ARM_MAGNET,
            MagnetCommand(arm=command.arm, on=command.on),
            OkReply,
            arm=command.arm,
            timeout_s=REQUEST_TIMEOUT_S,
        )
        return proto.OK_REPLY

    def _run_plan(self, command: proto.RunPlan, sender: Address) -> bytes:
        """`g`: the sender's uploaded plan as one trajectory, replied to when it has run."""
        points, magnet = self.plans.take(sender, command.arm, command.plan)
        traj = plans.to_trajectory(command.arm, points, magnet, geo=self.cell.geometry)
        self._at.pop(command.arm, None)
        self.service.request(
            keys.Routes.ARM_TRAJECTORY,
            traj,
            TrajectoryDone,
            arm=command.arm,
            timeout_s=MOVE_TIMEOUT_S + traj.points[-1].t_s,
        )
        return proto.OK_REPLY

    def _move_arm(self, command: proto.MoveArm) -> bytes:
        """`a`: move to the point, replied to when there; a repeat of the arm's last `a`
        (an untagged resend) is answered without moving again."""
        if self._at.get(command.arm) == command:
            with self._lock:
                self._replayed += 1
            return proto.OK_REPLY
        self._at.pop(command.arm, None)
        done = self.service.request(
            keys.Routes.ARM_MOVE_TO,
            MoveToPointCommand(arm=command.arm, x_m=command.x_m, y_m=command.y_m, z_m=command.z_m),
            TrajectoryDone,
            arm=command.arm,
            timeout_s=MOVE_TIMEOUT_S,
        )
        recording.set_sim_time(done.stamp_s)
        self._at[command.arm] = command
        return proto.OK_REPLY

    def _live_image(self) -> Image:
        """A frame of the moving scene (robot/live_image), or robot/image when the sim
        rendered none in time (`no_frame`) or serves no such route (an older sim)."""
        try:
            return self.service.request(
                keys.Routes.ROBOT_LIVE_IMAGE, Empty(), Image, timeout_s=REQUEST_TIMEOUT_S
            )
        except bus.BusError as exc:
            if exc.code not in ("no_frame", "no_reply", "timeout"):
                raise
        return self.service.request(
            keys.Routes.ROBOT_IMAGE, Empty(), Image, timeout_s=REQUEST_TIMEOUT_S
        )

    # --- sending ---------------------------------------------------------------------------------

    def _send_error(self, sender: Address, seq: int | None, code: str, detail: str) -> None:
        with self._lock:
            self._errors += 1
        recording.note(
            "gateway-inbound", f"err,{code} to {sender[0]}:{sender[1]}: {detail}", level="WARN"
        )
        self._send(sender, proto.tag(seq, proto.error_reply(code, detail)))

    def _send(self, sender: Address, datagram: bytes) -> None:
        try:
            self.sock.sendto(datagram, sender)
        except OSError as exc:
            log.warning("reply to %s failed: %s", sender, exc)

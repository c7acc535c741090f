"""The hardware gateway's workspace monitor on the robot's link (issue 23; the core is
services/gateway/watch.py).

Tagged dialect: while a plan runs, a thread reads `i` as fast as its own link allows (a second
UDP socket with its own seqs, since the main link waits for the `g`), and sends `h,1` on the
first frame that shows an intrusion and `h,0` once the view has been clear for the clear time;
the robot brakes along its path and goes on from where it stopped. Paper dialect: Table 3 has
no halt and one command at a time, so the monitor can act only between commands: before each
`a` or `m` of a stream it reads one `i`, and waits while something is in the view.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from schemas.messages import ArmId, SafetyEvent, SafetyEventKind, SafetyReport
from services.common import geometry as g
from services.common import run_options
from services.common.cell import CameraSpec
from services.common.refusal import Refused
from services.gateway.watch import HaltPolicy, ImageWatch, WatchConfig, Xyz, sweep_mask

log = logging.getLogger("chessbot.gateway.monitor")

PAPER_LINE = run_options.PAPER_MONITOR_LINE
"""What a run with the monitor on says once, at start, when the robot speaks paper."""


@dataclass
class MonitorStats:
    """What the monitor did since start."""

    frames: int = 0
    halts: int = 0
    resumes: int = 0
    waits: int = 0
    """Paper dialect: commands held back while something was in the view."""
    events: list[str] = field(default_factory=list)


class LinkMonitor:
    """Watches the view while an arm moves, through `image` (an `i` on a link of its own in
    the tagged dialect) and `halt` (an `h` on that link; None in the paper dialect)."""

    def __init__(
        self,
        image: Callable[[], np.ndarray],
        halt: Callable[[bool], None] | None,
        *,
        camera: CameraSpec,
        geo: g.Geometry,
        config: WatchConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.image = image
        self.halt = halt
        self.camera = camera
        self.geo = geo
        self.config = config or WatchConfig()
        self.clock = clock
        self.stats = MonitorStats()
        self.timed_out: str | None = None
        """Why the last motion's watch gave up (a hand that stayed, a lost camera)."""
        self._left_halted = False
        """The last motion ended with the robot halted (the camera was lost)."""
        self._t0 = clock()
        self._lock = threading.Lock()
        self._events: list[SafetyEvent] = []
        """Since the last report (the watching thread appends, the bus route takes)."""
        self._reported_frames = 0

    def _event(self, kind: SafetyEventKind, t_s: float, latency_s: float | None = None) -> None:
        """One event at the gateway's clock time t_s (seconds since it started)."""
        with self._lock:
            self._events.append(SafetyEvent(kind=kind, t_s=t_s - self._t0, latency_s=latency_s))

    def report(self) -> SafetyReport:
        """The events and frames since the last report (then forgotten), on the gateway's
        clock: no sim time here, and no ground truth (contacts, distances) to give."""
        with self._lock:
            events, self._events = tuple(self._events), []
            frames = self.stats.frames - self._reported_frames
            self._reported_frames = self.stats.frames
        return SafetyReport(
            stamp_s=self.clock() - self._t0,
            monitor_on=True,
            events=events,
            hand_contacts=0,
            least_distance_m=None,
            monitor_frames=frames,
            clock="wall",
        )

    def _watch(self, paths: Mapping[ArmId, Sequence[Xyz]]) -> ImageWatch:
        mask = sweep_mask(self.camera, self.geo, paths, self.config)
        self.stats.frames += 1
        return ImageWatch(self.config, self.image(), mask)

    @contextmanager
    def watching(self, paths: Mapping[ArmId, Sequence[Xyz]]) -> Iterator[None]:
        """Tagged dialect: watch in a thread while the body runs the motion; a halt still on
        when it ends is lifted once the view is clear (bounded by the hold timeout), but not
        after the camera was lost: the robot stays halted, and the next motion, which a
        person resumed on purpose, lifts it first."""
        assert self.halt is not None
        if self._left_halted:
            self.halt(False)
            self._left_halted = False
        self.timed_out = None
        watch, policy = self._watch(paths), HaltPolicy(self.config)
        stop = threading.Event()
        thread = threading.Thread(
            target=self._loop, args=(watch, policy, stop), name="workspace-monitor", daemon=True
        )
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join(timeout=30.0)
            while policy.halted and self.timed_out is None and policy.timed_out is None:
                self._step(watch, policy)
            if policy.halted and self.timed_out is None:
                self.halt(False)
            self._left_halted = policy.halted and self.timed_out is not None

    def _loop(self, watch: ImageWatch, policy: HaltPolicy, stop: threading.Event) -> None:
        try:
            while not stop.is_set():
                self._step(watch, policy)
                if policy.timed_out is not None:
                    self.timed_out = policy.timed_out
                    return
        except Refused as exc:
            # A monitor that cannot see (or halt) must not let the arm move blind: halt it.
            log.error("workspace monitor: %s; the robot is halted", exc.message)
            self.timed_out = f"the workspace monitor stopped watching ({exc.message})"
            if not policy.halted and self.halt is not None:
                policy.halted = True
                t = self.clock()
                self._event("camera_loss", t)
                try:
                    self.halt(True)
                    self._event("halt", self.clock(), self.clock() - t)
                    self.stats.halts += 1
                except Refused as halt_exc:
                    log.error("workspace monitor: the halt failed too: %s", halt_exc.message)

    def _step(self, watch: ImageWatch, policy: HaltPolicy) -> None:
        sight = watch.check(self.image())
        self.stats.frames += 1
        t = self.clock()
        action = policy.see(t, sight.intrusion)
        if policy.timed_out is not None and self.timed_out is None:
            self._event("timeout", t)
        if action is None:
            return
        assert self.halt is not None
        if action == "halt":
            self._event("intrusion", t)
        self.halt(action == "halt")
        # The halt's latency: from the frame that showed the hand to the robot's `h` reply.
        self._event(
            "halt" if action == "halt" else "resume",
            self.clock(),
            self.clock() - t if action == "halt" else None,
        )
        if action == "halt":
            self.stats.halts += 1
            log.warning("workspace monitor: intrusion (%d blocks): halt sent", sight.blocks)
        else:
            self.stats.resumes += 1
            log.warning("workspace monitor: clear for %.1f s: halt lifted", self.config.clear_s)

    def between(self, paths: Mapping[ArmId, Sequence[Xyz]]) -> Callable[[], None]:
        """Paper dialect: a check to call before each command of a stream; it returns once
        the view is clear (at once when it is), and refuses `workspace_occupied` after the
        hold timeout."""
        watch, policy = self._watch(paths), HaltPolicy(self.config)

        def check() -> None:
            waited = False
            while True:
                sight = watch.check(self.image())
                self.stats.frames += 1
                policy.see(self.clock(), sight.intrusion)
                if not policy.halted:
                    return
                if not waited:
                    waited = True
                    self._event("intrusion", self.clock())
                    self.stats.waits += 1
                    log.warning("workspace monitor: intrusion; the next command waits")
                if policy.timed_out is not None:
                    self._event("timeout", self.clock())
                    raise Refused(
                        "workspace_occupied",
                        f"{policy.timed_out}; clear the workspace and resume the game (--resume)",
                    )

        return check

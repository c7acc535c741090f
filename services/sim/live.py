"""Camera frames for a reader on another thread, even while a motion runs (UDP `i` during a
`g`: the hardware gateway's workspace monitor). The sim's one thread runs the motion, and
MuJoCo renders only there: a reader's ask waits until that thread renders it, between two
physics chunks of a motion, or at its next idle tick (0.1 s) when nothing moves. An ask that
no one serves within `wait_s` (the sim's thread is in a long command that is no motion, such
as a hand's teleport) is refused `no_frame`."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from services.common.refusal import Refused

WAIT_S = 1.0
"""Longest a reader waits for the motion loop (a chunk takes milliseconds)."""


@dataclass
class _Ask:
    done: threading.Event = field(default_factory=threading.Event)
    frame: np.ndarray | None = None


class LiveFrames:
    """Asks from reader threads, answered by the motion loop."""

    def __init__(self, wait_s: float = WAIT_S):
        self.wait_s = wait_s
        self._lock = threading.Lock()
        self._asks: list[_Ask] = []
        self.served = 0
        """Frames rendered for readers (tests, stats)."""

    def ask(self) -> np.ndarray:
        """The next frame the sim's thread renders (any thread); Refused `no_frame` when none
        comes within wait_s."""
        ask = _Ask()
        with self._lock:
            self._asks.append(ask)
        if not ask.done.wait(self.wait_s) or ask.frame is None:
            with self._lock:
                if ask in self._asks:
                    self._asks.remove(ask)
            raise Refused(
                "no_frame",
                f"the sim rendered no frame within {self.wait_s:g} s "
                "(busy with a command that is no motion): ask robot/image",
            )
        return ask.frame

    def serve(self, render: Callable[[], np.ndarray]) -> None:
        """Between physics chunks and at idle ticks (the sim's thread): one frame for all
        waiting asks."""
        with self._lock:
            asks, self._asks = self._asks, []
        if not asks:
            return
        frame = render()
        self.served += 1
        for ask in asks:
            ask.frame = frame
            ask.done.set()

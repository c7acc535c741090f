"""The supervisor's restart policy, pure: when to restart a service that exited, and when to
give up. Time is passed in, so the policy is tested without processes."""

from __future__ import annotations

from dataclasses import dataclass

FIRST_BACKOFF_S = 0.5
MAX_BACKOFF_S = 8.0
STABLE_S = 30.0
"""A service that ran this long before it exited counts as stable: its backoff starts over."""


def backoff(previous_s: float) -> float:
    """Next restart delay: doubling, capped at MAX_BACKOFF_S."""
    return min(MAX_BACKOFF_S, previous_s * 2.0)


@dataclass
class RestartState:
    """One service's restart bookkeeping."""

    max_restarts: int
    stable_s: float = STABLE_S
    restarts: int = 0
    backoff_s: float = FIRST_BACKOFF_S
    """Delay before the next restart."""
    started_at_s: float = 0.0
    restart_at_s: float | None = None
    """When the exited service is due to start again (None while it runs)."""

    def started(self, now_s: float) -> None:
        self.started_at_s = now_s
        self.restart_at_s = None

    def exited(self, now_s: float) -> bool:
        """Note an exit; False when the restarts are used up (the supervisor gives up)."""
        if self.restart_at_s is not None:
            return True
        if self.restarts >= self.max_restarts:
            return False
        if now_s - self.started_at_s >= self.stable_s:
            self.backoff_s = FIRST_BACKOFF_S
        self.restart_at_s = now_s + self.backoff_s
        return True

    def due(self, now_s: float) -> bool:
        return self.restart_at_s is not None and now_s >= self.restart_at_s

    def restarting(self, now_s: float) -> float:
        """Count a restart; returns the delay it waited (the next one doubles)."""
        waited = self.backoff_s
        self.restarts += 1
        self.backoff_s = backoff(self.backoff_s)
        self.started(now_s)
        return waited

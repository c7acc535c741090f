"""The conductor's side of the workspace monitor (issue 23): switch the sim's monitor for this
game, send a spectator's hand into a robot ply with probability `--intrusions P` (seeded),
collect each ply's safety row for report.json and sum them up for the game.

The monitor itself runs in the robot (services/sim/safety.py): it must stop the arms within
a fraction of a second of sim time, which a request over the bus cannot promise.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import random
from typing import Any

import chess
import numpy as np

from schemas.codec import field_array
from schemas.keys import Routes
from schemas.messages import (
    ArmId,
    ArmTrajectory,
    FaultCommand,
    OkReply,
    SafetyQuery,
    SafetyReport,
)
from services.common import geometry as g
from services.common.bus import BusError, Service

log = logging.getLogger("chessbot.conductor")

SAFETY_TIMEOUT_S = 5.0


def destination_square(traj: ArmTrajectory) -> str:
    """The square nearest where the trajectory first lets go of a piece (its move's target):
    where a spectator's hand would reach."""
    cols = field_array(traj.points, "t_s", "x_m", "y_m")
    releases = [e.t_s for e in traj.magnet_events if not e.on]
    t = releases[0] if releases else float(cols[-1, 0])
    x = float(np.interp(t, cols[:, 0], cols[:, 1]))
    y = float(np.interp(t, cols[:, 0], cols[:, 2]))
    f = min(max(math.floor(x / g.SQUARE_M + 4), 0), 7)
    r = min(max(math.floor(y / g.SQUARE_M + 4), 0), 7)
    return g.FILES[f] + g.RANKS[r]


def early_windows(traj: ArmTrajectory) -> list[tuple[float, float]]:
    """When the early mover of the Moscow case may reach (trajectory seconds): while a captured
    piece is carried off the board to the tray (a grip whose release lies off the board), and
    while the arm goes home after its last release (always, last)."""
    cols = field_array(traj.points, "t_s", "x_m", "y_m")
    end = float(cols[-1, 0])
    events = sorted((e.t_s, e.on) for e in traj.magnet_events)
    windows: list[tuple[float, float]] = []
    grip: float | None = None
    for t, on in events:
        if on:
            grip = t
            continue
        x = float(np.interp(t, cols[:, 0], cols[:, 1]))
        y = float(np.interp(t, cols[:, 0], cols[:, 2]))
        if grip is not None and max(abs(x), abs(y)) > 4 * g.SQUARE_M:
            windows.append((grip, t))
        grip = None
    releases = [t for t, on in events if not on]
    windows.append((releases[-1] if releases else 0.0, end))
    return windows


class SafetyDriver:
    """Talks to the sim's sim/safety and sim/fault routes for one game."""

    def __init__(
        self,
        service: Service,
        *,
        intrusions: float,
        monitor: bool,
        seed: int,
        human_hand: bool = False,
        early: float = 0.0,
        human_arm: ArmId | None = None,
    ):
        self.service = service
        self.early = early if human_arm is not None else 0.0
        """Probability of the early mover in a robot ply (--human-early)."""
        self.human_arm = human_arm
        """The human's colour's arm: the side of the board their hand comes from."""
        self._early_rng = random.Random(f"human-early-{seed}")
        self._early_open = True
        """No early mover yet in this ply, and no human's move (a teleport) in it: only a
        robot's ply has one, in its first trajectory (not a repair after a human's move)."""
        self.human_hand = human_hand
        """A person's hand, which the camera sees, makes the human's moves (teleports)."""
        self.intrusions = intrusions
        self.monitor = monitor
        self._rng = random.Random(f"intrusions-{seed}")
        self.available = True
        """False when neither a sim nor a hardware gateway's monitor answers: nothing more is
        asked."""
        self._held: list[SafetyReport] = []
        """This ply's reports taken before its end (hand_seen), for its row."""
        self.route = Routes.SIM_SAFETY
        """Where the ply's safety rows come from: the sim, or the hardware gateway's
        monitor (gateway/hardware/safety: its events on its own clock, no hands to send)."""

    def start(self) -> None:
        """Switch the sim's monitor for this game (and forget what came before); on a
        hardware robot, take the gateway's monitor's events instead."""
        try:
            self.service.request(
                Routes.SIM_SAFETY,
                SafetyQuery(
                    monitor="on" if self.monitor else "off",
                    human_hand="on" if self.human_hand else "off",
                ),
                SafetyReport,
                timeout_s=SAFETY_TIMEOUT_S,
            )
            return
        except BusError as exc:
            missing = exc
        try:
            self.service.request(
                Routes.GATEWAY_HARDWARE_SAFETY,
                SafetyQuery(),
                SafetyReport,
                timeout_s=SAFETY_TIMEOUT_S,
            )
            self.route = Routes.GATEWAY_HARDWARE_SAFETY
            self.intrusions, self.early, self.human_hand = 0.0, 0.0, False
            return
        except BusError:
            self.available = False
        if self.monitor or self.intrusions > 0 or self.early > 0:
            log.warning(
                "no sim/safety on this robot (%s), and no hardware gateway monitor "
                "(gateway/hardware/safety): no simulated hands and no safety rows in "
                "report.json",
                missing,
            )

    def before_motion(self, traj: ArmTrajectory) -> None:
        """With probability `intrusions`, a spectator's hand during this trajectory: toward
        its destination square, at a moment drawn over the motion."""
        if not self.available or not traj.points:
            return
        if self.early > 0 and self._early_open:
            self._early_open = False
            if self._early_rng.random() < self.early:
                self._send_early(traj)
                return
        if self.intrusions <= 0 or self._rng.random() >= self.intrusions:
            return
        duration = traj.points[-1].t_s
        delay = self._rng.uniform(0.0, max(duration - 0.3, 0.0))
        try:
            self.service.request(
                Routes.SIM_FAULT,
                FaultCommand(fault="intrusion", square=destination_square(traj), delay_s=delay),
                OkReply,
                timeout_s=SAFETY_TIMEOUT_S,
            )
        except BusError as exc:
            log.warning("intrusion not sent: %s", exc)

    def _send_early(self, traj: ArmTrajectory) -> None:
        """The early mover: the human's hand toward the square the robot's move goes to (a
        recapture, as in Moscow), timed to come while the arm carries a captured piece to the
        tray or goes home."""
        assert self.human_arm is not None
        start, end = self._early_rng.choice(early_windows(traj))
        delay = self._early_rng.uniform(max(start - 0.4, 0.0), max(end - 0.6, start - 0.4, 0.0))
        square = destination_square(traj)
        try:
            self.service.request(
                Routes.SIM_FAULT,
                FaultCommand(fault="early_hand", square=square, delay_s=delay, arm=self.human_arm),
                OkReply,
                timeout_s=SAFETY_TIMEOUT_S,
            )
        except BusError as exc:
            log.warning("early mover not sent: %s", exc)

    def human_moved(self) -> None:
        """A teleport (a human's move, or a set-up) in this ply: it is no robot's ply, so no
        early mover in it."""
        self._early_open = False

    def _ask(self) -> SafetyReport | None:
        """The monitor's report since the last ask (None: none came)."""
        try:
            return self.service.request(
                self.route, SafetyQuery(), SafetyReport, timeout_s=SAFETY_TIMEOUT_S
            )
        except BusError as exc:
            log.warning("no safety report for the ply: %s", exc)
            return None

    def hand_seen(self) -> bool | None:
        """Whether the monitor has seen something come into the workspace in this ply so far
        (its own events, never the sim's ground truth); None when no monitor watched."""
        if not self.available or not self.monitor:
            return None
        rep = self._ask()
        if rep is None:
            return None
        self._held.append(rep)
        return any(e.kind == "intrusion" for r in self._held for e in r.events)

    def after_ply(self) -> dict[str, Any] | None:
        """The ply's safety row (PlySafety as a dict), or None without a sim."""
        self._early_open = True
        if not self.available:
            return None
        last = self._ask()
        held, self._held = self._held, []
        if last is None:
            return None
        rep = merged([*held, last])
        return {
            "monitor_on": rep.monitor_on,
            "events": [dataclasses.asdict(e) for e in rep.events],
            "hand_contacts": rep.hand_contacts if rep.clock == "sim" else None,
            "least_distance_m": rep.least_distance_m,
            "reach_least_m": list(rep.reach_least_m),
            "monitor_frames": rep.monitor_frames,
            "clock": rep.clock,
        }


def merged(reports: list[SafetyReport]) -> SafetyReport:
    """One report for a ply asked in parts: events and reaches in order, counts summed."""
    if len(reports) == 1:
        return reports[0]
    least = [r.least_distance_m for r in reports if r.least_distance_m is not None]
    return dataclasses.replace(
        reports[-1],
        events=tuple(e for r in reports for e in r.events),
        hand_contacts=sum(r.hand_contacts for r in reports),
        least_distance_m=min(least) if least else None,
        monitor_frames=sum(r.monitor_frames for r in reports),
        reach_least_m=tuple(d for r in reports for d in r.reach_least_m),
    )


def _sum_known(values: list[int | None]) -> int | None:
    """The sum of the counts known (None where none is: a hardware gateway's rows)."""
    known = [v for v in values if v is not None]
    return sum(known) if known else None


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summary(plies: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The game's safety figures from its ply rows (None when no ply has a safety row)."""
    rows = [p["safety"] for p in plies if p.get("safety")]
    if not rows:
        return None
    events = [e for r in rows for e in r["events"]]
    stops = [e["latency_s"] for e in events if e["kind"] == "stopped"]
    least = [d for r in rows for d in r["reach_least_m"]]
    return {
        "monitor_on": any(r["monitor_on"] for r in rows),
        "intrusions": sum(e["kind"] == "intrusion" for e in events),
        "hand_reaches": len(least),
        "halts": sum(e["kind"] == "halt" for e in events),
        "resumes": sum(e["kind"] == "resume" for e in events),
        "slows": sum(e["kind"] == "slow" for e in events),
        "camera_losses": sum(e["kind"] == "camera_loss" for e in events),
        "hand_contacts": _sum_known([r["hand_contacts"] for r in rows]),
        "least_distance_m": min(least) if least else None,
        "least_distance_p5_m": _percentile(least, 5),
        "halt_latency_p50_s": _percentile(stops, 50),
        "halt_latency_p95_s": _percentile(stops, 95),
    }


def summary_line(s: dict[str, Any]) -> str:
    """The one line run_all.sh prints at the end."""

    def mm(v: float | None) -> str:
        return "n/a" if v is None else f"{v * 1000:.0f} mm"

    def ms(v: float | None) -> str:
        return "n/a" if v is None else f"{v * 1000:.0f} ms"

    return (
        f"safety: monitor {'on' if s['monitor_on'] else 'off'}, {s['hand_reaches']} hand "
        f"reaches, {s['intrusions']} intrusions seen, {s['halts']} halts, "
        f"{s['resumes']} resumes, {s.get('slows', 0)} slow-downs, "
        f"{'n/a' if s['hand_contacts'] is None else s['hand_contacts']} "
        f"hand-arm contacts, least distance "
        f"{mm(s['least_distance_m'])} (p5 {mm(s['least_distance_p5_m'])}), halt latency "
        f"p50 {ms(s['halt_latency_p50_s'])} p95 {ms(s['halt_latency_p95_s'])}"
    )


def moved_before_finished(placement: str, expected: chess.Board, mover: chess.Color) -> str | None:
    """The early mover who actually moved a piece: where a full board read (`placement`, a
    board FEN) after the `mover`'s ply differs from the position it should show only by the
    other side's pieces (one left its square; it stands elsewhere or is gone, perhaps on a
    mover's piece it took), that side moved before the robot had finished. Their move is not
    taken (a move is made on one's own turn, and the robot's ply could not be confirmed under
    it): the one line that asks for the piece back, or None when the difference is anything
    else (the robot's own pieces are the robot's repair)."""
    seen = chess.Board(None)
    try:
        seen.set_board_fen(placement)
    except ValueError:
        return None
    left: list[tuple[chess.Square, chess.Piece]] = []
    arrived: dict[chess.Piece, list[chess.Square]] = {}
    for sq in chess.SQUARES:
        want, got = expected.piece_at(sq), seen.piece_at(sq)
        if want == got:
            continue
        if want is not None and want.color == mover and (got is None or got.color == mover):
            return None  # a robot's piece missing or changed: not theirs
        if got is not None and got.color == mover:
            return None
        if want is not None:
            left.append((sq, want))
        if got is not None:
            arrived.setdefault(got, []).append(sq)
    if not left:
        return None
    parts = []
    for sq, piece in left:
        name = f"{chess.COLOR_NAMES[piece.color]} {chess.piece_name(piece.piece_type)}"
        now = arrived.get(piece, [])
        where = f"seen on {', '.join(chess.square_name(s) for s in now)}" if now else "gone"
        parts.append(
            f"the {name} left {chess.square_name(sq)} ({where}): put it back on "
            f"{chess.square_name(sq)}"
        )
    return (
        "; ".join(parts) + ", then --resume: a piece moved before the robot had finished "
        "its move is not taken (the robot's move comes first, and vision confirms it "
        "before the other side moves)"
    )

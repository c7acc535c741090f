"""Chess clocks, pure: time controls, what a ply costs the mover, thinking time, flag falls.

Time bases (docs/ARCHITECTURE.md, *Clocks*): a robot's ply is charged its wall time with the
arm's execution replaced by the motion's own duration in robot time (`motion_s`), so a sim that
runs faster than real time gives the robot no free seconds and a real-time sim or a real robot
is charged the same; a human's ply is wall time.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

import chess

from schemas.messages import Color

TIME_CONTROL = re.compile(r"^(\d+(?:\.\d+)?)(?:\+(\d+(?:\.\d+)?))?$")
MOVES_TO_GO = 20
"""A robot plans its thinking as if this many moves were left to play on its clock."""
MIN_THINK_S = 0.01
"""The least an engine is given to think (a robot out of time still moves)."""
MOTION_GUESS_S = 5.0
"""The motion a robot expects before the planner has timed any of its moves."""


@dataclass(frozen=True)
class TimeControl:
    """A Fischer clock: `base_s` to start with, `increment_s` added after every move."""

    base_s: float
    increment_s: float = 0.0

    def pgn(self) -> str:
        """The PGN TimeControl value: `300+3`, or `300` without an increment."""
        base, inc = _number(self.base_s), _number(self.increment_s)
        return base if self.increment_s == 0 else f"{base}+{inc}"


def _number(value: float) -> str:
    return str(int(value)) if value == int(value) else f"{value:g}"


def parse_time_control(text: str) -> TimeControl:
    """`BASE+INC` or `BASE` in seconds; ValueError saying what is wrong with `text`."""
    match = TIME_CONTROL.match(text.strip())
    if match is None:
        if text.strip().startswith("+"):
            raise ValueError(
                f"{text!r} has an increment but no base: write BASE+INC in seconds, e.g. 300+3"
            )
        raise ValueError(
            f"{text!r} is not BASE+INC in seconds (e.g. 300+3, or 300 with no "
            "increment; no negative values)"
        )
    base, inc = float(match.group(1)), float(match.group(2) or 0.0)
    if base <= 0:
        raise ValueError(f"{text!r}: the base must be more than 0 seconds (e.g. 300+3)")
    return TimeControl(base, inc)


def clock_text(seconds: float) -> str:
    """`h:mm:ss` (the PGN `%clk` form), whole seconds rounded down, never negative."""
    whole = max(0, int(seconds))
    return f"{whole // 3600}:{whole // 60 % 60:02d}:{whole % 60:02d}"


def robot_charge_s(wall_s: float, execute_wall_s: float, motion_s: float) -> float:
    """A robot ply's clock time: its wall time, with the execution counted as the motion's
    own duration (robot time) instead of the wall time the sim took for it."""
    return max(0.0, wall_s - execute_wall_s) + motion_s


def think_time_s(
    remaining_s: float, increment_s: float, expected_motion_s: float, cap_s: float
) -> float:
    """The engine's time for a robot's move: a share of what its clock holds beyond the motion
    it expects, plus the increment, never more than that spare time, the cap (--movetime), nor
    less than MIN_THINK_S. A robot short of time moves sooner."""
    spare = remaining_s - expected_motion_s
    if spare <= 0:
        return MIN_THINK_S
    return max(MIN_THINK_S, min(cap_s, spare, spare / MOVES_TO_GO + increment_s))


def flag_result(board: chess.Board, flagged: chess.Color) -> tuple[str, str]:
    """(result, termination) when `flagged`'s clock ran out in `board` (FIDE 6.9): lost on
    time, or drawn when the opponent cannot mate by any series of legal moves."""
    if board.has_insufficient_material(not flagged):
        return "1/2-1/2", "timeout_vs_insufficient_material"
    return ("0-1" if flagged == chess.WHITE else "1-0"), "time_forfeit"


def flag_text(board: chess.Board, flagged: chess.Color, san: str | None = None) -> str:
    """A flag fall in words: before the side moved, or during its move `san`."""
    who = "White" if flagged == chess.WHITE else "Black"
    when = f"during its move {san}" if san else "before it moved"
    if board.has_insufficient_material(not flagged):
        other = "Black" if flagged == chess.WHITE else "White"
        return f"{who}'s flag fell {when}; {other} cannot mate: drawn"
    return f"{who} lost on time (its flag fell {when})"


class Clocks:
    """Both sides' clocks (a side without a time control has none); `remaining_s` is what
    each holds between plies (state.json keeps it for --resume)."""

    def __init__(
        self, controls: Mapping[Color, TimeControl | None], remaining_s: Mapping[Color, float]
    ):
        self.controls = dict(controls)
        self.remaining_s: dict[Color, float] = {
            color: remaining_s.get(color, tc.base_s)
            for color, tc in controls.items()
            if tc is not None
        }

    def runs(self, color: Color) -> bool:
        return color in self.remaining_s

    def left_s(self, color: Color, elapsed_s: float = 0.0) -> float:
        """What `color`'s clock shows `elapsed_s` into its turn."""
        return self.remaining_s[color] - elapsed_s

    def charge(self, color: Color, used_s: float) -> bool:
        """Take a finished move's time off `color`'s clock; True when its flag fell (the clock
        stays at 0), else the increment is added."""
        left = self.remaining_s[color] - used_s
        if left <= 0:
            self.remaining_s[color] = 0.0
            return True
        control = self.controls[color]
        assert control is not None
        self.remaining_s[color] = round(left + control.increment_s, 3)
        return False

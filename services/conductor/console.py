"""The conductor's terminal: one progress line per ply, and a human's moves typed on stdin."""

from __future__ import annotations

import sys

import chess

from schemas.messages import PlyRecord
from services.conductor.clock import clock_text


def progress_line(row: PlyRecord) -> str:
    """A ply in one line: the move, what vision read, the stages' times, placement, clock."""
    t = row.timing
    ok = "ok" if row.detection_ok else f"MISMATCH (read {row.detected_uci})"
    if row.confirmed_by == "board_read" and row.detected_uci is None:
        ok = "ok (board read)" if row.detection_ok is None else "unread (board read ok)"
    errors = row.placement_error_mm.values()
    # No ground truth (a hardware robot, a failed truth request): say so, never "0.0 mm".
    placement = f"max placement error {max(errors):.1f} mm" if errors else "placement n/a"
    clock = f"  clock {clock_text(row.clock_s)}" if row.clock_s is not None else ""
    return (
        f"ply {row.ply:3d}  {row.color:5s} {row.actor:5s}  {row.san:8s} "
        f"({row.move_uci})  vision {ok}  solver {t.solver_ms:.0f} ms  "
        f"plan {t.plan_ms:.0f} ms  motion {t.motion_s:.1f} s  "
        f"wall {t.wall_s:.1f} s  {placement}{clock}"
    )


def stdin_input(_board: chess.Board, prompt: str) -> str:
    """A line the human typed (EOFError when input ended); piped lines are echoed."""
    print(prompt, end="", flush=True)
    line = sys.stdin.readline()
    if not line:
        raise EOFError
    if not sys.stdin.isatty():
        print(line.rstrip("\n"), flush=True)  # piped moves: the transcript shows what was read
    return line


def printed(text: str) -> None:
    """A line for the person at the terminal, at once."""
    print(text, flush=True)

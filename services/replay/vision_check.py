"""`--vision`: each recorded ply's images sent to the vision service of today, on a bus given or
on a router and vision service of its own; the agreement table."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from schemas import keys
from schemas.messages import DetectMoveReply, DetectMoveRequest
from services.common import bus
from services.common.loopback import free_port as _free_port
from services.replay.recording_file import PlyInputs

ROOT = Path(__file__).resolve().parents[2]
VISION_TIMEOUT_S = 30.0
"""The longest one re-read waits for vision's answer."""


@contextmanager
def own_vision() -> Iterator[str]:
    """A router and a vision service of our own on free loopback ports; yields the endpoint."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "services.router", "--listen", endpoint],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        time.sleep(0.3)
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "services.vision", "--bus", endpoint],
                cwd=ROOT,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        yield endpoint
    finally:
        for proc in reversed(procs):
            proc.terminate()
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@dataclass(frozen=True)
class Check:
    """One ply's re-read: what vision says today about the recorded images."""

    ply: int
    recorded: str
    seen: str
    agrees: bool


def check_vision(
    plies: list[PlyInputs],
    endpoint: str,
    *,
    cell: str = keys.DEFAULT_CELL,
    ready_timeout_s: float = 60.0,
) -> list[Check]:
    """Each ply's recorded before/after images through the vision service on `endpoint`."""
    checks = []
    with bus.client_session(bus.BusOptions(connect=(endpoint,))) as session:
        bus.wait_for_services(session, cell, ["vision"], timeout_s=ready_timeout_s)
        key = keys.build(keys.Routes.VISION_DETECT_MOVE, cell)
        for p in plies:
            if p.before is None or p.after is None:
                checks.append(Check(p.record.ply, p.record.uci, "(no images recorded)", False))
                continue
            request = DetectMoveRequest(
                fen_before=p.fen_before,
                image_before=p.before.message(),
                image_after=p.after.message(),
            )
            try:
                reply = bus.request(
                    session, key, request, DetectMoveReply, timeout_s=VISION_TIMEOUT_S
                )
                seen = reply.move_uci or f"desync ({', '.join(reply.desync_squares)})"
            except bus.BusError as exc:
                seen = f"refused: {exc}"
            checks.append(Check(p.record.ply, p.record.uci, seen, seen == p.record.uci))
    return checks


def table(checks: list[Check]) -> str:
    """The agreement table, one line a ply."""
    lines = [f"{'ply':>4}  {'recorded':<8}  {'vision now':<28}  agrees"]
    lines += [
        f"{c.ply:>4}  {c.recorded:<8}  {c.seen:<28}  {'yes' if c.agrees else 'NO'}" for c in checks
    ]
    bad = [c.ply for c in checks if not c.agrees]
    lines.append(
        f"{len(checks) - len(bad)}/{len(checks)} plies agree"
        + (f"; disagreement at ply {', '.join(map(str, bad))}" if bad else "")
    )
    return "\n".join(lines)

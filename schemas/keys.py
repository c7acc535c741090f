"""The Zenoh key grammar: the only place where key expressions are built or parsed.

    key      = "chessbot" "/" "@v1" "/" cell "/" route
    cell     = [a-z0-9_-]+            one board with its pair of arms
    route    = see ROUTES; "{arm}" is "w" or "b", "{service}" a service name

The `@v1` chunk keeps wildcards from ever matching keys of another version. The robot routes are
the same whether the sim or the hardware gateway stands behind them: that is what makes the swap
possible. Each route also names its message types, so a reader knows what travels on it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum

from schemas import messages as m
from schemas.codec import Message

ROOT = "chessbot"
VERSION = "@v1"
DEFAULT_CELL = "cell0"
_CELL_RE = re.compile(r"^[a-z0-9_-]{1,32}$")
_SERVICE_RE = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")
ARMS = ("w", "b")


class KeyGrammarError(ValueError):
    """A key expression or a key part that does not fit the grammar."""


@dataclass(frozen=True)
class Route:
    """One key pattern and the message types that travel on it."""

    pattern: str
    """Route below the cell, with `{arm}` / `{service}` placeholders."""
    request: type[Message] | None
    """Query payload type (None for a publication)."""
    reply: type[Message]
    """Reply type for a query, or the published type."""


class Routes(Enum):
    """Every key the services use."""

    ALIVE = Route("alive/{service}", None, m.Empty)
    ROBOT_READY = Route("robot/ready", m.Empty, m.ReadyReply)
    ROBOT_IMAGE = Route("robot/image", m.Empty, m.Image)
    ROBOT_TELEPORT = Route("robot/teleport", m.TeleportCommand, m.OkReply)
    ROBOT_RESET = Route("robot/reset", m.ResetCommand, m.OkReply)
    ARM_TRAJECTORY = Route("robot/arm/{arm}/trajectory", m.ArmTrajectory, m.TrajectoryDone)
    ARM_MOVE_TO = Route("robot/arm/{arm}/move_to", m.MoveToPointCommand, m.TrajectoryDone)
    ARM_MAGNET = Route("robot/arm/{arm}/magnet", m.MagnetCommand, m.OkReply)
    ARM_STATE = Route("robot/arm/{arm}/state", None, m.ArmState)
    SIM_TRUTH = Route("sim/truth/pieces", m.Empty, m.PiecePoses)
    SIM_FAULT = Route("sim/fault", m.FaultCommand, m.OkReply)
    SOLVER_BEST_MOVE = Route("solver/best_move", m.BestMoveRequest, m.BestMoveReply)
    PLANNER_PLAN = Route("planner/plan", m.PlanRequest, m.PlanReply)
    VISION_DETECT_MOVE = Route("vision/detect_move", m.DetectMoveRequest, m.DetectMoveReply)
    VISION_READ_BOARD = Route("vision/read_board", m.ReadBoardRequest, m.ReadBoardReply)
    VISION_CALIBRATE = Route("vision/calibrate", m.Image, m.CalibrateReply)
    GAME_STATE = Route("game/state", None, m.GameState)
    GATEWAY_INBOUND_STATS = Route("gateway/inbound/stats", m.Empty, m.GatewayStats)
    GATEWAY_HARDWARE_STATS = Route("gateway/hardware/stats", m.Empty, m.GatewayStats)


@dataclass(frozen=True)
class ParsedKey:
    """A key split into its parts."""

    cell: str
    route: Routes
    arm: str | None = None
    service: str | None = None


def check_cell(cell: str) -> str:
    """Return the cell id, or raise naming why it is not one."""
    if not _CELL_RE.match(cell):
        raise KeyGrammarError(f"cell id {cell!r} must be 1-32 characters of a-z, 0-9, '_' or '-'")
    return cell


def build(route: Routes, cell: str = DEFAULT_CELL, *, arm: str | None = None,
          service: str | None = None) -> str:
    """The key expression of a route in a cell."""
    pattern = route.value.pattern
    check_cell(cell)
    if "{arm}" in pattern:
        if arm not in ARMS:
            raise KeyGrammarError(f"arm {arm!r} is not one of {', '.join(ARMS)}")
        pattern = pattern.replace("{arm}", arm)
    elif arm is not None:
        raise KeyGrammarError(f"route {route.name} takes no arm")
    if "{service}" in pattern:
        if service is None or not _SERVICE_RE.match(service):
            raise KeyGrammarError(f"service name {service!r} is not a lowercase identifier")
        pattern = pattern.replace("{service}", service)
    elif service is not None:
        raise KeyGrammarError(f"route {route.name} takes no service")
    return f"{ROOT}/{VERSION}/{cell}/{pattern}"


def wildcard(route: Routes, cell: str = DEFAULT_CELL) -> str:
    """The route's key expression with its placeholders as `*` (for subscribers)."""
    check_cell(cell)
    pattern = route.value.pattern.replace("{arm}", "*").replace("{service}", "*")
    return f"{ROOT}/{VERSION}/{cell}/{pattern}"


def parse(key: str) -> ParsedKey:
    """Split a concrete key into cell, route and placeholders; raise naming what does not fit."""
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != ROOT:
        raise KeyGrammarError(f"key {key!r} does not start with {ROOT}/{VERSION}/<cell>/")
    if parts[1] != VERSION:
        raise KeyGrammarError(f"key {key!r} has version {parts[1]!r}, this build speaks {VERSION}")
    cell = check_cell(parts[2])
    rest = parts[3:]
    for route in Routes:
        chunks = route.value.pattern.split("/")
        if len(chunks) != len(rest):
            continue
        found: dict[str, str] = {}
        for chunk, part in zip(chunks, rest, strict=True):
            if chunk in ("{arm}", "{service}"):
                found[chunk[1:-1]] = part
            elif chunk != part:
                break
        else:
            if "arm" in found and found["arm"] not in ARMS:
                raise KeyGrammarError(f"key {key!r}: arm {found['arm']!r} is not one of w, b")
            if "service" in found and not _SERVICE_RE.match(found["service"]):
                raise KeyGrammarError(f"key {key!r}: bad service name {found['service']!r}")
            return ParsedKey(cell, route, found.get("arm"), found.get("service"))
    raise KeyGrammarError(f"key {key!r}: no route {'/'.join(rest)!r}")

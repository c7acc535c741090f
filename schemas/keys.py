"""The Zenoh key grammar: the only place where key expressions are built or parsed.

    key      = "chessbot" "/" "@v1" "/" cell "/" route [ "/" "@" replica ]
    cell     = [a-z0-9_-]+            one board with its pair of arms
    route    = see ROUTES; "{arm}" is "w" or "b", "{service}" a service name
    replica  = [a-z0-9]{1,8}          one replica of a pooled service (vision, planner, solver)

The `@v1` chunk keeps wildcards from ever matching keys of another version. The robot routes are
the same whether the sim or the hardware gateway stands behind them: that is what makes the swap
possible. Each route also names its message types, so a reader knows what travels on it.

Pools: a replica of vision, planner or solver answers every cell (it declares its routes with
`*` for the cell), both on the plain key, where Zenoh gives a query to one replica, and on its
own `@<replica>` key, which lets a client spread its requests. `@` chunks are verbatim in Zenoh:
no wildcard matches them, so nothing that subscribes to a cell's keys sees the addressed copies.
A replica's liveliness token is `chessbot/@v1/pool/replica/<service>/<replica>`; `pool` is
reserved for these tokens and is no board's cell id.
"""

from __future__ import annotations

import re
import typing
from dataclasses import dataclass
from enum import Enum

from schemas import messages as m
from schemas.codec import Message

ROOT = "chessbot"
VERSION = "@v1"
DEFAULT_CELL = "cell0"
POOL_CELL = "pool"
"""The cell part of pool replicas' liveliness tokens (reserved: no board uses it)."""
ANY_CELL = "*"
"""The cell part of the routes a pool replica serves: every cell."""
_REPLICA_RE = re.compile(r"^[a-z0-9]{1,8}$")
_CELL_RE = re.compile(r"^[a-z0-9_-]{1,32}$")
_SERVICE_RE = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")
ARMS = typing.get_args(m.ArmId)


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
    pool: str | None = None
    """The pooled service that answers it (its replicas serve every cell), or None."""


class Routes(Enum):
    """Every key the services use."""

    ALIVE = Route("alive/{service}", None, m.Empty)
    REPLICA_ALIVE = Route("replica/{service}/{replica}", None, m.Empty)
    ROBOT_READY = Route("robot/ready", m.Empty, m.ReadyReply)
    ROBOT_IMAGE = Route("robot/image", m.Empty, m.Image)
    ROBOT_TELEPORT = Route("robot/teleport", m.TeleportCommand, m.OkReply)
    ROBOT_RESET = Route("robot/reset", m.ResetCommand, m.OkReply)
    ARM_TRAJECTORY = Route("robot/arm/{arm}/trajectory", m.ArmTrajectory, m.TrajectoryDone)
    ARM_MOVE_TO = Route("robot/arm/{arm}/move_to", m.MoveToPointCommand, m.TrajectoryDone)
    ARM_MAGNET = Route("robot/arm/{arm}/magnet", m.MagnetCommand, m.OkReply)
    ARM_STATE = Route("robot/arm/{arm}/state", None, m.ArmState)
    ROBOT_HALT = Route("robot/halt", m.HaltCommand, m.OkReply)
    ROBOT_LIVE_IMAGE = Route("robot/live_image", m.Empty, m.Image)
    SIM_TRUTH = Route("sim/truth/pieces", m.Empty, m.PiecePoses)
    SIM_FAULT = Route("sim/fault", m.FaultCommand, m.OkReply)
    SIM_SAFETY = Route("sim/safety", m.SafetyQuery, m.SafetyReport)
    SOLVER_BEST_MOVE = Route("solver/best_move", m.BestMoveRequest, m.BestMoveReply, "solver")
    PLANNER_PLAN = Route("planner/plan", m.PlanRequest, m.PlanReply, "planner")
    PLANNER_STRAIGHT_MOVE = Route(
        "planner/straight_move", m.StraightMoveRequest, m.ArmTrajectory, "planner"
    )
    VISION_DETECT_MOVE = Route(
        "vision/detect_move", m.DetectMoveRequest, m.DetectMoveReply, "vision"
    )
    VISION_READ_BOARD = Route("vision/read_board", m.ReadBoardRequest, m.ReadBoardReply, "vision")
    VISION_CALIBRATE = Route("vision/calibrate", m.Image, m.CalibrateReply, "vision")
    VISION_OVERLAY = Route("vision/overlay", None, m.Image)
    GAME_STATE = Route("game/state", None, m.GameState)
    GAME_VIEW = Route("game/view", None, m.GameView)
    GAME_CAMERA = Route("game/camera", None, m.Image)
    GAME_HUMAN_ACTION = Route("game/human_action", m.HumanAction, m.OkReply)
    GATEWAY_INBOUND_STATS = Route("gateway/inbound/stats", m.Empty, m.GatewayStats)
    GATEWAY_HARDWARE_STATS = Route("gateway/hardware/stats", m.Empty, m.GatewayStats)
    GATEWAY_HARDWARE_SAFETY = Route("gateway/hardware/safety", m.SafetyQuery, m.SafetyReport)


@dataclass(frozen=True)
class ParsedKey:
    """A key split into its parts."""

    cell: str
    route: Routes
    arm: str | None = None
    service: str | None = None
    replica: str | None = None


def check_cell(cell: str) -> str:
    """Return the cell id of a board, or raise naming why it is not one."""
    if not _CELL_RE.match(cell):
        raise KeyGrammarError(f"cell id {cell!r} must be 1-32 characters of a-z, 0-9, '_' or '-'")
    if cell == POOL_CELL:
        raise KeyGrammarError(f"cell id {POOL_CELL!r} is reserved for pool replicas' tokens")
    return cell


def check_replica(replica: str) -> str:
    """Return the replica id, or raise naming why it is not one."""
    if not _REPLICA_RE.match(replica):
        raise KeyGrammarError(f"replica id {replica!r} must be 1-8 characters of a-z or 0-9")
    return replica


def _check_cell_part(route: Routes, cell: str) -> None:
    if route is Routes.REPLICA_ALIVE:
        if cell != POOL_CELL:
            raise KeyGrammarError(f"route {route.name} lives in cell {POOL_CELL!r} only")
    elif cell != ANY_CELL or route.value.pool is None:
        check_cell(cell)


def build(
    route: Routes,
    cell: str = DEFAULT_CELL,
    *,
    arm: str | None = None,
    service: str | None = None,
    replica: str | None = None,
) -> str:
    """The key expression of a route in a cell (ANY_CELL: every cell, for a pool replica's
    queryables); `replica` addresses one replica of a pooled route, or names the replica of a
    REPLICA_ALIVE token."""
    pattern = route.value.pattern
    _check_cell_part(route, cell)
    if "{arm}" in pattern:
        if arm is None or arm not in ARMS:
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
    if "{replica}" in pattern:
        pattern = pattern.replace("{replica}", check_replica(replica or ""))
    elif replica is not None:
        if route.value.pool is None:
            raise KeyGrammarError(f"route {route.name} is not pooled: it takes no replica")
        pattern = f"{pattern}/@{check_replica(replica)}"
    return f"{ROOT}/{VERSION}/{cell}/{pattern}"


def wildcard(route: Routes, cell: str = DEFAULT_CELL) -> str:
    """The route's key expression with its placeholders as `*` (for subscribers)."""
    _check_cell_part(route, cell)
    pattern = route.value.pattern
    for placeholder in ("{arm}", "{service}", "{replica}"):
        pattern = pattern.replace(placeholder, "*")
    return f"{ROOT}/{VERSION}/{cell}/{pattern}"


def replica_tokens(service: str) -> str:
    """The key expression of every replica token of one pooled service."""
    if not _SERVICE_RE.match(service):
        raise KeyGrammarError(f"service name {service!r} is not a lowercase identifier")
    return f"{ROOT}/{VERSION}/{POOL_CELL}/replica/{service}/*"


def parse(key: str) -> ParsedKey:
    """Split a concrete key into cell, route and placeholders; raise naming what does not fit."""
    parts = key.split("/")
    if len(parts) < 4 or parts[0] != ROOT:
        raise KeyGrammarError(f"key {key!r} does not start with {ROOT}/{VERSION}/<cell>/")
    if parts[1] != VERSION:
        raise KeyGrammarError(f"key {key!r} has version {parts[1]!r}, this build speaks {VERSION}")
    cell = parts[2]
    if cell != POOL_CELL:
        check_cell(cell)
    rest = parts[3:]
    addressed: str | None = None
    if rest[-1].startswith("@"):
        addressed = check_replica(rest[-1][1:])
        rest = rest[:-1]
    for route in Routes:
        if (cell == POOL_CELL) != (route is Routes.REPLICA_ALIVE):
            continue
        found = _placeholders(route, rest)
        if found is None:
            continue
        _check_placeholders(key, found)
        if addressed is not None and route.value.pool is None:
            raise KeyGrammarError(f"key {key!r}: route {route.name} takes no replica")
        return ParsedKey(
            cell, route, found.get("arm"), found.get("service"), found.get("replica", addressed)
        )
    raise KeyGrammarError(f"key {key!r}: no route {'/'.join(rest)!r}")


def _placeholders(route: Routes, rest: list[str]) -> dict[str, str] | None:
    """The placeholder values of a key's route part if it is `route`'s, else None."""
    chunks = route.value.pattern.split("/")
    if len(chunks) != len(rest):
        return None
    found: dict[str, str] = {}
    for chunk, part in zip(chunks, rest, strict=True):
        if chunk in ("{arm}", "{service}", "{replica}"):
            found[chunk[1:-1]] = part
        elif chunk != part:
            return None
    return found


def _check_placeholders(key: str, found: dict[str, str]) -> None:
    if "arm" in found and found["arm"] not in ARMS:
        raise KeyGrammarError(f"key {key!r}: arm {found['arm']!r} is not one of {', '.join(ARMS)}")
    if "service" in found and not _SERVICE_RE.match(found["service"]):
        raise KeyGrammarError(f"key {key!r}: bad service name {found['service']!r}")
    if "replica" in found:
        check_replica(found["replica"])

"""The paper's UDP protocol (Table 3) plus our extensions: parse, check, format. Pure.

docs/PROTOCOL.md is the reference of what is on the wire. Two dialects:
`paper` is Table 3 only (untagged `r`, `i`, `p`, `a`, `m`; spaces a1..h8 and `off`);
`tagged` (the default) adds the `<seq>#` tag, the timed-plan commands `s` (upload a chunk of
setpoints) and `g` (run an uploaded plan), the halt `h` (every arm stops, or goes on), and the
space `reserve`.

Every function here is a function of its arguments (no sockets, no bus, no clock), so the
transcript tests can drive request line -> reply line directly. Parsing validates everything a
robot can check without its state (syntax, numbers, names, the arm's workspace); a command that
parses is safe to hand to the robot, and one that does not gets `err,<reason>` and changes
nothing.

Reply format decided here: `ready`, `ok`, the raw image bytes, or `err,<code>: <detail>` where
`<code>` is a snake_case token (the machine-readable part) and `<detail>` has no commas, so a
client that splits on `,` always sees two fields. Tagged requests get the same reply behind
the same `<seq>#`.

Frames: the wire uses the paper's Unreal units, 5000 uu = 1 m, left-handed with z up:
`x_uu = 5000 x`, `y_uu = -5000 y`, `z_uu = 5000 z` (ARCHITECTURE.md).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from schemas.messages import ArmId, Dialect
from services.common import geometry as g
from services.common import kinematics as kin
from services.common.cell import CameraSpec
from services.common.refusal import Refused

UU_PER_M = 5000.0
"""Unreal units per metre (50 uu per cm)."""
MAX_COMMAND_BYTES = 1400
"""Longest command datagram accepted; longer ones get `err,oversize` (a plan chunk fills up
to this; it stays under a 1500-byte Ethernet MTU, so no IP fragmentation)."""
IMAGE_WIDTH_PX = 250
IMAGE_HEIGHT_PX = 250
IMAGE_BYTES = IMAGE_WIDTH_PX * IMAGE_HEIGHT_PX
"""The image reply: 62,500 bytes of 8-bit gray, row-major, row 0 at the top."""
MAX_DATAGRAM_BYTES = 65507
"""The largest UDP payload over IPv4: the largest image reply."""
MAX_SEQ_DIGITS = 18
"""A sequence tag has 1..18 decimal digits (fits in a signed 64-bit integer)."""

_NUMBER_RE = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")
_NON_FINITE = {"nan", "inf", "infinity"}
_SEQ_RE = re.compile(r"^\d{1,18}$")
_FIELDS = {"r": 1, "i": 1, "p": 3, "a": 5, "m": 3, "g": 3, "h": 2}
_FORMS = {
    "r": "r",
    "i": "i",
    "p": "p,<piece>,<space>",
    "a": "a,<arm>,<x>,<y>,<z>",
    "m": "m,<arm>,<0|1>",
    "g": "g,<arm>,<plan>",
    "h": "h,<0|1>",
    "s": "s,<arm>,<plan>,<chunk>,<chunks>,<t>,<x>,<y>,<z>|m,<t>,<0|1>...",
}
PAPER_COMMANDS = frozenset("ripam")
"""Table 3: all that the `paper` dialect knows."""
MAX_PLAN_ID = 10**9
"""Plan ids are 0..10^9."""
MAX_PLAN_CHUNKS = 256
"""A plan has at most this many chunks."""


# --- commands --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Ready:
    """`r`: is the robot ready?"""


@dataclass(frozen=True)
class GetImage:
    """`i`: one camera frame."""


@dataclass(frozen=True)
class Teleport:
    """`p,<piece>,<space>`: put a piece on a square or into the tray (`off`)."""

    piece: str
    """Canonical piece name (`whiteking1`)."""
    space: str
    """A square or `off`."""


@dataclass(frozen=True)
class MoveArm:
    """`a,<arm>,<x>,<y>,<z>`: straight move of the magnet tip, board frame, metres."""

    arm: ArmId
    """`w` or `b`."""
    x_m: float
    """Target x, board frame."""
    y_m: float
    """Target y, board frame."""
    z_m: float
    """Target z, board frame."""


@dataclass(frozen=True)
class Magnet:
    """`m,<arm>,<state>`: switch an electromagnet."""

    arm: ArmId
    """`w` or `b`."""
    on: bool
    """True for `1`."""


@dataclass(frozen=True)
class PlanChunk:
    """`s,<arm>,<plan>,<chunk>,<chunks>,<records>`: part of a timed plan, stored, not run.

    Records are setpoints `<t>,<x>,<y>,<z>` (t: seconds from the plan's start; x, y, z: uu,
    paper frame) and magnet switches `m,<t>,<0|1>`, in time order."""

    arm: ArmId
    """`w` or `b`."""
    plan: int
    """The plan's id, chosen by the controller."""
    index: int
    """This chunk's number, 0..count-1."""
    count: int
    """How many chunks the plan has."""
    points: tuple[tuple[float, float, float, float], ...]
    """(t_s, x_m, y_m, z_m), board frame."""
    magnet: tuple[tuple[float, bool], ...] = ()
    """(t_s, on)."""


@dataclass(frozen=True)
class RunPlan:
    """`g,<arm>,<plan>`: follow an uploaded plan, setpoints interpolated in time; `ok` when
    done."""

    arm: ArmId
    """`w` or `b`."""
    plan: int
    """The plan's id."""


@dataclass(frozen=True)
class Halt:
    """`h,<0|1>` (tagged dialect): 1 every arm makes a controlled stop along its path and
    stands, the magnets as they are, until `h,0` lets them go on from where they stopped.
    The robot answers it at once, even while a `g` or `a` runs (a halt that waited for the
    motion would be no halt)."""

    on: bool
    """True for `1` (halt), False for `0` (go on)."""


Command = Ready | GetImage | Teleport | MoveArm | Magnet | PlanChunk | RunPlan | Halt


@dataclass(frozen=True)
class Request:
    """A parsed datagram: an optional sequence tag and the command."""

    seq: int | None
    """The `<seq>#` tag, or None for an untagged (paper) command."""
    command: Command
    """What to do."""


# --- units and frames ------------------------------------------------------------------------


def uu_to_m(x_uu: float, y_uu: float, z_uu: float) -> tuple[float, float, float]:
    """Paper frame (Unreal units, left-handed) -> board frame (metres, right-handed)."""
    return (x_uu / UU_PER_M, -y_uu / UU_PER_M, z_uu / UU_PER_M)


def m_to_uu(x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
    """Board frame (metres) -> paper frame (Unreal units): x 5000x, y -5000y, z 5000z."""
    return (x_m * UU_PER_M, -y_m * UU_PER_M, z_m * UU_PER_M)


# --- parsing ---------------------------------------------------------------------------------


def split_tag(datagram: bytes) -> tuple[int | None, str]:
    """Check size and encoding, strip the `<seq>#` tag; (seq, command text) or Refused.

    The tag is split off first so that even an error reply can carry it back."""
    if len(datagram) > MAX_COMMAND_BYTES:
        raise Refused(
            "oversize", f"{len(datagram)} bytes; commands are at most {MAX_COMMAND_BYTES}"
        )
    try:
        text = datagram.decode("ascii")
    except UnicodeDecodeError:
        raise Refused("non_ascii", "the datagram is not ASCII") from None
    text = text.strip()
    seq: int | None = None
    if "#" in text:
        tag, _, text = text.partition("#")
        tag = tag.strip()
        if not _SEQ_RE.match(tag):
            raise Refused(
                "bad_seq", f"sequence tag {_show(tag)} is not 1-{MAX_SEQ_DIGITS} decimal digits"
            )
        seq = int(tag)
    return seq, text.strip()


def parse_tag(datagram: bytes) -> int | None:
    """The datagram's sequence tag if it has a well-formed one, else None (for error replies)."""
    try:
        return split_tag(datagram)[0]
    except Refused:
        return None


def parse(datagram: bytes, dialect: Dialect = "tagged", geo: g.Geometry = g.PAPER) -> Request:
    """A datagram -> Request, or Refused naming the first thing wrong. The `paper`
    dialect refuses tags (`tag_refused`) and everything beyond Table 3."""
    seq, text = split_tag(datagram)
    if seq is not None and dialect == "paper":
        raise Refused(
            "tag_refused", "this robot speaks the paper dialect: Table 3 only; no <seq># tags"
        )
    return Request(seq=seq, command=parse_command(text, dialect, geo))


def parse_command(text: str, dialect: Dialect = "tagged", geo: g.Geometry = g.PAPER) -> Command:
    """One untagged command line -> Command, or Refused (targets checked against the arms of
    the cell's geometry)."""
    fields = [f.strip() for f in text.split(",")]
    name = _command_name(fields, dialect)
    if name == "r":
        return Ready()
    if name == "i":
        return GetImage()
    if name == "p":
        return Teleport(piece=_piece(fields[1]), space=_space(fields[2], dialect))
    if name == "s":
        return _plan_chunk(fields, geo)
    if name == "g":
        return RunPlan(arm=_arm(fields[1]), plan=_integer(fields[2], "plan", MAX_PLAN_ID))
    if name == "h":
        if fields[1] not in ("0", "1"):
            raise Refused("bad_state", f"halt state {_show(fields[1])}: want 0 or 1")
        return Halt(on=fields[1] == "1")
    if name == "m":
        arm = _arm(fields[1])
        if fields[2] not in ("0", "1"):
            raise Refused("bad_state", f"magnet state {_show(fields[2])}: want 0 or 1")
        return Magnet(arm=arm, on=fields[2] == "1")
    arm = _arm(fields[1])
    x_uu, y_uu, z_uu = (_number(f, axis) for f, axis in zip(fields[2:], "xyz", strict=True))
    x_m, y_m, z_m = uu_to_m(x_uu, y_uu, z_uu)
    check_target(geo, arm, x_m, y_m, z_m)
    return MoveArm(arm=arm, x_m=x_m, y_m=y_m, z_m=z_m)


def _command_name(fields: list[str], dialect: Dialect) -> str:
    """The command's name, once the dialect knows it and its field count is right."""
    name = fields[0]
    if not name:
        raise Refused("empty", "no command")
    want = _FIELDS.get(name) if name != "s" else len(fields)
    if want is None or (dialect == "paper" and name not in PAPER_COMMANDS):
        known = "r, i, p, a or m" if dialect == "paper" else "r, i, p, a, m, s, g or h"
        raise Refused("unknown_command", f"unknown command {_show(name)}; want {known}")
    if len(fields) != want:
        raise Refused(
            "field_count", f"{name} takes {want} field(s) ({_FORMS[name]}), got {len(fields)}"
        )
    return name


def check_target(geo: g.Geometry, arm: ArmId, x_m: float, y_m: float, z_m: float) -> None:
    """Refused unless the arm can reach the point: `below_board` or `outside_workspace`."""
    if z_m < 0:
        raise Refused("below_board", f"z {z_m * UU_PER_M:g} uu is below the board surface")
    try:
        kin.inverse(geo.arms[arm], x_m, y_m, z_m)
    except kin.Unreachable as exc:
        raise Refused("outside_workspace", _clean(str(exc))) from None


def _arm(text: str) -> ArmId:
    for arm in g.ARM_IDS:
        if text == arm:
            return arm
    raise Refused("unknown_arm", f"arm {_show(text)}: want {' or '.join(g.ARM_IDS)}")


def _piece(text: str) -> str:
    try:
        return g.canonical_piece(text)
    except ValueError:
        raise Refused(
            "unknown_piece",
            f"unknown piece {_show(text)}; want <white|black><type><n> e.g. whitepawn5",
        ) from None


def _space(text: str, dialect: Dialect) -> str:
    if text == "off" or g.is_square(text) or (text == "reserve" and dialect != "paper"):
        return text
    known = "a1..h8 or off" if dialect == "paper" else "a1..h8, off or reserve"
    raise Refused("unknown_space", f"unknown space {_show(text)}; want {known}")


def _integer(text: str, what: str, most: int) -> int:
    if not text.isdigit() or len(text) > 10 or int(text) > most:
        raise Refused("bad_plan", f"{what} {_show(text)}: want an integer 0..{most}")
    return int(text)


def _plan_chunk(fields: list[str], geo: g.Geometry) -> PlanChunk:
    """`s,<arm>,<plan>,<chunk>,<chunks>,<records>` with at least one record."""
    if len(fields) < 9:
        raise Refused("field_count", f"s takes {_FORMS['s']}, got {len(fields)} field(s)")
    arm = _arm(fields[1])
    plan = _integer(fields[2], "plan", MAX_PLAN_ID)
    count = _integer(fields[4], "chunk count", MAX_PLAN_CHUNKS)
    index = _integer(fields[3], "chunk", MAX_PLAN_CHUNKS)
    if not 0 <= index < count:
        raise Refused("bad_plan", f"chunk {index} of {count}: want 0..count-1")
    points: list[tuple[float, float, float, float]] = []
    magnet: list[tuple[float, bool]] = []
    last_t = -math.inf
    i = 5
    while i < len(fields):
        if fields[i] == "m":
            if i + 3 > len(fields) or fields[i + 2] not in ("0", "1"):
                raise Refused("bad_plan", f"field {i}: a magnet record is m,<t>,<0|1>")
            t = _number(fields[i + 1], "t")
            if t < 0:
                raise Refused("bad_plan", f"field {i + 1}: magnet time {t:g} s is negative")
            magnet.append((t, fields[i + 2] == "1"))
            i += 3
            continue
        if i + 4 > len(fields):
            raise Refused("field_count", f"field {i}: a setpoint is <t>,<x>,<y>,<z>")
        t = _number(fields[i], "t")
        if not t > last_t or t < 0:
            raise Refused("bad_plan", f"field {i}: setpoint time {t:g} s does not increase")
        last_t = t
        x_m, y_m, z_m = uu_to_m(
            *(_number(f, a) for f, a in zip(fields[i + 1 : i + 4], "xyz", strict=True))
        )
        check_target(geo, arm, x_m, y_m, z_m)
        points.append((t, x_m, y_m, z_m))
        i += 4
    return PlanChunk(
        arm=arm, plan=plan, index=index, count=count, points=tuple(points), magnet=tuple(magnet)
    )


def _number(text: str, axis: str) -> float:
    if text.lower().lstrip("+-") in _NON_FINITE:
        raise Refused("non_finite", f"{axis} {_show(text)} is not a finite number")
    if not _NUMBER_RE.match(text):
        raise Refused("not_a_number", f"{axis} {_show(text)} is not a number")
    value = float(text)
    if not math.isfinite(value):
        raise Refused("non_finite", f"{axis} {_show(text)} is not a finite number")
    return value


def _show(text: str) -> str:
    """A field quoted for an error detail: short, printable, commas as `;`."""
    short = text if len(text) <= 24 else text[:21] + "..."
    return "'" + _clean(short) + "'"


def _clean(text: str) -> str:
    return "".join(";" if c == "," else c if 32 <= ord(c) < 127 else "?" for c in text)


# --- formatting ------------------------------------------------------------------------------


def format_command(command: Command) -> str:
    """The wire text of a command (untagged); positions in uu with 3 decimals (0.2 um)."""
    if isinstance(command, Ready):
        return "r"
    if isinstance(command, GetImage):
        return "i"
    if isinstance(command, Teleport):
        return f"p,{command.piece},{command.space}"
    if isinstance(command, Magnet):
        return f"m,{command.arm},{1 if command.on else 0}"
    if isinstance(command, RunPlan):
        return f"g,{command.arm},{command.plan}"
    if isinstance(command, Halt):
        return f"h,{1 if command.on else 0}"
    if isinstance(command, PlanChunk):
        return ",".join(
            [
                f"s,{command.arm},{command.plan},{command.index},{command.count}",
                *chunk_records(command.points, command.magnet),
            ]
        )
    x, y, z = m_to_uu(command.x_m, command.y_m, command.z_m)
    return f"a,{command.arm},{_num(x)},{_num(y)},{_num(z)}"


def chunk_records(
    points: tuple[tuple[float, float, float, float], ...], magnet: tuple[tuple[float, bool], ...]
) -> list[str]:
    """The records of a chunk in time order (a magnet switch after the setpoint at its time);
    setpoints to 0.01 uu (2 um), times to 0.1 ms."""
    out: list[tuple[float, int, str]] = []
    for t, x_m, y_m, z_m in points:
        x, y, z = m_to_uu(x_m, y_m, z_m)
        out.append((t, 0, f"{_time(t)},{_num(x, 2)},{_num(y, 2)},{_num(z, 2)}"))
    for t, on in magnet:
        out.append((t, 1, f"m,{_time(t)},{1 if on else 0}"))
    return [text for _, _, text in sorted(out)]


def _time(t_s: float) -> str:
    return f"{t_s:.4f}".rstrip("0").rstrip(".") or "0"


def _num(value: float, digits: int = 3) -> str:
    text = f"{value:.{digits}f}"
    return text[1:] if text.startswith("-") and not text.strip("-0.") else text


def tag(seq: int | None, body: bytes) -> bytes:
    """Prefix `<seq>#` when seq is given."""
    return body if seq is None else f"{seq}#".encode("ascii") + body


def error_reply(code: str, detail: str = "") -> bytes:
    """`err,<code>: <detail>` (no commas in either)."""
    code = _clean(code) or "error"
    return (
        f"err,{code}: {_clean(detail)}".encode("ascii")
        if detail
        else (f"err,{code}".encode("ascii"))
    )


READY_REPLY = b"ready"
OK_REPLY = b"ok"


@dataclass(frozen=True)
class Reply:
    """A parsed reply line, as the controller side sees it."""

    seq: int | None
    """Its tag, None when untagged."""
    kind: str
    """`ready`, `ok`, `err` or `image`."""
    body: bytes = b""
    """Image bytes for `image`; the reason (`code: detail`) for `err`."""

    @property
    def code(self) -> str:
        """The error code of an `err` reply."""
        return self.body.decode("ascii", "replace").split(":", 1)[0].strip()

    @property
    def detail(self) -> str:
        """The error detail of an `err` reply."""
        parts = self.body.decode("ascii", "replace").split(":", 1)
        return parts[1].strip() if len(parts) == 2 else ""


def udp_image_bytes(camera: CameraSpec) -> int:
    """Bytes of the image reply of a cell's camera (width x height x channels); ValueError
    when that exceeds one datagram (with a cell file the image is what its camera sees)."""
    n = camera.width_px * camera.height_px * (3 if camera.color == "rgb" else 1)
    if n > MAX_DATAGRAM_BYTES:
        raise ValueError(
            f"the cell's camera image ({camera.width_px}x{camera.height_px} "
            f"{camera.color}) is {n} bytes, more than one UDP datagram "
            f"({MAX_DATAGRAM_BYTES}): the UDP `i` reply cannot carry it"
        )
    return n


def parse_reply(datagram: bytes, image_bytes: int = IMAGE_BYTES) -> Reply:
    """A reply datagram -> Reply; Refused when it is none of ready, ok, err, image (an image
    is `image_bytes` long: the cell camera's width x height x channels)."""
    seq: int | None = None
    body = datagram
    head = datagram[: MAX_SEQ_DIGITS + 1]
    if b"#" in head:
        t, _, rest = datagram.partition(b"#")
        if t.isdigit():
            seq, body = int(t), rest
    if len(body) == image_bytes:
        return Reply(seq, "image", body)
    text = body.strip()
    if text == READY_REPLY:
        return Reply(seq, "ready")
    if text == OK_REPLY:
        return Reply(seq, "ok")
    if text.startswith(b"err"):
        _, _, reason = text.partition(b",")
        return Reply(seq, "err", reason.strip())
    raise Refused("bad_reply", f"unexpected reply of {len(body)} bytes")

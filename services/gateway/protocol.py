"""The paper's UDP protocol (Table 3) plus the `<seq>#` tag: parse, check, format. Pure.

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

from services.common import geometry as g
from services.common import kinematics as kin

UU_PER_M = 5000.0
"""Unreal units per metre (50 uu per cm)."""
MAX_COMMAND_BYTES = 512
"""Longest command datagram accepted; longer ones get `err,oversize`."""
IMAGE_WIDTH_PX = 250
IMAGE_HEIGHT_PX = 250
IMAGE_BYTES = IMAGE_WIDTH_PX * IMAGE_HEIGHT_PX
"""The image reply: 62,500 bytes of 8-bit gray, row-major, row 0 at the top."""
MAX_SEQ_DIGITS = 18
"""A sequence tag has 1..18 decimal digits (fits in a signed 64-bit integer)."""

_NUMBER_RE = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")
_NON_FINITE = {"nan", "inf", "infinity"}
_SEQ_RE = re.compile(r"^\d{1,18}$")
_FIELDS = {"r": 1, "i": 1, "p": 3, "a": 5, "m": 3}
_FORMS = {"r": "r", "i": "i", "p": "p,<piece>,<space>", "a": "a,<arm>,<x>,<y>,<z>",
          "m": "m,<arm>,<0|1>"}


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

    arm: str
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

    arm: str
    """`w` or `b`."""
    on: bool
    """True for `1`."""


Command = Ready | GetImage | Teleport | MoveArm | Magnet


class ParseError(ValueError):
    """A datagram that is not a valid command; `code` is the reply's reason token."""

    def __init__(self, code: str, detail: str):
        super().__init__(f"{code}: {detail}")
        self.code = code
        """snake_case reason, e.g. `unknown_command`, `field_count`, `outside_workspace`."""
        self.detail = detail
        """Human-readable explanation."""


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
    """Check size and encoding, strip the `<seq>#` tag; (seq, command text) or ParseError.

    The tag is split off first so that even an error reply can carry it back."""
    if len(datagram) > MAX_COMMAND_BYTES:
        raise ParseError("oversize", f"{len(datagram)} bytes; commands are at most "
                         f"{MAX_COMMAND_BYTES}")
    try:
        text = datagram.decode("ascii")
    except UnicodeDecodeError:
        raise ParseError("non_ascii", "the datagram is not ASCII") from None
    text = text.strip()
    seq: int | None = None
    if "#" in text:
        tag, _, text = text.partition("#")
        tag = tag.strip()
        if not _SEQ_RE.match(tag):
            raise ParseError("bad_seq", f"sequence tag {_show(tag)} is not 1-{MAX_SEQ_DIGITS} "
                             "decimal digits")
        seq = int(tag)
    return seq, text.strip()


def parse_tag(datagram: bytes) -> int | None:
    """The datagram's sequence tag if it has a well-formed one, else None (for error replies)."""
    try:
        return split_tag(datagram)[0]
    except ParseError:
        return None


def parse(datagram: bytes) -> Request:
    """A datagram -> Request, or ParseError naming the first thing wrong."""
    seq, text = split_tag(datagram)
    return Request(seq=seq, command=parse_command(text))


def parse_command(text: str) -> Command:
    """One untagged command line -> Command, or ParseError."""
    fields = [f.strip() for f in text.split(",")]
    name = fields[0]
    if not name:
        raise ParseError("empty", "no command")
    want = _FIELDS.get(name)
    if want is None:
        raise ParseError("unknown_command", f"unknown command {_show(name)}; want r, i, p, a "
                         "or m")
    if len(fields) != want:
        raise ParseError("field_count", f"{name} takes {want} field(s) ({_FORMS[name]}), "
                         f"got {len(fields)}")
    if name == "r":
        return Ready()
    if name == "i":
        return GetImage()
    if name == "p":
        return Teleport(piece=_piece(fields[1]), space=_space(fields[2]))
    if name == "m":
        arm = _arm(fields[1])
        if fields[2] not in ("0", "1"):
            raise ParseError("bad_state", f"magnet state {_show(fields[2])}: want 0 or 1")
        return Magnet(arm=arm, on=fields[2] == "1")
    arm = _arm(fields[1])
    x_uu, y_uu, z_uu = (_number(f, axis) for f, axis in zip(fields[2:], "xyz", strict=True))
    x_m, y_m, z_m = uu_to_m(x_uu, y_uu, z_uu)
    check_target(arm, x_m, y_m, z_m)
    return MoveArm(arm=arm, x_m=x_m, y_m=y_m, z_m=z_m)


def check_target(arm: str, x_m: float, y_m: float, z_m: float) -> None:
    """ParseError unless the arm can reach the point: `below_board` or `outside_workspace`."""
    if z_m < 0:
        raise ParseError("below_board", f"z {z_m * UU_PER_M:g} uu is below the board surface")
    try:
        kin.inverse(g.ARMS[arm], x_m, y_m, z_m)
    except kin.Unreachable as exc:
        raise ParseError("outside_workspace", _clean(str(exc))) from None


def _arm(text: str) -> str:
    if text not in g.ARMS:
        raise ParseError("unknown_arm", f"arm {_show(text)}: want w or b")
    return text


def _piece(text: str) -> str:
    try:
        return g.canonical_piece(text)
    except ValueError:
        raise ParseError("unknown_piece", f"unknown piece {_show(text)}; want "
                         "<white|black><type><n> e.g. whitepawn5") from None


def _space(text: str) -> str:
    if text == "off" or g.is_square(text):
        return text
    raise ParseError("unknown_space", f"unknown space {_show(text)}; want a1..h8 or off")


def _number(text: str, axis: str) -> float:
    if text.lower().lstrip("+-") in _NON_FINITE:
        raise ParseError("non_finite", f"{axis} {_show(text)} is not a finite number")
    if not _NUMBER_RE.match(text):
        raise ParseError("not_a_number", f"{axis} {_show(text)} is not a number")
    value = float(text)
    if not math.isfinite(value):
        raise ParseError("non_finite", f"{axis} {_show(text)} is not a finite number")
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
    x, y, z = m_to_uu(command.x_m, command.y_m, command.z_m)
    return f"a,{command.arm},{_num(x)},{_num(y)},{_num(z)}"


def _num(value: float) -> str:
    text = f"{value:.3f}"
    return "0.000" if text == "-0.000" else text


def tag(seq: int | None, body: bytes) -> bytes:
    """Prefix `<seq>#` when seq is given."""
    return body if seq is None else f"{seq}#".encode("ascii") + body


def error_reply(code: str, detail: str = "") -> bytes:
    """`err,<code>: <detail>` (no commas in either)."""
    code = _clean(code) or "error"
    return f"err,{code}: {_clean(detail)}".encode("ascii") if detail else (
        f"err,{code}".encode("ascii"))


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


def parse_reply(datagram: bytes) -> Reply:
    """A reply datagram -> Reply; ParseError when it is none of ready, ok, err, image."""
    seq: int | None = None
    body = datagram
    head = datagram[:MAX_SEQ_DIGITS + 1]
    if b"#" in head:
        t, _, rest = datagram.partition(b"#")
        if t.isdigit():
            seq, body = int(t), rest
    if len(body) == IMAGE_BYTES:
        return Reply(seq, "image", body)
    text = body.strip()
    if text == READY_REPLY:
        return Reply(seq, "ready")
    if text == OK_REPLY:
        return Reply(seq, "ok")
    if text.startswith(b"err"):
        _, _, reason = text.partition(b",")
        return Reply(seq, "err", reason.strip())
    raise ParseError("bad_reply", f"unexpected reply of {len(body)} bytes")

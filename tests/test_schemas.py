"""Message round trips, rejects, and the JSON Schema files kept in sync with the code."""

from __future__ import annotations

import dataclasses
import json
import math
import struct
import types
import typing
from collections.abc import Sequence
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import pytest

from schemas import export
from schemas.codec import (
    SCHEMA_VERSION,
    WIRE_MAGIC,
    Message,
    MessageError,
    Records,
    field_array,
    records_from_columns,
)
from schemas.messages import (
    ALL_MESSAGES,
    ArmTrajectory,
    BestMoveRequest,
    ErrorReply,
    MagnetCommand,
    MagnetEvent,
    MoveToPointCommand,
    TeleportCommand,
    TrajectoryPoint,
)


def example(tp: Any, depth: int = 0) -> Any:
    """A non-default value of any field type used in messages."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        return example(next(a for a in get_args(tp) if a is not type(None)), depth)
    if origin is Literal:
        return get_args(tp)[-1]
    if origin in (tuple, Sequence):
        return (example(get_args(tp)[0], depth + 1),) * 2
    if origin is dict:
        return {"k": example(get_args(tp)[1], depth + 1)}
    if dataclasses.is_dataclass(tp):
        cls = typing.cast(type, tp)
        hints = get_type_hints(cls)
        return cls(**{f.name: example(hints[f.name], depth + 1) for f in dataclasses.fields(cls)})
    return {bool: True, int: 7, float: 0.25, str: "e2e4"}[tp]


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.KIND)
def test_every_message_round_trips(cls: type[Message]) -> None:
    msg = example(cls)
    payload = msg.to_json()
    assert json.loads(payload)["kind"] == cls.KIND
    assert json.loads(payload)["schema_version"] == SCHEMA_VERSION
    assert cls.from_json(payload) == msg


def test_kinds_are_unique() -> None:
    kinds = [cls.KIND for cls in ALL_MESSAGES]
    assert len(kinds) == len(set(kinds))


def test_json_schema_files_match_the_code() -> None:
    expected = export.rendered()
    on_disk = {p.name: p.read_text() for p in export.JSON_DIR.glob("*.schema.json")}
    assert on_disk == expected, "schemas/json is stale: run `python -m schemas.export`"


@pytest.mark.parametrize(
    ("payload", "fragment"),
    [
        (b"not json", "not JSON"),
        (b"[1, 2]", "not a JSON object"),
        (
            b'{"kind": "magnet", "schema_version": 1, "arm": "w", "on": true}',
            "expected a 'teleport'",
        ),
        (
            b'{"kind": "teleport", "schema_version": 2, "piece": "a", "space": "e4"}',
            "schema_version",
        ),
        (
            b'{"kind": "teleport", "schema_version": 1, "piece": "whiteking"}',
            "teleport.space: missing",
        ),
        (
            b'{"kind": "teleport", "schema_version": 1, "piece": "k", "space": "e4", "x": 1}',
            "unknown field(s) x",
        ),
        (
            b'{"kind": "teleport", "schema_version": 1, "piece": 3, "space": "e4"}',
            "teleport.piece: expected a string",
        ),
    ],
)
def test_bad_payloads_are_rejected_naming_the_problem(payload: bytes, fragment: str) -> None:
    with pytest.raises(MessageError, match=None) as info:
        TeleportCommand.from_json(payload)
    assert fragment in str(info.value)


def test_literal_numbers_and_booleans_are_checked() -> None:
    with pytest.raises(MessageError, match="arm: 'x' is not one of"):
        MagnetCommand.from_json(b'{"kind":"magnet","schema_version":1,"arm":"x","on":true}')
    with pytest.raises(MessageError, match="on: expected true or false"):
        MagnetCommand.from_json(b'{"kind":"magnet","schema_version":1,"arm":"w","on":1}')
    with pytest.raises(MessageError, match="x_m: expected a number"):
        MoveToPointCommand.from_json(
            b'{"kind":"move_to_point","schema_version":1,"arm":"w","x_m":"1","y_m":0,"z_m":0}'
        )
    with pytest.raises(MessageError, match="depth: expected an integer"):
        BestMoveRequest.from_json(
            b'{"kind":"best_move_request","schema_version":1,"fen":"x","depth":1.5}'
        )


def test_non_finite_numbers_never_reach_the_wire() -> None:
    with pytest.raises(MessageError, match="non-finite"):
        MoveToPointCommand(arm="w", x_m=float("nan"), y_m=0.0, z_m=0.0).to_json()
    with pytest.raises(MessageError, match="finite"):
        MoveToPointCommand.from_json(
            b'{"kind":"move_to_point","schema_version":1,"arm":"w","x_m":1e999,"y_m":0,"z_m":0}'
        )


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.KIND)
def test_every_message_round_trips_on_the_wire(cls: type[Message]) -> None:
    msg = example(cls)
    assert cls.from_wire(msg.to_wire()) == msg
    assert cls.from_wire(msg.to_json()) == msg  # plain JSON is always accepted


def _trajectory(n: int) -> ArmTrajectory:
    pts = tuple(
        TrajectoryPoint(
            t_s=i * 0.002,
            x_m=0.1 + i * 1e-4,
            y_m=-0.2,
            z_m=0.05,
            shoulder_rad=0.3 - i * 1e-5,
            elbow_rad=1.25,
            quill_m=0.05,
        )
        for i in range(n)
    )
    return ArmTrajectory(
        arm="b", sample_period_s=0.002, points=pts, magnet_events=(MagnetEvent(t_s=0.004, on=True),)
    )


def _frame(payload: bytes) -> tuple[dict[str, Any], bytes]:
    size = int.from_bytes(payload[4:8], "little")
    return json.loads(payload[8 : 8 + size]), payload[8 + size :]


def test_trajectory_points_travel_as_float64_columns() -> None:
    traj = _trajectory(5)
    wire = traj.to_wire()
    assert wire[:4] == WIRE_MAGIC
    header, columns = _frame(wire)
    ref = header["points"]
    assert ref["count"] == 5 and ref["offset"] == 0 and len(columns) == 5 * 7 * 8
    # Column-major little-endian float64, in the order the header names.
    x = struct.unpack_from("<5d", columns, 8 * 5 * ref["columns"].index("x_m"))
    assert x == tuple(p.x_m for p in traj.points)
    assert header["magnet_events"] == [{"t_s": 0.004, "on": True}]
    assert ArmTrajectory.from_wire(wire) == traj
    big = _trajectory(2000)
    assert len(big.to_wire()) < len(big.to_json()) / 2


def test_records_built_from_columns_or_decoded_encode_as_if_built_one_by_one() -> None:
    """A trajectory built from columns, or decoded from the wire, is encoded again from the
    columns it came from: the same bytes as the same points built one by one."""
    built = _trajectory(50)
    cols = {
        name: [getattr(p, name) for p in built.points]
        for name in ("quill_m", "t_s", "x_m", "y_m", "z_m", "shoulder_rad", "elbow_rad")
    }
    fast = dataclasses.replace(built, points=records_from_columns(TrajectoryPoint, cols))
    assert fast == built and fast.to_wire() == built.to_wire()
    # A frame whose columns come in another order decodes to the same points, and re-encodes
    # in the field order.
    header, columns = _frame(built.to_wire())
    order = header["points"]["columns"]
    flipped = list(reversed(order))
    header["points"]["columns"] = flipped
    block = struct.unpack(f"<{50 * 7}d", columns)
    by_name = {n: block[50 * order.index(n) : 50 * (order.index(n) + 1)] for n in order}
    data = b"".join(struct.pack("<50d", *by_name[n]) for n in flipped)
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    decoded = ArmTrajectory.from_wire(WIRE_MAGIC + len(text).to_bytes(4, "little") + text + data)
    assert decoded == built and decoded.to_wire() == built.to_wire()
    with pytest.raises(MessageError, match=r"TrajectoryPoint\[3\]\.x_m: number must be finite"):
        records_from_columns(TrajectoryPoint, {**cols, "x_m": [0.0] * 3 + [math.inf] + [0.0] * 46})
    with pytest.raises(MessageError, match="are not the fields"):
        records_from_columns(TrajectoryPoint, {k: v for k, v in cols.items() if k != "t_s"})


def test_decoded_points_read_like_the_tuple_they_were_built_from() -> None:
    """A decoded trajectory's points are Records: equal to the tuple, indexable from either
    end, sliceable, hashable like it; columns read without building points; read-only."""
    built = _trajectory(40)
    decoded = ArmTrajectory.from_wire(built.to_wire())
    points = decoded.points
    assert isinstance(points, Records) and not isinstance(built.points, Records)
    assert decoded == built and built == decoded and points == built.points
    assert points != built.points[:-1] and points != _trajectory(41).points
    assert len(points) == 40 and points[-1] == built.points[-1] and points[0] == built.points[0]
    assert points[3:9] == built.points[3:9] and list(points) == list(built.points)
    assert hash(decoded) == hash(built)
    assert (
        field_array(points, "x_m", "t_s").tolist()
        == field_array(built.points, "x_m", "t_s").tolist()
        == [[p.x_m, p.t_s] for p in built.points]
    )
    assert points.column("quill_m").tolist() == [p.quill_m for p in built.points]
    with pytest.raises(IndexError):
        ArmTrajectory.from_wire(built.to_wire()).points[40]
    with pytest.raises(KeyError, match="no field 'speed_m_s'"):
        points.column("speed_m_s")
    with pytest.raises(ValueError, match="read-only"):
        points.column("x_m")[0] = 1.0
    assert ArmTrajectory.from_json(decoded.to_json()) == built  # JSON: objects, as before
    assert field_array((), "x_m", "y_m").shape == (0, 2)


def test_bad_frames_are_rejected_naming_the_problem() -> None:
    wire = _trajectory(3).to_wire()
    header, columns = _frame(wire)

    def framed(head: dict[str, Any], body: bytes) -> bytes:
        text = json.dumps(head).encode()
        text += b" " * (-len(text) % 8)
        return WIRE_MAGIC + struct.pack("<I", len(text)) + text + body

    nan = bytearray(columns)
    at = 8 * 3 * header["points"]["columns"].index("z_m") + 8  # z_m of point 1
    nan[at : at + 8] = struct.pack("<d", math.inf)
    cases = [
        (wire[:30], "binary frame header length"),
        (framed(header, columns[:-8]), "do not fit"),
        (framed(header, bytes(nan)), "points[1].z_m: number must be finite"),
        (
            framed({**header, "points": {**header["points"], "columns": ["t_s"]}}, columns),
            "are not the fields",
        ),
        (
            framed({**header, "points": {**header["points"], "count": -1}}, columns),
            "points.count: expected a non-negative integer",
        ),
        (json.dumps(header).encode(), "packed columns outside a binary frame"),
    ]
    for payload, fragment in cases:
        with pytest.raises(MessageError) as info:
            ArmTrajectory.from_wire(payload)
        assert fragment in str(info.value), (fragment, str(info.value))


def test_python_json_spelling_decodes_as_msgspec_spelling() -> None:
    """The codec writes numbers in msgspec's shortest spelling and text as UTF-8; a sender that
    spells them as Python's json does (`1e-05`, `1e+22`, `\\u00e9`) sends the same message."""
    msg = ErrorReply(code="bad_request", message="é 1e-5", service="x")
    spelled = json.dumps(json.loads(msg.to_json())).encode()
    assert b"\\u00e9" in spelled and ErrorReply.from_json(spelled) == msg
    point = MoveToPointCommand(arm="w", x_m=1e-5, y_m=1e22, z_m=-2.5e-7)
    spelled = json.dumps(json.loads(point.to_json())).encode()
    assert b"1e-05" in spelled and b"1e+22" in spelled
    assert (
        MoveToPointCommand.from_json(spelled)
        == point
        == MoveToPointCommand.from_json(point.to_json())
    )

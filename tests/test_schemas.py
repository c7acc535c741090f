"""Message round trips, rejects, and the JSON Schema files kept in sync with the code."""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import pytest

from schemas import export
from schemas.codec import SCHEMA_VERSION, Message, MessageError
from schemas.messages import (
    ALL_MESSAGES,
    BestMoveRequest,
    MagnetCommand,
    MoveToPointCommand,
    TeleportCommand,
)


def example(tp: Any, depth: int = 0) -> Any:
    """A non-default value of any field type used in messages."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        return example(next(a for a in get_args(tp) if a is not type(None)), depth)
    if origin is Literal:
        return get_args(tp)[-1]
    if origin is tuple:
        return (example(get_args(tp)[0], depth + 1),) * 2
    if origin is dict:
        return {"k": example(get_args(tp)[1], depth + 1)}
    if dataclasses.is_dataclass(tp):
        cls = typing.cast(type, tp)
        hints = get_type_hints(cls)
        return cls(**{f.name: example(hints[f.name], depth + 1)
                      for f in dataclasses.fields(cls)})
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


@pytest.mark.parametrize(("payload", "fragment"), [
    (b"not json", "not JSON"),
    (b"[1, 2]", "not a JSON object"),
    (b'{"kind": "magnet", "schema_version": 1, "arm": "w", "on": true}', "expected a 'teleport'"),
    (b'{"kind": "teleport", "schema_version": 2, "piece": "a", "space": "e4"}', "schema_version"),
    (b'{"kind": "teleport", "schema_version": 1, "piece": "whiteking"}', "teleport.space: missing"),
    (b'{"kind": "teleport", "schema_version": 1, "piece": "k", "space": "e4", "x": 1}',
     "unknown field(s) x"),
    (b'{"kind": "teleport", "schema_version": 1, "piece": 3, "space": "e4"}',
     "teleport.piece: expected a string"),
])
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
            b'{"kind":"move_to_point","schema_version":1,"arm":"w","x_m":"1","y_m":0,"z_m":0}')
    with pytest.raises(MessageError, match="depth: expected an integer"):
        BestMoveRequest.from_json(b'{"kind":"best_move_request","schema_version":1,'
                                  b'"fen":"x","depth":1.5}')


def test_non_finite_numbers_never_reach_the_wire() -> None:
    with pytest.raises(MessageError, match="non-finite"):
        MoveToPointCommand(arm="w", x_m=float("nan"), y_m=0.0, z_m=0.0).to_json()
    with pytest.raises(MessageError, match="finite"):
        MoveToPointCommand.from_json(
            b'{"kind":"move_to_point","schema_version":1,"arm":"w","x_m":1e999,"y_m":0,"z_m":0}')

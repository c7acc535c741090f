"""Typed, versioned messages as frozen dataclasses, encoded as JSON on the bus.

Why not a schema library: the bus payloads must be readable by a non-Python robot, so the
JSON Schema of each message is exported from the same type hints that Python checks. This module
is the only place that knows how a dataclass becomes JSON and back.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, ClassVar, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

SCHEMA_VERSION = 1
"""Version of every message in this package; a reader rejects any other."""


class MessageError(ValueError):
    """A payload that is not a valid message of the expected type; the text names the field."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Message:
    """Base of every bus message: a `kind` tag and a `schema_version` travel with each payload."""

    KIND: ClassVar[str] = "message"
    """Tag written into every payload so that a reader can tell messages apart without the key."""

    def to_json(self) -> bytes:
        """Encode as compact UTF-8 JSON with `kind` and `schema_version` first."""
        body: dict[str, Any] = {"kind": self.KIND, "schema_version": SCHEMA_VERSION}
        body.update(_encode(self))
        return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()

    @classmethod
    def from_json(cls: type[M], payload: bytes | str) -> M:
        """Decode and validate a payload; raise MessageError naming the first wrong field."""
        try:
            raw = json.loads(payload)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise MessageError(f"{cls.KIND}: payload is not JSON ({exc})") from None
        return cls.from_dict(raw)

    @classmethod
    def from_dict(cls: type[M], raw: Any) -> M:
        """Validate an already parsed JSON object."""
        if not isinstance(raw, dict):
            raise MessageError(f"{cls.KIND}: payload is not a JSON object")
        kind = raw.get("kind")
        if kind != cls.KIND:
            raise MessageError(f"expected a {cls.KIND!r} message, got kind {kind!r}")
        version = raw.get("schema_version")
        if version != SCHEMA_VERSION:
            raise MessageError(
                f"{cls.KIND}: schema_version {version!r} is not supported (want {SCHEMA_VERSION})"
            )
        fields = {k: v for k, v in raw.items() if k not in ("kind", "schema_version")}
        return typing.cast(M, _decode_dataclass(cls, fields, cls.KIND))


M = TypeVar("M", bound=Message)


def _encode(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _encode(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [_encode(v) for v in value]
    if isinstance(value, dict):
        return {k: _encode(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        raise MessageError(f"non-finite number {value!r} cannot be encoded")
    return value


@functools.cache
def _field_specs(cls: type) -> tuple[tuple[str, Any, bool], ...]:
    """(name, type, required) of a dataclass's fields; cached, since resolving type hints is
    the slowest part of decoding a trajectory of thousands of points."""
    hints = get_type_hints(cls)
    return tuple((f.name, hints[f.name], f.default is dataclasses.MISSING
                  and f.default_factory is dataclasses.MISSING) for f in dataclasses.fields(cls))


def _decode_dataclass(cls: type, raw: Mapping[str, Any], path: str) -> Any:
    specs = _field_specs(cls)
    kwargs: dict[str, Any] = {}
    seen = 0
    for name, tp, required in specs:
        if name in raw:
            seen += 1
            kwargs[name] = _decode(tp, raw[name], f"{path}.{name}")
        elif required:
            raise MessageError(f"{path}.{name}: missing")
    if seen != len(raw):
        unknown = sorted(set(raw) - {name for name, _, _ in specs})
        raise MessageError(f"{path}: unknown field(s) {', '.join(unknown)}")
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise MessageError(f"{path}: {exc}") from None


def _decode(tp: Any, value: Any, path: str) -> Any:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        options = get_args(tp)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _decode(option, value, path)
            except MessageError as exc:
                errors.append(str(exc))
        raise MessageError(errors[0] if len(errors) == 1 else f"{path}: no variant matches")
    if origin is Literal:
        if value not in get_args(tp):
            allowed = ", ".join(repr(a) for a in get_args(tp))
            raise MessageError(f"{path}: {value!r} is not one of {allowed}")
        return value
    if origin is tuple:
        item_tp = get_args(tp)[0]
        if not isinstance(value, list):
            raise MessageError(f"{path}: expected a list")
        return tuple(_decode(item_tp, v, f"{path}[{i}]") for i, v in enumerate(value))
    if origin is dict:
        _, val_tp = get_args(tp)
        if not isinstance(value, dict):
            raise MessageError(f"{path}: expected an object")
        return {k: _decode(val_tp, v, f"{path}.{k}") for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise MessageError(f"{path}: expected an object")
        return _decode_dataclass(typing.cast(type, tp), value, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise MessageError(f"{path}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageError(f"{path}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise MessageError(f"{path}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise MessageError(f"{path}: number must be finite")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise MessageError(f"{path}: expected a string, got {value!r}")
        return value
    raise MessageError(f"{path}: unsupported type {tp!r}")


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one message type, derived from its type hints."""
    defs: dict[str, Any] = {}
    body = _object_schema(cls, defs)
    body["properties"] = {
        "kind": {"const": cls.KIND},
        "schema_version": {"const": SCHEMA_VERSION},
        **body["properties"],
    }
    body["required"] = ["kind", "schema_version", *body["required"]]
    schema: dict[str, Any] = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": f"chessbot/{cls.KIND}.schema.json",
        "title": cls.__name__,
        "description": (cls.__doc__ or "").strip().splitlines()[0],
        **body,
    }
    if defs:
        schema["$defs"] = defs
    return schema


def _object_schema(cls: type, defs: dict[str, Any]) -> dict[str, Any]:
    hints = get_type_hints(cls)
    props: dict[str, Any] = {}
    required: list[str] = []
    for f in dataclasses.fields(cls):
        props[f.name] = _type_schema(hints[f.name], defs)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
    return {"type": "object", "properties": props, "required": required,
            "additionalProperties": False}


def _type_schema(tp: Any, defs: dict[str, Any]) -> dict[str, Any]:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        return {"anyOf": [_type_schema(a, defs) for a in get_args(tp)]}
    if origin is Literal:
        return {"enum": list(get_args(tp))}
    if origin is tuple:
        return {"type": "array", "items": _type_schema(get_args(tp)[0], defs)}
    if origin is dict:
        return {"type": "object", "additionalProperties": _type_schema(get_args(tp)[1], defs)}
    if dataclasses.is_dataclass(tp):
        name = typing.cast(type, tp).__name__
        if name not in defs:
            defs[name] = {}
            defs[name] = _object_schema(typing.cast(type, tp), defs)
        return {"$ref": f"#/$defs/{name}"}
    simple = {bool: "boolean", int: "integer", float: "number", str: "string", type(None): "null"}
    if tp in simple:
        return {"type": simple[tp]}
    raise TypeError(f"no JSON Schema for {tp!r}")

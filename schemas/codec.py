"""Typed, versioned messages as frozen dataclasses, encoded as JSON on the bus.

The bus payloads must be readable by a non-Python robot, so the JSON Schema of each message is
exported from the same type hints that Python checks. This module is the only place that knows
how a dataclass becomes JSON and back. msgspec does the JSON work: it encodes the dataclasses
as they are, and decodes and validates a payload against a msgspec mirror of each dataclass
(`_mirror`: the same fields, unknown fields refused, `kind` and `schema_version` checked), which
is then turned into the frozen dataclass. A failed check becomes one MessageError naming the
field in the project's words (`teleport.piece: expected a string, got int`).

On the bus (`to_wire` / `from_wire`) a message that holds a tuple of all-number records (an
arm trajectory's points) travels as a binary frame: the JSON of the message with that field
replaced by a packed-columns reference, followed by the numbers as little-endian float64
columns (docs/BUS_WIRE.md). A decoded field stays columns (`Records`) until it is read. Every
other message is plain JSON, and `from_wire` accepts plain JSON for every message, packed
fields included.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import operator
import re
import struct
import types
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Annotated, Any, ClassVar, Literal, TypeVar, Union, get_args, get_origin

import msgspec
import numpy as np

SCHEMA_VERSION = 1
"""Version of every message in this package; a reader rejects any other."""
WIRE_MAGIC = b"CBF1"
"""First four bytes of a binary frame (a JSON payload starts with `{`)."""
_FRAME_HEAD = struct.Struct("<4sI")
"""Magic, then the byte length of the JSON header (padded with spaces to a multiple of 8)."""
_FRAME_ALIGN = 8
"""The JSON header, the column section and each packed field's offset align to float64."""


class MessageError(ValueError):
    """A payload that is not a valid message of the expected type; the text names the field."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Message:
    """Base of every bus message: a `kind` tag and a `schema_version` travel with each payload."""

    KIND: ClassVar[str] = "message"
    """Tag written into every payload so that a reader can tell messages apart without the key."""

    def to_json(self) -> bytes:
        """Encode as compact UTF-8 JSON with `kind` and `schema_version` first."""
        return _with_head(self.KIND, _fields_json(self))

    def to_wire(self) -> bytes:
        """Encode for the bus: a binary frame when the message has packed fields, else JSON."""
        plan = _packed_plan(type(self))
        if not plan:
            return self.to_json()
        blobs: list[bytes] = []
        header = _with_head(self.KIND, _fields_json(_substitute(self, plan, blobs)))
        if not blobs:
            return header
        header += b" " * (-len(header) % _FRAME_ALIGN)
        return b"".join([_FRAME_HEAD.pack(WIRE_MAGIC, len(header)), header, *blobs])

    @classmethod
    def from_wire(cls: type[M], payload: bytes) -> M:
        """Decode a bus payload (binary frame or JSON) once; MessageError names what is wrong."""
        header, binary = split_frame(payload, cls.KIND)
        return _decode_bytes(cls, header, binary)

    @classmethod
    def from_json(cls: type[M], payload: bytes | str) -> M:
        """Decode and validate a payload; raise MessageError naming the first wrong field."""
        return _decode_bytes(cls, payload.encode() if isinstance(payload, str) else payload, None)

    @classmethod
    def from_dict(cls: type[M], raw: Any, *, binary: memoryview | None = None) -> M:
        """Validate an already parsed JSON object (`binary`: the frame's column section)."""
        try:
            mirrored = msgspec.convert(raw, _mirror(cls, top=True))
        except msgspec.ValidationError as exc:
            raise _explain(cls, str(exc), lambda: raw) from None
        return typing.cast(M, _builder(cls)(mirrored, binary, cls.KIND))


M = TypeVar("M", bound=Message)
T = TypeVar("T")
F = TypeVar("F", bound=Callable[..., Any])
_per_type = typing.cast(Callable[[F], F], functools.cache)
"""functools.cache for the functions of a type (typed so that a message class may be passed)."""


def split_frame(
    payload: bytes, what: str = "message"
) -> tuple[bytes | memoryview, memoryview | None]:
    """A bus payload's JSON (the header of a binary frame) and the frame's column section."""
    if payload[:4] != WIRE_MAGIC:
        return payload, None
    if len(payload) < _FRAME_HEAD.size:
        raise MessageError(f"{what}: binary frame shorter than its header")
    _, size = _FRAME_HEAD.unpack_from(payload)
    end = _FRAME_HEAD.size + size
    if size % _FRAME_ALIGN or end > len(payload):
        raise MessageError(
            f"{what}: binary frame header length {size} is not a "
            f"multiple of {_FRAME_ALIGN} within the {len(payload)}-byte payload"
        )
    view = memoryview(payload)
    return view[_FRAME_HEAD.size : end], view[end:]


class _Kind(msgspec.Struct):
    kind: Any = None


_KIND_DECODER = msgspec.json.Decoder(_Kind)


def kind_of(payload: bytes) -> Any:
    """The `kind` of a bus payload (None when it names none), without decoding the rest."""
    header, _ = split_frame(payload)
    try:
        return _KIND_DECODER.decode(header).kind
    except msgspec.ValidationError:  # before DecodeError, its base class
        raise MessageError("message: payload is not a JSON object") from None
    except msgspec.DecodeError as exc:
        raise MessageError(f"message: payload is not JSON ({exc})") from None


def _packable(item_tp: Any) -> tuple[str, ...] | None:
    """Field names of a record type that packs into float64 columns (all fields float)."""
    if not dataclasses.is_dataclass(item_tp):
        return None
    hints = _hints(typing.cast(type, item_tp))
    if all(tp is float for tp in hints.values()):
        return tuple(hints)
    return None


@_per_type
def _hints(cls: Any) -> dict[str, Any]:
    """A dataclass's field types, in field order (resolving them is slow: cached)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


class Records(Sequence[T]):
    """An immutable sequence of all-float records kept as float64 columns: what decoding a
    packed field (or `records_from_columns`) gives. The records are built as objects only when
    someone iterates them (the conductor, which only forwards the planner's trajectory, never
    does); `column()` reads one field as an array without building any; encoding it again
    reuses its bytes. It compares equal to a tuple of the same records."""

    __slots__ = ("_block", "_bytes", "_items", "_names", "_type")

    def __init__(self, item_tp: type[T], names: tuple[str, ...], block: np.ndarray):
        self._type = item_tp
        self._names = names
        self._block = np.array(block, dtype="<f8")
        self._block.flags.writeable = False
        self._bytes: bytes | None = None
        self._items: tuple[T, ...] | None = None

    @property
    def names(self) -> tuple[str, ...]:
        """The record's field names, in the order of its fields."""
        return self._names

    def column(self, name: str) -> np.ndarray:
        """One field of every record, as a read-only float64 array."""
        try:
            return typing.cast(np.ndarray, self._block[self._names.index(name)])
        except ValueError:
            raise KeyError(f"{self._type.__name__} has no field {name!r}") from None

    def columns(self, *names: str) -> np.ndarray:
        """Several fields as an (n, len(names)) float64 array, a record a row."""
        return np.stack([self.column(n) for n in names], axis=1)

    def data(self) -> bytes:
        """The columns as they travel in a binary frame (field order, column by column)."""
        if self._bytes is None:
            self._bytes = self._block.tobytes()
        return self._bytes

    def _all(self) -> tuple[T, ...]:
        if self._items is None:
            self._items = _records(self._type, self._names, self._block)
        return self._items

    def __len__(self) -> int:
        return int(self._block.shape[1])

    @typing.overload
    def __getitem__(self, index: int) -> T: ...

    @typing.overload
    def __getitem__(self, index: slice) -> tuple[T, ...]: ...

    def __getitem__(self, index: int | slice) -> T | tuple[T, ...]:
        if isinstance(index, slice):
            return self._all()[index]
        if self._items is None:  # one record (a trajectory's last point): build only it
            one = self._block[:, [operator.index(index)]]  # IndexError past either end
            return typing.cast(T, _records(self._type, self._names, one)[0])
        return self._items[index]

    def __iter__(self) -> Iterator[T]:
        return iter(self._all())

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Records):
            return (
                self._type is other._type
                and self._names == other._names
                and bool(np.array_equal(self._block, other._block))
            )
        if isinstance(other, tuple):
            return self._all() == other
        return NotImplemented

    def __hash__(self) -> int:
        return hash(self._all())

    def __repr__(self) -> str:
        return f"Records({self._type.__name__} x {len(self)})"


def field_array(records: Sequence[Any], *names: str) -> np.ndarray:
    """The named fields of every record as an (n, len(names)) float64 array: straight from
    the columns of Records, else read record by record (a plain tuple)."""
    if isinstance(records, Records):
        return records.columns(*names)
    return np.array([[getattr(r, n) for n in names] for r in records], dtype=float).reshape(
        len(records), len(names)
    )


def _pack(records: Sequence[Any], names: tuple[str, ...], blobs: list[bytes]) -> dict[str, Any]:
    if isinstance(records, Records) and records.names == names:
        data = records.data()
    else:
        columns = np.array([operator.attrgetter(*names)(r) for r in records], dtype="<f8")
        if not np.isfinite(columns).all():
            raise MessageError("non-finite number cannot be encoded")
        data = columns.T.tobytes()
    offset = sum(len(b) for b in blobs)
    blobs.append(data)
    return {"columns": list(names), "count": len(records), "offset": offset}


def records_from_columns(item_tp: type[T], columns: Mapping[str, Any]) -> Records[T]:
    """Records of a dataclass whose fields are all floats, from one array per field (equal
    lengths, finite), without building a record each (see Records). MessageError names a
    missing or non-finite column."""
    names = _packable(item_tp)
    if names is None:
        raise MessageError(f"{item_tp.__name__} is not a record of floats")
    missing = sorted(set(names) - set(columns))
    if missing or len(columns) != len(names):
        raise MessageError(
            f"{item_tp.__name__}: columns {sorted(columns)} are not the fields {list(names)}"
        )
    block = np.array([np.asarray(columns[n], dtype="<f8") for n in names])
    if block.ndim != 2:
        raise MessageError(f"{item_tp.__name__}: columns of different lengths")
    finite = np.isfinite(block)
    if not finite.all():
        c, i = (int(x[0]) for x in np.nonzero(~finite))
        raise MessageError(f"{item_tp.__name__}[{i}].{names[c]}: number must be finite")
    return Records(item_tp, names, block)


def _records(item_tp: type, names: tuple[str, ...], block: np.ndarray) -> tuple[Any, ...]:
    """Records from validated float64 columns (one row of `block` a field, in `names` order)."""
    cols = [row.tolist() for row in block]
    if hasattr(item_tp, "__slots__") or hasattr(item_tp, "__post_init__"):
        return tuple(
            item_tp(**dict(zip(names, row, strict=True))) for row in zip(*cols, strict=True)
        )
    # Plain frozen dataclasses of floats, already validated: fill __dict__ directly, since
    # __init__ sets each field through object.__setattr__ (thousands of points).
    new = object.__new__
    out = []
    for row in zip(*cols, strict=True):
        record: Any = new(item_tp)
        record.__dict__.update(zip(names, row, strict=True))
        out.append(record)
    return tuple(out)


# --- encoding -------------------------------------------------------------------------------


def _enc_hook(value: Any) -> Any:
    if isinstance(value, Records):  # plain JSON: the records as objects
        return list(value)
    raise NotImplementedError(f"cannot encode {type(value).__name__}")


_ENCODER = msgspec.json.Encoder(enc_hook=_enc_hook)
_NON_FINITE_SIGN = b"null"
"""msgspec writes a NaN or an infinity as null: only a body holding null is searched for one."""


def _fields_json(value: Any) -> bytes:
    """A dataclass's fields as a JSON object; MessageError for a non-finite number."""
    body = _ENCODER.encode(value)
    if _NON_FINITE_SIGN in body:
        _check_finite(value)
    return body


def _check_finite(value: Any) -> None:
    if isinstance(value, float):
        if not math.isfinite(value):
            raise MessageError(f"non-finite number {value!r} cannot be encoded")
    elif dataclasses.is_dataclass(value):
        for name in _hints(typing.cast(type, type(value))):
            _check_finite(getattr(value, name))
    elif isinstance(value, tuple | list):
        for item in value:
            _check_finite(item)
    elif isinstance(value, dict):
        for item in value.values():
            _check_finite(item)


@functools.cache
def _head(kind: str) -> bytes:
    return b'{"kind":' + msgspec.json.encode(kind) + b',"schema_version":%d' % SCHEMA_VERSION


def _with_head(kind: str, body: bytes) -> bytes:
    """`{"kind":...,"schema_version":1` before the fields of an encoded dataclass."""
    return _head(kind) + (b"}" if body == b"{}" else b"," + body[1:])


_Plan = tuple[tuple[str, "tuple[str, ...] | _Plan"], ...]


@_per_type
def _packed_plan(cls: type) -> _Plan:
    """The fields of a dataclass that pack into columns in a binary frame (a record tuple's
    field names), or hold such a field (the plan of that dataclass), reached through fields."""
    plan: list[tuple[str, tuple[str, ...] | _Plan]] = []
    for name, tp in _hints(cls).items():
        for option in get_args(tp) if get_origin(tp) in (Union, types.UnionType) else (tp,):
            if get_origin(option) in (tuple, Sequence):
                names = _packable(get_args(option)[0])
                if names is not None:
                    plan.append((name, names))
            elif dataclasses.is_dataclass(option):
                sub = _packed_plan(typing.cast(type, option))
                if sub:
                    plan.append((name, sub))
    return tuple(plan)


def _substitute(value: Any, plan: _Plan, blobs: list[bytes]) -> Any:
    """A shallow copy of a dataclass whose packed fields are references to `blobs`."""
    copy = object.__new__(type(value))
    copy.__dict__.update(value.__dict__)
    for name, how in plan:
        v = getattr(value, name)
        if how and isinstance(how[0], str):
            names = how
            if isinstance(v, Records) or (
                isinstance(v, tuple)
                and v
                and all(type(r) is type(v[0]) for r in v)
                and _packable(type(v[0])) == names
            ):
                copy.__dict__[name] = _pack(v, names, blobs)
        elif dataclasses.is_dataclass(v):
            copy.__dict__[name] = _substitute(v, typing.cast(_Plan, how), blobs)
    return copy


# --- decoding -------------------------------------------------------------------------------


class PackedColumns(msgspec.Struct, forbid_unknown_fields=True):
    """Only in a binary frame (docs/BUS_WIRE.md): the records are `count` rows of little-endian
    float64, stored column by column in the order of `columns` (the record's field names),
    starting `offset` bytes into the frame's column section."""

    columns: list[str]
    count: Annotated[int, msgspec.Meta(ge=0)]
    offset: Annotated[int, msgspec.Meta(ge=0, multiple_of=_FRAME_ALIGN)]


@_per_type
def _mirror(cls: Any, *, top: bool = False) -> type[msgspec.Struct]:
    """The msgspec Struct a dataclass is checked as: the same fields and defaults, unknown
    fields refused; a message at the top of a payload also has `kind` and `schema_version`."""
    fields: list[Any] = []
    if top:
        fields += [("kind", _literal(cls.KIND)), ("schema_version", _literal(SCHEMA_VERSION))]
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        tp = _mirror_type(hints[f.name])
        if f.default is not dataclasses.MISSING:
            fields.append((f.name, tp, f.default))
        elif f.default_factory is not dataclasses.MISSING:
            fields.append((f.name, tp, msgspec.field(default_factory=f.default_factory)))
        else:
            fields.append((f.name, tp))
    return msgspec.defstruct(cls.__name__, fields, kw_only=True, forbid_unknown_fields=True)


_GENERIC: dict[Any, Any] = {Literal: Literal, Union: Union, tuple: tuple, dict: dict}
"""The generics a mirror type is built from at run time (typed Any: no static type is meant)."""


def _literal(value: Any) -> Any:
    return _GENERIC[Literal][value]


def _mirror_type(tp: Any) -> Any:
    """A field type with each dataclass replaced by its mirror (and a packable record tuple
    also allowed as PackedColumns)."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        return _GENERIC[Union][tuple(_mirror_type(a) for a in get_args(tp))]
    if origin in (tuple, Sequence):
        item = get_args(tp)[0]
        array = _GENERIC[tuple][_mirror_type(item), ...]
        return array | PackedColumns if _packable(item) is not None else array
    if origin is dict:
        key, val = get_args(tp)
        return _GENERIC[dict][key, _mirror_type(val)]
    if dataclasses.is_dataclass(tp):
        return _mirror(typing.cast(type, tp))
    return tp


@_per_type
def _decoder(cls: Any) -> msgspec.json.Decoder[Any]:
    return msgspec.json.Decoder(_mirror(cls, top=True))


def _decode_bytes(cls: type[M], data: bytes | memoryview, binary: memoryview | None) -> M:
    try:
        mirrored = _decoder(cls).decode(data)
    except msgspec.ValidationError as exc:  # before DecodeError, its base class
        raise _explain(cls, str(exc), lambda: json.loads(bytes(data))) from None
    except msgspec.DecodeError as exc:
        raise MessageError(f"{cls.KIND}: payload is not JSON ({exc})") from None
    return typing.cast(M, _builder(cls)(mirrored, binary, cls.KIND))


_Convert = Callable[[Any, "memoryview | None", str], Any]
"""Mirror value, the frame's column section, the value's path -> the dataclass value."""


@_per_type
def _builder(cls: Any) -> _Convert:
    """Mirror Struct -> frozen dataclass, with each field's value converted as its type says."""
    names = tuple(_hints(cls))
    convert = [(name, c) for name, tp in _hints(cls).items() if (c := _converter(tp)) is not None]
    direct = not hasattr(cls, "__post_init__")

    def build(obj: Any, binary: memoryview | None, path: str) -> Any:
        values = {name: getattr(obj, name) for name in names}
        for name, c in convert:
            values[name] = c(values[name], binary, f"{path}.{name}")
        if direct:  # fields already checked: set them as __init__ would, minus its checks
            out: Any = object.__new__(cls)
            out.__dict__.update(values)
            return out
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:
            raise MessageError(f"{path}: {exc}") from None

    return build


def _converter(tp: Any) -> _Convert | None:
    """How a decoded mirror value becomes the field's value; None: it already is."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        found = [c for a in get_args(tp) if (c := _converter(a)) is not None]
        if not found:
            return None
        inner = found[0]  # msgspec allows one object-like and one array-like type a union
        return lambda v, binary, path: (
            v if v is None or isinstance(v, str | int | float) else inner(v, binary, path)
        )
    if origin in (tuple, Sequence):
        item = get_args(tp)[0]
        names = _packable(item)
        if names is not None:
            return lambda v, binary, path: (
                _unpack(item, names, v, path, binary)
                if isinstance(v, PackedColumns)
                else _records_of(item, names, v)
            )
        item_of = _converter(item)
        if item_of is None:
            return None
        return lambda v, binary, path: tuple(
            item_of(x, binary, f"{path}[{i}]") for i, x in enumerate(v)
        )
    if origin is dict:
        value_of = _converter(get_args(tp)[1])
        if value_of is None:
            return None
        return lambda v, binary, path: {k: value_of(x, binary, f"{path}.{k}") for k, x in v.items()}
    if dataclasses.is_dataclass(tp):
        return _builder(typing.cast(type, tp))
    return None


def _records_of(item_tp: type, names: tuple[str, ...], mirrored: Sequence[Any]) -> tuple[Any, ...]:
    """Records given as JSON objects (checked by their mirror) as a tuple of records."""
    if not mirrored:
        return ()
    get = operator.attrgetter(*names)
    rows = [get(m) for m in mirrored] if len(names) > 1 else [(get(m),) for m in mirrored]
    return _records(item_tp, names, np.array(rows, dtype="<f8").T)


def _unpack(
    item_tp: type, names: tuple[str, ...], ref: PackedColumns, path: str, binary: memoryview | None
) -> Records[Any]:
    """Records from a packed-columns reference into the frame's column section."""
    if binary is None:
        raise MessageError(f"{path}: packed columns outside a binary frame")
    columns, count, offset = ref.columns, ref.count, ref.offset
    if sorted(columns) != sorted(names):
        raise MessageError(f"{path}: columns {columns!r} are not the fields {list(names)}")
    size = 8 * count * len(names)
    if offset + size > len(binary):
        raise MessageError(
            f"{path}: {count} rows at offset {offset} do not fit the "
            f"{len(binary)}-byte column section"
        )
    block = np.frombuffer(binary, dtype="<f8", count=count * len(names), offset=offset).reshape(
        len(names), count
    )
    finite = np.isfinite(block)
    if not finite.all():
        c, i = (int(x[0]) for x in np.nonzero(~finite))
        raise MessageError(f"{path}[{i}].{columns[c]}: number must be finite")
    if list(names) != columns:
        block = block[[columns.index(n) for n in names]]
    return Records(item_tp, names, block)


# --- errors ---------------------------------------------------------------------------------

_Step = str | int | None
"""One step of a path into a payload: a field name, a list index, a dict key not yet known."""
_TYPE_WORDS = {
    "str": "a string",
    "int": "an integer",
    "float": "a number",
    "bool": "true or false",
    "object": "an object",
    "array": "a list",
    "null": "null",
}
_RULES: tuple[tuple[re.Pattern[str], Callable[[re.Match[str]], str]], ...] = (
    (re.compile(r"Object missing required field `(.+)`"), lambda m: f".{m[1]}: missing"),
    (re.compile(r"Object contains unknown field `(.+)`"), lambda m: f": unknown field(s) {m[1]}"),
    (
        re.compile(r"Expected `(.+?)`, got `(.+)`"),
        lambda m: (
            ": expected "
            + " or ".join(_TYPE_WORDS.get(w, w) for w in m[1].split(" | "))
            + f", got {m[2]}"
        ),
    ),
    (re.compile(r"Expected `int` >= 0"), lambda m: ": expected a non-negative integer"),
    (re.compile(r"Number out of range"), lambda m: ": number out of range (must be finite)"),
)
"""msgspec's error text -> the project's wording, after the path it names."""


def _explain(cls: type[Message], text: str, raw: Callable[[], Any]) -> MessageError:
    """A msgspec ValidationError's text as one MessageError naming the field, in our words."""
    what, _, where = text.partition(" - at `")
    steps = _steps(where.rstrip("`"))
    if None in steps:  # msgspec names no dict key: find the entry that fails
        steps = _find_keys(cls, steps, raw())
    if steps == ["kind"] or (not steps and what == "Object missing required field `kind`"):
        got = what.removeprefix("Invalid enum value ") if steps else "None"
        return MessageError(f"expected a {cls.KIND!r} message, got kind {got}")
    if steps == ["schema_version"] and what.startswith("Invalid enum value"):
        return MessageError(
            f"{cls.KIND}: schema_version {what.split()[-1]} is not supported "
            f"(want {SCHEMA_VERSION})"
        )
    if not steps and what.startswith("Expected `object`"):
        return MessageError(f"{cls.KIND}: payload is not a JSON object")
    path = cls.KIND + "".join(f"[{s}]" if isinstance(s, int) else f".{s}" for s in steps)
    if what.startswith("Invalid enum value "):
        allowed = ", ".join(repr(a) for a in _literals(_type_at(cls, steps)))
        return MessageError(
            f"{path}: {what.removeprefix('Invalid enum value ')} is not one of {allowed}"
        )
    for pattern, word in _RULES:
        if (m := pattern.fullmatch(what)) is not None:
            return MessageError(path + word(m))
    return MessageError(f"{path}: {what}")


def _steps(where: str) -> list[_Step]:
    steps: list[_Step] = []
    for name, index in re.findall(r"\.([^.\[]+)|\[([^\]]*)\]", where.removeprefix("$")):
        steps.append(name if name else None if index == "..." else int(index))
    return steps


def _type_at(cls: type, steps: Sequence[_Step]) -> Any:
    """The declared type at a path into a message."""
    tp: Any = cls
    for step in steps:
        options = get_args(tp) if get_origin(tp) in (Union, types.UnionType) else (tp,)
        for option in options:
            origin = get_origin(option)
            if isinstance(step, str) and dataclasses.is_dataclass(option):
                tp = _hints(typing.cast(type, option))[step]
                break
            if isinstance(step, int) and origin in (tuple, Sequence):
                tp = get_args(option)[0]
                break
            if step is None and origin is dict:
                tp = get_args(option)[1]
                break
    return tp


def _literals(tp: Any) -> tuple[Any, ...]:
    if get_origin(tp) is Literal:
        return get_args(tp)
    return tuple(v for a in get_args(tp) for v in _literals(a))


def _find_keys(cls: type, steps: list[_Step], raw: Any) -> list[_Step]:
    """`steps` with each unknown dict key replaced by the key of the first entry that fails."""
    found = list(steps)
    for i, step in enumerate(steps):
        if step is None and isinstance(raw, dict):
            check = _mirror_type(_type_at(cls, [*found[:i], None]))
            for key, value in raw.items():
                try:
                    msgspec.convert(value, check)
                except msgspec.ValidationError:
                    found[i], raw = key, value
                    break
        elif isinstance(raw, dict | list):
            try:
                raw = raw[step]  # type: ignore[index]
            except (KeyError, IndexError, TypeError):
                break
    return found


# --- JSON Schema ----------------------------------------------------------------------------


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one message type, derived from its type hints."""
    _, defs = msgspec.json.schema_components(
        [_mirror(cls, top=True)], ref_template="#/$defs/{name}"
    )
    body = defs.pop(cls.__name__)
    body["properties"]["kind"] = {"const": cls.KIND}
    body["properties"]["schema_version"] = {"const": SCHEMA_VERSION}
    for part in (body, *defs.values()):
        part.pop("title", None)
        if "description" in part:  # a docstring: one line
            part["description"] = " ".join(part["description"].split())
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

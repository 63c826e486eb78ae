"""The reason a refused payload is counted under, from msgspec's account of what was wrong.

The reasons are those the receivers count (`MessageError.reason`): `shape` for a missing
or unexpected field or a row (a pose, a neighbour...) of the wrong form, `type` for a
value of the wrong kind, `value` for one out of its bounds, `oversized` for one too long,
`version` and `wrong-type` for the `v` and `type` keys, `msgpack` for a key that is not
text. A check raised as a `MessageError` (by a hook or a `__post_init__`) keeps its own.
"""

from __future__ import annotations

import functools
import re
from typing import Any

import msgspec
import msgspec.inspect as mi

from swarm.core.errors import MessageError

_BOUND = re.compile(r"^Expected `[^`]*` (>=|<=|>|<) ")
_NAMED = re.compile(r"^Object (missing required|contains unknown) field `([^`]*)`")
_WHERE = " - at `"


def refusal(cls: Any, err: msgspec.ValidationError, data: Any) -> MessageError:
    """The `MessageError` for msgspec's refusal `err` of `data`, a payload of message
    class `cls`."""
    if isinstance(err.__cause__, MessageError):
        return err.__cause__
    what, _, where = str(err).partition(_WHERE)
    where = where.removesuffix("`")
    named = _NAMED.match(what)
    if named:
        missing, name = named.group(1) == "missing required", named.group(2)
        return MessageError("shape", f"{'missing' if missing else 'unexpected'} field "
                                     f"{name!r}")
    if where.startswith("key` in `"):  # a map's key
        path = where.removeprefix("key` in `")
        if ", got `" in what:
            return MessageError("msgpack", f"{_field_path(path)}: a map key that is not "
                                           f"text")
        return MessageError(_reason(what, is_row=False), f"{_field_path(path)} key: {what}")
    path = where or "$"
    name = _top_field(path)
    detail = f"{_field_path(path)}: {what}"
    if name == "v":
        return MessageError("version", detail)
    if name == "type":
        return MessageError("wrong-type", detail)
    if path == f"$.{name}" and name in cls.REFUSED_AS:
        return MessageError(cls.REFUSED_AS[name], detail)
    if _in_a_row_of_the_wrong_length(cls, data, path):  # msgspec reads the items first
        return MessageError("shape", detail)
    is_row = path.endswith("]") or name in row_fields(cls)
    return MessageError(_reason(what, is_row), detail)


def _reason(what: str, is_row: bool) -> str:
    if "of length <=" in what:
        return "oversized"
    if "length" in what:  # a row of the wrong length, an empty blob
        return "shape"
    if _BOUND.match(what) or what.startswith(("Invalid enum value", "Invalid value")):
        return "value"
    if what.startswith("Expected `array`, got") and is_row:
        return "shape"
    if what.startswith("Expected `") and ", got `" in what:
        return "type"
    return "value"


_ITEM = re.compile(r"\$\.(\w+)((?:\[\d+\])*)\[\d+\]")


def _in_a_row_of_the_wrong_length(cls: Any, data: Any, path: str) -> bool:
    """Whether the item at `path` (`$.neighbours[2][0]`) is in a row (a fixed-length array)
    that is not an array of that length: a refusal only, so the payload is read again."""
    m = _ITEM.fullmatch(path)
    if not m:
        return False
    kind = next((f.type for f in _info(cls).fields if f.name == m.group(1)), None)
    try:
        row = msgspec.msgpack.decode(data)[m.group(1)]
        for i in map(int, re.findall(r"\d+", m.group(2))):
            row, kind = row[i], kind.item_type  # type: ignore[union-attr]
    except (msgspec.DecodeError, KeyError, IndexError, TypeError, AttributeError):
        return False
    if isinstance(kind, mi.TupleType):
        size = len(kind.item_types)
    elif isinstance(kind, mi.StructType) and kind.array_like:
        size = len(kind.fields)
    else:
        return False
    return not (isinstance(row, list) and len(row) == size)


def _top_field(path: str) -> str:
    """`$.robots[3][0]` -> `robots`."""
    return re.split(r"[.\[]", path.removeprefix("$."), maxsplit=1)[0] if path != "$" else ""


def _field_path(path: str) -> str:
    return path.removeprefix("$.") if path != "$" else "payload"


@functools.cache
def row_fields(cls: Any) -> frozenset[str]:
    """The fields of `cls` that are rows: arrays of a fixed length (a pose, a pair...),
    whose wrong form the wire calls `shape` rather than `type`."""
    return frozenset(f.name for f in _info(cls).fields if isinstance(f.type, mi.TupleType)
                     or (isinstance(f.type, mi.StructType) and f.type.array_like))


@functools.cache
def _info(cls: Any) -> mi.StructType:
    info = mi.type_info(cls)
    assert isinstance(info, mi.StructType)
    return info

"""`Message`: the base of every wire message, a frozen `msgspec.Struct` encoded as msgpack.

Every payload is a msgpack map whose first keys are `v` (the protocol version) and `type`,
then the message's fields in their declared order. `decode` is the one validating decoder
of every type: wrong type, shape, range, size or sender raises `MessageError` with a short
reason code; nothing else escapes it.
"""

from __future__ import annotations

import functools
from typing import Any, ClassVar, TypeVar

import msgspec
import numpy as np

from swarm.core.errors import MessageError
from swarm.core.wire.fields import MAX_MESSAGE_BYTES, PROTOCOL_VERSION
from swarm.core.wire.refusals import refusal

_M = TypeVar("_M", bound="Message")
MAX_RANGES = 10_000
"""The most laser beams a scan may have (a `Sense`'s ranges)."""


class Message(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True,
              tag_field="v", tag=PROTOCOL_VERSION):
    """Base of every wire message. Each subclass declares `TYPE` and a `type` field of that
    value (`wire_type`), then its fields, each with its type and bounds
    (`swarm.core.wire.fields`): that declaration is both the encoding and the checks."""

    TYPE: ClassVar[str] = ""
    # how a refusal of a whole field is counted where it differs from the rule of
    # `refusals` (`{"counters": "shape"}`: a status whose counters are not a small map)
    REFUSED_AS: ClassVar[dict[str, str]] = {}

    def encode(self) -> bytes:
        """The msgpack payload: `v`, `type`, then the fields in declared order."""
        return _ENCODER.encode(self)

    @classmethod
    def decode(cls: type[_M], data: bytes, *, sender: int | None = None,
               max_bytes: int = MAX_MESSAGE_BYTES) -> _M:
        """Validate and build; `sender` is the robot id the key expression says sent it."""
        msg: _M = read(cls, _decoder(cls), data, max_bytes)
        if sender is not None and msg.origin() != sender:
            raise MessageError("sender", f"message from robot {msg.origin()} on robot "
                                         f"{sender}'s key")
        return msg

    def origin(self) -> int | None:
        """The robot that sent this message (None for the world's messages)."""
        return None


def read(cls: type[Message], decoder: msgspec.msgpack.Decoder, data: Any,
         max_bytes: int) -> Any:
    """`decoder`'s reading of a payload of `cls`'s type and protocol version; every refusal
    as a `MessageError`, in the order of the checks: bytes, size, msgpack, map, version,
    type, then the fields."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MessageError("type", "payload is not bytes")
    if len(data) > max_bytes:
        raise MessageError("oversized", f"{len(data)} bytes exceed {max_bytes}")
    head = _head(cls)
    if data[1:1 + len(head)] != head:  # not laid out as `encode` lays it out: look closer
        check_head(cls, data)
    entries = _entries(cls)
    exact = _map_len(data) == entries
    if entries and not exact:  # msgspec reads an absent field as its default
        check_keys(cls, data)
    try:
        msg = decoder.decode(data)
    except msgspec.ValidationError as err:
        malformed = _malformed(data)  # msgspec checks a value before it reads the rest
        if malformed:
            raise malformed from None
        check_keys(cls, data)
        raise refusal(cls, err, data) from None
    except msgspec.DecodeError as err:
        raise MessageError("msgpack", f"not msgpack: {err}") from None
    if entries and exact and any(getattr(msg, f, msgspec.UNSET) is not msgspec.UNSET
                                 for f in _unset(cls)):
        check_keys(cls, data)  # an `UNSET` field came in the place of one left off
    return msg


class _Head(msgspec.Struct):
    """The two keys every payload starts with (any other key is skipped unread)."""

    v: Any = None
    type: Any = None


_HEAD = msgspec.msgpack.Decoder(_Head)


def head_type(data: Any) -> Any:
    """The `type` of a payload (None when it has none); refuses what is not a msgpack map
    with text keys."""
    return _read_head(data, "wrong-type").type


def check_head(cls: type[Message], data: Any) -> None:
    """Refuse a payload that is not a map of `cls`'s type and protocol version, wherever in
    the map its `v` and `type` are."""
    head = _read_head(data, "shape")
    if type(head.v) is not int or head.v != PROTOCOL_VERSION:
        raise MessageError("version", f"protocol version {head.v!r}, expected "
                                      f"{PROTOCOL_VERSION}")
    if head.type != cls.TYPE:
        raise MessageError("wrong-type", f"type {head.type!r}, expected {cls.TYPE!r}")


def check_keys(cls: type[Message], data: Any) -> None:
    """Refuse a payload with a field `cls` does not have, or without one it has (a field
    with a default included: the wire carries every field, but those `omit_defaults`
    leaves off at their defaults and those that are `UNSET`). The keys come first: a
    payload of the wrong shape is refused as such, whatever its values."""
    try:
        keys = _KEYS.decode(data).keys()
    except (msgspec.DecodeError, msgspec.ValidationError):
        return  # the decoder names what is wrong
    extra = keys - set(cls.__struct_fields__) - {"v"}
    if extra:
        raise MessageError("shape", f"unexpected field {sorted(extra)[0]!r}")
    missing = _on_the_wire(cls) - keys
    if missing:
        raise MessageError("shape", f"missing field {sorted(missing)[0]!r}")


@functools.cache
def _on_the_wire(cls: type[Message]) -> frozenset[str]:
    """The fields every payload of `cls` carries."""
    omitted = cls.__struct_config__.omit_defaults
    return frozenset(f.name for f in msgspec.structs.fields(cls)
                     if f.required or not (omitted or f.default is msgspec.UNSET))


@functools.cache
def _unset(cls: type[Message]) -> tuple[str, ...]:
    """The fields of `cls` left off the wire when they are `UNSET`."""
    return tuple(f.name for f in msgspec.structs.fields(cls) if f.default is msgspec.UNSET)


_KEYS = msgspec.msgpack.Decoder(dict[str, msgspec.Raw])


def _map_len(data: Any) -> int:
    """The entries of a payload that is a map of fewer than 16 (what `encode` writes)."""
    first = data[0] if len(data) else 0
    return first - 0x80 if 0x80 <= first <= 0x8F else -1


@functools.cache
def _entries(cls: type[Message]) -> int:
    """The entries of an encoded `cls` with every `UNSET` field off: `v` and every other
    field (one with more has its keys checked); 0 for a class with `omit_defaults`, whose
    encoding leaves some off."""
    return 0 if cls.__struct_config__.omit_defaults else len(_on_the_wire(cls)) + 1


def _read_head(data: Any, not_a_map: str) -> _Head:
    try:
        return _HEAD.decode(data)
    except msgspec.ValidationError as err:  # (a DecodeError too)
        if "`key`" in str(err):  # msgpack allows keys of any type, the wire only text
            raise MessageError("msgpack", f"not msgpack: {err}") from None
        raise (_malformed(data) or MessageError(not_a_map, "payload is not a map")) from None
    except (msgspec.DecodeError, TypeError) as err:
        raise MessageError("msgpack", f"not msgpack: {err}") from None


def _malformed(data: Any) -> MessageError | None:
    """The refusal of a payload that is not one whole msgpack object (truncated, or bytes
    after it), which outranks what is wrong inside it; None if it is one."""
    try:
        msgspec.msgpack.decode(data)
    except msgspec.DecodeError as err:
        return MessageError("msgpack", f"not msgpack: {err}")
    return None


@functools.cache
def _head(cls: type[Message]) -> bytes:
    """The bytes after the map's header of a payload `encode` wrote: `v` and `type`."""
    return msgspec.msgpack.encode({"v": PROTOCOL_VERSION, "type": cls.TYPE})[1:]


@functools.cache
def _decoder(cls: type[Message]) -> msgspec.msgpack.Decoder:
    return msgspec.msgpack.Decoder(cls, dec_hook=dec_hook)


def ranges_from_wire(v: Any) -> np.ndarray:
    """A laser scan's ranges: little-endian float32 bytes, at least one beam, each finite
    and >= 0 (what a bound per field cannot say of an array)."""
    if not isinstance(v, bytes):
        raise MessageError("type", "ranges must be bytes")
    if len(v) > 4 * MAX_RANGES:
        raise MessageError("oversized", f"ranges longer than {4 * MAX_RANGES} bytes")
    if len(v) % 4 or not v:
        raise MessageError("shape", "ranges must be float32 values")
    ranges = np.frombuffer(v, dtype="<f4")
    if not (ranges.min() >= 0 and ranges.max() < np.inf):  # a NaN fails both
        raise MessageError("value", "ranges must be finite and >= 0")
    return ranges


def dec_hook(kind: type, v: Any) -> Any:
    """msgspec's reading of the wire's one numpy field (a `Sense`'s ranges)."""
    if kind is np.ndarray:
        return ranges_from_wire(v)
    raise NotImplementedError(f"no wire reading of {kind!r}")


def _enc_hook(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return np.ascontiguousarray(v, dtype="<f4").tobytes()
    if isinstance(v, np.generic):  # a numpy scalar where a float or an int is declared
        return v.item()
    raise NotImplementedError(f"no wire form of {type(v).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)

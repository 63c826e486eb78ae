"""Writing a run's MCAP log: raw wire messages and Foxglove views, chunked, zstd, flushed often.

The `run` metadata record holds the run's config (JSON-quoted values, see `encode_metadata`), and
`world.toml` rides as an attachment, so a log alone says how its run was made.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import zstandard
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import register_schema

from swarm import __version__

LIBRARY = f"swarm-map/{__version__} {LIBRARY_IDENTIFIER}"


RUN_METADATA = "run"


RAW_ENCODING = MessageEncoding.MessagePack  # "msgpack"


CHUNK_ZSTD_LEVEL = 1  # zstd level of the log's chunks (see _ChunkZstd)


PROTO_ENCODING = MessageEncoding.Protobuf  # "protobuf"


def _looks_like_json(text: str) -> bool:
    try:
        json.loads(text)
    except ValueError:
        return False
    return True


def encode_metadata(values: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata is str -> str: nested and non-str values become JSON.

    A plain string stays as it is, unless it would itself parse as JSON ("3", "true"), in
    which case it is JSON-quoted, so that `decode_metadata` inverts this exactly.
    """
    out: dict[str, str] = {}
    for key, value in values.items():
        if isinstance(value, str) and not _looks_like_json(value):
            out[str(key)] = value
        else:
            out[str(key)] = json.dumps(value, sort_keys=True)
    return out


def decode_metadata(values: Mapping[str, str]) -> dict[str, Any]:
    """The inverse of `encode_metadata`: JSON-decode each value that parses, keep the rest."""
    out: dict[str, Any] = {}
    for key, text in values.items():
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
    return out


class _ChunkZstd:
    """`mcap.writer` compresses a chunk with `zstandard.compress(data)`, zstd's default
    level 3, and has no option for the level; this stands in for the `zstandard` module
    there so that chunks are compressed at `CHUNK_ZSTD_LEVEL`: chunk compression is a
    large part of the recorder's CPU, and a lower level costs only a few more bytes."""

    def __getattr__(self, name: str) -> Any:
        return getattr(zstandard, name)

    @staticmethod
    def compress(data: bytes, level: int = CHUNK_ZSTD_LEVEL) -> bytes:
        return zstandard.compress(data, level)


class RunWriter:
    """Writes one MCAP segment of a run: chunked, zstd, flushed on a wall-clock interval.

    Use as a context manager or call `close()` in `finally`; a signal handler should only
    set a flag for the loop to see, never exit mid-write (that leaves a corrupt file).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        flush_interval_s: float = 1.0,
        profile: str = "",
        chunk_size: int = 1024 * 1024,
    ) -> None:
        self.path = Path(path)
        self.flush_interval_s = float(flush_interval_s)
        self.counts: dict[str, int] = {}
        self._file = open(self.path, "wb")  # closed in close()
        try:
            self._writer = McapWriter(
                self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD
            )
            self._writer.start(profile=profile, library=LIBRARY)
            self._file.flush()
        except BaseException:
            self._file.close()
            raise
        self._schemas: dict[tuple[str, str], int] = {}  # (encoding, name) -> schema id
        self._channels: dict[str, tuple[int, str, str]] = {}  # topic -> (id, enc, schema)
        self._started = False
        self._closed = False
        self._last_flush = time.monotonic()

    # context manager
    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def start(self, metadata: Mapping[str, Any], *, name: str = RUN_METADATA) -> None:
        """Write the run's metadata record (`run`: the full configuration, JSON values)."""
        if self._started:
            raise RuntimeError(f"{self.path}: start() was already called")
        self._started = True
        self.add_metadata(name, metadata)

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """Write a further metadata record, values encoded as in `encode_metadata`."""
        self._check_open()
        self._writer.add_metadata(name, encode_metadata(values))
        self._file.flush()

    def attach(
        self,
        name: str,
        data: bytes,
        media_type: str = "application/octet-stream",
        *,
        log_time_ns: int = 0,
    ) -> None:
        """Attach a file (e.g. `world.toml`); attachments live outside chunks."""
        self._check_open()
        self._writer.add_attachment(
            create_time=time.time_ns(),
            log_time=int(log_time_ns),
            name=name,
            media_type=media_type,
            data=bytes(data),
        )
        self._file.flush()

    def write_raw(
        self,
        topic: str,
        schema_name: str,
        payload: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Write msgpack bytes as they are on a `msgpack` channel with schema `schema_name`."""
        channel_id, new = self._channel(topic, RAW_ENCODING, schema_name, None)
        self._add(topic, channel_id, payload, log_time_ns, publish_time_ns, new)

    def write_proto(
        self,
        topic: str,
        message: Any,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Write a protobuf message; its schema is registered from its descriptor."""
        schema_name = type(message).DESCRIPTOR.full_name
        channel_id, new = self._channel(topic, PROTO_ENCODING, schema_name, type(message))
        self._add(topic, channel_id, message.SerializeToString(), log_time_ns, publish_time_ns, new)

    def maybe_flush(self) -> bool:
        """Flush if `flush_interval_s` of wall time passed since the last flush; True if so."""
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """End the open chunk and hand everything written so far to the OS."""
        self._check_open()
        self._writer.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary and footer and close the file; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._file.close()

    # internals
    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: the run log is closed")

    def _channel(
        self, topic: str, encoding: str, schema_name: str, message_class: type | None
    ) -> tuple[int, bool]:
        known = self._channels.get(topic)
        if known is not None:
            channel_id, enc, name = known
            if (enc, name) != (encoding, schema_name):
                raise ValueError(
                    f"topic {topic!r} carries {enc} {name}, cannot write {encoding} {schema_name}"
                )
            return channel_id, False
        self._check_open()
        schema_id = self._schemas.get((encoding, schema_name))
        if schema_id is None:
            if message_class is not None:
                schema_id = register_schema(self._writer, message_class)
            else:
                schema_id = self._writer.register_schema(
                    name=schema_name, encoding=SchemaEncoding.SelfDescribing, data=b""
                )
            self._schemas[(encoding, schema_name)] = schema_id
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=encoding, schema_id=schema_id
        )
        self._channels[topic] = (channel_id, encoding, schema_name)
        self.counts[topic] = 0
        return channel_id, True

    def _add(
        self,
        topic: str,
        channel_id: int,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None,
        new_channel: bool,
    ) -> None:
        self._check_open()
        log_time = int(log_time_ns)
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time,
            data=data,
            publish_time=log_time if publish_time_ns is None else int(publish_time_ns),
        )
        self.counts[topic] += 1
        if new_channel:
            # Schemas and channels live inside chunks: get them on disk at once, so that a
            # killed writer's file still says how to read its messages.
            self.flush()

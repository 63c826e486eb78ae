"""Writing a run's MCAP log: raw wire messages and Foxglove views, chunked, flushed often.

The file is written by the Foxglove SDK's MCAP writer (Rust, `foxglove.open_mcap`) as a sink
of a `foxglove.Context` of the writer's own: a message is logged once on its channel, and
every sink of that context gets it, the file and, when a run is served live
(`swarm.runtime.live`), the WebSocket server.

The `run` metadata record holds the run's config (JSON-quoted values, see `encode_metadata`), and
`world.toml` rides as an attachment, so a log alone says how its run was made.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Self

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from mcap.well_known import MessageEncoding

from swarm.core.keys import Topics

RUN_METADATA = "run"
RAW_ENCODING = MessageEncoding.MessagePack  # "msgpack"
PROTO_ENCODING = MessageEncoding.Protobuf  # "protobuf"
JSON_ENCODING = MessageEncoding.JSON  # "json"

# the chunks' compression (`swarm.runlog.view_modes` picks one by the log's views)
COMPRESSIONS = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4}
# zstd level of the log's chunks: compression is most of the writer's CPU, and level 1
# costs about half of the default level 3 for a few per cent more bytes
CHUNK_ZSTD_LEVEL = 1
# zstd worker threads per chunk (0: on the logging thread); one worker takes the compression
# off the recorder's main thread, which then goes on decoding
CHUNK_ZSTD_THREADS = 1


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


def _is_raw(channel: foxglove.ChannelDescriptor) -> bool:
    return Topics.is_raw(channel.topic)


class ChannelLog:
    """Messages logged on the channels of a `foxglove.Context` of its own, to whatever sinks
    are attached to it (a live server); `RunWriter` adds the MCAP file. Metadata and
    attachments have no place here and are dropped."""

    def __init__(self, context: foxglove.Context | None = None) -> None:
        self.counts: dict[str, int] = {}
        self.context = context if context is not None else foxglove.Context()
        # topic -> (the channel's log function, message encoding, schema name)
        self._channels: dict[str, tuple[Callable[[bytes, int], None], str, str]] = {}
        self._started = False
        self._closed = False

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def start(self, metadata: Mapping[str, Any], *, name: str = RUN_METADATA) -> None:
        """Write the run's metadata record (`run`: the full configuration, JSON values)."""
        if self._started:
            raise RuntimeError(f"{self}: start() was already called")
        self._started = True
        self.add_metadata(name, metadata)

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        self._check_open()

    def attach(self, name: str, data: bytes, media_type: str = "application/octet-stream", *,
               log_time_ns: int = 0) -> None:
        self._check_open()

    def flush(self) -> None:
        self._check_open()

    def maybe_flush(self) -> bool:
        return False

    def close(self) -> None:
        self._closed = True

    def write_raw(self, topic: str, schema_name: str, payload: bytes, log_time_ns: int) -> None:
        """Write msgpack bytes as they are on a `msgpack` channel with schema `schema_name`."""
        log = self._log_of(topic, RAW_ENCODING, schema_name)
        log(payload, log_time_ns)
        self._count(topic)

    def write_proto(self, topic: str, schema: foxglove.Schema, data: bytes,
                    log_time_ns: int) -> None:
        """Write a protobuf message of `schema` (its name and descriptors), already
        serialised to `data`."""
        log = self._log_of(topic, PROTO_ENCODING, schema.name, schema)
        log(data, log_time_ns)
        self._count(topic)

    def write_json(self, topic: str, schema: Mapping[str, Any], value: Any,
                   log_time_ns: int) -> None:
        """Write `value` as JSON on a `json` channel with the JSON Schema `schema` (its
        `title` names it)."""
        log = self._log_of(topic, JSON_ENCODING, str(schema["title"]), dict(schema))
        log(json.dumps(value).encode(), log_time_ns)
        self._count(topic)

    def declare(self, topic: str, schema: foxglove.Schema | Mapping[str, Any]) -> None:
        """Create the channel of a protobuf topic (`schema` a protobuf `foxglove.Schema`) or
        a JSON one (a JSON Schema) before its first message, so that a live client can
        subscribe to it from the start (the file gets it with its first message)."""
        if isinstance(schema, foxglove.Schema):
            self._log_of(topic, PROTO_ENCODING, schema.name, schema)
        else:
            self._log_of(topic, JSON_ENCODING, str(schema["title"]), dict(schema))

    # internals
    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self}: the run log is closed")

    def _count(self, topic: str) -> None:
        self.counts[topic] += 1

    def _log_of(self, topic: str, encoding: str, schema_name: str,
                schema: foxglove.Schema | dict[str, Any] | None = None
                ) -> Callable[[bytes, int], None]:
        """The log function of `topic`'s channel, created on first use with `schema` (a
        raw channel's schema is its name alone)."""
        known = self._channels.get(topic)
        if known is not None:
            if self._closed:
                self._check_open()
            log, enc, name = known
            if (enc, name) != (encoding, schema_name):
                raise ValueError(
                    f"topic {topic!r} carries {enc} {name}, cannot write {encoding} {schema_name}"
                )
            return log
        self._check_open()
        if schema is None:
            schema = foxglove.Schema(name=schema_name, encoding="", data=b"")
        channel = foxglove.Channel(topic, schema=schema, message_encoding=encoding,
                                   context=self.context)
        log = channel.base.log
        self._channels[topic] = (log, encoding, schema_name)
        self.counts[topic] = 0
        return log


class RunWriter(ChannelLog):
    """Writes one MCAP segment of a run: chunked, compressed with `compression` (zstd or
    lz4), flushed on a wall-clock interval.

    `views=False` keeps the Foxglove topics out of the file: only the `/zenoh/` channels,
    the metadata and the attachments are written, while every message still reaches the
    context's other sinks (a live server). Use as a context manager or call `close()` in
    `finally`; a signal handler should only set a flag for the loop to see, never exit
    mid-write (that leaves a file without its summary, which `recover` salvages).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        flush_interval_s: float = 1.0,
        profile: str = "",
        chunk_size: int = 1024 * 1024,
        views: bool = True,
        context: foxglove.Context | None = None,
        compression: str = "zstd",
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r}: use {' or '.join(COMPRESSIONS)}")
        super().__init__(context)
        self.path = Path(path)
        self.flush_interval_s = float(flush_interval_s)
        zstd = compression == "zstd"
        self._mcap = foxglove.open_mcap(
            self.path, context=self.context, allow_overwrite=True,
            channel_filter=None if views else _is_raw,
            writer_options=MCAPWriteOptions(
                compression=COMPRESSIONS[compression],
                compression_level=CHUNK_ZSTD_LEVEL if zstd else 0,
                compression_threads=CHUNK_ZSTD_THREADS if zstd else 0,
                chunk_size=chunk_size, profile=profile or None))
        self._last_flush = time.monotonic()

    def __repr__(self) -> str:
        return str(self.path)

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """Write a further metadata record, values encoded as in `encode_metadata`."""
        self._check_open()
        self._mcap.write_metadata(name, encode_metadata(values))
        self.flush()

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
        self._mcap.attach(log_time=int(log_time_ns), create_time=time.time_ns(), name=name,
                          media_type=media_type, data=bytes(data))
        self.flush()

    def maybe_flush(self) -> bool:
        """Flush if `flush_interval_s` of wall time passed since the last flush; True if so."""
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """End the open chunk and hand everything written so far to the OS."""
        self._check_open()
        self._mcap.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary and footer and close the file; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._mcap.close()

    # internals
    def _count(self, topic: str) -> None:
        n = self.counts[topic]
        self.counts[topic] = n + 1
        if not n:
            # Schemas and channels live inside chunks: get them on disk at once, so that a
            # killed writer's file still says how to read its messages
            self.flush()

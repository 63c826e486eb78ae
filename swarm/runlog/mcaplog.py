"""The run log in MCAP: writing it, reading it back (across segments), recovering a crash.

A run is one file `run.mcap`, or several segments `run.mcap`, `run.1.mcap`, ... when a
restarted recorder carried on (`next_segment_path`); `open_run` reads them as one
time-ordered stream. Two kinds of channel:

- `msgpack` channels carry wire messages byte for byte (schema `swarm.<Type>`, schema
  encoding "" = self-describing, no schema data). Foxglove flags these topics only.
- `protobuf` channels carry Foxglove messages (`swarm.runlog.views`), schema registered from
  the message's descriptor by `mcap_protobuf`.

Crash safety (see NOTES-mcap): chunks are zstd, flushed at least every `flush_interval_s`
of wall time and right after a new channel's first message, so a SIGKILL loses at most
that much. A killed writer leaves a file without footer: `open_run` refuses it with
`BrokenLogError`, and `recover` copies every complete record into a valid file.
Only the `mcap` packages are used, so any tool can read the files.
"""

from __future__ import annotations

import heapq
import json
import os
import re
import struct
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mcap.writer as _mcap_writer
import zstandard
from google.protobuf.message import DecodeError
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import McapReader, make_reader
from mcap.records import (
    Attachment,
    Channel,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import register_schema

from swarm import __version__

__all__ = [
    "BrokenLogError",
    "RecoveryReport",
    "RunLog",
    "RunWriter",
    "decode_metadata",
    "encode_metadata",
    "next_segment_path",
    "open_run",
    "recover",
    "segment_paths",
]

LIBRARY = f"swarm-map/{__version__} {LIBRARY_IDENTIFIER}"
RUN_METADATA = "run"
RAW_ENCODING = MessageEncoding.MessagePack  # "msgpack"
CHUNK_ZSTD_LEVEL = 1  # zstd level of the log's chunks (see _ChunkZstd)
PROTO_ENCODING = MessageEncoding.Protobuf  # "protobuf"
_MAGIC = b"\x89MCAP0\r\n"
# What a damaged file makes the mcap readers raise (CRC mismatches are ValueErrors).
_READ_ERRORS = (McapError, ValueError, EOFError, struct.error, zstandard.ZstdError, DecodeError)


# --- metadata values -------------------------------------------------------------------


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


# --- writing ---------------------------------------------------------------------------


class _ChunkZstd:
    """`mcap.writer` compresses a chunk with `zstandard.compress(data)`, zstd's default
    level 3, and has no option for the level; this stands in for the `zstandard` module
    there so that chunks are compressed at `CHUNK_ZSTD_LEVEL`. On the chunks of a 5-robot
    run (mostly float32 pheromone grids), level 1 compressed 1.75x faster than level 3 for
    3 % more bytes; the recorder spent a fifth of its CPU in chunk compression."""

    def __getattr__(self, name: str) -> Any:
        return getattr(zstandard, name)

    @staticmethod
    def compress(data: bytes, level: int = CHUNK_ZSTD_LEVEL) -> bytes:
        return zstandard.compress(data, level)


if getattr(_mcap_writer, "zstandard", None) is zstandard:  # an mcap that compresses so
    _mcap_writer.zstandard = _ChunkZstd()  # type: ignore[attr-defined]



class RunWriter:
    """Writes one MCAP segment of a run: chunked, zstd, flushed on a wall-clock interval.

    Use as a context manager or call `close()` in `finally`; a signal handler should only
    set a flag for the loop to see, never exit mid-write (NOTES-mcap: 1 file in 5 corrupt).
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
            # Schemas and channels live inside chunks: get them on disk at once (NOTES-mcap).
            self.flush()


# --- segments --------------------------------------------------------------------------


def _base_path(path_or_dir: str | os.PathLike[str]) -> Path:
    p = Path(path_or_dir)
    return p / "run.mcap" if p.is_dir() else p


def segment_paths(path_or_dir: str | os.PathLike[str]) -> list[Path]:
    """The segment files of a run, in order: `X.mcap`, `X.1.mcap`, `X.2.mcap`, ...

    A directory means its `run.mcap`. Segments that exist are listed, gaps allowed.
    """
    base = _base_path(path_or_dir)
    stem = base.name[: -len(".mcap")] if base.name.endswith(".mcap") else base.name
    pattern = re.compile(re.escape(stem) + r"\.(\d+)\.mcap$")
    numbered: list[tuple[int, Path]] = []
    if base.parent.is_dir():
        for entry in base.parent.iterdir():
            m = pattern.match(entry.name)
            if m and entry.is_file():
                numbered.append((int(m.group(1)), entry))
    out = [base] if base.is_file() else []
    return out + [p for _, p in sorted(numbered)]


def next_segment_path(path_or_dir: str | os.PathLike[str]) -> Path:
    """Where a (re)started recorder should write: `run.mcap`, else the next `run.N.mcap`."""
    base = _base_path(path_or_dir)
    existing = segment_paths(base)
    if not existing:
        return base
    stem = base.name[: -len(".mcap")] if base.name.endswith(".mcap") else base.name
    last = 0
    for p in existing[1:] if existing[0] == base else existing:
        last = max(last, int(p.name[len(stem) + 1 : -len(".mcap")]))
    return base.with_name(f"{stem}.{last + 1}.mcap")


# --- reading ---------------------------------------------------------------------------


class BrokenLogError(Exception):
    """A segment that is not a complete MCAP file (typically: the recorder was killed)."""

    def __init__(self, path: str | os.PathLike[str], reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        fixed = self.path.with_name(self.path.name.removesuffix(".mcap") + ".fixed.mcap")
        super().__init__(
            f"{self.path}: {reason}. If the recorder was killed, keep everything up to the"
            f" break with: swarm log recover {self.path} -o {fixed}"
        )


def check_segment(path: Path) -> Summary | None:
    """Check a segment is a complete MCAP file; return its summary (None if it has none)."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(8)
        if head != _MAGIC:
            what = "empty file" if size == 0 else "no MCAP magic at the start"
            raise BrokenLogError(path, f"not an MCAP file ({what})")
        f.seek(max(0, size - 8))
        if size < 16 or f.read(8) != _MAGIC:
            raise BrokenLogError(
                path, f"truncated: {size} bytes and no footer (the writer did not finish)"
            )
        f.seek(0)
        try:
            return make_reader(f).get_summary()
        except _READ_ERRORS as e:
            raise BrokenLogError(path, f"unreadable summary ({type(e).__name__}: {e})") from e


class RunLog:
    """A run made of one or more complete segment files, read as one stream.

    Iterators open their own file handles, so they can interleave freely.
    """

    def __init__(self, paths: list[Path]) -> None:
        if not paths:
            raise FileNotFoundError("no run segments given")
        self.segments = list(paths)
        self._summaries = {p: check_segment(p) for p in self.segments}

    def __repr__(self) -> str:
        return f"RunLog({[str(p) for p in self.segments]})"

    # records outside chunks
    def metadata(self, name: str = RUN_METADATA) -> dict[str, Any]:
        """The metadata record `name` (default `run`, the configuration), JSON-decoded."""
        seen: list[str] = []
        for path in self.segments:
            with open(path, "rb") as f:
                for record in make_reader(f).iter_metadata():
                    if record.name == name:
                        return decode_metadata(record.metadata)
                    seen.append(record.name)
        raise KeyError(f"{self}: no metadata record {name!r} (found: {sorted(set(seen))})")

    def metadata_names(self) -> list[str]:
        names: list[str] = []
        for path in self.segments:
            with open(path, "rb") as f:
                names += [m.name for m in make_reader(f).iter_metadata()]
        return list(dict.fromkeys(names))

    def attachments(self) -> dict[str, bytes]:
        """Attachments by name; a later segment's copy wins."""
        out: dict[str, bytes] = {}
        for path in self.segments:
            with open(path, "rb") as f:
                for att in make_reader(f).iter_attachments():
                    out[att.name] = bytes(att.data)
        return out

    # channels and counts
    def _channels_of(self, path: Path) -> list[tuple[Channel, Schema | None]]:
        summary = self._summaries[path]
        if summary is None:
            return self._scan_channels(path)
        return [(c, summary.schemas.get(c.schema_id)) for c in summary.channels.values()]

    @staticmethod
    def _scan_channels(path: Path) -> list[tuple[Channel, Schema | None]]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        with open(path, "rb") as f:
            for record in StreamReader(f).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
        return [(c, schemas.get(c.schema_id)) for c in channels.values()]

    def channels(self) -> dict[str, tuple[str, str, str]]:
        """topic -> (message encoding, schema name, schema encoding)."""
        out: dict[str, tuple[str, str, str]] = {}
        for path in self.segments:
            for c, s in self._channels_of(path):
                out.setdefault(
                    c.topic, (c.message_encoding, s.name if s else "", s.encoding if s else "")
                )
        return out

    def topics(self) -> dict[str, int]:
        """topic -> message count over all segments (from the summary statistics)."""
        counts: dict[str, int] = {}
        for path in self.segments:
            summary = self._summaries[path]
            if summary is not None and summary.statistics is not None:
                per_channel = summary.statistics.channel_message_counts
                for c in summary.channels.values():
                    counts[c.topic] = counts.get(c.topic, 0) + per_channel.get(c.id, 0)
            else:
                with open(path, "rb") as f:
                    for _, c, _ in make_reader(f).iter_messages(log_time_order=False):
                        counts[c.topic] = counts.get(c.topic, 0) + 1
        return counts

    def time_span(self) -> tuple[int, int] | None:
        """(first, last) log time [ns] over all segments, from the statistics; None if empty."""
        spans = []
        for summary in self._summaries.values():
            if summary is not None and summary.statistics and summary.statistics.message_count:
                st = summary.statistics
                spans.append((st.message_start_time, st.message_end_time))
        if not spans:
            return None
        return min(s for s, _ in spans), max(e for _, e in spans)

    # messages
    def _selected(self, path: Path, encoding: str, topics: Iterable[str] | None) -> list[str]:
        wanted = None if topics is None else set(topics)
        return sorted(
            {
                c.topic
                for c, _ in self._channels_of(path)
                if c.message_encoding == encoding and (wanted is None or c.topic in wanted)
            }
        )

    def _iter_segment(
        self,
        path: Path,
        encoding: str,
        topics: Iterable[str] | None,
        start_ns: int | None,
        end_ns: int | None,
        reverse: bool = False,
    ) -> Iterator[tuple[str, int, Any]]:
        chosen = self._selected(path, encoding, topics)
        if not chosen:
            return
        decode = encoding == PROTO_ENCODING
        with open(path, "rb") as f:
            reader: McapReader = make_reader(
                f, decoder_factories=[DecoderFactory()] if decode else ()
            )
            try:
                if decode:
                    for _, channel, message, obj in reader.iter_decoded_messages(
                        chosen, reverse=reverse, starting_at=start_ns, ending_before=end_ns
                    ):
                        yield channel.topic, message.log_time, obj
                else:
                    for _, channel, message in reader.iter_messages(
                        chosen, reverse=reverse, starting_at=start_ns, ending_before=end_ns
                    ):
                        yield channel.topic, message.log_time, message.data
            except _READ_ERRORS as e:
                raise BrokenLogError(path, f"unreadable data ({type(e).__name__}: {e})") from e

    def _iter(
        self,
        encoding: str,
        topics: Iterable[str] | str | None,
        start_ns: int | None,
        end_ns: int | None,
    ) -> Iterator[tuple[str, int, Any]]:
        if isinstance(topics, str):
            topics = [topics]
        topic_list = None if topics is None else list(topics)
        streams = [
            self._iter_segment(p, encoding, topic_list, start_ns, end_ns) for p in self.segments
        ]
        if len(streams) == 1:
            return streams[0]
        return heapq.merge(*streams, key=lambda item: item[1])

    def iter_raw(
        self,
        topics: Iterable[str] | str | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log_time_ns, payload) of msgpack channels, log-time order, [start, end)."""
        return self._iter(RAW_ENCODING, topics, start_ns, end_ns)

    def iter_proto(
        self,
        topics: Iterable[str] | str | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[tuple[str, int, Any]]:
        """(topic, log_time_ns, decoded message) of protobuf channels, log-time order."""
        return self._iter(PROTO_ENCODING, topics, start_ns, end_ns)

    def last_message(self, topic: str) -> tuple[int, Any] | None:
        """(log_time_ns, payload bytes or decoded message) of the topic's latest message.

        Reads backwards from the chunks with the latest times, so it costs a chunk or two.
        """
        encoding = self.channels().get(topic, ("",))[0]
        if encoding not in (RAW_ENCODING, PROTO_ENCODING):
            return None
        best: tuple[int, Any] | None = None
        for path in self.segments:
            for _, log_time, obj in self._iter_segment(
                path, encoding, [topic], None, None, reverse=True
            ):
                if best is None or log_time >= best[0]:
                    best = (log_time, obj)
                break
        return best


def open_run(path_or_dir: str | os.PathLike[str]) -> RunLog:
    """Open a run (`run.mcap` and its later segments) for reading; refuses broken files."""
    paths = segment_paths(path_or_dir)
    if not paths:
        raise FileNotFoundError(
            f"no MCAP run at {path_or_dir} (looked for {_base_path(path_or_dir)})"
        )
    return RunLog(paths)


# --- recovery --------------------------------------------------------------------------


@dataclass(frozen=True)
class RecoveryReport:
    """What `recover` kept: message count, where and why it stopped, last message time."""

    kept: int
    stopped_at: str
    last_log_time_ns: int | None


def recover(
    broken_path: str | os.PathLike[str], fixed_path: str | os.PathLike[str]
) -> RecoveryReport:
    """Copy every complete record of a (truncated) MCAP file into a new, valid file.

    Streams the records in file order, re-registers schemas and channels, copies messages,
    metadata and attachments, and stops at the first record that does not read whole.
    """
    src_path, dst_path = Path(broken_path), Path(fixed_path)
    if src_path.resolve() == dst_path.resolve():
        raise ValueError("recover writes a new file: give a different output path")
    size = src_path.stat().st_size
    kept = 0
    last_time: int | None = None
    stopped_at = "end of file without footer"
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    with open(src_path, "rb") as src, open(dst_path, "wb") as dst:
        writer = McapWriter(dst, compression=CompressionType.ZSTD)
        started = False
        records = StreamReader(src, validate_crcs=True).records
        try:
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    break
                except Exception as e:  # the broken tail: any parse failure stops the copy
                    pos = src.tell()
                    if isinstance(e, EndOfFile) and pos >= size:
                        stopped_at = f"end of data at byte {size}, no footer"
                    elif pos >= size:
                        stopped_at = f"the file ends inside a record at byte {size}, no footer"
                    else:
                        stopped_at = f"broken record before byte {pos} of {size}"
                        stopped_at += f" ({type(e).__name__}: {e})" if str(e) else f" ({e!r})"
                    break
                if not started:
                    header = record if isinstance(record, Header) else Header("", LIBRARY)
                    writer.start(profile=header.profile, library=header.library)
                    started = True
                if isinstance(record, Schema):
                    if record.id not in schema_ids:
                        schema_ids[record.id] = writer.register_schema(
                            name=record.name, encoding=record.encoding, data=record.data
                        )
                elif isinstance(record, Channel):
                    if record.id not in channel_ids and (
                        record.schema_id == 0 or record.schema_id in schema_ids
                    ):
                        channel_ids[record.id] = writer.register_channel(
                            topic=record.topic,
                            message_encoding=record.message_encoding,
                            schema_id=schema_ids.get(record.schema_id, 0),
                            metadata=dict(record.metadata),
                        )
                elif isinstance(record, Message):
                    if record.channel_id in channel_ids:
                        writer.add_message(
                            channel_id=channel_ids[record.channel_id],
                            log_time=record.log_time,
                            data=record.data,
                            publish_time=record.publish_time,
                            sequence=record.sequence,
                        )
                        kept += 1
                        last_time = (
                            record.log_time
                            if last_time is None
                            else max(last_time, record.log_time)
                        )
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Attachment):
                    writer.add_attachment(
                        record.create_time,
                        record.log_time,
                        record.name,
                        record.media_type,
                        record.data,
                    )
                elif isinstance(record, Footer):
                    stopped_at = "footer reached: the data was complete"
                    break
        finally:
            if not started:
                writer.start(profile="", library=LIBRARY)
            writer.finish()
    return RecoveryReport(kept=kept, stopped_at=stopped_at, last_log_time_ns=last_time)

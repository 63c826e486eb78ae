"""Reading a run's MCAP log back, across the segments a restarted recorder leaves.

A run is `run.mcap`, or `run.mcap`, `run.1.mcap`, ... when the recorder was restarted; `open_run`
reads them as one log. A segment that cannot be read raises `BrokenLogError`.
"""

from __future__ import annotations

import heapq
import os
import re
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import zstandard
from google.protobuf.message import DecodeError
from mcap.exceptions import McapError
from mcap.reader import McapReader, make_reader
from mcap.records import (
    Channel,
    Schema,
)
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from mcap_protobuf.decoder import DecoderFactory

from swarm.runlog.writer import (
    PROTO_ENCODING,
    RAW_ENCODING,
    RUN_METADATA,
    decode_metadata,
)

_MAGIC = b"\x89MCAP0\r\n"


# What a damaged file makes the mcap readers raise (CRC mismatches are ValueErrors).
_READ_ERRORS = (McapError, ValueError, EOFError, struct.error, zstandard.ZstdError, DecodeError)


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

"""Recovering a log cut off by a crash: every complete record copied into a valid file.

The copy is written by `mcap.writer`, whose chunks are zstd at its default level (3): a
little more CPU than the recorder's level (`swarm.runlog.writer.CHUNK_ZSTD_LEVEL`) and a
slightly smaller file, once per crash.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import EndOfFile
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
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType
from mcap.writer import Writer as McapWriter

from swarm import __version__

LIBRARY = f"swarm-map/{__version__} {LIBRARY_IDENTIFIER}"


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

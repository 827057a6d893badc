"""What survives a power cut: an unfinished MCAP file told from a tampered one, and its
readable part saved as a valid file.

A file the recorder had open when the power went has no footer (an MCAP file ends with
its magic bytes) and no manifest entry. Its chunks up to the last one the disk kept are
whole: they are read in order until the first torn record and written again, with their
schemas and channels, into `NAME.recovered.mcap`, which the manifest then lists (chained
like any other file, marked `recovered_from`).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"
PLAIN_NAME = re.compile(r"^[A-Za-z0-9_.-]+\.mcap$")
RECOVERED = ".recovered.mcap"


def finished(path: Path) -> bool:
    """Whether an MCAP file was closed: it ends with the format's magic bytes."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        if f.tell() < len(MAGIC):
            return False
        f.seek(-len(MAGIC), 2)
        return f.read() == MAGIC


def readable_messages(path: Path):
    """(schema, channel, message) in file order, up to the first record the file lost;
    the reader's own error at the torn end ends it, nothing more."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, object] = {}
    channels: dict[int, object] = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    channel = channels[record.channel_id]
                    yield schemas.get(channel.schema_id), channel, record
        except Exception:  # the torn end: a record cut short, a chunk half written
            return


def recover(path: Path) -> tuple[Path, int, int | None, int | None]:
    """Write the readable part of an unfinished file as `NAME.recovered.mcap`: (the new
    file, its message count, first and last log time in ns)."""
    from mcap.writer import CompressionType, Writer

    path = Path(path)
    out = path.with_name(path.name.removesuffix(".mcap") + RECOVERED)
    tmp = out.with_suffix(".part")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    count, first, last = 0, None, None
    with open(tmp, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library="teleop record recover")
        for schema, channel, message in readable_messages(path):
            if schema is not None and schema.id not in schema_ids:
                schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_ids.get(channel.schema_id, 0), channel.metadata
                )
            writer.add_message(
                channel_ids[channel.id], message.log_time, message.data, message.publish_time, message.sequence
            )
            count += 1
            first = message.log_time if first is None else first
            last = message.log_time
        writer.finish()
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(out)
    return out, count, first, last

"""A general MCAP file writer: any schemas, channels and messages (the Foxglove export's container).

:mod:`ftclab.store.mcaplog` writes the signal log, whose every message is an ``ftclab.Step`` laid
out by numpy; this writer takes messages already encoded (bytes) on any channel, e.g. the
official Foxglove protobuf schemas, and writes the same container (the MCAP specification,
https://mcap.dev/spec): header, schema and channel records up front, zstd chunks with their
message indexes, metadata, and a full summary (schemas, channels, statistics, chunk and
metadata indexes, summary offsets) and footer at :meth:`McapWriter.close`, so that readers that
seek (Foxglove, Lichtblick, ``mcap`` and ``@mcap/core``'s indexed readers) find every message.

Messages should be written in log-time order: a chunk's index sorts its own messages, but a
player streams chunks in file order. Times are integer nanoseconds.

Writes to an open binary file (the caller owns it: :meth:`ftclab.store.output.Output.write`
gives a temporary file renamed into place).
"""

from __future__ import annotations

import struct
import zlib
from typing import BinaryIO, Mapping

import zstandard

from ftclab.store.mcaplog import (MAGIC, _OP_CHANNEL, _OP_CHUNK, _OP_CHUNK_INDEX, _OP_DATA_END, _OP_FOOTER,
                                  _OP_HEADER, _OP_MESSAGE, _OP_MESSAGE_INDEX, _OP_METADATA, _OP_METADATA_INDEX,
                                  _OP_SCHEMA, _OP_STATISTICS, _OP_SUMMARY_OFFSET, _record, _string, _string_map)

__all__ = ["McapWriter"]

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time


class McapWriter:
    """Write one MCAP file to ``f`` (a binary file open for writing, at its start).

    ``profile``: the header's profile ("" for none); ``chunk_size``: a chunk closes once its
    records exceed this many bytes (uncompressed); ``level``: zstd's compression level.
    """

    def __init__(self, f: BinaryIO, *, profile: str = "", library: str = "ftclab",
                 chunk_size: int = 1 << 20, level: int = 3) -> None:
        self._f = f
        self._pos = 0
        self._crc = 0
        self._zstd = zstandard.ZstdCompressor(level=level)
        self._chunk_size = chunk_size
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._counts: dict[int, int] = {}
        self._metadata_index: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._n_messages = 0
        self._t_min: int | None = None
        self._t_max = 0
        self._reset_chunk()
        self._emit(MAGIC + _record(_OP_HEADER, _string(profile) + _string(library)))

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Write a schema record; returns its id (1, 2, ...)."""
        sid = len(self._schemas) + 1
        rec = _record(_OP_SCHEMA, struct.pack("<H", sid) + _string(name) + _string(encoding)
                      + struct.pack("<I", len(data)) + data)
        self._emit(rec)
        self._schemas.append(rec)
        return sid

    def add_channel(self, topic: str, schema_id: int, encoding: str,
                    metadata: Mapping[str, str] | None = None) -> int:
        """Write a channel record; returns its id (1, 2, ...)."""
        cid = len(self._channels) + 1
        rec = _record(_OP_CHANNEL, struct.pack("<HH", cid, schema_id) + _string(topic) + _string(encoding)
                      + _string_map(metadata or {}))
        self._emit(rec)
        self._channels.append(rec)
        self._counts[cid] = 0
        return cid

    def write(self, channel_id: int, log_time: int, data: bytes, publish_time: int | None = None) -> None:
        """One message on ``channel_id`` at ``log_time`` ns (publish time: the same unless given)."""
        seq = self._counts[channel_id]
        self._counts[channel_id] = seq + 1
        head = _MESSAGE_HEAD.pack(_OP_MESSAGE, 22 + len(data), channel_id, seq & 0xFFFFFFFF, log_time,
                                  log_time if publish_time is None else publish_time)
        self._index.setdefault(channel_id, []).append((log_time, self._chunk_len))
        self._parts += (head, data)
        self._chunk_len += len(head) + len(data)
        self._start = log_time if self._start is None else min(self._start, log_time)
        self._end = max(self._end, log_time)
        if self._chunk_len >= self._chunk_size:
            self._finish_chunk()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (strings only), outside the chunks."""
        self._finish_chunk()
        rec = _record(_OP_METADATA, _string(name) + _string_map(data))
        self._metadata_index.append(_record(_OP_METADATA_INDEX, struct.pack("<QQ", self._pos, len(rec)) + _string(name)))
        self._emit(rec)

    def close(self) -> None:
        """The last chunk, the data end, the summary and the footer (the file is not closed)."""
        self._finish_chunk()
        self._emit(_record(_OP_DATA_END, struct.pack("<I", self._crc)))
        summary_start = self._pos
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in self._counts.items())
        stats = _record(_OP_STATISTICS, struct.pack(
            "<QHIIIIQQ", self._n_messages, len(self._schemas), len(self._channels), 0,
            len(self._metadata_index), len(self._chunk_indexes), self._t_min or 0, self._t_max)
            + struct.pack("<I", len(counts)) + counts)
        groups = ((_OP_SCHEMA, b"".join(self._schemas)), (_OP_CHANNEL, b"".join(self._channels)),
                  (_OP_STATISTICS, stats), (_OP_CHUNK_INDEX, b"".join(self._chunk_indexes)),
                  (_OP_METADATA_INDEX, b"".join(self._metadata_index)))
        summary = bytearray()
        offsets = bytearray()
        for opcode, data in groups:
            if data:
                offsets += _record(_OP_SUMMARY_OFFSET, struct.pack("<BQQ", opcode, summary_start + len(summary),
                                                                   len(data)))
                summary += data
        offset_start = summary_start + len(summary)
        summary += offsets
        footer = struct.pack("<BQQQ", _OP_FOOTER, 20, summary_start, offset_start)
        crc = zlib.crc32(footer, zlib.crc32(summary))
        self._emit(bytes(summary) + footer + struct.pack("<I", crc) + MAGIC)

    # ------------------------------------------------------------------------------------ internals

    def _emit(self, data: bytes) -> None:
        self._f.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    def _reset_chunk(self) -> None:
        self._parts: list[bytes] = []
        self._chunk_len = 0
        self._index: dict[int, list[tuple[int, int]]] = {}
        self._start: int | None = None
        self._end = 0

    def _finish_chunk(self) -> None:
        if not self._parts:
            return
        records = b"".join(self._parts)
        packed = self._zstd.compress(records)
        start, end = self._start or 0, self._end
        chunk = _record(_OP_CHUNK, struct.pack("<QQQI", start, end, len(records), zlib.crc32(records))
                        + _string("zstd") + struct.pack("<Q", len(packed)) + packed)
        chunk_at = self._pos
        self._emit(chunk)
        index_start = self._pos
        offsets = []
        n = 0
        for cid, entries in sorted(self._index.items()):
            entries.sort()
            body = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
            offsets.append(struct.pack("<HQ", cid, self._pos))
            self._emit(_record(_OP_MESSAGE_INDEX, struct.pack("<HI", cid, len(body)) + body))
            n += len(entries)
        self._chunk_indexes.append(_record(_OP_CHUNK_INDEX, struct.pack("<QQQQ", start, end, chunk_at, len(chunk))
                                           + struct.pack("<I", 10 * len(offsets)) + b"".join(offsets)
                                           + struct.pack("<Q", self._pos - index_start) + _string("zstd")
                                           + struct.pack("<QQ", len(packed), len(records))))
        self._n_messages += n
        self._t_min = start if self._t_min is None else min(self._t_min, start)
        self._t_max = max(self._t_max, end)
        self._reset_chunk()

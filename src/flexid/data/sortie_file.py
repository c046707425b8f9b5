"""Sortie files: one flight in one MCAP file (SPEC §7).

Layout written here, readable by any MCAP tool (Foxglove plots ``/imu.q_dps`` directly):

- one topic per channel group (``/controls``, ``/air_data``, ``/imu``, ``/wing_accel``,
  ``/strain``), one protobuf message per sample, scalar ``optional double`` fields named for the
  canonical channels (explicit presence, so every field is always on the wire);
- all groups of a sample share its ``log_time`` (ns) and ``sequence`` (the logger frame counter);
  a dropout is a jump in both, never a row of NaNs;
- schemas, channels, then metadata records and attachments come first, outside any chunk, so a
  file cut short by a crash still says what it holds;
- zstd chunks of about 1 MiB, each followed by its MessageIndex records, then the usual summary.

Why our own reader: the stock reader decodes message by message in Python (5-20 k samples/s).
Every message of a topic has the same fixed length here, so after one CRC-checked decompression
per chunk, the MessageIndex offsets let a single numpy gather pull a whole topic out of a chunk
and view it as float64 columns. Files from other writers whose payloads do not match that
fixed layout are still read, through protobuf, only slower.
"""
from __future__ import annotations

import io
import json
import struct
import warnings
import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Iterable

import numpy as np
import pandas as pd
import lz4.frame
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from flexid.atomic import write_atomic
from flexid.data.channels import ChannelSet, load_channel_set
from flexid.data.sortie import GAP_FACTOR, Sortie, SortieWarning
from flexid.errors import ChannelError, MissingChannelsError, SortieFileError

MAGIC = b"\x89MCAP0\r\n"
KNOWN_OPCODES = frozenset(int(o) for o in Opcode)
FORMAT_VERSION = "flexid-sortie/1"
PROTO_PACKAGE = "flexid"
CHUNK_BYTES = 1 << 20
RECOVER_HINT = "`flexid-data recover IN OUT` salvages its intact chunks"
# Message record: opcode u8, length u64, channel u16, sequence u32, log_time u64, publish_time u64.
_MESSAGE_HEADER = np.dtype(
    [("opcode", "u1"), ("length", "<u8"), ("channel_id", "<u2"), ("sequence", "<u4"),
     ("log_time", "<u8"), ("publish_time", "<u8")]
)
_RECORD_PREFIX = 9  # opcode + length


# --------------------------------------------------------------------------------------------
# Protobuf schemas and the fixed payload layout
# --------------------------------------------------------------------------------------------

def _message_name(topic: str) -> str:
    """'/air_data' -> 'AirData'."""
    return "".join(part.capitalize() for part in topic.strip("/").replace("/", "_").split("_"))


def _file_descriptor(topic: str, fields: Iterable[str]) -> descriptor_pb2.FileDescriptorProto:
    name = _message_name(topic)
    proto = descriptor_pb2.FileDescriptorProto(
        name=f"{PROTO_PACKAGE}/{name}.proto", package=PROTO_PACKAGE, syntax="proto2"
    )
    message = proto.message_type.add(name=name)
    for number, field_name in enumerate(fields, start=1):
        message.field.add(
            name=field_name,
            number=number,
            type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
            label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL,
        )
    return proto


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte, value = value & 0x7F, value >> 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return bytes(out)


@dataclass(frozen=True)
class _Layout:
    """Fixed wire layout of one topic's payload: every double field once, in number order."""

    fields: tuple[str, ...]
    tags: tuple[bytes, ...]  # wire tag of each field (field number, wire type 1 = 64-bit)

    @classmethod
    def for_fields(cls, numbered: list[tuple[int, str]]) -> "_Layout":
        numbered = sorted(numbered)
        return cls(tuple(n for _, n in numbered), tuple(_varint(num << 3 | 1) for num, _ in numbered))

    @property
    def payload_bytes(self) -> int:
        return sum(len(t) + 8 for t in self.tags)

    def value_offsets(self) -> list[int]:
        offsets, position = [], 0
        for tag in self.tags:
            position += len(tag)
            offsets.append(position)
            position += 8
        return offsets

    def encode(self, values: np.ndarray) -> np.ndarray:
        """(n, fields) float64 -> (n, payload_bytes) uint8."""
        n = values.shape[0]
        payload = np.empty((n, self.payload_bytes), dtype=np.uint8)
        little = np.ascontiguousarray(values, dtype="<f8")
        for k, (tag, offset) in enumerate(zip(self.tags, self.value_offsets())):
            payload[:, offset - len(tag):offset] = np.frombuffer(tag, dtype=np.uint8)
            payload[:, offset:offset + 8] = little[:, k:k + 1].view(np.uint8)
        return payload

    def runs(self) -> list[tuple[int, int, int]]:
        """(first field, field count, tag length) of each run of fields with equal tag length:
        within a run the payload is a regular (fields, tag + 8) grid of bytes."""
        runs, k = [], 0
        while k < len(self.tags):
            width = len(self.tags[k])
            end = k
            while end < len(self.tags) and len(self.tags[end]) == width:
                end += 1
            runs.append((k, end - k, width))
            k = end
        return runs

    def decode(self, payload: np.ndarray) -> np.ndarray | None:
        """(n, payload_bytes) uint8, possibly a strided view -> (n, fields) float64, or None if
        the bytes do not follow this layout (another writer's field order or omissions)."""
        n = payload.shape[0]
        values = np.empty((n, len(self.fields)), dtype=np.float64)
        position = 0
        for first, count, width in self.runs():
            grid = payload[:, position:position + count * (width + 8)].reshape(n, count, width + 8)
            expected = np.frombuffer(b"".join(self.tags[first:first + count]), dtype=np.uint8).reshape(count, width)
            if not (grid[:, :, :width] == expected).all():
                return None
            values[:, first:first + count] = np.ascontiguousarray(grid[:, :, width:]).view("<f8")[:, :, 0]
            position += count * (width + 8)
        return values


_NUMERIC_TYPES = (
    descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE, descriptor_pb2.FieldDescriptorProto.TYPE_FLOAT,
    descriptor_pb2.FieldDescriptorProto.TYPE_INT32, descriptor_pb2.FieldDescriptorProto.TYPE_INT64,
    descriptor_pb2.FieldDescriptorProto.TYPE_UINT32, descriptor_pb2.FieldDescriptorProto.TYPE_UINT64,
    descriptor_pb2.FieldDescriptorProto.TYPE_SINT32, descriptor_pb2.FieldDescriptorProto.TYPE_SINT64,
)


@dataclass
class _Topic:
    """One topic of a file: its numeric fields (the channels) and how to decode them."""

    topic: str
    fields: tuple[str, ...]
    layout: _Layout | None  # None: not a flat message of doubles, always decoded through protobuf
    message_class: type

    @classmethod
    def from_schema(cls, topic: str, schema: Schema, path) -> "_Topic":
        if schema.encoding != "protobuf":
            raise SortieFileError(path, f"topic {topic}: schema encoding '{schema.encoding}', expected 'protobuf'")
        pool = descriptor_pool.DescriptorPool()
        try:
            for file_proto in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                pool.Add(file_proto)
            descriptor = pool.FindMessageTypeByName(schema.name)
            message_class = message_factory.GetMessageClass(descriptor)
        except Exception as err:
            raise SortieFileError(path, f"topic {topic}: schema '{schema.name}' cannot be loaded ({err})") from None
        numbered = sorted((f.number, f.name) for f in descriptor.fields if f.type in _NUMERIC_TYPES)
        all_double = all(f.type == f.TYPE_DOUBLE for f in descriptor.fields)
        return cls(
            topic=topic,
            fields=tuple(name for _, name in numbered),
            layout=_Layout.for_fields(numbered) if all_double else None,
            message_class=message_class,
        )

    def decode_slow(self, payloads: list[bytes], path, where: str) -> np.ndarray:
        """Through protobuf, for payloads that are not in the fixed layout. Absent fields -> NaN.
        ``where`` (e.g. "chunk at byte 1882") names the messages in the error for a bad payload."""
        values = np.full((len(payloads), len(self.fields)), np.nan)
        message = self.message_class()
        for i, payload in enumerate(payloads):
            try:
                message.ParseFromString(payload)
            except DecodeError as err:
                raise SortieFileError(path, f"{where}, topic {self.topic}: message {i} is not a valid "
                                            f"'{self.message_class.DESCRIPTOR.full_name}' protobuf ({err})",
                                      RECOVER_HINT) from None
            for k, name in enumerate(self.fields):
                if message.HasField(name):
                    values[i, k] = getattr(message, name)
        return values


# --------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------

@lru_cache(maxsize=1)
def _catalogue() -> ChannelSet:
    return load_channel_set("eolo")


def _metadata_records(metadata: dict) -> dict[str, dict[str, str]]:
    """Top-level scalars and lists go in the 'sortie' record; each dict gets a record of its own.
    Every value is JSON, so types survive the round trip."""
    records: dict[str, dict[str, str]] = {"sortie": {}}
    for key, value in metadata.items():
        if isinstance(value, dict):
            records[key] = {str(k): json.dumps(v) for k, v in value.items()}
        else:
            records["sortie"][key] = json.dumps(value)
    return records


def _sequence_numbers(time_s: np.ndarray, fs_hz: float) -> np.ndarray:
    """Logger frame counter consistent with the gap rule: +1 per normal step, the number of
    missed periods across a gap."""
    steps = np.diff(time_s) * fs_hz
    increments = np.where(steps > GAP_FACTOR, np.rint(steps), 1).astype(np.int64)
    return np.concatenate([[0], np.cumsum(increments)])


def _group_columns(columns: list[str], channel_set: ChannelSet) -> dict[str, list[str]]:
    unknown = [c for c in columns if c not in channel_set.channel_names]
    if unknown:
        raise ChannelError(
            f"cannot write channels {unknown}: not canonical names of channel set '{channel_set.name}'"
        )
    by_topic: dict[str, list[str]] = {}
    for name in channel_set.channel_names:  # schema order, whatever the frame's order
        if name in columns:
            by_topic.setdefault(channel_set.topic(name), []).append(name)
    return by_topic


def write_sortie(path, sortie: Sortie, channel_set: ChannelSet | None = None, chunk_bytes: int = CHUNK_BYTES) -> Path:
    """Write ``sortie`` to ``path`` atomically (temp file in the same folder, then rename)."""
    path = Path(path)
    channel_set = channel_set or _catalogue()
    frame = sortie.frame
    time_s = frame.index.to_numpy(dtype=np.float64)
    if len(time_s) == 0:
        raise SortieFileError(path, f"sortie '{sortie.id}' has no samples to write")
    if np.any(np.diff(time_s) <= 0):
        first = int(np.flatnonzero(np.diff(time_s) <= 0)[0]) + 1
        raise SortieFileError(path, f"sortie '{sortie.id}': time index not strictly increasing at row {first}")
    by_topic = _group_columns(list(frame.columns), channel_set)
    fs_hz = float(sortie.metadata["fs_hz"])
    metadata = {**sortie.metadata, "sortie_id": sortie.id, "format_version": FORMAT_VERSION}
    start_ns = int(metadata.setdefault("start_time_ns", 0))
    log_time = start_ns + np.rint(time_s * 1e9).astype(np.int64)
    sequence = _sequence_numbers(time_s, fs_hz)

    return write_atomic(path, lambda stream: _write_mcap(stream, frame, by_topic, metadata, sortie.attachments,
                                                         log_time, sequence, chunk_bytes))


class _Counter:
    """Wraps a binary stream, counting bytes and the running data-section CRC."""

    def __init__(self, stream):
        self.stream, self.offset, self.crc = stream, 0, 0

    def write(self, data) -> int:
        start = self.offset
        self.stream.write(data)
        self.crc = zlib.crc32(data, self.crc)
        self.offset += len(data)
        return start


def _record_bytes(record) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def write_topics(stream, frame: pd.DataFrame, by_topic: dict[str, list[str]], metadata: dict, fs_hz: float,
                 start_time_ns: int = 0, field_names: dict[str, str] | None = None) -> None:
    """``frame``'s columns as MCAP topics in this module's layout (one message per row and topic,
    protobuf double fields), for files other than sortie files (an evaluation's predictions):
    ``by_topic`` topic -> frame columns; ``field_names`` column -> protobuf field name where they
    differ (two topics may each hold a ``q_dps``)."""
    time_s = frame.index.to_numpy(dtype=np.float64)
    log_time = start_time_ns + np.rint(time_s * 1e9).astype(np.int64)
    _write_mcap(stream, frame, by_topic, metadata, {}, log_time, _sequence_numbers(time_s, fs_hz), CHUNK_BYTES,
                field_names or {})


def _write_mcap(stream, frame, by_topic, metadata, attachments, log_time, sequence, chunk_bytes, field_names=None):
    field_names = field_names or {}
    out = _Counter(stream)
    out.write(MAGIC)
    out.write(_record_bytes(Header(profile="", library=f"flexid {FORMAT_VERSION}")))

    topics = list(by_topic)
    schemas, channels, layouts = [], [], []
    for i, topic in enumerate(topics, start=1):
        proto = _file_descriptor(topic, [field_names.get(c, c) for c in by_topic[topic]])
        data = descriptor_pb2.FileDescriptorSet(file=[proto]).SerializeToString()
        schemas.append(Schema(id=i, name=f"{PROTO_PACKAGE}.{_message_name(topic)}", encoding="protobuf", data=data))
        channels.append(Channel(id=i, schema_id=i, topic=topic, message_encoding="protobuf", metadata={}))
        layouts.append(_Layout.for_fields(list(enumerate(by_topic[topic], start=1))))
    for record in schemas + channels:
        out.write(_record_bytes(record))

    metadata_indexes = []
    for name, values in _metadata_records(metadata).items():
        record = _record_bytes(Metadata(name=name, metadata=values))
        metadata_indexes.append(MetadataIndex(offset=out.write(record), length=len(record), name=name))
    attachment_indexes = []
    for name, data in attachments.items():
        media = "application/json" if name.endswith(".json") else "application/octet-stream"
        record = _record_bytes(Attachment(create_time=0, log_time=int(log_time[0]), name=name, media_type=media, data=bytes(data)))
        attachment_indexes.append(AttachmentIndex(offset=out.write(record), length=len(record), log_time=int(log_time[0]),
                                                  create_time=0, data_size=len(data), name=name, media_type=media))

    # One sample = one message per topic, back to back; a structured dtype makes a whole chunk of
    # samples one array, and its MessageIndex offsets plain arithmetic.
    sample_dtype = np.dtype([(f"m{i}", [("header", _MESSAGE_HEADER), ("payload", "u1", (lay.payload_bytes,))])
                             for i, lay in enumerate(layouts)])
    n = len(log_time)
    samples = np.empty(n, dtype=sample_dtype)
    for i, (topic, layout) in enumerate(zip(topics, layouts)):
        message = samples[f"m{i}"]
        header = message["header"]
        header["opcode"] = Opcode.MESSAGE
        header["length"] = _MESSAGE_HEADER.itemsize - _RECORD_PREFIX + layout.payload_bytes
        header["channel_id"] = i + 1
        header["sequence"] = sequence.astype(np.uint32)
        header["log_time"] = log_time
        header["publish_time"] = log_time
        message["payload"] = layout.encode(frame[list(layout.fields)].to_numpy(dtype=np.float64))
    message_offsets = [sample_dtype.fields[f"m{i}"][1] for i in range(len(topics))]

    compressor = zstandard.ZstdCompressor(level=3)
    per_chunk = max(1, chunk_bytes // sample_dtype.itemsize)
    chunk_indexes = []
    for start in range(0, n, per_chunk):
        block = samples[start:start + per_chunk]
        raw = block.tobytes()
        t0, t1 = int(log_time[start]), int(log_time[start + len(block) - 1])
        compressed = compressor.compress(raw)
        chunk_record = _record_bytes(Chunk(message_start_time=t0, message_end_time=t1, uncompressed_size=len(raw),
                                           uncompressed_crc=zlib.crc32(raw), compression="zstd", data=compressed))
        chunk_offset = out.write(chunk_record)
        index_offsets, index_start = {}, out.offset
        rows = np.arange(len(block), dtype=np.uint64) * np.uint64(sample_dtype.itemsize)
        for i in range(len(topics)):
            pairs = np.empty((len(block), 2), dtype="<u8")
            pairs[:, 0] = log_time[start:start + len(block)]
            pairs[:, 1] = rows + np.uint64(message_offsets[i])
            body = struct.pack("<HI", i + 1, pairs.nbytes) + pairs.tobytes()
            index_offsets[i + 1] = out.write(struct.pack("<BQ", Opcode.MESSAGE_INDEX, len(body)) + body)
        chunk_indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=chunk_offset,
            chunk_length=len(chunk_record), message_index_offsets=index_offsets,
            message_index_length=out.offset - index_start, compression="zstd",
            compressed_size=len(compressed), uncompressed_size=len(raw)))
    out.write(_record_bytes(DataEnd(data_section_crc=out.crc)))

    summary_start = out.offset
    out.crc = 0  # from here on: the summary CRC
    summary_offsets = []
    groups = [(Opcode.SCHEMA, schemas), (Opcode.CHANNEL, channels),
              (Opcode.STATISTICS, [Statistics(
                  message_count=n * len(topics), schema_count=len(schemas), channel_count=len(channels),
                  attachment_count=len(attachment_indexes), metadata_count=len(metadata_indexes),
                  chunk_count=len(chunk_indexes), message_start_time=int(log_time[0]),
                  message_end_time=int(log_time[-1]), channel_message_counts={c.id: n for c in channels})]),
              (Opcode.CHUNK_INDEX, chunk_indexes), (Opcode.ATTACHMENT_INDEX, attachment_indexes),
              (Opcode.METADATA_INDEX, metadata_indexes)]
    for opcode, records in groups:
        if records:
            group_start = out.offset
            out.write(b"".join(_record_bytes(r) for r in records))
            summary_offsets.append(SummaryOffset(group_opcode=opcode, group_start=group_start,
                                                 group_length=out.offset - group_start))
    summary_offset_start = out.offset
    out.write(b"".join(_record_bytes(r) for r in summary_offsets))
    footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start)
    out.write(footer_head)
    out.write(struct.pack("<I", out.crc))
    out.write(MAGIC)


# --------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------

@dataclass
class _Scan:
    """What a pass over the data section found."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    chunks: list[tuple[int, Chunk]] = field(default_factory=list)  # (file offset, chunk)
    message_indexes: dict[int, dict[int, np.ndarray]] = field(default_factory=dict)  # chunk -> channel -> offsets
    loose_messages: list[tuple[int, int, int, bytes]] = field(default_factory=list)  # unchunked (ch, seq, t, data)
    end_offset: int = 0  # where the scan stopped
    stop_reason: str | None = None  # None: reached DataEnd cleanly
    cut_chunk_times: tuple[int, int] | None = None  # (t0, t1) ns of a chunk the file ends inside
    # DataEnd's CRC of every byte before it, against the bytes read: None when the file stores
    # none (0: other writers' default) or the scan was not strict.
    data_crc: tuple[int, int] | None = None  # (stored, computed)


def _scan(data: memoryview, path, strict: bool) -> _Scan:
    """Walk the top-level records from the start. ``strict``: raise on the first damage;
    otherwise stop there and say why (recovery)."""
    scan = _Scan()
    position, size = len(MAGIC), len(data)
    while True:
        if position + _RECORD_PREFIX > size:
            reason = f"file ends inside a record header at byte {position}"
            break
        opcode, length = struct.unpack_from("<BQ", data, position)
        content_start = position + _RECORD_PREFIX
        if length > size - content_start:
            reason = f"record (opcode 0x{opcode:02x}) at byte {position} claims {length} bytes; only {size - content_start} remain"
            if opcode == Opcode.CHUNK and size - content_start >= 16:
                # The chunk header's time range survives: it says what the cut cost.
                scan.cut_chunk_times = struct.unpack_from("<QQ", data, content_start)
            break
        content = data[content_start:content_start + length]
        stream = ReadDataStream(io.BytesIO(content))
        try:
            if opcode == Opcode.DATA_END:
                scan.end_offset = content_start + length
                # The chunks carry CRCs of their own; schemas, channels, metadata and message
                # indexes do not. DataEnd's data-section CRC covers them (and every other byte
                # before it), so a damaged record outside the chunks cannot be read back silently.
                stored = struct.unpack_from("<I", content, 0)[0]
                if strict and stored:
                    scan.data_crc = (stored, zlib.crc32(data[:position]))
                return scan
            if opcode == Opcode.SCHEMA:
                schema = Schema.read(stream)
                scan.schemas[schema.id] = schema
            elif opcode == Opcode.CHANNEL:
                channel = Channel.read(stream)
                scan.channels[channel.id] = channel
            elif opcode == Opcode.METADATA:
                record = Metadata.read(stream)
                scan.metadata[record.name] = record.metadata
            elif opcode == Opcode.ATTACHMENT:
                record = Attachment.read(stream)
                stored_crc = struct.unpack_from("<I", content, length - 4)[0]
                if stored_crc and zlib.crc32(content[:-4]) != stored_crc:
                    raise SortieFileError(path, f"attachment '{record.name}' at byte {position} fails its CRC")
                scan.attachments[record.name] = record.data
            elif opcode == Opcode.CHUNK:
                scan.chunks.append((position, Chunk.read(stream)))
            elif opcode == Opcode.MESSAGE_INDEX and scan.chunks:
                channel_id, nbytes = struct.unpack_from("<HI", content, 0)
                # The record is its channel, the array's byte count, then (log_time, offset)
                # pairs, nothing else: a count that disagrees with the record's length is damage.
                if nbytes != length - 6 or nbytes % 16:
                    if strict:
                        raise SortieFileError(path, f"message index of chunk {len(scan.chunks) - 1}, channel {channel_id}"
                                                    f" (byte {position}): holds {length - 6} bytes of entries but declares "
                                                    f"{nbytes}; expected a whole number of 16-byte (time, offset) pairs",
                                              RECOVER_HINT)
                else:  # recovering: a bad index is left out (chunks are walked, not indexed, then)
                    pairs = np.frombuffer(content, dtype="<u8", count=nbytes // 8, offset=6).reshape(-1, 2)
                    scan.message_indexes.setdefault(len(scan.chunks) - 1, {})[channel_id] = pairs[:, 1]
            elif opcode == Opcode.MESSAGE:
                channel_id, seq, log_time, _ = struct.unpack_from("<HIQQ", content, 0)
                scan.loose_messages.append((channel_id, seq, log_time, bytes(content[22:])))
            elif opcode in (Opcode.HEADER, Opcode.FOOTER) or opcode >= 0x80 or opcode in KNOWN_OPCODES:
                pass  # header, summary-type records, or private records: nothing we need
            else:
                reason = f"unknown record opcode 0x{opcode:02x} at byte {position}"
                break
        except SortieFileError:
            if strict:
                raise
            reason = f"damaged record at byte {position}"
            break
        except Exception as err:  # a record whose fields do not parse
            reason = f"record (opcode 0x{opcode:02x}) at byte {position} does not parse: {err}"
            break
        position = content_start + length
    scan.end_offset, scan.stop_reason = position, reason
    if strict:
        raise SortieFileError(path, reason, RECOVER_HINT)
    return scan


def _summary_channels(data: memoryview, scan: _Scan, path) -> None:
    """Schema and channel records repeated in the summary section. Writers that put them only
    inside the first chunk (the stock mcap Writer does) repeat them here."""
    position, end = scan.end_offset, len(data) - len(MAGIC)
    while position + _RECORD_PREFIX <= end:
        opcode, length = struct.unpack_from("<BQ", data, position)
        if length > end - position - _RECORD_PREFIX:
            raise SortieFileError(path, f"summary record (opcode 0x{opcode:02x}) at byte {position} claims {length} "
                                        f"bytes; only {end - position - _RECORD_PREFIX} remain before the closing magic")
        content = data[position + _RECORD_PREFIX:position + _RECORD_PREFIX + length]
        if opcode == Opcode.FOOTER:
            return
        try:
            if opcode == Opcode.SCHEMA:
                schema = Schema.read(ReadDataStream(io.BytesIO(content)))
                scan.schemas.setdefault(schema.id, schema)
            elif opcode == Opcode.CHANNEL:
                channel = Channel.read(ReadDataStream(io.BytesIO(content)))
                scan.channels.setdefault(channel.id, channel)
        except Exception as err:  # fields that do not parse: mcap raises struct, EOF and Unicode errors
            raise SortieFileError(path, f"summary record (opcode 0x{opcode:02x}) at byte {position} does not parse "
                                        f"({type(err).__name__}: {err})") from None
        position += _RECORD_PREFIX + length


def _open_bytes(path) -> memoryview:
    path = Path(path)
    if not path.exists():
        raise SortieFileError(path, "no such file")
    if path.is_dir():
        raise SortieFileError(path, "is a directory, expected a .mcap sortie file")
    data = path.read_bytes()
    if len(data) == 0:
        raise SortieFileError(path, "empty file, expected an MCAP sortie file")
    if not data.startswith(MAGIC):
        raise SortieFileError(path, "not an MCAP file (the leading magic bytes are missing)")
    return memoryview(data)


def _zstd_decompress(data: bytes, size: int, path, offset: int) -> bytes:
    """A zstd frame that should hold ``size`` bytes. zstd allocates the size the frame header
    claims (or, when it claims none, ``size``) before decompressing: a damaged header must not
    make it try to allocate terabytes."""
    claimed = zstandard.frame_content_size(data)
    if claimed >= 0 and claimed != size:
        raise SortieFileError(path, f"chunk at byte {offset} is corrupted (its zstd frame holds {claimed} bytes, "
                                    f"the chunk header says {size})", RECOVER_HINT)
    if claimed >= 0:
        return zstandard.ZstdDecompressor().decompress(data)
    # No size in the frame (another writer): read it in bounded pieces, one byte past ``size``
    # at most, so a wrong size in the chunk header costs no more memory than the data.
    pieces, total = [], 0
    with zstandard.ZstdDecompressor().stream_reader(data) as reader:
        while total <= size and (piece := reader.read(min(size + 1 - total, 1 << 20))):
            pieces.append(piece)
            total += len(piece)
    return b"".join(pieces)


def _decompress(chunk: Chunk, path, offset: int) -> bytes:
    try:
        if chunk.compression == "zstd":
            raw = _zstd_decompress(chunk.data, chunk.uncompressed_size, path, offset)
        elif chunk.compression == "":
            raw = bytes(chunk.data)
        elif chunk.compression == "lz4":  # other writers' choice (the stock Writer's other compression)
            raw = lz4.frame.decompress(chunk.data)
        else:
            raise SortieFileError(path, f"chunk at byte {offset}: unsupported compression '{chunk.compression}', "
                                        f"expected 'zstd', 'lz4' or none")
    except zstandard.ZstdError as err:
        raise SortieFileError(path, f"chunk at byte {offset} is corrupted (zstd: {err})", RECOVER_HINT) from None
    except (RuntimeError, ValueError, MemoryError) as err:  # lz4's errors; a frame too large to allocate
        raise SortieFileError(path, f"chunk at byte {offset} is corrupted ({chunk.compression}: "
                                    f"{type(err).__name__}: {err})", RECOVER_HINT) from None
    if len(raw) != chunk.uncompressed_size:
        raise SortieFileError(path, f"chunk at byte {offset} is corrupted (decompressed to {len(raw)} bytes, expected {chunk.uncompressed_size})", RECOVER_HINT)
    if chunk.uncompressed_crc and zlib.crc32(raw) != chunk.uncompressed_crc:
        raise SortieFileError(path, f"chunk at byte {offset} fails its CRC check (corrupted data)", RECOVER_HINT)
    return raw


def _walk_chunk(raw: bytes, path, chunk_offset: int) -> tuple[dict[int, list[int]], list[Schema], list[Channel]]:
    """Message offsets per channel by walking a chunk's records (for chunks without indexes),
    plus any schema or channel records inside it (other writers put them there)."""
    offsets: dict[int, list[int]] = {}
    schemas, channels = [], []
    position = 0
    while position + _RECORD_PREFIX <= len(raw):
        opcode, length = struct.unpack_from("<BQ", raw, position)
        if length > len(raw) - position - _RECORD_PREFIX:
            raise SortieFileError(path, f"chunk at byte {chunk_offset}: record (opcode 0x{opcode:02x}) at byte {position} "
                                        f"of the chunk claims {length} bytes; the chunk holds {len(raw)}", RECOVER_HINT)
        content = raw[position + _RECORD_PREFIX:position + _RECORD_PREFIX + length]
        try:
            if opcode == Opcode.MESSAGE:
                offsets.setdefault(struct.unpack_from("<H", content, 0)[0], []).append(position)
            elif opcode == Opcode.SCHEMA:
                schemas.append(Schema.read(ReadDataStream(io.BytesIO(content))))
            elif opcode == Opcode.CHANNEL:
                channels.append(Channel.read(ReadDataStream(io.BytesIO(content))))
        except Exception as err:  # fields that do not parse: mcap raises struct, EOF and Unicode errors
            raise SortieFileError(path, f"chunk at byte {chunk_offset}: record (opcode 0x{opcode:02x}) at byte {position} "
                                        f"of the chunk does not parse ({type(err).__name__}: {err})", RECOVER_HINT) from None
        position += _RECORD_PREFIX + length
    return offsets, schemas, channels


@dataclass
class _TopicData:
    sequence: list[np.ndarray] = field(default_factory=list)
    log_time: list[np.ndarray] = field(default_factory=list)
    values: list[np.ndarray] = field(default_factory=list)


def _gather(raw: np.ndarray, offsets: np.ndarray, channel_id: int, topic: _Topic, path, chunk_offset: int):
    """All messages of one channel in one decompressed chunk -> (sequence, log_time, values).

    ``offsets`` (sorted) come from the MessageIndex. When they are evenly spaced, as in files
    written here, headers and payloads are strided views of the chunk: no copy, no index arrays.
    The index lies outside the chunk's CRC, so every offset and every message length is checked
    against the chunk before it is used.
    """
    offsets = np.asarray(offsets)
    n = offsets.size
    if n == 0:
        return None
    header_bytes = _MESSAGE_HEADER.itemsize
    where = f"chunk at byte {chunk_offset}, channel {channel_id} ({topic.topic})"
    # Checked in Python ints: an offset of 2**63 or more would wrap negative as int64.
    if int(offsets.max()) > raw.size - header_bytes:
        raise SortieFileError(path, f"{where}: its message index gives offset {int(offsets.max())}; expected at most "
                                    f"{raw.size - header_bytes} (the chunk holds {raw.size} bytes)", RECOVER_HINT)
    offsets = offsets.astype(np.int64)
    if (raw[offsets] != Opcode.MESSAGE).any():
        bad = int(offsets[np.flatnonzero(raw[offsets] != Opcode.MESSAGE)[0]])
        raise SortieFileError(path, f"{where}: its message index points at byte {bad}, which is not the start of a "
                                    f"message record", RECOVER_HINT)
    steps = np.diff(offsets)
    stride = int(steps[0]) if n > 1 else header_bytes
    evenly = n == 1 or (stride >= header_bytes and (steps == stride).all())
    if evenly:
        headers = np.ndarray((n,), dtype=_MESSAGE_HEADER, buffer=raw, offset=int(offsets[0]), strides=(stride,))
    else:
        headers = raw[offsets[:, None] + np.arange(header_bytes)].reshape(-1).view(_MESSAGE_HEADER)
    if (headers["channel_id"] != channel_id).any():
        bad = int(headers["channel_id"][np.flatnonzero(headers["channel_id"] != channel_id)[0]])
        raise SortieFileError(path, f"{where}: its message index points at a message of channel {bad}", RECOVER_HINT)
    # A message record's length counts its fixed fields (channel .. publish_time) and its payload.
    # Compared as unsigned, before any subtraction: a length near 2**64 must not wrap into range.
    lengths, fixed = headers["length"], np.uint64(header_bytes - _RECORD_PREFIX)
    longest = (raw.size - offsets).astype(np.uint64) - np.uint64(_RECORD_PREFIX)  # up to the chunk's end
    bad = (lengths < fixed) | (lengths > longest)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise SortieFileError(path, f"{where}: the message at byte {int(offsets[i])} claims {int(lengths[i])} bytes; "
                                    f"expected {int(fixed)} to {int(longest[i])} (its header, then a payload that ends "
                                    f"within the chunk)", RECOVER_HINT)
    payload_len = lengths.astype(np.int64) - int(fixed)
    values = None
    layout = topic.layout
    if layout is not None and (payload_len == layout.payload_bytes).all():
        if evenly and stride >= header_bytes + layout.payload_bytes:
            payload = np.ndarray((n, layout.payload_bytes), dtype=np.uint8, buffer=raw,
                                 offset=int(offsets[0]) + header_bytes, strides=(stride, 1))
        else:
            payload = raw[offsets[:, None] + header_bytes + np.arange(layout.payload_bytes)]
        values = layout.decode(payload)
    if values is None:
        start = offsets + header_bytes
        values = topic.decode_slow([raw[a:a + m].tobytes() for a, m in zip(start, payload_len)], path,
                                   f"chunk at byte {chunk_offset}")
    return headers["sequence"].astype(np.int64), headers["log_time"].astype(np.int64), values


def _topics(scan: _Scan, path) -> dict[int, _Topic]:
    topics = {}
    for channel_id, channel in scan.channels.items():
        if channel.message_encoding != "protobuf":
            continue  # a foreign topic (video, logs, ...): not ours to read
        schema = scan.schemas.get(channel.schema_id)
        if schema is None:
            raise SortieFileError(path, f"topic {channel.topic} refers to schema {channel.schema_id}, which the file does not hold")
        topics[channel_id] = _Topic.from_schema(channel.topic, schema, path)
    return topics


def _collect(scan: _Scan, path, strict: bool, report: "RecoveryReport | None" = None):
    """Decode every chunk into per-topic arrays. Non-strict: skip damaged chunks, noting them."""
    def damaged(number: int, offset: int, err: SortieFileError) -> None:
        if strict:
            raise err
        report.damaged_chunks.append((number, offset, err.problem))

    raw_chunks: list[tuple[int, int, np.ndarray]] = []  # (chunk number, offset, bytes)
    for number, (offset, chunk) in enumerate(scan.chunks):
        try:
            raw = _decompress(chunk, path, offset)
        except SortieFileError as err:
            damaged(number, offset, err)
            continue
        raw_chunks.append((number, offset, np.frombuffer(raw, dtype=np.uint8)))
    index_by_chunk = scan.message_indexes
    walked, unwalkable = {}, set()
    for number, offset, raw in raw_chunks:
        if number not in index_by_chunk or not strict:
            # No index (another writer), or recovering: the index of a damaged file cannot be
            # trusted, the records themselves can.
            try:
                offsets, schemas, channels = _walk_chunk(raw.tobytes(), path, offset)
            except SortieFileError as err:
                damaged(number, offset, err)
                unwalkable.add(number)
                continue
            walked[number] = offsets
            for s in schemas:
                scan.schemas.setdefault(s.id, s)
            for c in channels:
                scan.channels.setdefault(c.id, c)
    topics = _topics(scan, path)
    data = {cid: _TopicData() for cid in topics}
    for number, offset, raw in raw_chunks:
        if number in unwalkable:
            continue
        per_channel = walked.get(number) or index_by_chunk.get(number, {})
        try:  # the whole chunk or none of it: a recovered file must not hold half a chunk's topics
            got = [(channel_id, _gather(raw, np.sort(np.asarray(offsets)), channel_id, topics[channel_id], path, offset))
                   for channel_id, offsets in per_channel.items() if channel_id in topics]
        except SortieFileError as err:
            damaged(number, offset, err)
            continue
        for channel_id, gathered in got:
            if gathered is not None:
                data[channel_id].sequence.append(gathered[0])
                data[channel_id].log_time.append(gathered[1])
                data[channel_id].values.append(gathered[2])
    for channel_id, seq, log_time, payload in scan.loose_messages:
        if channel_id in topics:
            values = topics[channel_id].decode_slow([payload], path, "unchunked message")
            data[channel_id].sequence.append(np.array([seq]))
            data[channel_id].log_time.append(np.array([log_time]))
            data[channel_id].values.append(values)
    return topics, data


def _decode_metadata(records: dict[str, dict[str, str]], path) -> dict:
    def value(text: str):
        try:
            return json.loads(text)
        except (json.JSONDecodeError, RecursionError):
            return text  # another writer's plain string

    if "sortie" not in records:
        raise SortieFileError(path, "no 'sortie' metadata record (expected sortie id and fs_hz)")
    metadata = {k: value(v) for k, v in records["sortie"].items()}
    for name, values in records.items():
        if name != "sortie":
            metadata[name] = {k: value(v) for k, v in values.items()}
    return metadata


def _check_metadata(metadata: dict, path) -> None:
    """The two metadata values reading computes with: a positive sample rate and a whole
    number of nanoseconds for the start time."""
    if "fs_hz" not in metadata:
        raise SortieFileError(path, "metadata does not declare the sample rate 'fs_hz'")
    fs_hz = metadata["fs_hz"]
    if isinstance(fs_hz, bool) or not isinstance(fs_hz, (int, float)) or not np.isfinite(fs_hz) or fs_hz <= 0:
        raise SortieFileError(path, f"metadata fs_hz = {fs_hz!r}; expected a positive number of samples per second")
    start = metadata.get("start_time_ns", 0)
    if isinstance(start, float) and start.is_integer():  # another writer's 1.7e18
        start = int(start)
    if isinstance(start, bool) or not isinstance(start, int) or not 0 <= start < 2 ** 63:
        raise SortieFileError(path, f"metadata start_time_ns = {start!r}; expected a whole number of nanoseconds "
                                    f"from 0 to 2**63 - 1")


def _assemble(path, topics: dict[int, _Topic], data: dict[int, _TopicData], metadata: dict,
              channel_set: ChannelSet | None) -> tuple[pd.DataFrame, np.ndarray]:
    """Per-topic arrays -> one frame on the common samples; checks timestamps and rate."""
    by_topic = {}
    for channel_id, topic in topics.items():
        d = data[channel_id]
        if not d.log_time:
            continue
        by_topic[topic.topic] = (
            topic,
            np.concatenate(d.sequence),
            np.concatenate(d.log_time),
            np.concatenate(d.values),
        )
    if not by_topic:
        raise SortieFileError(path, "holds no samples")
    if channel_set is not None:
        present = {name for t in by_topic.values() for name in t[0].fields}
        needed_topics = {channel_set.topic(n) for n in channel_set.required}
        missing_topics = sorted(needed_topics - set(by_topic))
        if missing_topics:
            raise MissingChannelsError(path, f"topic(s) {missing_topics} missing; channel set '{channel_set.name}' needs them")
        missing = [n for n in channel_set.required if n not in present]
        if missing:
            raise MissingChannelsError(path, f"channel(s) {missing} missing; channel set '{channel_set.name}' needs them")

    for name, (topic, seq, log_time, _) in by_topic.items():
        steps = np.diff(log_time)
        if (steps < 0).any():
            i = int(np.flatnonzero(steps < 0)[0]) + 1
            raise SortieFileError(path, f"topic {name}: timestamps go backwards at sample {i} (log_time {log_time[i]} ns after {log_time[i - 1]} ns)")
        if (steps == 0).any():
            i = int(np.flatnonzero(steps == 0)[0]) + 1
            raise SortieFileError(path, f"topic {name}: duplicate timestamp at sample {i} (log_time {log_time[i]} ns)")

    common = None
    for _, _, log_time, _ in by_topic.values():
        common = log_time if common is None else np.intersect1d(common, log_time, assume_unique=True)
    unmatched = {name: len(t[2]) - len(common) for name, t in by_topic.items() if len(t[2]) != len(common)}
    if unmatched:
        warnings.warn(f"{path}: samples missing from some topics are dropped as gaps: {unmatched}", SortieWarning, stacklevel=3)
    if len(common) == 0:
        raise SortieFileError(path, "no sample is present in every topic")

    columns: dict[str, np.ndarray] = {}
    sequence = None
    for topic, seq, log_time, values in by_topic.values():
        keep = np.searchsorted(log_time, common) if len(log_time) != len(common) else slice(None)
        for k, name in enumerate(topic.fields):
            if name in columns:
                raise SortieFileError(path, f"channel '{name}' appears on two topics")
            columns[name] = values[keep, k]
        if sequence is None:
            sequence = seq[keep]

    start_ns = int(metadata.get("start_time_ns", common[0]))
    time_s = (common - start_ns) / 1e9
    fs_hz = float(metadata["fs_hz"])
    if len(time_s) > 1:
        steps = np.diff(time_s)
        regular = steps[steps <= GAP_FACTOR / fs_hz]
        measured = 1.0 / np.median(regular) if len(regular) else 1.0 / np.median(steps)
        if abs(measured - fs_hz) > 0.01 * fs_hz:
            raise SortieFileError(path, f"samples arrive at {measured:.4g} Hz but the metadata declares fs_hz = {fs_hz:g}")
        if (steps < 0.5 / fs_hz).any():
            i = int(np.flatnonzero(steps < 0.5 / fs_hz)[0]) + 1
            raise SortieFileError(path, f"sample {i} comes {steps[i - 1] * 1e3:.3g} ms after the previous one; at {fs_hz:g} Hz expected {1e3 / fs_hz:.3g} ms")
    frame = pd.DataFrame(columns, index=pd.Index(time_s, name="time_s"))
    return frame, sequence


def read_sortie(path, channel_set: ChannelSet | None = None) -> Sortie:
    """Read a sortie file, validating every CRC.

    With ``channel_set``, a topic or channel the set needs must be present. Gaps and NaN rows
    split the sortie into segments (with a ``SortieWarning``); every other problem raises a
    ``SortieFileError`` naming the file.
    """
    data = _open_bytes(path)
    if bytes(data[-len(MAGIC):]) != MAGIC or len(data) < 2 * len(MAGIC):
        raise SortieFileError(path, "truncated: the closing magic bytes are missing (was the logger stopped before finishing the file?)", RECOVER_HINT)
    scan = _scan(data, path, strict=True)
    if scan.data_crc is not None and scan.data_crc[0] != scan.data_crc[1]:
        for offset, chunk in scan.chunks:
            _decompress(chunk, path, offset)  # a damaged chunk is named as such
        raise SortieFileError(path, f"fails its data-section CRC check (stored 0x{scan.data_crc[0]:08x}, computed "
                                    f"0x{scan.data_crc[1]:08x}) while every chunk passes its own: a record outside "
                                    f"the chunks' data (schema, channel, metadata, attachment, message index or a "
                                    f"chunk's header) is damaged", RECOVER_HINT)
    indexed_channels = {c for per_chunk in scan.message_indexes.values() for c in per_chunk}
    if not indexed_channels <= set(scan.channels):
        _summary_channels(data, scan, path)
    metadata = _decode_metadata(scan.metadata, path)
    _check_metadata(metadata, path)
    topics, topic_data = _collect(scan, path, strict=True)
    frame, sequence = _assemble(path, topics, topic_data, metadata, channel_set)
    if channel_set is not None:
        frame = frame[[n for n in frame.columns if n in channel_set.required]]
    return _make_sortie(path, metadata, frame, sequence, scan.attachments)


def _make_sortie(path, metadata, frame, sequence, attachments) -> Sortie:
    sortie = Sortie(id=str(metadata.get("sortie_id", Path(path).stem)), metadata=metadata, frame=frame,
                    segments=[], attachments=attachments)
    uses_sequence = sequence is not None and np.any(sequence != 0)  # other writers may leave it 0
    sortie.segments = sortie.find_segments(source=str(path), sequence=sequence if uses_sequence else None)
    return sortie


def list_sorties(directory) -> list[Path]:
    """The sortie files (``*.mcap``) of a folder, sorted by name."""
    directory = Path(directory)
    if not directory.is_dir():
        raise SortieFileError(directory, "no such folder of sortie files")
    return sorted(p for p in directory.glob("*.mcap") if p.is_file())


# --------------------------------------------------------------------------------------------
# Recovery
# --------------------------------------------------------------------------------------------

@dataclass
class RecoveryReport:
    source: str
    destination: str | None = None
    chunks_total: int = 0
    damaged_chunks: list[tuple[int, int, str]] = field(default_factory=list)  # (number, byte offset, problem)
    stop_reason: str | None = None  # why the walk through the file stopped early, if it did
    samples_recovered: int = 0
    samples_lost_damaged: int = 0  # in chunks that fail their CRC or do not decompress
    samples_lost_cut: int = 0  # in the chunk the file ends inside (more may never have been written)
    recovered_span_s: tuple[float, float] | None = None

    @property
    def samples_lost(self) -> int:
        return self.samples_lost_damaged + self.samples_lost_cut

    def __str__(self) -> str:
        lines = [f"recovered {self.source}" + (f" -> {self.destination}" if self.destination else "")]
        lines.append(f"  chunks: {self.chunks_total - len(self.damaged_chunks)} intact of {self.chunks_total} complete")
        for _, offset, problem in self.damaged_chunks:
            lines.append(f"  lost chunk at byte {offset}: {problem}")
        if self.stop_reason:
            lines.append(f"  the file is damaged or cut short after its last whole record: {self.stop_reason}")
        lines.append(f"  samples recovered: {self.samples_recovered}")
        lines.append(f"  samples lost: {self.samples_lost} ({self.samples_lost_damaged} in damaged chunks, "
                     f"{self.samples_lost_cut} in the chunk the file ends inside)")
        if self.recovered_span_s:
            lines.append(f"  recovered time span: {self.recovered_span_s[0]:.2f} s to {self.recovered_span_s[1]:.2f} s")
        return "\n".join(lines)


def recover_sortie(source, destination) -> RecoveryReport:
    """Salvage every intact chunk of a damaged sortie file into a new, valid one.

    Works on files cut short (no summary, no closing magic), with corrupted chunks, or both.
    Schemas, channels and metadata are written before any chunk, so they survive a crash.
    """
    data = _open_bytes(source)
    scan = _scan(data, source, strict=False)
    report = RecoveryReport(source=str(source), chunks_total=len(scan.chunks), stop_reason=scan.stop_reason)
    metadata = _decode_metadata(scan.metadata, source)
    _check_metadata(metadata, source)
    fs_hz = float(metadata["fs_hz"])
    topics, topic_data = _collect(scan, source, strict=False, report=report)
    if not any(d.log_time for d in topic_data.values()):
        raise SortieFileError(source, f"no intact chunk to recover ({report.chunks_total} complete chunks found)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SortieWarning)
        frame, _ = _assemble(source, topics, topic_data, metadata, None)

    def samples_in(t0_ns: int, t1_ns: int) -> int:
        return int(round((t1_ns - t0_ns) / 1e9 * fs_hz)) + 1

    for number, _, _ in report.damaged_chunks:
        index = scan.message_indexes.get(number)
        # The MessageIndex records sit outside the chunk, so they usually survive its damage
        # and give the exact count; otherwise the chunk's time range and the rate bound it.
        chunk = scan.chunks[number][1]
        report.samples_lost_damaged += (len(next(iter(index.values()))) if index
                                        else samples_in(chunk.message_start_time, chunk.message_end_time))
    if scan.cut_chunk_times:
        report.samples_lost_cut = samples_in(*scan.cut_chunk_times)
    report.samples_recovered = len(frame)
    report.recovered_span_s = (float(frame.index[0]), float(frame.index[-1]))
    sortie = Sortie(id=str(metadata.get("sortie_id", Path(source).stem)), metadata=metadata, frame=frame,
                    attachments=scan.attachments, segments=[])
    write_sortie(destination, sortie)
    report.destination = str(destination)
    return report

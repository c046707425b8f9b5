"""Sortie files: round trip, compatibility with the stock MCAP reader, and every kind of bad input."""
from __future__ import annotations

import io
import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from google.protobuf import descriptor_pb2
from mcap.opcode import Opcode
from mcap.writer import CompressionType, Writer

import flexid
from flexid.data.channels import load_channel_set
from flexid.data.sortie import Sortie, SortieWarning
from flexid.data.sortie_file import _file_descriptor, read_sortie, recover_sortie, write_sortie
from flexid.errors import SortieFileError
from tests.helpers.mcap_bytes import records, without_data_crc

FS = 100.0


@pytest.fixture(scope="module")
def eolo():
    return load_channel_set("eolo")


@pytest.fixture(scope="module")
def rigid():
    return load_channel_set("rigid")


def make_sortie(channels, n=2000, fs=FS, seed=0, drop=None) -> Sortie:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs
    frame = pd.DataFrame(rng.normal(size=(n, len(channels))), columns=list(channels), index=t)
    if drop is not None:
        frame = frame.drop(frame.index[drop])
    metadata = {"fs_hz": fs, "aircraft": "test", "configuration": {"mass_kg": 8.87}, "noise_sigma": {"p_dps": 0.1}}
    return Sortie("t1", metadata, frame, attachments={"sensor_positions.json": b'{"a01z_mps2": [0, 0.2, 0]}'})


def test_round_trip_is_exact(tmp_path, eolo):
    sortie = make_sortie(eolo.channel_names, n=5000)
    path = write_sortie(tmp_path / "t1.mcap", sortie)
    back = flexid.read_sortie(path)
    assert back.id == "t1"
    assert list(back.frame.columns) == list(eolo.channel_names)
    np.testing.assert_array_equal(back.frame.to_numpy(), sortie.frame.to_numpy())
    np.testing.assert_array_equal(back.frame.index.to_numpy(), sortie.frame.index.to_numpy())
    assert back.metadata["fs_hz"] == FS and back.metadata["configuration"] == {"mass_kg": 8.87}
    assert back.metadata["noise_sigma"]["p_dps"] == 0.1
    assert back.attachments == sortie.attachments
    assert back.segments == [(0, 5000)]


def test_chunks_and_indexes_are_readable_by_the_stock_reader(tmp_path, eolo):
    """Foxglove and the mcap CLI must see what we see: decode through protobuf, CRCs on."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    sortie = make_sortie(eolo.channel_names, n=30000)  # several chunks
    path = write_sortie(tmp_path / "t1.mcap", sortie, chunk_bytes=1 << 18)
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()], validate_crcs=True)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 30000 * 5
        assert len(summary.chunk_indexes) > 3
        q = [(m.log_time, m.sequence, d.q_dps) for _, _, m, d in reader.iter_decoded_messages(topics=["/imu"])]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert len(q) == 30000
    np.testing.assert_array_equal([v for _, _, v in q], sortie.frame["q_dps"].to_numpy())
    assert [s for _, s, _ in q[:3]] == [0, 1, 2]
    assert json.loads(metadata["sortie"]["fs_hz"]) == FS


def test_gaps_split_segments_and_sequence_jumps(tmp_path, eolo):
    with pytest.warns(SortieWarning, match="1 logging gap"):
        sortie = make_sortie(eolo.channel_names, n=3000, drop=slice(1000, 1050))
    path = write_sortie(tmp_path / "t1.mcap", sortie)
    with pytest.warns(SortieWarning, match="1 logging gap"):
        back = read_sortie(path)
    assert back.segments == [(0, 1000), (1000, 2950)]
    assert back.frame.index[1000] == pytest.approx(10.5)


def test_nan_rows_are_kept_but_outside_segments(tmp_path, eolo):
    sortie = make_sortie(eolo.channel_names, n=1000)
    sortie.frame.iloc[400:403, 5] = np.nan
    path = write_sortie(tmp_path / "t1.mcap", sortie)
    with pytest.warns(SortieWarning, match="3 samples hold NaN"):
        back = read_sortie(path)
    assert len(back.frame) == 1000
    assert back.segments == [(0, 400), (403, 1000)]


def test_rigid_only_sortie_reads_for_the_rigid_set_not_the_full_one(tmp_path, eolo, rigid):
    path = write_sortie(tmp_path / "r.mcap", make_sortie(rigid.inputs))
    assert read_sortie(path, channel_set=rigid).frame.shape[1] == 18
    with pytest.raises(SortieFileError, match=r"r\.mcap.*topic\(s\) \['/strain', '/wing_accel'\] missing"):
        read_sortie(path, channel_set=eolo)


def test_missing_channel_is_named(tmp_path, eolo):
    channels = [c for c in eolo.channel_names if c != "a09y_mps2"]
    path = write_sortie(tmp_path / "m.mcap", make_sortie(channels))
    with pytest.raises(SortieFileError, match=r"channel\(s\) \['a09y_mps2'\] missing"):
        read_sortie(path, channel_set=eolo)


def test_sample_rate_other_than_declared(tmp_path, rigid):
    sortie = make_sortie(rigid.inputs, fs=50.0)
    sortie.metadata["fs_hz"] = 100.0
    path = write_sortie(tmp_path / "r.mcap", sortie)
    with pytest.raises(SortieFileError, match=r"r\.mcap: samples arrive at 50 Hz but the metadata declares fs_hz = 100"):
        read_sortie(path)


def test_empty_and_non_mcap_files(tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(SortieFileError, match="empty.mcap: empty file"):
        read_sortie(empty)
    text = tmp_path / "notes.mcap"
    text.write_text("time,q\n0,1\n")
    with pytest.raises(SortieFileError, match="notes.mcap: not an MCAP file"):
        read_sortie(text)
    with pytest.raises(SortieFileError, match="no such file"):
        read_sortie(tmp_path / "absent.mcap")


def test_truncated_file_is_refused_and_recovered(tmp_path, eolo):
    sortie = make_sortie(eolo.channel_names, n=20000)
    path = write_sortie(tmp_path / "t1.mcap", sortie, chunk_bytes=1 << 18)
    data = path.read_bytes()
    chunks = _chunk_indexes(data)
    k = len(chunks) // 2
    cut = tmp_path / "cut.mcap"
    # A logger killed mid-flight, in the middle of writing chunk k.
    cut.write_bytes(data[: chunks[k].chunk_start_offset + chunks[k].chunk_length // 2])
    with pytest.raises(SortieFileError, match="cut.mcap: truncated.*flexid-data recover"):
        read_sortie(cut)
    report = recover_sortie(cut, tmp_path / "fixed.mcap")
    fixed = read_sortie(tmp_path / "fixed.mcap")
    n = len(fixed.frame)
    in_chunk = lambda c: round((c.message_end_time - c.message_start_time) / 1e9 * FS) + 1  # noqa: E731
    assert report.samples_recovered == n == sum(in_chunk(c) for c in chunks[:k])
    # What comes back is exactly what was logged, from the first sample on.
    np.testing.assert_array_equal(fixed.frame.to_numpy(), sortie.frame.to_numpy()[:n])
    # The chunk the file ends inside is counted as lost, from its surviving header.
    assert report.samples_lost_cut == in_chunk(chunks[k])
    assert f"samples recovered: {n}" in str(report)


def test_file_cut_between_chunks_recovers_every_chunk(tmp_path, eolo):
    sortie = make_sortie(eolo.channel_names, n=20000)
    path = write_sortie(tmp_path / "t1.mcap", sortie, chunk_bytes=1 << 18)
    data = path.read_bytes()
    chunks = _chunk_indexes(data)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: chunks[-1].chunk_start_offset + chunks[-1].chunk_length + 40])  # inside its index
    report = recover_sortie(cut, tmp_path / "fixed.mcap")
    assert report.samples_recovered == 20000 and report.samples_lost == 0


def _chunk_indexes(data: bytes):
    import io

    from mcap.reader import make_reader

    return make_reader(io.BytesIO(data)).get_summary().chunk_indexes


def _flip_byte_inside_chunk(data: bytes, which: int) -> bytes:
    """Corrupt the compressed payload of the ``which``-th chunk."""
    chunk = _chunk_indexes(data)[which]
    position = chunk.chunk_start_offset + chunk.chunk_length // 2
    damaged = bytearray(data)
    damaged[position] ^= 0xFF
    return bytes(damaged)


def test_corrupted_chunk_is_refused_and_the_rest_recovered(tmp_path, eolo):
    sortie = make_sortie(eolo.channel_names, n=20000)
    path = write_sortie(tmp_path / "t1.mcap", sortie, chunk_bytes=1 << 18)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(_flip_byte_inside_chunk(path.read_bytes(), which=2))
    with pytest.raises(SortieFileError, match=r"bad.mcap: chunk at byte \d+ (fails its CRC|is corrupted)"):
        read_sortie(bad)
    report = recover_sortie(bad, tmp_path / "fixed.mcap")
    assert len(report.damaged_chunks) == 1
    with pytest.warns(SortieWarning, match="1 logging gap"):
        fixed = read_sortie(tmp_path / "fixed.mcap")
    # Exactly one chunk's samples are gone, counted exactly from its surviving MessageIndex.
    assert report.samples_lost_damaged == 20000 - len(fixed.frame) > 0
    assert len(fixed.segments) == 2
    kept = sortie.frame.index.isin(fixed.frame.index)
    np.testing.assert_array_equal(fixed.frame.to_numpy(), sortie.frame.to_numpy()[kept])


# --- files from other writers: the stock mcap Writer, one message at a time ----------------

def write_with_stock_writer(path, times_s, values, columns, topic="/imu", fs=FS, omit_field=None,
                            compression=CompressionType.ZSTD):
    proto = _file_descriptor(topic, columns)
    descriptor_set = descriptor_pb2.FileDescriptorSet(file=[proto]).SerializeToString()
    from google.protobuf import descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    name = f"flexid.{proto.message_type[0].name}"
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=compression)
        writer.start()
        schema_id = writer.register_schema(name=name, encoding="protobuf", data=descriptor_set)
        channel_id = writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=schema_id)
        writer.add_metadata("sortie", {"fs_hz": json.dumps(fs), "sortie_id": json.dumps("foreign")})
        for i, (t, row) in enumerate(zip(times_s, values)):
            message = cls(**{c: float(v) for c, v in zip(columns, row) if c != omit_field or i % 2})
            ns = int(round(t * 1e9))
            writer.add_message(channel_id, log_time=ns, data=message.SerializeToString(), publish_time=ns, sequence=i)
        writer.finish()


IMU = ["ax_mps2", "ay_mps2", "az_mps2", "phi_deg", "theta_deg", "psi_deg", "p_dps", "q_dps", "r_dps"]


@pytest.mark.parametrize("compression", list(CompressionType))  # the stock Writer's three: none, lz4, zstd
def test_foreign_writer_file_reads_the_same(tmp_path, compression):
    rng = np.random.default_rng(1)
    t = np.arange(500) / FS
    values = rng.normal(size=(500, len(IMU)))
    path = tmp_path / "foreign.mcap"
    write_with_stock_writer(path, t, values, IMU, compression=compression)
    back = read_sortie(path)
    assert back.id == "foreign"
    np.testing.assert_array_equal(back.frame[IMU].to_numpy(), values)


def test_foreign_file_with_omitted_fields_decodes_them_as_nan(tmp_path):
    t = np.arange(200) / FS
    path = tmp_path / "sparse.mcap"
    write_with_stock_writer(path, t, np.ones((200, len(IMU))), IMU, omit_field="q_dps")
    with pytest.warns(SortieWarning, match="100 samples hold NaN"):
        back = read_sortie(path)
    assert np.isnan(back.frame["q_dps"].to_numpy()[::2]).all()


@pytest.mark.parametrize(
    "times, problem",
    [
        (np.r_[0:100, 99, 101:200] / FS, "duplicate timestamp at sample 100"),
        (np.r_[0:100, 98.5, 101:200] / FS, "timestamps go backwards at sample 100"),
    ],
)
def test_bad_timestamps_are_named(tmp_path, times, problem):
    path = tmp_path / "bad_time.mcap"
    write_with_stock_writer(path, times, np.zeros((len(times), len(IMU))), IMU)
    with pytest.raises(SortieFileError, match=f"bad_time.mcap: topic /imu: {problem}"):
        read_sortie(path)


def test_writer_refuses_unknown_channels_and_leaves_no_file(tmp_path, eolo):
    sortie = make_sortie(list(eolo.channel_names[:3]) + ["airspeed_kt"])
    with pytest.raises(flexid.errors.ChannelError, match="airspeed_kt"):
        write_sortie(tmp_path / "x.mcap", sortie)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_the_previous_file(tmp_path, eolo):
    path = write_sortie(tmp_path / "t1.mcap", make_sortie(eolo.channel_names, n=500))
    before = path.read_bytes()
    broken = make_sortie(eolo.channel_names, n=500)
    broken.frame.index = np.r_[broken.frame.index[:-1], 0.0]  # not increasing
    with pytest.raises(SortieFileError, match="not strictly increasing"):
        write_sortie(path, broken)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["t1.mcap"]


# --- lengths and offsets decoded from the file are checked before use ------------------------

def _write_restamped(tmp_path: Path, data: bytearray) -> Path:
    """``data`` as ``bad.mcap``, its data-section CRC rewritten to match what it now holds: a file
    whose every CRC passes, damaged only where a test put it (as a buggy writer would leave it)."""
    position = [p for p, opcode, _ in records(data) if opcode == Opcode.DATA_END][0]
    struct.pack_into("<I", data, position + 9, zlib.crc32(data[:position]))
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    return bad


def _first_message_index(data: bytes) -> int:
    return next(p for p, opcode, _ in records(data) if opcode == Opcode.MESSAGE_INDEX)


@pytest.mark.parametrize("offset, problem", [
    (760_000_000_000, r"its message index gives offset 760000000000; expected at most \d+"),  # the IndexError
    (2 ** 63 + 8, r"its message index gives offset 9223372036854775816; expected at most"),  # negative as int64
    (2 ** 64 - 1, r"its message index gives offset 18446744073709551615; expected at most"),
    (1, r"its message index points at byte 1, which is not the start of a message record"),
])
def test_a_message_index_offset_outside_the_chunk_is_refused(tmp_path, eolo, offset, problem):
    path = write_sortie(tmp_path / "t1.mcap", make_sortie(eolo.channel_names, n=200))
    data = bytearray(path.read_bytes())
    index = _first_message_index(data)  # channel 1 (/controls) of the first chunk
    struct.pack_into("<Q", data, index + 9 + 6 + 16 * 3 + 8, offset)  # its 4th (time, offset) pair's offset
    bad = _write_restamped(tmp_path, data)
    with pytest.raises(SortieFileError, match=rf"bad.mcap: chunk at byte \d+, channel 1 \(/controls\): {problem}"):
        read_sortie(bad)


def test_a_message_index_pointing_at_another_channels_message_is_refused(tmp_path, eolo):
    path = write_sortie(tmp_path / "t1.mcap", make_sortie(eolo.channel_names, n=200))
    data = bytearray(path.read_bytes())
    index = _first_message_index(data)  # channel 1's, then channel 2's (/air_data)
    air_data = next(p for p, opcode, _ in records(data) if opcode == Opcode.MESSAGE_INDEX and p > index)
    struct.pack_into("<Q", data, index + 9 + 6 + 8, *struct.unpack_from("<Q", data, air_data + 9 + 6 + 8))
    bad = _write_restamped(tmp_path, data)
    with pytest.raises(SortieFileError, match=r"channel 1 \(/controls\): its message index points at a message of "
                                              r"channel 2"):
        read_sortie(bad)


def test_a_message_index_whose_count_disagrees_with_its_length_is_refused(tmp_path, eolo):
    path = write_sortie(tmp_path / "t1.mcap", make_sortie(eolo.channel_names, n=200))
    data = bytearray(path.read_bytes())
    index = _first_message_index(data)
    nbytes, = struct.unpack_from("<I", data, index + 9 + 2)
    struct.pack_into("<I", data, index + 9 + 2, nbytes - 16)  # one pair fewer than the record holds
    bad = _write_restamped(tmp_path, data)
    with pytest.raises(SortieFileError, match=r"message index of chunk 0, channel 1 .*declares \d+; expected a whole "
                                              r"number of 16-byte"):
        read_sortie(bad)


# Too short; past the chunk's end; past it too, but back in range if wrapped as int64.
@pytest.mark.parametrize("length", [3, 2 ** 64 - 1, 2 ** 63 - 1])
def test_a_message_length_past_the_chunk_is_refused(tmp_path, length):
    """Inside a chunk (its own CRC guards it in our files; another writer may set none)."""
    from mcap.records import Schema

    from flexid.data.sortie_file import _MESSAGE_HEADER, _gather, _Layout, _Topic

    columns = ["p_dps", "q_dps"]
    schema = Schema(id=1, name="flexid.Imu", encoding="protobuf",
                    data=descriptor_pb2.FileDescriptorSet(file=[_file_descriptor("/imu", columns)]).SerializeToString())
    topic = _Topic.from_schema("/imu", schema, "x.mcap")
    layout = _Layout.for_fields(list(enumerate(columns, start=1)))
    messages = np.zeros(4, dtype=[("header", _MESSAGE_HEADER), ("payload", "u1", (layout.payload_bytes,))])
    messages["header"]["opcode"], messages["header"]["channel_id"] = Opcode.MESSAGE, 1
    messages["header"]["length"] = _MESSAGE_HEADER.itemsize - 9 + layout.payload_bytes
    messages["header"]["length"][2] = length
    raw = np.frombuffer(messages.tobytes(), dtype=np.uint8)
    offsets = np.arange(4, dtype=np.uint64) * np.uint64(messages.itemsize)
    with pytest.raises(SortieFileError, match=rf"x.mcap: chunk at byte 7, channel 1 \(/imu\): the message at byte "
                                              rf"{2 * messages.itemsize} claims {length} bytes; expected 22 to \d+"):
        _gather(raw, offsets, 1, topic, "x.mcap", chunk_offset=7)


def test_damaged_metadata_fails_the_data_section_crc_and_a_file_without_one_still_reads(tmp_path, eolo):
    """Metadata, schemas, channels and message indexes carry no CRC of their own: the data
    section's, in DataEnd, covers them. A file that stores none (0) is read without it."""
    path = write_sortie(tmp_path / "t1.mcap", make_sortie(eolo.channel_names, n=200))
    data = path.read_bytes()
    assert data.count(b"8.87") == 1
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data.replace(b"8.87", b"9.87"))  # configuration.mass_kg, still valid JSON
    with pytest.raises(SortieFileError, match=r"bad.mcap: fails its data-section CRC check \(stored 0x[0-9a-f]{8}, "
                                              r"computed 0x[0-9a-f]{8}\) while every chunk passes its own"):
        read_sortie(bad)
    unstamped = tmp_path / "no_crc.mcap"
    unstamped.write_bytes(without_data_crc(data))
    back = read_sortie(unstamped)
    np.testing.assert_array_equal(back.frame.to_numpy(), read_sortie(path).frame.to_numpy())
    assert back.metadata == read_sortie(path).metadata


@pytest.mark.parametrize("fs, problem", [("fast", "fs_hz = 'fast'"), (0, "fs_hz = 0"), (-100.0, "fs_hz = -100.0")])
def test_a_sample_rate_that_is_not_a_positive_number_is_refused(tmp_path, fs, problem):
    path = tmp_path / "foreign.mcap"
    write_with_stock_writer(path, np.arange(50) / FS, np.zeros((50, len(IMU))), IMU, fs=fs)
    with pytest.raises(SortieFileError, match=rf"foreign.mcap: metadata {problem}; expected a positive number"):
        read_sortie(path)


def test_the_mcap_names_the_reader_builds_on_are_still_there():
    """The sortie reader parses records with mcap's own record classes through
    ``mcap.data_stream``, a module mcap does not document as public: an mcap release that moves
    it must fail here, by name, not deep inside a read."""
    import importlib
    from importlib.metadata import version

    expected = {"mcap.data_stream": ["ReadDataStream", "RecordBuilder"],
                "mcap.records": ["Schema", "Channel", "Chunk", "ChunkIndex", "Statistics", "SummaryOffset",
                                 "Metadata", "MetadataIndex", "Attachment", "AttachmentIndex", "DataEnd", "Header"],
                "mcap.opcode": ["Opcode"]}
    missing = [f"{module}.{name}" for module, names in expected.items() for name in names
               if not hasattr(importlib.import_module(module), name)]
    opcodes = ["HEADER", "FOOTER", "SCHEMA", "CHANNEL", "MESSAGE", "CHUNK", "MESSAGE_INDEX", "CHUNK_INDEX",
               "ATTACHMENT", "ATTACHMENT_INDEX", "STATISTICS", "METADATA", "METADATA_INDEX", "SUMMARY_OFFSET",
               "DATA_END"]
    missing += [f"Opcode.{name}" for name in opcodes if not hasattr(Opcode, name)]
    assert not missing, f"mcap {version('mcap')} lacks what flexid's sortie reader uses: {missing}"
    from mcap.data_stream import ReadDataStream, RecordBuilder
    from mcap.records import Channel

    builder = RecordBuilder()
    Channel(id=3, schema_id=1, topic="/imu", message_encoding="protobuf", metadata={}).write(builder)
    record = builder.end()
    assert record[0] == Opcode.CHANNEL  # opcode, length, then the body Channel.read parses
    assert Channel.read(ReadDataStream(io.BytesIO(record[9:]))).topic == "/imu"

"""The raw bytes of a sortie file, for tests that damage them: its top-level records, and the
file without its data-section CRC."""
from __future__ import annotations

import struct

from mcap.opcode import Opcode


def records(data: bytes):
    """(byte offset, opcode, content length) of each top-level record up to DataEnd."""
    position = 8  # after the opening magic
    while True:
        opcode, length = struct.unpack_from("<BQ", data, position)
        yield position, opcode, length
        if opcode == Opcode.DATA_END:
            return
        position += 9 + length


def without_data_crc(data: bytes) -> bytes:
    """The same file with DataEnd's data-section CRC set to 0 ("not computed", as the stock MCAP
    writer leaves it)."""
    position = next(p for p, opcode, _ in records(data) if opcode == Opcode.DATA_END)
    return data[:position + 9] + b"\0\0\0\0" + data[position + 13:]

# Copyright 2026 nfodd maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
The MCAP record layer the bag writer and reader share.

Every record that is not one per message is an ``mcap.records`` object, framed by the ``mcap``
library: :func:`record_bytes` writes one with its ``RecordBuilder`` and :func:`read_record`
reads one back from a record body with its ``ReadDataStream``. Chunk decompression and CRC
checking are ``mcap.stream_reader.get_chunk_data_stream``'s.

The per-message layouts stay here, because the library's way costs a Python object per message:

* the 43-byte Message record of a 12-byte CDR payload (std_msgs/Float64, std_msgs/UInt64),
  :data:`FIXED_REC`, written and read as numpy arrays, and the 16-byte Message Index entries,
  :data:`IDX_REC`: a Python object per message through the libraries costs several times the
  CPU per message (``python benchmarks/bench_bag.py`` compares ``BagWriter.write_float64`` and
  ``read_bag`` with ``mcap``'s and ``rosbags``' writers and readers).
* the header of any other Message record (:func:`message_record`, :func:`read_message`): one
  ``struct`` call, against ``mcap.records.Message`` with its ``RecordBuilder`` /
  ``ReadDataStream``.
"""

from __future__ import annotations

import io
import struct
from typing import Tuple, Type, TypeVar

import numpy as np
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import McapRecord
from mcap.writer import MCAP0_MAGIC
from nfodd_common.cdr import CDR_LE_HEADER
from nfodd_common.constants import SAMPLE_PERIOD_NS

try:  # the mcap library itself needs zstandard for zstd chunks; lz4 is optional
    import zstandard as zstd
except ImportError:  # pragma: no cover
    zstd = None
try:
    import lz4.frame as lz4
except ImportError:  # pragma: no cover
    lz4 = None

__all__ = ["BagError", "SAMPLE_PERIOD_NS", "MCAP_MAGIC", "LIBRARY", "NFODD_METADATA_NAME",
           "FIXED_REC", "FIXED_LEN", "ENC_LE", "IDX_REC", "MESSAGE_HEAD", "MESSAGE_HEAD_SIZE",
           "Opcode",
           "record_bytes", "read_record", "read_message", "message_record",
           "message_index_record", "zstd", "lz4"]

MCAP_MAGIC = MCAP0_MAGIC
LIBRARY = "nfodd_bringup.bag"  # the MCAP header's library field
NFODD_METADATA_NAME = "nfodd"  # name of the MCAP Metadata record holding custom_data


class BagError(Exception):
    """A bag cannot be written or read; ``str(err)`` is a one-line message for the user."""


# A Message record of a 12-byte CDR payload (Float64 / UInt64): opcode, length, channel id,
# sequence, log time, publish time, encapsulation header, 8-byte value.
FIXED_REC = np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"),
                      ("lt", "<u8"), ("pt", "<u8"), ("enc", "<u4"), ("val", "<f8")])
assert FIXED_REC.itemsize == 43
FIXED_LEN = FIXED_REC.itemsize - 9  # the record's length field (everything after opcode+length)
#: The encapsulation header of a little-endian payload, as FIXED_REC's ``enc`` field reads it.
ENC_LE = struct.unpack("<I", CDR_LE_HEADER)[0]
#: One Message Index entry: log time, offset of the message record in the chunk's records.
IDX_REC = np.dtype([("lt", "<u8"), ("off", "<u8")])
#: A Message record up to its payload: opcode, length, channel id, sequence, log and publish time.
MESSAGE_HEAD = struct.Struct("<BQHIQQ")
MESSAGE_HEAD_SIZE = MESSAGE_HEAD.size


def record_bytes(rec: McapRecord) -> bytes:
    """Return one record (opcode, length, body) as the ``mcap`` library frames it."""
    b = RecordBuilder()
    rec.write(b)
    return b.end()


R = TypeVar("R")


def read_record(cls: Type[R], body) -> R:
    """Parse one record body (the bytes after opcode and length) with ``cls.read``."""
    return cls.read(ReadDataStream(io.BytesIO(body)))


def read_message(buf, pos: int, end: int) -> Tuple[int, int, bytes]:
    """Return ``(channel id, log time, payload)`` of the Message record at ``buf[pos:end]``."""
    if end - pos < MESSAGE_HEAD_SIZE:
        raise ValueError(f"message record of {end - pos - 9} bytes is too short")
    _, _, channel_id, _, log_time, _ = MESSAGE_HEAD.unpack_from(buf, pos)
    return channel_id, log_time, bytes(buf[pos + MESSAGE_HEAD_SIZE:end])


def message_record(channel_id: int, sequence: int, log_time: int, data: bytes) -> bytes:
    """Frame a Message record whose publish time equals its log time."""
    return MESSAGE_HEAD.pack(Opcode.MESSAGE, MESSAGE_HEAD_SIZE - 9 + len(data), channel_id,
                             sequence, log_time, log_time) + data


def message_index_record(channel_id: int, log_times: np.ndarray, offsets: np.ndarray) -> bytes:
    """Frame a Message Index record: ``mcap`` framing around a numpy (time, offset) body."""
    idx = np.empty(log_times.size, dtype=IDX_REC)
    idx["lt"] = log_times
    idx["off"] = offsets
    body = idx.tobytes()
    b = RecordBuilder()
    b.start_record(Opcode.MESSAGE_INDEX)
    b.write2(channel_id)
    b.write4(len(body))
    b.write(body)
    b.finish_record()
    return b.end()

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
The one CDR codec for the fixed-size std_msgs types nfodd puts on the wire and in bags.

Pure Python (no rclpy): the nodes use it on ``raw=True`` subscriptions and serialized
publications, the bag writer and reader use it for records. A payload starts with the 4-byte
encapsulation header: ``00 01 00 00`` is CDR little endian (what every ROS 2 RMW here writes),
``00 00 00 00`` CDR big endian; both are decoded, little endian is written.
"""

from __future__ import annotations

import struct

#: Encapsulation header of a little-endian CDR payload.
CDR_LE_HEADER = b"\x00\x01\x00\x00"
#: Encapsulation header of a big-endian CDR payload.
CDR_BE_HEADER = b"\x00\x00\x00\x00"

_F64_LE = struct.Struct("<4sd")
_U64_LE = struct.Struct("<4sQ")
_f64_le_at = struct.Struct("<d").unpack_from
_f64_be_at = struct.Struct(">d").unpack_from
_u64_le_at = struct.Struct("<Q").unpack_from
_u64_be_at = struct.Struct(">Q").unpack_from

#: Size in bytes of a serialized std_msgs/msg/Float64 (and UInt64).
FLOAT64_CDR_SIZE = _F64_LE.size


def encode_float64(value: float, _pack=_F64_LE.pack, _hdr=CDR_LE_HEADER) -> bytes:
    """CDR (little endian) of a std_msgs/msg/Float64 holding ``value``: 12 bytes."""
    return _pack(_hdr, value)


def decode_float64(data, _le=_f64_le_at, _be=_f64_be_at) -> float:
    """Value of a serialized std_msgs/msg/Float64, little- or big-endian encapsulation."""
    return (_be if data[1] == 0 else _le)(data, 4)[0]


def encode_uint64(value: int) -> bytes:
    """CDR (little endian) of a std_msgs/msg/UInt64 holding ``value``: 12 bytes."""
    return _U64_LE.pack(CDR_LE_HEADER, int(value))


def decode_uint64(data) -> int:
    """Value of a serialized std_msgs/msg/UInt64, little- or big-endian encapsulation."""
    return (_u64_be_at if data[1] == 0 else _u64_le_at)(data, 4)[0]

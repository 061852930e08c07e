"""Message definitions, REP-2011 type hashes and fast CDR codecs for the types nfodd records.

Pure Python (no rclpy). The ``.msg`` texts below are verbatim copies of the Jazzy interface files
(``std_msgs``, ``builtin_interfaces``, ``rosgraph_msgs``, ``diagnostic_msgs`` 5.3 / 2.0) and of
``nfodd_interfaces/msg/FilterWeights.msg``. From them this module builds

* the full message definition that rosbag2 stores in an MCAP ``ros2msg`` schema
  (:func:`full_definition`: the type's own text, then each dependency as
  ``\\n====...====\\nMSG: pkg/Type\\n<text>``, depth first, each once, in the order rosbag2's
  ``LocalMessageDefinitionSource`` produces), and
* the RIHS01 type-description hash of REP 2011 (:func:`type_hash`), computed exactly as
  ``rosidl_generator_type_description`` does (type description without default values, JSON with
  ``', '`` / ``': '`` separators, SHA-256). The results for the std types are checked by the tests
  against the hashes that Jazzy ships.

CDR: every payload starts with the 4-byte encapsulation header ``00 01 00 00`` (CDR, little
endian); alignment is relative to the byte after that header.
"""

from __future__ import annotations

import hashlib
import json
import re
import struct
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

FLOAT64 = "std_msgs/msg/Float64"
UINT64 = "std_msgs/msg/UInt64"
HEADER = "std_msgs/msg/Header"
TIME = "builtin_interfaces/msg/Time"
CLOCK = "rosgraph_msgs/msg/Clock"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
DIAGNOSTIC_STATUS = "diagnostic_msgs/msg/DiagnosticStatus"
KEY_VALUE = "diagnostic_msgs/msg/KeyValue"
FILTER_WEIGHTS = "nfodd_interfaces/msg/FilterWeights"

_STD_DEPRECATION = (
    "# This was originally provided as an example message.\n"
    "# It is deprecated as of Foxy\n"
    "# It is recommended to create your own semantically meaningful message.\n"
    "# However if you would like to continue using this please use the equivalent in example_msgs.\n"
    "\n"
)

#: The ``.msg`` file text of each known type (exactly as installed, including comments).
MSG_TEXT: Dict[str, str] = {
    FLOAT64: _STD_DEPRECATION + "float64 data\n",
    UINT64: _STD_DEPRECATION + "uint64 data\n",
    HEADER: (
        "# Standard metadata for higher-level stamped data types.\n"
        "# This is generally used to communicate timestamped data\n"
        "# in a particular coordinate frame.\n"
        "\n"
        "# Two-integer timestamp that is expressed as seconds and nanoseconds.\n"
        "builtin_interfaces/Time stamp\n"
        "\n"
        "# Transform frame with which this data is associated.\n"
        "string frame_id\n"
    ),
    TIME: (
        "# This message communicates ROS Time defined here:\n"
        "# https://design.ros2.org/articles/clock_and_time.html\n"
        "\n"
        "# The seconds component, valid over all int32 values.\n"
        "int32 sec\n"
        "\n"
        "# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds "
        "component. \n"
        "# e.g.\n"
        "# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}\n"
        "# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}\n"
        "uint32 nanosec\n"
    ),
    CLOCK: (
        "# This message communicates the current time.\n"
        "#\n"
        "# For more information, see https://design.ros2.org/articles/clock_and_time.html.\n"
        "builtin_interfaces/Time clock\n"
    ),
    DIAGNOSTIC_ARRAY: (
        "# This message is used to send diagnostic information about the state of the robot.\n"
        "std_msgs/Header header # for timestamp\n"
        "DiagnosticStatus[] status # an array of components being reported on\n"
    ),
    DIAGNOSTIC_STATUS: (
        "# This message holds the status of an individual component of the robot.\n"
        "\n"
        "# Possible levels of operations.\n"
        "byte OK=0\n"
        "byte WARN=1\n"
        "byte ERROR=2\n"
        "byte STALE=3\n"
        "\n"
        "# Level of operation enumerated above.\n"
        "byte level\n"
        "# A description of the test/component reporting.\n"
        "string name\n"
        "# A description of the status.\n"
        "string message\n"
        "# A hardware unique string.\n"
        "string hardware_id\n"
        "# An array of values associated with the status.\n"
        "KeyValue[] values\n"
        "\n"
    ),
    KEY_VALUE: (
        "# What to label this value when viewing.\n"
        "string key\n"
        "# A value to track over time.\n"
        "string value\n"
    ),
    FILTER_WEIGHTS: (
        "# Snapshot of an adaptive FIR filter's weights.\n"
        "std_msgs/Header header   # stamp: simulated time of sample_index\n"
        "uint64 sample_index      # the sample after which the snapshot was taken\n"
        "float64[] weights        # FIR taps w_0 .. w_{N-1} (filter-internal units: um per um)\n"
    ),
}

#: RIHS01 hashes as shipped by ROS 2 Jazzy (share/<pkg>/msg/<Type>.json) and, for FilterWeights,
#: as rosidl_generator_type_description produced it in a colcon build of nfodd_interfaces; the
#: tests check :func:`type_hash` against them (and against rosbags' hash_rihs01).
JAZZY_TYPE_HASHES: Dict[str, str] = {
    FILTER_WEIGHTS: "RIHS01_f631a92042a08a339c2072724a8826fe72b139dc588cce823576d64dbd8c24ce",
    FLOAT64: "RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a",
    UINT64: "RIHS01_fbdc52018fc13755dce18024d1a671c856aa8b4aaf63adfb095b608f98e8c943",
    HEADER: "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    TIME: "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
    CLOCK: "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
    DIAGNOSTIC_ARRAY: "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
    DIAGNOSTIC_STATUS: "RIHS01_b0e3e692ea2d54a8af2f4ef1930e81556a2db55216b771f8a7d2724ed47bf0e4",
    KEY_VALUE: "RIHS01_d68081eaa540288c5440753baecef0c4e16e81a5f78ad68902ded5100413bb42",
}

KNOWN_TYPES = tuple(MSG_TEXT)

# --------------------------------------------------------------------------------------------
# .msg parsing (enough of the grammar for the types above and simple custom ones)

_PRIMITIVE_IDS = {
    # .msg name -> FieldType id (type_description_interfaces/msg/FieldType); char -> uint8 and
    # byte -> octet as rosidl_adapter maps them.
    "int8": 2, "uint8": 3, "char": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7,
    "int64": 8, "uint64": 9, "float32": 10, "float64": 11, "bool": 15, "byte": 16,
    "string": 17, "wstring": 18,
}
_NESTED_ID = 1
_BOUNDED_STRING_ID = 21
_BOUNDED_WSTRING_ID = 22
_ARRAY_OFFSET, _BOUNDED_SEQ_OFFSET, _UNBOUNDED_SEQ_OFFSET = 48, 96, 144

# rosbag2 LocalMessageDefinitionSource's dependency regex and primitive set (same behaviour).
_DEP_REGEX = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_DEP_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                   "uint16", "int32", "uint32", "int64", "uint64", "string"}


def _normalise(type_name: str, package: str) -> str:
    """``pkg/Type`` or ``Type`` (in package) -> ``pkg/msg/Type``."""
    parts = type_name.split("/")
    if len(parts) == 1:
        return f"{package}/msg/{parts[0]}"
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return type_name


def parse_fields(text: str, package: str) -> List[Tuple[str, str]]:
    """Fields ``(type, name)`` of a ``.msg`` text in order; constants and comments dropped."""
    fields = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split(None, 1)
        if len(parts) != 2:
            raise ValueError(f"cannot parse message line {raw!r}")
        ftype, rest = parts
        rest = rest.strip()
        name = re.split(r"[\s=]", rest, maxsplit=1)[0]
        if "=" in rest.split(None, 1)[0] or re.match(r"^[A-Za-z0-9_]+\s*=", rest):
            continue  # constant
        fields.append((ftype, name))
    return fields


def _field_type(ftype: str, package: str) -> dict:
    m = re.fullmatch(r"([A-Za-z0-9_/]+?)(?:<=(\d+))?(?:\[(<=)?(\d*)\])?", ftype)
    if not m:
        raise ValueError(f"cannot parse field type {ftype!r}")
    base, str_bound, seq_bounded, seq_size = m.group(1), m.group(2), m.group(3), m.group(4)
    is_seq = "[" in ftype
    nested = ""
    string_capacity = 0
    if base in ("string", "wstring") and str_bound:
        type_id = _BOUNDED_STRING_ID if base == "string" else _BOUNDED_WSTRING_ID
        string_capacity = int(str_bound)
    elif base in _PRIMITIVE_IDS:
        type_id = _PRIMITIVE_IDS[base]
    else:
        type_id = _NESTED_ID
        nested = _normalise(base, package)
    capacity = 0
    if is_seq:
        if seq_bounded:
            type_id += _BOUNDED_SEQ_OFFSET
            capacity = int(seq_size)
        elif seq_size:
            type_id += _ARRAY_OFFSET
            capacity = int(seq_size)
        else:
            type_id += _UNBOUNDED_SEQ_OFFSET
    return {"type_id": type_id, "capacity": capacity, "string_capacity": string_capacity,
            "nested_type_name": nested}


def _individual_description(type_name: str, texts: Dict[str, str]) -> dict:
    package = type_name.split("/")[0]
    fields = [{"name": name, "type": _field_type(ftype, package)}
              for ftype, name in parse_fields(texts[type_name], package)]
    if not fields:  # rosidl adds a dummy member to empty structures
        fields = [{"name": "structure_needs_at_least_one_member",
                   "type": {"type_id": 3, "capacity": 0, "string_capacity": 0,
                            "nested_type_name": ""}}]
    return {"type_name": type_name, "fields": fields}


def type_description(type_name: str, texts: Optional[Dict[str, str]] = None) -> dict:
    """REP-2011 TypeDescription (without default values) of a type, as a plain dict."""
    texts = dict(MSG_TEXT, **(texts or {}))
    main = _individual_description(type_name, texts)
    refs: Dict[str, dict] = {}
    queue = [f["type"]["nested_type_name"] for f in main["fields"] if f["type"]["nested_type_name"]]
    while queue:
        name = queue.pop()
        if name in refs:
            continue
        if name not in texts:
            raise KeyError(f"definition of {name} (used by {type_name}) is not known")
        refs[name] = _individual_description(name, texts)
        queue.extend(f["type"]["nested_type_name"] for f in refs[name]["fields"]
                     if f["type"]["nested_type_name"])
    return {"type_description": main,
            "referenced_type_descriptions": [refs[n] for n in sorted(refs)]}


def type_hash(type_name: str, texts: Optional[Dict[str, str]] = None) -> str:
    """RIHS01 type hash (``RIHS01_<sha256 hex>``) of a type, per REP 2011."""
    desc = type_description(type_name, texts)
    text = json.dumps(desc, skipkeys=False, ensure_ascii=True, check_circular=True,
                      allow_nan=False, indent=None, separators=(", ", ": "), sort_keys=False)
    return "RIHS01_" + hashlib.sha256(text.encode("utf-8")).hexdigest()


def _dependencies(text: str, package: str) -> List[str]:
    deps = set()
    for m in _DEP_REGEX.finditer(text):
        t = m.group(1)
        if t in _DEP_PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


def full_definition(type_name: str, texts: Optional[Dict[str, str]] = None) -> str:
    """Concatenated definition text as rosbag2 (Jazzy) stores it in a ``ros2msg`` schema."""
    texts = dict(MSG_TEXT, **(texts or {}))
    seen = set()
    sep = "=" * 80 + "\n"

    def rec(name: str, depth: int) -> str:
        if depth <= 0:
            raise ValueError(f"definition of {type_name} recurses too deeply")
        full = _normalise(name, name.split("/")[0])
        if full not in texts:
            raise KeyError(f"definition of {full} is not known")
        text = texts[full]
        out = text
        for dep in _dependencies(text, full.split("/")[0]):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + sep + "MSG: " + dep + "\n" + rec(dep, depth - 1)
        return out

    return rec(type_name, 50)


# --------------------------------------------------------------------------------------------
# CDR codecs

CDR_LE_HEADER = b"\x00\x01\x00\x00"
_F64 = struct.Struct("<4sd")
_U64 = struct.Struct("<4sQ")
_f64_pack = _F64.pack
_f64_unpack = _F64.unpack


def encode_float64(value: float) -> bytes:
    """CDR of std_msgs/msg/Float64 (12 bytes)."""
    return _f64_pack(CDR_LE_HEADER, value)


def decode_float64(data: bytes) -> float:
    """Value of a CDR std_msgs/msg/Float64 (little- or big-endian encapsulation)."""
    if data[1] == 0:  # CDR_BE
        return struct.unpack_from(">d", data, 4)[0]
    return struct.unpack_from("<d", data, 4)[0]


def encode_uint64(value: int) -> bytes:
    """CDR of std_msgs/msg/UInt64 (12 bytes)."""
    return _U64.pack(CDR_LE_HEADER, int(value))


def decode_uint64(data: bytes) -> int:
    """Value of a CDR std_msgs/msg/UInt64."""
    if data[1] == 0:
        return struct.unpack_from(">Q", data, 4)[0]
    return struct.unpack_from("<Q", data, 4)[0]


def _pad(buf: bytearray, align: int) -> None:
    rem = (len(buf) - 4) % align  # alignment relative to the end of the encapsulation header
    if rem:
        buf.extend(b"\x00" * (align - rem))


def _stamp(time_ns: int) -> Tuple[int, int]:
    sec, nsec = divmod(int(time_ns), 1_000_000_000)
    return sec, nsec


def encode_time(time_ns: int) -> bytes:
    """CDR of builtin_interfaces/msg/Time (also the body of rosgraph_msgs/msg/Clock)."""
    return CDR_LE_HEADER + struct.pack("<iI", *_stamp(time_ns))


encode_clock = encode_time


def encode_filter_weights(sample_index: int, weights: Sequence[float], stamp_ns: Optional[int] = None,
                          frame_id: str = "") -> bytes:
    """CDR of nfodd_interfaces/msg/FilterWeights.

    ``stamp_ns`` defaults to the simulated time of ``sample_index`` (k x 100 us).
    """
    if stamp_ns is None:
        stamp_ns = int(sample_index) * 100_000
    sec, nsec = _stamp(stamp_ns)
    w = np.ascontiguousarray(weights, dtype="<f8").ravel()
    fid = frame_id.encode("utf-8") + b"\x00"
    buf = bytearray(CDR_LE_HEADER)
    buf += struct.pack("<iII", sec, nsec, len(fid))
    buf += fid
    _pad(buf, 8)
    buf += struct.pack("<Q", int(sample_index))
    buf += struct.pack("<I", w.size)
    if w.size:
        _pad(buf, 8)
        buf += w.tobytes()
    return bytes(buf)


def decode_filter_weights(data: bytes) -> Tuple[int, int, str, np.ndarray]:
    """``(stamp_ns, sample_index, frame_id, weights)`` of a CDR FilterWeights message."""
    mv = memoryview(data)
    big = mv[1] == 0
    e = ">" if big else "<"
    sec, nsec, flen = struct.unpack_from(e + "iII", mv, 4)
    pos = 16
    frame_id = bytes(mv[pos:pos + flen]).rstrip(b"\x00").decode("utf-8", "replace")
    pos += flen
    pos += (-(pos - 4)) % 8
    (sample_index,) = struct.unpack_from(e + "Q", mv, pos)
    pos += 8
    (n,) = struct.unpack_from(e + "I", mv, pos)
    pos += 4
    if n:
        pos += (-(pos - 4)) % 8
        if pos + 8 * n > len(mv):
            raise ValueError("FilterWeights message is shorter than its weight count")
        w = np.frombuffer(mv, dtype=e + "f8", count=n, offset=pos).astype(np.float64)
    else:
        w = np.zeros(0)
    return sec * 1_000_000_000 + nsec, sample_index, frame_id, w

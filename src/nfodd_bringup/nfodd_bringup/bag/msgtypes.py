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

r"""
Message types in a bag: definitions, RIHS01 type hashes and CDR, from the ROS install.

Nothing here is typed in by hand:

* The definition text rosbag2 stores in an MCAP ``ros2msg`` schema (:func:`full_definition`)
  is assembled from the installed interface files ``share/<pkg>/msg/<Type>.msg`` (found in the
  ament prefixes of ``AMENT_PREFIX_PATH``, then in ``sys.prefix``, which a PyPI-wheel venv is)
  the way rosbag2's ``LocalMessageDefinitionSource`` does it: the type's own text, then each
  dependency as ``\n====...====\nMSG: pkg/Type\n<text>``, depth first, each once. rosbags'
  ``Typestore.generate_msgdef`` is not used for this: it rebuilds the text from the fields,
  without the comments and blank lines that ``ros2 bag record`` stores.
* The RIHS01 hash (REP 2011) is rosbags' ``Typestore.hash_rihs01`` of the Jazzy typestore with
  every type we write registered from its installed ``.msg`` file (registering an installed
  definition that differs from rosbags' built-in one raises). The tests check the hashes
  against the ``.json`` type descriptions rosidl installs.
* FilterWeights and Clock CDR are rosbags' ``serialize_cdr`` / ``deserialize_cdr``. It is
  slower than the hand-written codec it replaces (timeit on a 100-weight FilterWeights, on the
  shared 2-core machine: 14-24 us to encode and 11-17 us to decode, against 6-8 us and 7-9 us)
  but not hot: 200 snapshots per simulated second, 12 000 in a 60 s run, ~0.2 s more to write
  and to read it, against 5-6 s CPU to write and ~2 s to read its 6.6 million Float64
  messages. Float64 and UInt64, one per topic per sample, use :mod:`nfodd_common.cdr`.
* Loading the rosbags Jazzy typestore costs ~0.4 s, once per process, on the first
  :func:`type_hash` or FilterWeights/Clock message.
"""

from __future__ import annotations

import functools
import os
import re
import sys
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np
from nfodd_common import topics as T
from nfodd_common.constants import SAMPLE_PERIOD_NS

from .records import BagError

FLOAT64 = T.FLOAT64_TYPE
UINT64 = "std_msgs/msg/UInt64"
CLOCK = "rosgraph_msgs/msg/Clock"
FILTER_WEIGHTS = T.FILTER_WEIGHTS_TYPE

# rosbag2 LocalMessageDefinitionSource's dependency regex and primitive set (same behaviour).
_DEP_REGEX = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_DEP_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                   "uint16", "int32", "uint32", "int64", "uint64", "string"}
_MAX_DEPTH = 50


def _split(type_name: str) -> Tuple[str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> ``(pkg, Type)``."""
    parts = type_name.split("/")
    if len(parts) not in (2, 3) or (len(parts) == 3 and parts[1] != "msg"):
        raise BagError(f"not a message type name: '{type_name}' (expected pkg/msg/Type)")
    return parts[0], parts[-1]


def _prefixes() -> List[Path]:
    paths = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    paths.append(sys.prefix)
    return list(dict.fromkeys(Path(p) for p in paths))


@functools.lru_cache(maxsize=None)
def msg_file(type_name: str) -> Optional[Path]:
    """Return the installed ``.msg`` file of a type, or None if no ament prefix has it."""
    pkg, name = _split(type_name)
    for prefix in _prefixes():
        f = prefix / "share" / pkg / "msg" / f"{name}.msg"
        if f.is_file():
            return f
    return None


def is_known(type_name: str) -> bool:
    """Tell whether the type's definition is installed (the writer can then add it by name)."""
    try:
        return msg_file(type_name) is not None
    except BagError:
        return False


@functools.lru_cache(maxsize=None)
def msg_text(type_name: str) -> str:
    """Return the installed ``.msg`` text of a type, exactly as on disk."""
    f = msg_file(type_name)
    if f is None:
        pkg, name = _split(type_name)
        raise BagError(f"no definition of {type_name}: share/{pkg}/msg/{name}.msg is in none of "
                       f"the ament prefixes (source scripts/env.sh, or pass msgdef=)")
    return f.read_text(encoding="utf-8")


def _dependencies(text: str, package: str) -> List[str]:
    deps = set()
    for m in _DEP_REGEX.finditer(text):
        t = m.group(1)
        if t not in _DEP_PRIMITIVES:
            deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def full_definition(type_name: str) -> str:
    """Return the definition text rosbag2 (Jazzy) stores in a ``ros2msg`` schema."""
    seen = set()
    sep = "=" * 80 + "\n"

    def rec(name: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f"definition of {type_name} recurses too deeply")
        pkg, _ = _split(name)
        text = msg_text(name)
        out = text
        for dep in _dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + sep + "MSG: " + dep + "\n" + rec(dep, depth - 1)
        return out

    return rec(type_name, _MAX_DEPTH)


@functools.lru_cache(maxsize=1)
def _store():
    from rosbags.typesys import Stores, get_typestore  # ~0.4 s: only when a bag needs it
    return get_typestore(Stores.ROS2_JAZZY)


def _full_name(type_name: str) -> str:
    pkg, name = _split(type_name)
    return f"{pkg}/msg/{name}"


def typestore_with(type_name: str):
    """Return the rosbags typestore with ``type_name`` and its dependencies registered."""
    return _register(_full_name(type_name))


@functools.lru_cache(maxsize=None)
def _register(full: str):
    from rosbags.typesys import TypesysError, get_types_from_msg
    ts = _store()
    text = msg_text(full)
    for dep in _dependencies(text, _split(full)[0]):
        _register(_full_name(dep))
    try:
        ts.register(get_types_from_msg(text, full))
    except TypesysError as e:
        raise BagError(f"installed definition of {full} cannot be used: it does not parse or "
                       f"differs from ROS 2 Jazzy's ({e})") from None
    return ts


def type_hash(type_name: str) -> str:
    """Return the RIHS01 type hash (``RIHS01_<sha256 hex>``, REP 2011) of an installed type."""
    full = _full_name(type_name)
    return typestore_with(full).hash_rihs01(full)


def _stamp(time_ns: int) -> Tuple[int, int]:
    return divmod(int(time_ns), 1_000_000_000)


def encode_clock(time_ns: int) -> bytes:
    """Serialize a rosgraph_msgs/msg/Clock carrying ``time_ns`` (CDR, little endian)."""
    ts = typestore_with(CLOCK)
    sec, nsec = _stamp(time_ns)
    msg = ts.types[CLOCK](clock=ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec))
    return bytes(ts.serialize_cdr(msg, CLOCK, little_endian=True))


def encode_filter_weights(sample_index: int, weights: Sequence[float],
                          stamp_ns: Optional[int] = None, frame_id: str = "") -> bytes:
    """
    Serialize an nfodd_interfaces/msg/FilterWeights (CDR, little endian).

    ``stamp_ns`` defaults to the simulated time of ``sample_index`` (k x 100 us).
    """
    ts = typestore_with(FILTER_WEIGHTS)
    if stamp_ns is None:
        stamp_ns = int(sample_index) * SAMPLE_PERIOD_NS
    sec, nsec = _stamp(stamp_ns)
    header = ts.types["std_msgs/msg/Header"](
        stamp=ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id)
    msg = ts.types[FILTER_WEIGHTS](
        header=header, sample_index=int(sample_index),
        weights=np.ascontiguousarray(weights, dtype=np.float64).ravel())
    return bytes(ts.serialize_cdr(msg, FILTER_WEIGHTS, little_endian=True))


def decode_filter_weights(data: bytes) -> Tuple[int, int, str, np.ndarray]:
    """Return ``(stamp_ns, sample_index, frame_id, weights)`` of a CDR FilterWeights."""
    m = typestore_with(FILTER_WEIGHTS).deserialize_cdr(data, FILTER_WEIGHTS)
    stamp = m.header.stamp
    return (stamp.sec * 1_000_000_000 + stamp.nanosec, int(m.sample_index), m.header.frame_id,
            np.array(m.weights, dtype=np.float64))


def encode_message(type_name: str, **fields) -> bytes:
    """Serialize a flat message of an installed type (primitive fields only; CDR, LE)."""
    full = _full_name(type_name)
    ts = typestore_with(full)
    return bytes(ts.serialize_cdr(ts.types[full](**fields), full, little_endian=True))


def decode_message(type_name: str, data: bytes) -> dict:
    """Return the fields of a flat message of an installed type as a dict."""
    full = _full_name(type_name)
    m = typestore_with(full).deserialize_cdr(bytes(data), full)
    return {k: getattr(m, k) for k in m.__dataclass_fields__ if k != "__msgtype__"}

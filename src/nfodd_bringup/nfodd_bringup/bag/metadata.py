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
What a bag says about itself: rosbag2 ``metadata.yaml``, QoS profiles and custom data.

``metadata.yaml`` is rosbag2 metadata version 9, as ``ros2 bag`` of Jazzy writes it (rosbag2 0.26,
``rosbag2_storage/bag_metadata.hpp``: ``version = 9``; ``yaml.hpp``: the field names, each topic's
``offered_qos_profiles`` a YAML list with the policies by name, ``qos.cpp``); the reader reads any
version with a ``rosbag2_bagfile_information`` mapping. The writer keeps it current while recording
(atomically replaced) so a killed recorder leaves one. custom_data (str -> str) goes to its
``custom_data`` and to an MCAP Metadata record named ``nfodd``; the keys the nfodd tools use are
the ``KEY_*`` names below.
"""

from __future__ import annotations

import functools
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import yaml

from nfodd_common.constants import SAMPLE_LIVELINESS_LEASE_S
from nfodd_common.topics import SETPOINT_HISTORY

from .records import BagError

METADATA_VERSION = 9  # rosbag2 Jazzy (0.26) writes 9; 8 had the QoS as integers in a string
ROS_DISTRO = "jazzy"
METADATA_FILE = "metadata.yaml"

# custom_data keys the nfodd tools use (all values are strings).
KEY_SCENARIO = "scenario"                # scenario name, e.g. "tracking"
KEY_SCENARIO_PARAMS = "scenario_params"  # JSON object: the scenario dict given to compute_metrics
KEY_SEED = "seed"
KEY_BACKEND = "backend"                  # "inprocess" | "graph"
KEY_WALL_CLOCK_S = "wall_clock_s"
KEY_REAL_TIME_FACTOR = "real_time_factor"
# JSON {"freq_hz": [...], "mag": [...], "phase_deg": [...]}
KEY_TRUE_PLANT_FRD = "true_plant_frd"

# --------------------------------------------------------------------------------------------
# QoS profiles (rosbag2 metadata version 9 encoding: policies by name, rmw's *_to_str)

_INF = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE
# the presets' integer codes (rmw enums) -> the names version 9 writes
_POLICY_NAMES = {
    "history": {0: "system_default", 1: "keep_last", 2: "keep_all"},
    "reliability": {0: "system_default", 1: "reliable", 2: "best_effort"},
    "durability": {0: "system_default", 1: "transient_local", 2: "volatile"},
    "liveliness": {0: "system_default", 1: "automatic", 3: "manual_by_topic"},
}
# history: 1 keep_last, 2 keep_all; reliability: 1 reliable, 2 best_effort;
# durability: 1 transient_local, 2 volatile; liveliness: 1 automatic. What the graph's publishers
# offer (nfodd_ros.qos), so that ``ros2 bag play`` publishes as they did.
QOS_PRESETS: Dict[str, dict] = {
    "default": {"history": 1, "depth": 10, "reliability": 1, "durability": 2},
    # the per-sample topics (SAMPLE_QOS)
    "sensor_reliable": {"history": 1, "depth": 10000, "reliability": 1, "durability": 2,
                        "liveliness_lease_s": SAMPLE_LIVELINESS_LEASE_S},
    "sensor_data": {"history": 1, "depth": 5, "reliability": 2, "durability": 2},
    "latched": {"history": 1, "depth": 1, "reliability": 1, "durability": 1},
    # the accepted setpoint and control_enabled (LATCHED_EVENT_QOS)
    "latched_history": {"history": 1, "depth": SETPOINT_HISTORY, "reliability": 1,
                        "durability": 1},
    # the weight snapshots (WEIGHTS_QOS): the last 100 kept for late joiners
    "weights": {"history": 1, "depth": 100, "reliability": 1, "durability": 1},
    # /clock as plant_sim publishes it (depth 10, reliable)
    "clock": {"history": 1, "depth": 10, "reliability": 1, "durability": 2},
}


def _duration(seconds) -> dict:
    if seconds is None:
        return dict(_INF)
    ns = int(round(float(seconds) * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_profiles(qos: Union[str, Mapping, None]) -> List[dict]:
    """Return a publisher's ``offered_qos_profiles`` list, as rosbag2 (metadata v9) writes it."""
    if qos is None or qos == "":
        qos = "default"
    if isinstance(qos, str):
        if qos not in QOS_PRESETS:
            raise BagError(f"unknown QoS preset '{qos}' (known: {', '.join(QOS_PRESETS)})")
        p = dict(QOS_PRESETS[qos])
    else:
        p = dict(QOS_PRESETS["default"], **dict(qos))

    def name(policy: str, value) -> str:
        if isinstance(value, str):
            return value
        return _POLICY_NAMES[policy].get(int(value), "unknown")
    return [{
        "history": name("history", p["history"]),
        "depth": int(p["depth"]),
        "reliability": name("reliability", p["reliability"]),
        "durability": name("durability", p["durability"]),
        "deadline": dict(_INF),
        "lifespan": dict(_INF),
        "liveliness": name("liveliness", p.get("liveliness", 1)),
        "liveliness_lease_duration": _duration(p.get("liveliness_lease_s")),
        "avoid_ros_namespace_conventions": False,
    }]


def qos_yaml(qos: Union[str, Mapping, None]) -> str:
    """
    Return the MCAP channel's ``offered_qos_profiles`` text.

    rosbag2_storage_mcap: ``serialize_rclcpp_qos_vector`` (version 9), the YAML of
    :func:`qos_profiles`.
    """
    return yaml.safe_dump(qos_profiles(qos), sort_keys=False, default_flow_style=False).rstrip()


# --------------------------------------------------------------------------------------------
# writing

@dataclass
class TopicEntry:
    """One entry of ``topics_with_message_count``."""

    name: str
    msg_type: str
    qos: str        # offered_qos_profiles text (:func:`qos_yaml`; a list in metadata.yaml)
    type_hash: str  # RIHS01_..., or "" for a custom type given without one
    count: int = 0


@functools.lru_cache(maxsize=256)
def _qos_list(qos: str) -> list:
    """Parse an ``offered_qos_profiles`` text (once per distinct text; not to be mutated)."""
    return yaml.safe_load(qos) if qos else []


def bagfile_information(file_name: str, topics: Iterable[TopicEntry], message_count: int,
                        start_ns: Optional[int], end_ns: Optional[int],
                        custom_data: Mapping[str, str]) -> dict:
    """Return the ``rosbag2_bagfile_information`` mapping of a one-file MCAP bag."""
    start = start_ns or 0
    topics = list(topics)
    return _information(file_name, topics, message_count, start, max(0, (end_ns or 0) - start),
                        [t.count for t in topics], custom_data)


def _information(file_name: str, topics: Sequence[TopicEntry], message_count: int, start: int,
                 duration: int, counts: Sequence[int], custom_data: Mapping[str, str]) -> dict:
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": message_count,
        "topics_with_message_count": [{
            "topic_metadata": {
                "name": t.name,
                "type": t.msg_type,
                "serialization_format": "cdr",
                "offered_qos_profiles": _qos_list(t.qos),
                "type_description_hash": t.type_hash,
            },
            "message_count": n,
        } for t, n in zip(topics, counts)],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{
            "path": file_name,
            "starting_time": {"nanoseconds_since_epoch": start},
            "duration": {"nanoseconds": duration},
            "message_count": message_count,
        }],
        "custom_data": dict(custom_data),
        "ros_distro": ROS_DISTRO,
    }


def serialized_metadata(info: dict) -> str:
    """Return the ``serialized_metadata`` value of the MCAP Metadata record ``rosbag2``."""
    return yaml.safe_dump(info, sort_keys=False)


def metadata_yaml_text(info: dict) -> str:
    """Return the text of metadata.yaml holding ``info`` (PyYAML, block style)."""
    return yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False,
                          default_flow_style=False, width=1 << 20)


#: stand-ins for the numbers of a metadata.yaml template (never a real count or time)
_SENTINEL = 8_765_432_109_876_500_000


class MetadataTemplate:
    """
    A writer's metadata.yaml text, made by PyYAML once per set of topics and custom data.

    :meth:`text` fills in the counts and times of the moment: the same text
    :func:`metadata_yaml_text` gives for them, without serialising the whole mapping again
    (a bag writes it every few seconds while it records).
    """

    def __init__(self):
        self._key = None
        self._parts: Optional[List[str]] = None
        self._slots: List[int] = []

    def text(self, key, file_name: str, topics: Sequence[TopicEntry], message_count: int,
             start_ns: Optional[int], end_ns: Optional[int],
             custom_data: Mapping[str, str]) -> str:
        """``key`` changes whenever the topics or the custom data do."""
        start = start_ns or 0
        values = [message_count, start, max(0, (end_ns or 0) - start)] + [t.count for t in topics]
        if key != self._key or self._parts is None:
            self._build(file_name, topics, custom_data, len(values))
            self._key = key
        if self._parts is None:  # a sentinel clashed with the text: PyYAML every time
            return metadata_yaml_text(_information(file_name, topics, values[0], values[1],
                                                   values[2], values[3:], custom_data))
        out = [self._parts[0]]
        for slot, part in zip(self._slots, self._parts[1:]):
            out.append(str(values[slot]))
            out.append(part)
        return "".join(out)

    def _build(self, file_name, topics, custom_data, n_values: int) -> None:
        sent = [_SENTINEL + i for i in range(n_values)]
        text = metadata_yaml_text(_information(file_name, topics, sent[0], sent[1], sent[2],
                                               sent[3:], custom_data))
        pieces = re.split(r"(%s\d{2})" % str(_SENTINEL)[:-2], text)
        slots = [int(p) - _SENTINEL for p in pieces[1::2]]
        expected = sorted([0, 0, 1, 1, 2, 2] + list(range(3, n_values)))
        if sorted(slots) != expected or n_values > 100:
            self._parts = None
            return
        self._parts = pieces[0::2]
        self._slots = slots


def write_metadata_yaml(path: Path, info: Union[dict, str], durable: bool) -> None:
    """
    Replace ``path`` atomically with the metadata.yaml of ``info``; fsync if ``durable``.

    ``info``: the information mapping, or the text already made (:class:`MetadataTemplate`).
    """
    text = info if isinstance(info, str) else metadata_yaml_text(info)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        if durable:
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, path)


# --------------------------------------------------------------------------------------------
# reading

def _load(path: Path) -> dict:
    meta = yaml.safe_load(path.read_text(encoding="utf-8"))
    if not isinstance(meta, dict) or not isinstance(meta.get("rosbag2_bagfile_information"), dict):
        raise ValueError("no rosbag2_bagfile_information mapping")
    return meta


def resolve_bag(path: Union[str, os.PathLike]) -> Tuple[List[Path], Optional[dict], List[str]]:
    """Return ``(mcap files, metadata.yaml contents or None, warnings)`` of a bag."""
    p = Path(path)
    warnings: List[str] = []
    if not p.exists():
        raise BagError(f"{p}: no such bag (file or directory not found)")
    meta = None
    if p.is_dir():
        mpath = p / METADATA_FILE
        files: List[Path] = []
        if mpath.exists():
            try:
                meta = _load(mpath)
            except Exception as e:  # noqa: BLE001
                warnings.append(f"{mpath}: unreadable metadata.yaml ({type(e).__name__}); "
                                f"looking for .mcap files instead")
                meta = None
            else:
                info = meta["rosbag2_bagfile_information"]
                sid = str(info.get("storage_identifier", ""))
                if sid and sid != "mcap":
                    raise BagError(f"{p}: a '{sid}' bag; only MCAP bags are supported "
                                   f"(convert it with 'ros2 bag convert')")
                for rel in info.get("relative_file_paths") or []:
                    fp = p / rel
                    if fp.exists():
                        files.append(fp)
                    else:
                        warnings.append(f"{p}: file {rel} listed in metadata.yaml is missing")
        if not files:
            files = sorted(x for x in p.glob("*.mcap") if x.is_file())
        if not files:
            raise BagError(f"{p}: not a bag (no metadata.yaml with MCAP files and no .mcap file)")
        return files, meta, warnings
    mpath = p.parent / METADATA_FILE
    if mpath.exists():
        try:
            m = _load(mpath)
            if p.name in (m["rosbag2_bagfile_information"].get("relative_file_paths") or []):
                meta = m
        except Exception:  # noqa: BLE001 - a file read on its own needs no metadata.yaml
            pass
    return [p], meta, warnings


def custom_data_of(meta: Optional[dict]) -> Dict[str, str]:
    """Return the custom_data of a loaded metadata.yaml (empty if none)."""
    if meta is None:
        return {}
    cd = (meta.get("rosbag2_bagfile_information") or {}).get("custom_data") or {}
    return {str(k): str(v) for k, v in cd.items()}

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
rosbag2-compatible MCAP bags: a fast writer for 10 kHz Float64 topics and a fast reader.

A bag is a directory ``<bag>/`` holding ``metadata.yaml`` (rosbag2 metadata version 9, as
``ros2 bag`` of Jazzy writes and reads it) and ``<bag>_0.mcap``: profile ``ros2``, schemas
``ros2msg`` with the full definition text, messages ``cdr``, each channel's metadata with
``offered_qos_profiles`` (the YAML string rosbag2 writes) and ``topic_type_hash`` (RIHS01).
The log time and publish time of the message of sample k are ``k * 100_000`` ns (simulated time).
custom_data (str -> str) goes to ``metadata.yaml`` ``custom_data`` and to an MCAP Metadata
record named ``nfodd`` (written at open and again, updated, at close; readers take the last).

Modules: :mod:`.writer` (:class:`BagWriter`), :mod:`.chunks` (the bytes of its chunks and
summary, built with numpy), :mod:`.reader` (:func:`read_bag`, :class:`BagData`,
:func:`bag_summary`), :mod:`.metadata` (metadata.yaml, QoS profiles, custom data keys),
:mod:`.msgtypes` (definitions, type hashes and CDR of the message types, from the ROS install
and rosbags), :mod:`.records` (MCAP record framing from the ``mcap`` library, the numpy record
layouts, :class:`BagError`).
"""

from .metadata import (KEY_BACKEND, KEY_REAL_TIME_FACTOR, KEY_SCENARIO, KEY_SCENARIO_PARAMS,
                       KEY_SEED, KEY_TRUE_PLANT_FRD, KEY_WALL_CLOCK_S, METADATA_VERSION,
                       QOS_PRESETS, ROS_DISTRO, qos_yaml)
from .reader import BagData, bag_summary, read_bag
from .records import (FIXED_LEN, FIXED_REC, LIBRARY, MCAP_MAGIC, NFODD_METADATA_NAME,
                      SAMPLE_PERIOD_NS, BagError)
from .writer import BagWriter

__all__ = [
    "BagData", "BagError", "BagWriter", "FIXED_LEN", "FIXED_REC", "KEY_BACKEND",
    "KEY_REAL_TIME_FACTOR", "KEY_SCENARIO", "KEY_SCENARIO_PARAMS", "KEY_SEED",
    "KEY_TRUE_PLANT_FRD", "KEY_WALL_CLOCK_S", "LIBRARY", "MCAP_MAGIC", "METADATA_VERSION",
    "NFODD_METADATA_NAME", "QOS_PRESETS", "ROS_DISTRO", "SAMPLE_PERIOD_NS", "bag_summary",
    "qos_yaml", "read_bag",
]

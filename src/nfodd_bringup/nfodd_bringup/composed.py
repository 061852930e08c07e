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
``composed``: the five nfodd nodes in one process on one EventsExecutor.

Same parameters as the separate executables (``--ros-args --params-file FILE -p bag_dir:=...``);
the process exits with the recorder once the bag is complete (or on Ctrl-C, bag closed). The
graph topics go through one :class:`~nfodd_ros.bus.IntraProcessBus` (``--no-intra-process``:
DDS between the nodes too).
"""

from __future__ import annotations

import functools
import sys
from typing import Optional

from nfodd_aic.adaptive_modeler_node import AdaptiveModelerNode
from nfodd_aic.inverse_controller_node import InverseControllerNode
from nfodd_common import topics as T
from nfodd_plant_sim.plant_sim_node import PlantSimNode
from nfodd_ros.bus import IntraProcessBus
from nfodd_ros.runner import run_nodes
from nfodd_sensors.ldv_sensors_node import LdvSensorsNode

from .recorder_node import RecorderNode


def factories(bus: Optional[IntraProcessBus] = None) -> list:
    """
    Return the node factories, each building its node on ``bus``.

    In build order: subscribers first, so the publishers find them matched as early as possible.
    """
    classes = [RecorderNode, InverseControllerNode, AdaptiveModelerNode, LdvSensorsNode,
               PlantSimNode]
    return [functools.partial(cls, bus=bus) for cls in classes]


def intra_process_topics() -> list:
    """Topics whose publisher and subscribers all live in this process."""
    return list(T.PER_SAMPLE_TOPICS) + [T.MODEL_WEIGHTS, T.CONTROLLER_WEIGHTS, T.FLOW_CREDIT]


def main(args=None) -> None:
    bus = None
    if "--no-intra-process" in sys.argv:
        sys.argv.remove("--no-intra-process")
    else:
        bus = IntraProcessBus(intra_process_topics())
    sys.exit(run_nodes(factories(bus), name="composed", bus=bus))


if __name__ == "__main__":
    main()

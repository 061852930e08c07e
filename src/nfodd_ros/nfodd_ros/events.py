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
The adaptive loops' shared ROS messages: guard actions (GuardEvent) and weight snapshots.

Both AIC nodes publish them; the records come from the core (nfodd_aic.guard), which this
module does not import (it holds no physics).
"""

from __future__ import annotations

from typing import Callable

from nfodd_common import constants as C
from nfodd_interfaces.msg import FilterWeights, GuardEvent

from .qos import LATCHED_EVENT_QOS


def guard_event_msg(record) -> GuardEvent:
    """Make the GuardEvent of a record (sample, action, state, reason) of nfodd_aic.guard."""
    m = GuardEvent()
    k, m.action, m.state, m.reason = record
    m.sample_index = int(k)
    return m


class GuardEvents:
    """
    One adaptive loop's guard actions, each logged as a warning and published on ``topic``.

    The topic is latched (a late recorder gets the history); its first message is
    ``initial_record`` (the guard's state at the start), published at construction;
    ``record_of`` turns a guard action into its record (nfodd_aic.guard.action_record).
    """

    def __init__(self, node, topic: str, initial_record: tuple,
                 record_of: Callable[[object], tuple]):
        self._node = node
        self._record_of = record_of
        self._pub = node.create_publisher(GuardEvent, topic, LATCHED_EVENT_QOS)
        self._pub.publish(guard_event_msg(initial_record))
        #: the guard events logged and published so far
        self.count = 0

    def update(self, events) -> None:
        """Log and publish the events from ``self.count`` on."""
        for ev in events[self.count:]:
            self._node.get_logger().warning(
                f"guard: {ev.action} at sample {ev.sample}: {ev.reason}")
            self._pub.publish(guard_event_msg(self._record_of(ev)))
        self.count = len(events)


def weights_msg(sample_index: int, weights) -> FilterWeights:
    """Make the FilterWeights snapshot of ``sample_index`` (stamped with its simulated time)."""
    m = FilterWeights()
    ns = int(sample_index) * C.SAMPLE_PERIOD_NS
    m.header.stamp.sec = ns // 1_000_000_000
    m.header.stamp.nanosec = ns % 1_000_000_000
    m.sample_index = int(sample_index)
    m.weights = [float(x) for x in weights]
    return m

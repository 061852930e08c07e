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
What a node says while it waits: rate-limited log lines, the subscriber gate, the stall watch.

* :class:`SubscriberGate`: "do not publish before every expected subscriber matched", with a
  ~1 Hz "waiting for subscribers on ..." log line.
* :class:`StallWatch`: "waiting for sample k on ..." when a node's inputs run dry.
* :func:`steady_timer`: a wall-clock timer (ticks while the simulated /clock stands still).
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from nfodd_common import topics as T


class RateLimitedLog:
    """Log a line at most every ``period_s`` (wall clock)."""

    def __init__(self, node: Node, period_s: float = 1.0):
        self._node = node
        self._period = period_s
        self._last = 0.0

    def __call__(self, text: str) -> None:
        now = time.monotonic()
        if now - self._last >= self._period:
            self._last = now
            self._node.get_logger().info(text)


class WaitingLogger:
    """``waiting for X`` at most once a second."""

    def __init__(self, node: Node, period_s: float = 1.0):
        self._log = RateLimitedLog(node, period_s)

    def __call__(self, what: str) -> None:
        self._log(f"waiting for {what}")


class SubscriberGate:
    """
    Holds a node's per-sample output until every expected subscriber matched.

    ``publishers``: {topic: Publisher}; the expected subscribers come from
    :data:`nfodd_common.topics.EXPECTED_SUBSCRIBERS` (minus the recorder if not required).
    Once open it stays open (a subscriber that leaves later does not stop the run).
    """

    def __init__(self, node: Node, publishers: dict, require_recorder: bool = True):
        self.node = node
        self.require_recorder = require_recorder
        self.pubs: dict = {}
        self.expected: dict = {}
        for t, pub in publishers.items():
            self.add(t, pub)
        self.open = False
        self.log = RateLimitedLog(node)

    def add(self, topic: str, publisher) -> None:
        """Hold the node's output until ``topic``'s expected subscribers matched too."""
        self.pubs[topic] = publisher
        self.expected[topic] = T.expected_subscribers(topic, self.require_recorder)

    def check(self) -> bool:
        """Open the gate if every expected subscriber matched; returns whether it is open."""
        if self.open:
            return True
        for t, pub in self.pubs.items():
            if pub.get_subscription_count() < len(self.expected[t]):
                return False
        self.open = True
        self.node.get_logger().info("all subscribers matched: publishing")
        return True

    def missing(self) -> dict:
        """{topic: names of the expected subscribers not matched yet}."""
        out = {}
        for t, want in self.expected.items():
            if self.pubs[t].get_subscription_count() >= len(want):
                continue
            have = {i.node_name for i in self.node.get_subscriptions_info_by_topic(t)}
            out[t] = [n for n in want if n not in have] or list(want)
        return out

    def ready(self) -> bool:
        """:meth:`check`, and while closed log (at most once a second) who is still missing."""
        if self.check():
            return True
        self.log_waiting()
        return False

    def log_waiting(self) -> None:
        """Log the ``waiting for subscribers on TOPIC: node, node`` lines."""
        for t, names in self.missing().items():
            self.log(f"waiting for subscribers on {t}: {', '.join(names)}")


class StallWatch:
    """
    Called from a node's periodic tick.

    When the node's sample count has not moved since the last tick, it logs (at most once a
    second) which inputs the next sample is still waiting for.
    """

    def __init__(self, node: Node, inputs: dict):
        self.inputs = inputs  # topic -> the node's FIFO of that input
        self.waiting = WaitingLogger(node)
        self._last_k = -1

    def __call__(self, k: int, n_total: int, extra: Sequence[str] = ()) -> None:
        stalled = k == self._last_k
        self._last_k = k
        if stalled and k < n_total:
            missing = [t for t, q in self.inputs.items() if not q] + list(extra)
            if missing:
                self.waiting(f"sample {k} on {', '.join(missing)}")


def steady_timer(node: Node, period_s: float, callback: Callable[[], None]):
    """Create a wall-clock timer (it ticks even while the simulated /clock stands still)."""
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))

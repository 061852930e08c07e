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
Intra-process delivery for the composed process (rclpy has no intra-process communication).

One :class:`IntraProcessBus` per composed process: ``composed.main`` makes it and hands it to
every node it builds (``Node(..., bus=bus)``) and to :func:`~nfodd_ros.runner.run_nodes`. There
is no module-level instance; a node built without a bus talks DDS only.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Iterable

from rclpy.serialization import deserialize_message, serialize_message


class IntraProcessBus:
    """
    rclcpp-style intra-process communication for rclpy.

    In the composed process, a message published on a graph topic reaches the subscribers in
    the same process by a function call instead of a DDS round trip, and goes out over DDS only
    while a subscriber outside the process is matched (so ``ros2 topic echo`` and external
    recorders still see every topic). Deliveries are queued and drained in FIFO order once the
    executor callback that published returns (every callback of these nodes is wrapped to count
    its depth), never inside the publishing node's code, so no node is re-entered while it is
    still in a loop of publishes. (rclpy's EventsExecutor has no guard conditions to post them
    with.) A drain gives the executor back every :attr:`TURN_S` and resumes as an executor
    task, so timers, services and the setpoint topic are served while the samples flow.
    """

    #: how often (s) a publisher re-reads its DDS subscription count (a late external
    #: subscriber, e.g. ``ros2 topic echo``, is served from then on)
    RECOUNT_PERIOD_S = 0.25
    #: longest stretch of deliveries (s) before the executor gets a turn
    TURN_S = 0.0005

    def __init__(self, topics: Iterable[str]):
        self.topics = set(topics)
        self.subs: dict = {t: [] for t in self.topics}
        self.publishers: list = []  # the bus publishers, re-counted by _drain
        self._queue: deque = deque()
        self._depth = 0
        #: set by :func:`~nfodd_ros.runner.run_nodes`: the executor the bus yields to
        self.executor = None
        self._resume_pending = False
        self._next_recount = 0.0

    def subscribe(self, topic: str, msg_type, callback, raw: bool) -> None:
        """Deliver ``topic`` to ``callback`` (serialized bytes if ``raw``, else a message)."""
        self.subs[topic].append((callback, raw, msg_type))

    def publisher(self, pub, topic: str) -> "_BusPublisher":
        """``pub`` (an rclpy Publisher of ``topic``) wrapped to deliver through the bus."""
        return _BusPublisher(pub, self, topic)

    def guard(self, callback):
        """Wrap ``callback`` so that deliveries it causes wait until it has returned."""
        def guarded(*args, **kwargs):
            self._depth += 1
            try:
                return callback(*args, **kwargs)
            finally:
                self._depth -= 1
                if self._depth == 0 and self._queue:
                    self._drain()
        return guarded

    def deliver(self, topic: str, data) -> None:
        """Queue ``data`` for every same-process subscriber of ``topic``."""
        q = self._queue
        for callback, raw, msg_type in self.subs[topic]:
            if raw != isinstance(data, (bytes, bytearray, memoryview)):
                payload = (serialize_message(data) if raw
                           else deserialize_message(bytes(data), msg_type))
            else:
                payload = data
            q.append((callback, payload))
        if self._depth == 0:
            self._drain()

    def _drain(self) -> None:
        q = self._queue
        now = time.monotonic()
        if now >= self._next_recount:
            self._next_recount = now + self.RECOUNT_PERIOD_S
            for pub in self.publishers:
                pub.recount()
        self._depth += 1
        try:
            # Hand the executor back after TURN_S, so timers, services, parameters and the
            # setpoint topic are served during a run (the data flow would otherwise never
            # return to it); the rest of the queue resumes as an executor task, FIFO kept.
            deadline = now + self.TURN_S if self.executor is not None else float("inf")
            n = 0
            while q:
                callback, payload = q.popleft()
                callback(payload)
                n += 1
                if n % 64 == 0 and time.monotonic() > deadline:
                    if q and not self._resume_pending:
                        self._resume_pending = True
                        self.executor.create_task(self._resume)
                    return
        finally:
            self._depth -= 1

    def _resume(self) -> None:
        self._resume_pending = False
        if self._depth == 0 and self._queue:
            self._drain()


class _BusPublisher:
    """A publisher that also delivers to same-process subscribers through the bus."""

    def __init__(self, pub, bus: IntraProcessBus, topic: str):
        self._pub = pub
        self._bus = bus
        self._topic = topic
        self._external = pub.get_subscription_count()
        bus.publishers.append(self)

    def recount(self) -> None:
        """Re-read the DDS subscription count (the bus calls it every RECOUNT_PERIOD_S)."""
        self._external = self._pub.get_subscription_count()

    def publish(self, msg) -> None:
        if self._external:
            self._pub.publish(msg)
        self._bus.deliver(self._topic, msg)

    def get_subscription_count(self) -> int:
        self.recount()
        return self._external + len(self._bus.subs[self._topic])

    def __getattr__(self, name):
        return getattr(self._pub, name)

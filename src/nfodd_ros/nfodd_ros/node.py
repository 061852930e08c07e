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

"""The rclpy Node every nfodd node derives from."""

from __future__ import annotations

import inspect
from typing import Optional

from rclpy.node import Node as RclpyNode
from rclpy.task import Future

from .bus import IntraProcessBus


def _message_and_info(msg, info):  # the signature rclpy inspects (message and message info)
    pass


def with_message_info(callback):
    """
    Wrap ``callback(msg, info)`` for a subscription that wants the message info, on any executor.

    rclpy decides from the callback's signature whether it wants the message info (a callable
    with two parameters), and its executors then call ``callback(msg, info)``; but rclpy
    Jazzy's EventsExecutor (7.1.x, ``EventsExecutor::HandleSubscriptionReady``) calls it with
    one argument, the ``(msg, info)`` tuple ``take_message`` returns, and the TypeError comes
    out of the C++ spin as ``SystemError: null argument to internal routine``. The wrapper
    takes both forms; its signature says two parameters, so rclpy hands it the info.
    """
    def cb(*args):
        msg, info = args[0] if len(args) == 1 else args
        return callback(msg, info)
    cb.__signature__ = inspect.signature(_message_and_info)
    return cb


class Node(RclpyNode):
    """
    rclpy Node with the nfodd run contract.

    * ``bus``: in the composed process, the :class:`~nfodd_ros.bus.IntraProcessBus` its graph
      topics go through (publishers and subscriptions on the bus's topics are delivered by
      function call; every other callback is guarded so deliveries wait until it returns).
      None (the default): plain DDS.
    * What :func:`~nfodd_ros.runner.run_nodes` reads: ``done`` (a Future the node completes
      to end the process), ``exit_code``, ``diag`` (its Diagnostics, for the cost line, or
      None) and :meth:`finish` (called once when the process ends, normally or on Ctrl-C).
    """

    def __init__(self, node_name: str, *, bus: Optional[IntraProcessBus] = None, **kwargs):
        # set before rclpy's __init__: it creates publishers, services and the /clock
        # subscription through the overrides below
        self.bus = bus
        super().__init__(node_name, **kwargs)
        self.done = Future()
        self.exit_code = 0
        self.diag = None

    def finish(self) -> None:
        """Clean up once when the process ends (after the executor stopped, or on Ctrl-C)."""

    def create_publisher(self, msg_type, topic, qos_profile, **kwargs):
        pub = super().create_publisher(msg_type, topic, qos_profile, **kwargs)
        bus = self.bus
        if bus is not None and topic in bus.topics:
            return bus.publisher(pub, topic)
        return pub

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        bus = self.bus
        if bus is not None and topic in bus.topics:
            bus.subscribe(topic, msg_type, callback, bool(kwargs.get("raw", False)))
            return None
        if bus is not None:
            callback = bus.guard(callback)
        return super().create_subscription(msg_type, topic, callback, qos_profile, **kwargs)

    def create_timer(self, timer_period_sec, callback, *args, **kwargs):
        if self.bus is not None:
            callback = self.bus.guard(callback)
        return super().create_timer(timer_period_sec, callback, *args, **kwargs)

    def create_service(self, srv_type, srv_name, callback, *args, **kwargs):
        if self.bus is not None:
            callback = self.bus.guard(callback)
        return super().create_service(srv_type, srv_name, callback, *args, **kwargs)

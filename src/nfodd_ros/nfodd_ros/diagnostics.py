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

"""1 Hz ``diagnostic_msgs/DiagnosticArray`` on /diagnostics for one node."""

from __future__ import annotations

import time
from typing import Callable, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from nfodd_common import constants as C
from nfodd_common import topics as T

from .watch import steady_timer


class Diagnostics:
    """
    Node state, real-time factor, sample count and node-specific values, once a second.

    ``values()`` returns the node-specific key values (str -> anything); ``state()`` the node
    state text (e.g. "waiting", "running", "done"). The real-time factor is the simulated time
    of ``samples()`` over the wall time since the first sample; ``cpu_us_per_sample`` is the
    process's CPU time (all threads, user + system: DDS included) per sample since then.
    """

    def __init__(self, node: Node, samples: Callable[[], int], state: Callable[[], str],
                 values: Optional[Callable[[], dict]] = None, period_s: float = 1.0):
        self.node = node
        self._samples = samples
        self._state = state
        self._values = values
        self._pub = node.create_publisher(DiagnosticArray, T.DIAGNOSTICS, 10)
        self._t0: Optional[float] = None
        self._cpu0 = 0.0
        self._n0 = 0
        self.rtf = float("nan")
        self.cpu_us_per_sample = float("nan")
        self._timer = steady_timer(node, period_s, self.publish)
        self._start_watch = steady_timer(node, 0.05, self._mark_start)  # until the first sample

    def _mark_start(self) -> None:
        n = self._samples()
        if self._t0 is None and n > 0:
            self._t0, self._n0, self._cpu0 = time.monotonic(), n, time.process_time()
        if self._t0 is not None:
            self._start_watch.cancel()

    def update(self) -> int:
        """Bring ``rtf`` and ``cpu_us_per_sample`` up to date; returns the sample count."""
        self._mark_start()
        n = self._samples()
        now = time.monotonic()
        if self._t0 is not None and now > self._t0 and n > self._n0:
            self.rtf = (n - self._n0) * C.SAMPLE_PERIOD_S / (now - self._t0)
            self.cpu_us_per_sample = (time.process_time() - self._cpu0) * 1e6 / (n - self._n0)
        return n

    def publish(self) -> None:
        """Publish one DiagnosticArray (the 1 Hz timer calls it)."""
        n = self.update()
        state = self._state()
        level = DiagnosticStatus.OK if state != "error" else DiagnosticStatus.ERROR
        name = f"{self.node.get_namespace().rstrip('/')}/{self.node.get_name()}"
        st = DiagnosticStatus(level=level, name=name, hardware_id="nfodd", message=state)
        kv = {"state": state, "samples": n, "real_time_factor": f"{self.rtf:.3f}",
              "cpu_us_per_sample": f"{self.cpu_us_per_sample:.0f}"}
        if self._values is not None:
            kv.update(self._values())
        st.values = [KeyValue(key=str(k), value=str(v)) for k, v in kv.items()]
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._pub.publish(msg)

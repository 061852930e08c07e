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
The recorder's gap rule, without ROS: which per-sample topic stopped while the run went on.

A topic is a *gap* when all of these hold:

* it stood still (its count of samples did not change) for ``timeout_s`` of wall clock,
* it has fewer samples than the run (``n_total``),
* its publisher is dead or stopped (the caller says so: liveliness lost or gone; a publisher
  that is only slow on a loaded machine is not a gap),
* the run went on without it: another topic moved on after this topic's last change was seen,
  **or** another topic holds more than ``lag_allowance`` samples beyond it.

The last alternative is what the sample indices say, whenever the changes were seen: a plant
that published its 500 parked samples between two of the recorder's looks, after the LDV's
last sample, was missed by the first alone. The allowance covers the normal spread of the
topics at a stop (the drive runs L samples ahead of the measurements, and messages of one
flow-credit period may be on their way), so a graph stopped as a whole is no gap.
"""

from __future__ import annotations

from typing import Callable, List, Sequence


class GapWatch:
    """Per-topic bookkeeping of :func:`check` calls (one per recorder tick)."""

    def __init__(self, topics: Sequence[str], n_total: int, timeout_s: float,
                 lag_allowance: int, now: float):
        self.topics = list(topics)
        self.n_total = int(n_total)
        self.timeout_s = float(timeout_s)
        self.lag_allowance = int(lag_allowance)
        #: per topic: (count, time) of its last change seen, the highest count at that time
        self._last_change = [(0, now)] * len(self.topics)
        self._top_at_change = [0] * len(self.topics)
        #: the topics already reported (each once)
        self.reported: set = set()

    def check(self, counts: Sequence[int], now: float,
              publisher_down: Callable[[int], bool]) -> List[str]:
        """Return one line per topic that became a gap at this look (module docstring)."""
        top = max(counts)
        lines = []
        for i, c in enumerate(counts):
            last, t = self._last_change[i]
            if c != last:
                self._last_change[i] = (c, now)
                self._top_at_change[i] = top
                continue
            went_on = top > self._top_at_change[i] or top - c > self.lag_allowance
            if (i in self.reported or c >= self.n_total or now - t < self.timeout_s
                    or not went_on or not publisher_down(i)):
                continue
            self.reported.add(i)
            j = list(counts).index(top)
            lines.append(f"sample gap: {self.topics[i]} stopped at sample {c} for "
                         f"{now - t:.1f} s while {self.topics[j]} went on to sample {top} "
                         "(its publisher lost its liveliness or left)")
        return lines

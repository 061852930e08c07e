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
A random stream drawn in blocks, for per-sample cores that must also run vectorised.

Drawing one number per 100 us sample from numpy costs a microsecond each; drawing blocks and
handing them out keeps the per-sample path cheap, and because scalar ``next()`` and array
``take(n)`` consume the same stream, a per-sample run and a block run give identical numbers.
"""

from __future__ import annotations

import numpy as np

BLOCK = 4096  # numbers drawn per refill


class BlockStream:
    """One random stream; ``draw(n)`` returns the next n values of the underlying generator."""

    __slots__ = ("_draw", "_buf", "_i")

    def __init__(self, draw):
        self._draw = draw
        self._buf: list = []
        self._i = 0

    def next(self) -> float:
        i = self._i
        if i >= len(self._buf):
            self._buf = self._draw(BLOCK).tolist()
            i = 0
        self._i = i + 1
        return self._buf[i]

    def take(self, n: int) -> np.ndarray:
        rest = self._buf[self._i:self._i + n]
        self._i += len(rest)
        if len(rest) == n:
            return np.array(rest, dtype=float)
        return np.concatenate((np.array(rest, dtype=float), self._draw(n - len(rest))))

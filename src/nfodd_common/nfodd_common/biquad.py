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
Second-order sections (biquads) stepped one sample at a time by a compiled kernel.

Filters are designed with ``scipy.signal`` (``butter(..., output="sos")`` and friends) and
whole records are filtered with ``scipy.signal.sosfilt``. A core whose loop runs one 100 us
sample at a time steps the same sections with :func:`sos_step` (through :class:`SosFilter`, or
from inside its own compiled kernel). Its arithmetic is that of ``sosfilt`` (transposed direct
form II), operation by operation and in the same order, so a per-sample run and ``sosfilt``
over the record give bit-identical results, and the state can pass between the two through
:attr:`SosFilter.zi` (the ``zi`` / ``zf`` of ``sosfilt``).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from .kernels import njit


@njit
def sos_step(sec, x):
    """
    Filter one sample through the packed sections ``sec`` (n, 7), state updated in place.

    Row layout: ``b0 b1 b2 a1 a2 z0 z1`` (a0 == 1 dropped, then the two state values).
    """
    for i in range(sec.shape[0]):
        s = sec[i]
        y = s[0] * x + s[5]
        s[5] = s[1] * x - s[3] * y + s[6]
        s[6] = s[2] * x - s[4] * y
        x = y
    return x


def pack_sos(sos) -> np.ndarray:
    """Rows ``b0 b1 b2 a0 a1 a2`` (scipy) -> the packed (n, 7) layout of :func:`sos_step`."""
    rows = np.atleast_2d(np.asarray(sos, dtype=float))
    if rows.ndim != 2 or rows.shape[1] != 6 or rows.shape[0] == 0:
        raise ValueError(f"sos must have shape (n_sections, 6), got {rows.shape}")
    if not np.all(rows[:, 3] == 1.0):
        raise ValueError("sos[:, 3] must be 1 (normalised sections)")
    sec = np.zeros((rows.shape[0], 7))
    sec[:, 0:3] = rows[:, 0:3]
    sec[:, 3:5] = rows[:, 4:6]
    return sec


class SosFilter:
    """Cascade of biquads; rows ``b0 b1 b2 a0 a1 a2`` with ``a0 == 1`` as scipy makes them."""

    __slots__ = ("sec",)

    def __init__(self, sos, zi: Optional[np.ndarray] = None):
        #: packed sections and state (:func:`sos_step`); a kernel may step it directly
        self.sec = pack_sos(sos)
        if zi is not None:
            self.zi = zi

    def step(self, x: float) -> float:
        """Filter one sample."""
        return sos_step(self.sec, float(x))

    @property
    def zi(self) -> np.ndarray:
        """Get or set the state as ``sosfilt`` takes and returns it: shape (n_sections, 2)."""
        return self.sec[:, 5:7].copy()

    @zi.setter
    def zi(self, value) -> None:
        z = np.asarray(value, dtype=float)
        if z.shape != (self.sec.shape[0], 2):
            raise ValueError(f"zi must have shape ({self.sec.shape[0]}, 2), got {z.shape}")
        self.sec[:, 5:7] = z

    def reset(self) -> None:
        """Zero state."""
        self.sec[:, 5:7] = 0.0

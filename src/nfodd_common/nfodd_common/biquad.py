"""
Second-order sections (biquads) stepped one sample at a time on plain Python floats.

Filters are designed with ``scipy.signal`` (``butter(..., output="sos")`` and friends) and
whole records are filtered with ``scipy.signal.sosfilt``. A core whose loop runs one 100 us
sample at a time steps the same sections with :class:`SosFilter`. Its arithmetic is that of
``sosfilt`` (transposed direct form II), operation by operation and in the same order, so
a per-sample run and ``sosfilt`` over the record give bit-identical results, and the state
can pass between the two through :attr:`SosFilter.zi` (the ``zi`` / ``zf`` of ``sosfilt``).
Plain floats, not numpy scalars: numpy per sample would be about ten times slower.
"""

from __future__ import annotations

from typing import Optional

import numpy as np


class SosFilter:
    """Cascade of biquads; rows ``b0 b1 b2 a0 a1 a2`` with ``a0 == 1`` as scipy makes them."""

    __slots__ = ("_sec",)

    def __init__(self, sos, zi: Optional[np.ndarray] = None):
        rows = np.atleast_2d(np.asarray(sos, dtype=float))
        if rows.ndim != 2 or rows.shape[1] != 6 or rows.shape[0] == 0:
            raise ValueError(f"sos must have shape (n_sections, 6), got {rows.shape}")
        if not np.all(rows[:, 3] == 1.0):
            raise ValueError("sos[:, 3] must be 1 (normalised sections)")
        # One list per section: b0, b1, b2, a1, a2, then the two state values z0, z1.
        self._sec = [[float(r[0]), float(r[1]), float(r[2]), float(r[4]), float(r[5]), 0.0, 0.0]
                     for r in rows]
        if zi is not None:
            self.zi = zi

    def step(self, x: float) -> float:
        """Filter one sample."""
        for s in self._sec:
            y = s[0] * x + s[5]
            s[5] = s[1] * x - s[3] * y + s[6]
            s[6] = s[2] * x - s[4] * y
            x = y
        return x

    @property
    def zi(self) -> np.ndarray:
        """Get or set the state as ``sosfilt`` takes and returns it: shape (n_sections, 2)."""
        return np.array([[s[5], s[6]] for s in self._sec])

    @zi.setter
    def zi(self, value) -> None:
        z = np.asarray(value, dtype=float)
        if z.shape != (len(self._sec), 2):
            raise ValueError(f"zi must have shape ({len(self._sec)}, 2), got {z.shape}")
        for s, (z0, z1) in zip(self._sec, z.tolist()):
            s[5], s[6] = z0, z1

    def reset(self) -> None:
        """Zero state."""
        for s in self._sec:
            s[5] = s[6] = 0.0

"""
One progress line on stderr, for ``nfodd run`` and ``nfodd analyse``.

``nfodd run`` shows simulated samples, ``nfodd analyse`` bag bytes read and figures drawn.

On a terminal it is a bar redrawn in place; otherwise it writes a plain line at every 25 % (or
nothing, with ``plain=False``), so logs and captured output stay short.
"""

from __future__ import annotations

import sys
import time

from nfodd_common import constants as C


class Progress:
    """``update(done, total, detail)`` draws ``label [####    ]  pct%  detail``."""

    def __init__(self, label: str, stream=None, plain: bool = True, keep: bool = True):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.label = label
        self.plain = plain
        self.keep = keep  # at close on a terminal: keep the last line (True) or erase it
        self.t0 = time.perf_counter()
        self._last = None
        self._plain_pct = None
        self._active = False

    def update(self, done: float, total: float, detail: str = "") -> None:
        pct = int(100 * done / total) if total else 100
        if (pct, detail) == self._last:
            return
        self._last = (pct, detail)
        if self.tty:
            bar = "#" * (pct // 4)
            self.stream.write(f"\r{self.label} [{bar:<25}] {pct:3d}%  {detail}\033[K")
            self.stream.flush()
            self._active = True
        elif self.plain and pct % 25 == 0 and pct != self._plain_pct:
            self._plain_pct = pct
            print(f"{self.label}: {pct}%{' (' + detail + ')' if detail else ''}",
                  file=self.stream)

    def __call__(self, done: int, total: int) -> None:
        """Show samples simulated: the runners' progress callback (sim time, real-time factor)."""
        pct = int(100 * done / total) if total else 100
        if self._last is not None and self._last[0] == pct:
            return
        wall = time.perf_counter() - self.t0
        sim = done * C.SAMPLE_PERIOD_S
        rtf = sim / wall if wall > 0 else 0.0
        self.update(done, total, f"sim {sim:6.2f} s  x{rtf:4.2f} real time")

    def fraction(self, frac: float) -> None:
        """Show a fraction done (0..1), e.g. bag bytes read."""
        self.update(frac, 1.0)

    def step(self, i: int, n: int, label: str) -> None:
        """Show step i of n, named (e.g. the figure being drawn)."""
        self.update(i, n, f"{i}/{n} {label}")

    def close(self) -> None:
        """End the line on a terminal (kept or erased); idempotent."""
        if self.tty and self._active:
            self.stream.write("\n" if self.keep else "\r\033[K")
            self.stream.flush()
        self._active = False
        self._last = None

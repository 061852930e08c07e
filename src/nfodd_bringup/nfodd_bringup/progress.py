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
One progress line on stderr, for ``nfodd run`` and ``nfodd analyse``.

``nfodd run`` shows simulated samples, ``nfodd analyse`` bag bytes read and figures drawn.

On a terminal it is a tqdm bar redrawn in place (one line); otherwise it writes a plain line at
every 25 % (or nothing, with ``plain=False``), so logs and captured output stay short.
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
        self._bar = None  # the tqdm bar, made at the first draw on a terminal

    def update(self, done: float, total: float, detail: str = "") -> None:
        pct = int(100 * done / total) if total else 100
        if (pct, detail) == self._last:
            return
        self._last = (pct, detail)
        if self.tty:
            # the detail is literal text of the format (braces escaped), not tqdm's postfix
            tail = detail.replace("{", "{{").replace("}", "}}")
            fmt = f"{self.label} [{{bar:25}}] {{percentage:3.0f}}%  {tail}"
            if self._bar is None:
                from tqdm import tqdm
                self._bar = tqdm(total=100, initial=pct, bar_format=fmt, file=self.stream,
                                 leave=self.keep, ascii=" #", dynamic_ncols=True, mininterval=0)
            else:
                self._bar.bar_format = fmt
                self._bar.n = pct
                self._bar.refresh()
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
        if self._bar is not None:
            self._bar.close()
        self._bar = None
        self._last = None

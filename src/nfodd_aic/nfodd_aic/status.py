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
The live status of the flying-height loop: what a person watches, over the last revolution.

The inverse controller node keeps one :class:`LiveStatus`; :meth:`LiveStatus.push` runs once
per sample and only stores four values in ring buffers (O(1), no numpy per sample: a list item
assignment is ~30 ns, a numpy scalar store ~100 ns); :meth:`LiveStatus.summary` runs from a
~10 Hz timer and does the arithmetic over the last revolution in numpy (a few hundred samples,
~50 us). Running sums per sample would cost more than that at 10 kHz and could not give the
peak-to-peak without a monotonic deque.

The model error is the prediction error of the controller's model copy over the last
revolution, e(k) = d(k) - sum_i w_i u(k-i) with its mean removed, d the measured slider,
u the drive applied at k and w the copy in use: the modeler's own e(k) travels on a 10 kHz topic
the controller does not subscribe to (a subscription costs a callback per sample), and the
window mean stands in for the modeler's DC blockers (whose corner is below 1 Hz, far below one
revolution's 90 Hz).
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from nfodd_common import constants as C

#: The controller's phase names -> the status phase (what a person reads).
PHASE_NAMES = {"identify": "identifying", "idle": "free", "control": "controlling",
               "open_loop": "open_loop", "start": "free"}


def status_phase(phase: str, guard_off: bool) -> str:
    """Map a controller phase to the status phase; AIC switched off by its guard is a fault."""
    if phase == "control" and guard_off:
        return "fault"
    return PHASE_NAMES.get(phase, phase)


class LiveStatus:
    """Ring buffers of the last revolution (and the model's span) of fh, slider and drive."""

    def __init__(self, rev_samples: Optional[int] = None, model_taps: int = C.MODEL_TAPS,
                 drive_latency_samples: int = C.DRIVE_LATENCY_SAMPLES):
        self.rev = int(rev_samples or round(C.SAMPLES_PER_REV))
        self.taps = int(model_taps)
        self.latency = int(drive_latency_samples)
        size = 1
        while size < self.rev + self.taps + self.latency + 1:
            size *= 2
        self._mask = size - 1
        self._fh = [0.0] * size
        self._d = [0.0] * size
        self._u = [0.0] * size  # drive applied at sample j (the L initial drives are 0)
        self._ok = [False] * size
        #: index of the last sample pushed (-1: none)
        self.k = -1

    def push(self, k: int, disk_nm: float, slider_nm: float, valid: bool,
             drive_for_later_nm: float) -> None:
        """Store sample k's measurements and the drive computed at k (applied at k + L)."""
        m = self._mask
        i = k & m
        self._fh[i] = slider_nm - disk_nm
        self._d[i] = slider_nm
        self._ok[i] = valid
        self._u[(k + self.latency) & m] = drive_for_later_nm
        self.k = k

    def _last(self, buf: list, n: int, end: int) -> np.ndarray:
        """Return buf's samples end-n+1 .. end (sample order)."""
        idx = np.arange(end - n + 1, end + 1) & self._mask
        return np.asarray(buf, dtype=float)[idx]

    def summary(self, model_weights: Optional[np.ndarray] = None) -> dict:
        """Flying height mean and peak-to-peak, model error rms over the last revolution."""
        nan = float("nan")
        out = {"sample_index": self.k + 1, "flying_height_mean_nm": nan,
               "flying_height_pp_nm": nan, "model_error_rms_nm": nan}
        n = min(self.rev, self.k + 1)
        if n <= 0:
            return out
        ok = self._last(self._ok, n, self.k).astype(bool)
        fh = self._last(self._fh, n, self.k)[ok]
        if fh.size:
            out["flying_height_mean_nm"] = float(fh.mean())
            out["flying_height_pp_nm"] = float(fh.max() - fh.min())
        w = None if model_weights is None else np.asarray(model_weights, dtype=float).ravel()
        if w is not None and w.size and np.any(w) and self.k + 1 >= n + w.size - 1:
            taps = min(w.size, self.taps)
            w = w[:taps]
            # drives of samples k-n-taps+2 .. k: the regressors of the window's n samples
            u = self._last(self._u, n + taps - 1, self.k)
            d = self._last(self._d, n, self.k)
            y = np.convolve(u, w, mode="valid")  # y[j] = sum_i w_i u(k_j - i)
            e = (d - y)[ok]
            if e.size:
                e = e - e.mean()  # the modeler's DC blockers: offsets are not model error
                out["model_error_rms_nm"] = float(math.sqrt(float(np.mean(e * e))))
        return out

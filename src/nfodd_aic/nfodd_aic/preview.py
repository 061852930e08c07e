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
The revolution preview: a once-per-revolution signal read one revolution back (section 3.2).

The disk's runout repeats once per revolution, so the controller's command "20 samples ahead"
is read from the previous revolution(s), aligned by the spindle index (a least-squares period
of ~111.11 samples, not an integer). :class:`RevolutionPreview` is the Python face; the
``pv_*`` numba kernels are what :func:`nfodd_aic.controller_kernels.controller_step` calls per
sample, on the packed state (``pv``: the :data:`PREVIEW_STATE` scalars, ``marks``: the index
marks, ``buf``: the signal).
"""

from __future__ import annotations

import math

import numpy as np

from nfodd_common.kernels import njit
from nfodd_common.state import StateLayout, as_record


#: The preview's scalars (:func:`pv_push`).
PREVIEW_STATE = StateLayout("revolution preview", {
    "marks": "index marks kept (the fit needs 2)",
    "period": "spindle period (samples; NaN: no fit yet)",
    "origin": "fractional sample of the latest revolution start (NaN: no fit yet)",
    "beta": "per-angle average's weight of the new sample (1 / smoothing_revs)",
    "lead": "samples the preview looks ahead"})
_PV = PREVIEW_STATE.dtype


@njit
def pv_at(buf, t):
    """Return the buffer at the fractional sample t (linear interpolation)."""
    i0 = math.floor(t)
    f = t - i0
    n = buf.size
    return (1.0 - f) * buf[i0 % n] + f * buf[(i0 + 1) % n]


@njit
def pv_push(pv, marks, buf, k, value, index_pulse):
    """Push sample k of the signal (:meth:`RevolutionPreview.push`); state in place."""
    r = as_record(pv, _PV)
    beta = r.beta
    m = int(r.marks)
    if beta < 1.0 and m >= 2:
        value = beta * value + (1.0 - beta) * pv_at(buf, k - r.period)
    buf[k % buf.size] = value
    if index_pulse:
        if m == marks.size:
            for i in range(m - 1):
                marks[i] = marks[i + 1]
            m -= 1
        marks[m] = k
        m += 1
        r.marks = m
        if m >= 2:
            # least-squares m_i = a + p i, i = 0 .. m-1 (once per revolution, a few points)
            i_mean = 0.5 * (m - 1)
            tot = 0.0
            for i in range(m):
                tot += marks[i]
            m_mean = tot / m
            sxy = 0.0
            for i in range(m):
                sxy += (i - i_mean) * (marks[i] - m_mean)
            sxx = m * (m * m - 1) / 12.0
            period = sxy / sxx
            r.period = period
            r.origin = m_mean + period * (m - 1 - i_mean)


@njit
def pv_ahead(pv, buf, k):
    """Estimate of the signal at sample k + lead from the latest whole revolutions."""
    r = as_record(pv, _PV)
    p = r.period
    lead = int(r.lead)
    revs = max(1, math.ceil((lead + 1) / p))
    return pv_at(buf, k + lead - revs * p)


@njit
def pv_predict(pv, buf, k):
    """Return the signal expected at sample k from the latest whole revolution."""
    r = as_record(pv, _PV)
    p = r.period
    revs = max(1, math.ceil(1.0 / p))
    return pv_at(buf, k - revs * p)


@njit
def pv_angle(pv, k):
    """Return the spindle's angle in rad (not wrapped) at sample k from the fit."""
    r = as_record(pv, _PV)
    return 2.0 * math.pi * (k - r.origin) / r.period


@njit
def pv_ready(pv):
    """Return True once the preview has a period fit (two index marks)."""
    return as_record(pv, _PV).marks >= 2


@njit
def pv_period(pv):
    """Return the spindle period of the fit (samples)."""
    return as_record(pv, _PV).period


class RevolutionPreview:
    """
    Reads a once-per-revolution signal one revolution back, to look ahead by ``lead`` samples.

    The spindle index marks revolutions on integer samples (the first sample at or after the
    true crossing, so each mark is up to one sample late); the period (~111.11 samples, not an
    integer) and the fractional sample of the latest revolution start (``origin``) are a
    least-squares line through the last ``average_revs`` + 1 marks, and the previous
    revolution is read with linear interpolation between samples. (Taken from the latest mark
    alone, the revolution start jumps by up to a sample from one revolution to the next - a
    10 Hz sawtooth for 111.11 samples per revolution - which phase-modulates everything
    locked to the spindle angle.)

    With ``smoothing_revs`` s > 1 the buffer holds a per-angle exponential average over
    revolutions instead of the raw signal: y(k) = v(k)/s + (1 - 1/s) y(k - period), a comb
    filter with unit gain at the spindle harmonics. Only the repeatable part of a signal can be
    predicted a revolution ahead; a non-repeatable part (disk flutter, a held sensor sample)
    read back from the previous revolution is pure prediction error, and the average divides
    its variance by 2s - 1.
    """

    def __init__(self, lead_samples: int, average_revs: int = 16, history: int = 4096,
                 smoothing_revs: float = 1.0):
        self.lead = lead_samples
        self.average_revs = average_revs
        #: packed state of the kernels: scalars (PREVIEW_STATE), the marks, the signal history
        self.pv = PREVIEW_STATE.zeros()
        r = PREVIEW_STATE.record(self.pv)
        r["period"] = r["origin"] = math.nan
        r["beta"] = 1.0 / max(1.0, float(smoothing_revs))
        r["lead"] = float(lead_samples)
        self.marks = np.zeros(average_revs + 1)
        self.buf = np.zeros(history)

    def push(self, k: int, value: float, index_pulse: bool) -> None:
        pv_push(self.pv, self.marks, self.buf, int(k), float(value), bool(index_pulse))

    @property
    def period_samples(self) -> float:
        return float(PREVIEW_STATE.record(self.pv)["period"])

    @property
    def origin(self) -> float:
        return float(PREVIEW_STATE.record(self.pv)["origin"])

    @property
    def ready(self) -> bool:
        return bool(PREVIEW_STATE.record(self.pv)["marks"] >= 2)

    @property
    def last_mark(self) -> int:
        """Sample of the latest spindle index pulse."""
        return int(self.marks[int(PREVIEW_STATE.record(self.pv)["marks"]) - 1])

    def predict(self, k: int) -> float:
        """Return the signal expected at sample k from the latest whole revolution."""
        return pv_predict(self.pv, self.buf, int(k))

    def angle(self, k: float) -> float:
        """Return the spindle's angle in rad (not wrapped) at sample k from the fit."""
        return pv_angle(self.pv, float(k))

    def ahead(self, k: int) -> float:
        """Estimate of the signal at sample k + lead from the latest whole revolutions."""
        return pv_ahead(self.pv, self.buf, int(k))

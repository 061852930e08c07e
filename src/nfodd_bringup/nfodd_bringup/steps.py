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
Setpoint steps of a run: every accepted setpoint change, its settling time and overshoot.

The accepted setpoints come from ``/nfodd/aic/setpoint`` (nfodd_interfaces/Setpoint: the first
sample each applies to; both backends record it). A *step* is an entry whose setpoint differs
from the one in force before it; its interval runs to the next step or to the end of the
recorded flying height.

The flying height carries the disk's runout, a once-per-revolution variation the loop reduces
but does not remove, so the step response is read from its one-revolution moving mean (centred,
``round(SAMPLES_PER_REV)`` = 111 samples: a comb with zeros at the spindle harmonics), not from
the raw samples. With Delta = new - old setpoint:

``settling_time_s``
    from the step's sample to the first sample from which the moving mean stays within
    +-5 % of |Delta| (:data:`SETTLING_BAND_FRACTION`) of the new setpoint until the end of the
    interval; NaN (JSON null, "not settled") if it leaves the band in the interval's last
    :data:`SETTLING_HOLD_S` or never enters it
``overshoot_pct``
    100 x max(0, max over the interval of (mean - new) x sign(Delta)) / |Delta|: how far the
    moving mean went beyond the new setpoint; ``overshoot_nm`` the same in nm
``peak_time_s``
    when that largest excursion (towards and beyond the new setpoint) happened, from the step

Samples the moving mean cannot be formed at (the first and last half revolution of the
recording, a hole) or that already see the next step (an interval's last half revolution) are
not used. Pure numpy: no ROS, no bag.
"""

from __future__ import annotations

import math
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from nfodd_common import constants as C

TS = C.SAMPLE_PERIOD_S
REV_SAMPLES = int(round(C.SAMPLES_PER_REV))
SETTLING_BAND_FRACTION = 0.05
#: a step must hold in band at least this long before the end of its interval to be settled
SETTLING_HOLD_S = 0.05


def revolution_mean(x: np.ndarray, span: int = REV_SAMPLES) -> np.ndarray:
    """Centred moving mean over ``span`` samples; NaN where the window leaves the signal."""
    x = np.asarray(x, dtype=float)
    out = np.full(x.size, np.nan)
    if x.size < span or span < 1:
        return out
    good = np.isfinite(x)
    c = np.concatenate([[0.0], np.cumsum(np.where(good, x, 0.0))])
    cnt = np.concatenate([[0], np.cumsum(good)])
    full = (cnt[span:] - cnt[:-span]) == span  # a window with a NaN (a hole) is no mean
    m = np.where(full, (c[span:] - c[:-span]) / span, np.nan)  # m[i]: mean of x[i .. i+span-1]
    lo = (span - 1) // 2
    out[lo:lo + m.size] = m
    return out


Step = Tuple[int, float, float]


def setpoint_steps(changes: Sequence[Tuple[int, float]],
                   first_sample: int = 0) -> Tuple[Optional[float], List[Step]]:
    """
    Return the setpoint in force at ``first_sample`` and the steps from there.

    ``changes``: accepted (sample, setpoint) entries in any order; a repeated value is no step.
    Steps: (sample, old, new) with sample >= first_sample.
    """
    entries = sorted((int(k), float(v)) for k, v in changes)
    current: Optional[float] = None
    steps: List[Step] = []
    for k, v in entries:
        if current is None or k <= first_sample:
            current = v
            continue
        if v != current:
            steps.append((k, current, v))
            current = v
    initial = None
    for k, v in entries:
        if k <= first_sample:
            initial = v
    if initial is None and entries:
        initial = entries[0][1]
    return initial, steps


def step_response(fh: np.ndarray, k_step: int, k_end: int, old_nm: float, new_nm: float,
                  first_sample: int = 0) -> Dict[str, object]:
    """
    Settling time and overshoot of one step (module docstring), from the flying height.

    ``fh[i]`` is sample ``first_sample + i``; the step applies from ``k_step``, its interval
    ends before ``k_end``.
    """
    delta = new_nm - old_nm
    out: Dict[str, object] = {"t_s": round(k_step * TS, 10), "from_nm": old_nm,
                              "to_nm": new_nm, "step_nm": delta}
    nan = float("nan")
    mean = revolution_mean(fh)
    i0 = max(0, k_step - first_sample)
    # the mean of the interval's last half revolution already sees the next step: not used
    i1 = min(len(fh), k_end - first_sample) - (REV_SAMPLES - 1 - (REV_SAMPLES - 1) // 2)
    seg = mean[i0:i1] if i1 > i0 else mean[0:0]
    ok = np.isfinite(seg)
    if not ok.any() or delta == 0.0:
        out.update(settling_time_s=nan, overshoot_pct=nan, overshoot_nm=nan, peak_time_s=nan,
                   why="no flying height over the step's interval")
        return out
    sign = 1.0 if delta > 0 else -1.0
    band = SETTLING_BAND_FRACTION * abs(delta)
    # the recording's last half revolution has no mean: the interval ends before it
    last = int(np.flatnonzero(ok)[-1])
    seg, ok = seg[:last + 1], ok[:last + 1]
    inside = ok & (np.abs(seg - new_nm) <= band)
    # the last sample outside the band (or not evaluable) ends the search
    outside = np.flatnonzero(~inside)
    first_in = 0 if outside.size == 0 else int(outside[-1]) + 1
    hold = int(round(SETTLING_HOLD_S / TS))
    if first_in < seg.size and seg.size - first_in >= hold:
        out["settling_time_s"] = round(first_in * TS + (i0 + first_sample - k_step) * TS, 10)
    else:
        out["settling_time_s"] = nan
    toward = np.where(ok, (seg - old_nm) * sign, -np.inf)
    j = int(np.argmax(toward))
    excess = (seg[j] - new_nm) * sign
    out["overshoot_nm"] = float(max(0.0, excess))
    out["overshoot_pct"] = float(100.0 * max(0.0, excess) / abs(delta))
    out["peak_time_s"] = round((i0 + j + first_sample - k_step) * TS, 10)
    return out


def step_metrics(fh: np.ndarray, changes: Sequence[Tuple[int, float]],
                 first_sample: int = 0) -> List[Dict[str, object]]:
    """Every step of ``changes`` inside the recorded flying height, with its response."""
    n_end = first_sample + len(fh)
    _, steps = setpoint_steps(changes, first_sample)
    steps = [s for s in steps if s[0] < n_end]
    out = []
    for i, (k, old, new) in enumerate(steps):
        k_end = steps[i + 1][0] if i + 1 < len(steps) else n_end
        out.append(step_response(fh, k, k_end, old, new, first_sample))
    return out


def format_step(s: Dict[str, object]) -> str:
    """One line of a step for the text table."""
    def num(v, fmt, unit):
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return None
        return f"{format(v, fmt)} {unit}"
    settle = num(s.get("settling_time_s"), ".4f", "s") or "not settled"
    over = num(s.get("overshoot_pct"), ".1f", "%") or "-"
    return (f"{s['from_nm']:g} -> {s['to_nm']:g} nm at {s['t_s']:.4f} s: settling {settle}, "
            f"overshoot {over}")

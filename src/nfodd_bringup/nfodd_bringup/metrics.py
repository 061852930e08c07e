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
The paper's figures of merit, computed from per-sample signals.

One implementation, shared by the in-process runner and ``nfodd analyse``.

``compute_metrics(spec, signals)``: ``signals`` maps the topic names of ``nfodd_common.topics``
to per-sample arrays (element k is sample k, t = k x 100 us); ``spec`` is the run's
:class:`~nfodd_bringup.analysis_spec.AnalysisSpec` (kind, phase times, setpoint and windows,
all derived from the scenario's parameters; see that module for the default windows) or its
``to_dict()`` form. A window [a, b] s means the samples k with a <= k x 1e-4 < b. Metrics whose
topics are absent (or whose window lies outside the run) are left out and named, with the
reason, in the returned ``"_missing"`` list. All values are floats (nm, %, dB or s; NaN where
undefined; ``convergence_time_s`` is NaN for a run that did not converge).

Topics: system error = ``/nfodd/aic/system_error_nm`` (M x - d), LDV slider/disk/flying height =
``/nfodd/ldv/*``, PZT drive = ``/nfodd/pzt/drive``, command x = ``/nfodd/aic/command_nm``, model
error = ``/nfodd/aic/model_error_nm``, true flying height = ``/nfodd/plant/flying_height_nm``.

Keys, each with its run kind and definition:

``tracking_error_peak_nm`` (tracking)
    max abs(system error) over the tracking window (fig. 10)
``tracking_error_rms_nm`` (tracking)
    rms of the system error over [control_start_s + 0.5 s, end of run] ("after convergence")
``tracking_error_vs_disk_peak_nm`` (tracking)
    max abs(e - mean(e)) over the tracking window, e = LDV slider - LDV disk (the head against the
    disk, constant gap removed)
``disk_deformation_pp_nm`` (tracking)
    max - min of the LDV disk displacement over the tracking window, extended to at least one
    revolution (1/90 s) from its start
``tracking_error_pct`` (tracking)
    100 x tracking_error_peak_nm / disk_deformation_pp_nm
``tracking_repeatable_peak_nm`` (tracking)
    max abs of the spindle-synchronous (repeatable) part of the system error over
    [control_start_s + 0.5 s, end of run]: a least-squares fit of harmonics 1-20 of the spindle
    angle (to 1.8 kHz, past the head loop's band) and a constant to the samples the LDV marks
    valid; the angle is the revolution count fitted (a quadratic in the sample index) through
    the index marks of the window. What the controller can cancel; the rest is the flutter the
    air bearing passes on (docs/tracking-floor.md). The fit also takes up sigma sqrt(41 / N) rms
    of a broadband error of rms sigma over N samples (0.7 nm rms for 7.5 nm over 0.5 s)
``tracking_floor_peak_nm`` (tracking, if the caller has :data:`FLUTTER_FLOOR` among the signals)
    max abs of the flutter-only floor over the tracking window: the true slider minus the same
    plant's slider with the flutter off under the run's own drive (:func:`flutter_floor_nm`),
    the slider motion no causal controller of this rig can cancel (docs/tracking-floor.md)
``tracking_peak_over_floor`` (tracking, with ``tracking_floor_peak_nm``)
    tracking_error_peak_nm / tracking_floor_peak_nm
``hysteresis_width_open_pct`` (hysteresis)
    loop width (below) of LDV slider (output) vs PZT drive (input) over the open-loop window
``hysteresis_width_aic_pct`` (hysteresis)
    loop width of LDV slider vs M x = command delayed by 20 samples (the reference model output)
    over the AIC window
``hysteresis_reduction_pct`` (hysteresis)
    100 x (1 - width_aic / width_open)
``setpoint_nm`` (flying_height)
    the scenario's flying-height setpoint
``fh_mean_before_nm``, ``fh_pp_before_nm`` (flying_height)
    mean and max - min of the LDV flying height over the before window (fig. 14b/15b)
``fh_midrange_before_nm`` (flying_height)
    (max + min) / 2 over the before window (the paper's "average" is this)
``fh_mean_after_nm``, ``fh_pp_after_nm``, ``fh_midrange_after_nm`` (flying_height)
    the same over the after window (fig. 14c/15c)
``fh_variation_reduction_pct`` (flying_height)
    100 x (1 - fh_pp_after_nm / fh_pp_before_nm)
``fh_mean_error_after_nm`` (flying_height)
    fh_mean_after_nm - the setpoint in force over the after window (the accepted setpoints
    when the caller has them: ``setpoint_after_nm`` when that is not ``setpoint_nm``; not
    computed when the setpoint changes inside the window)
``convergence_time_s`` (flying_height)
    see :func:`convergence_time_s`, over the samples before the first setpoint change after
    switch-on (if any); NaN (JSON null, "not converged") if the run never settles in
    the bands
``fh_measured_minus_true_after_nm`` (flying_height, with the plant's true flying height)
    mean of the LDV flying height (slider minus disk beam: what the loop regulates) minus the
    true flying height over the after window. The loop holds the LDV reading at the setpoint,
    so a positive value is how far the true gap sits below the setpoint (the beams' noise,
    their sample-and-hold and the air-bearing film's response to the runout at the spot)
``landed_samples_before_takeoff`` (flying_height)
    samples with true flying height <= 0 before the take-off (the head resting on the disk
    while it spins up: landed, not a contact; all of them if it never took off). Contact
    after the take-off is ``contact_samples_after_takeoff``
``model_error_db`` (all)
    10 log10(mean(model_error^2) / mean(s^2)) over [identification_end_s - 0.2,
    identification_end_s], s = LDV slider minus its mean over that window
``model_error_db_end`` (all)
    the same over the last 0.5 s of the run
``ldv_invalid_samples`` (all, if the run has ``/nfodd/ldv/validity``)
    number of samples whose LDV validity mask is not 0 (either beam in a dropout or clipped;
    a value that is no mask, e.g. NaN, counts as invalid too). Every metric skips these
    samples of the LDV-measured topics (:data:`LDV_DERIVED_TOPICS`: LDV slider, disk and
    flying height, the AIC's system and model error): a dropout's held sample neither restarts
    ``convergence_time_s`` nor makes a tracking peak
``ldv_{disk,slider}_{dropout,clipped}_samples`` (all, if the run has ``/nfodd/ldv/validity``)
    number of samples with that bit of the mask set (``nfodd_common.topics.LDV_*``); a sample
    can have several; a value that is no mask has none. A bag recorded before the validity
    topic existed has none of these keys and no ``_missing`` entry for them (not an error)
``supervisor_final_state`` (all)
    the plant-side safety supervisor's state (name: ok, degraded, retracting, parked, contact,
    reloading) on the last sample of ``/nfodd/plant/supervisor_state``
``supervisor_reloads`` (all)
    how many reloads after a near-contact retract started (changes to the reloading code)
``supervisor_transitions`` (all)
    every change of that code: a list of {t_s, state} (t_s = k x 100 us of the first sample
    with the new code); with ``reason`` when the caller has the supervisor's own record (the
    in-process run's stats; a bag holds the codes only)
``time_to_safe_state_s`` (all)
    from the start of the non-ok episode that led to the first retract (its first non-ok
    sample) to the first parked sample; NaN if the head never parked, absent without a retract
``contact_samples_after_takeoff`` (all)
    samples with true flying height <= 0 after the take-off: the start of the first flight
    (h > 0) lasting 10 ms (the plant's definition; sampled at t_k, the plant's own count also
    has the integration sub-steps)
``setpoint_steps`` (flying_height, when the caller has the accepted setpoints)
    every accepted setpoint change: a list of {t_s, from_nm, to_nm, step_nm, settling_time_s,
    overshoot_pct, overshoot_nm, peak_time_s} (:mod:`nfodd_bringup.steps`); ``setpoint_changes``
    their count; with a step, ``step_settling_max_s`` (the slowest step's settling time, NaN
    if one did not settle), ``steps_not_settled`` and ``step_overshoot_max_pct``

A recording that starts late (``first_samples``: topic -> the sample of its first element, e.g.
a ``ros2 bag record`` started mid-run) is analysed over what it holds: a window that begins
before a topic's first sample is not computed (named in ``_missing`` with the reason); counts
(contact, LDV validity) and the supervisor's transitions are over the recorded samples.

Loop width (:func:`loop_width_pct`): the input's samples are split into monotonic runs (rising:
input increasing, falling: decreasing); on a grid of 201 input levels spanning the central 90 %
of the input range, each run that covers a level gives the output there by linear
interpolation; the rising (falling) branch at a level is the mean over the rising (falling)
runs. The width is the maximum over levels of abs(rising - falling), divided by the output's
peak-to-peak (max - min) over the window, times 100.

Size (over 500 lines, on purpose): the table above is the one definition of every metric (the
README's metrics table is taken from it), and the per-kind functions below share its window and
"not computed: why" helpers; one module keeps each definition next to its code.
"""

from __future__ import annotations

import math
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_plant_sim.hysteresis import loop_width_pct as plant_loop_width_pct
from nfodd_plant_sim.plant import TAKEOFF_MIN_FLIGHT_S
from nfodd_plant_sim.supervisor import STATE_NAMES

from .analysis_spec import AnalysisSpec, MetricsError, default_aic_window
from .steps import step_metrics

__all__ = ["MetricsError", "compute_metrics", "convergence_time_s", "default_aic_window",
           "loop_width_pct", "model_error_db", "as_spec", "json_safe", "supervisor_fault",
           "supervisor_metrics", "supervisor_note", "aic_switched_off", "aic_frozen"]

TS = C.SAMPLE_PERIOD_S
REV_S = 1.0 / C.SPINDLE_HZ

TRACKING_SETTLE_S = 0.5
#: spindle harmonics fitted for the repeatable part of the tracking error
REPEATABLE_ORDERS = 20
#: key of the flutter-only floor among the signals (not a topic: :func:`flutter_floor_nm`)
FLUTTER_FLOOR = "flutter_floor_nm"
CONVERGENCE_MEAN_BAND_FRACTION = 0.05
CONVERGENCE_VARIATION_FRACTION = 0.5
CONVERGENCE_FREE_SPAN_S = 0.5
CONVERGENCE_HOLD_S = 0.2
CONVERGENCE_SETTLE_FACTOR = 1.5
CONVERGENCE_BEFORE_FRACTION = 0.1
CONVERGENCE_REFERENCE_S = 0.5
MODEL_ERROR_IDENT_SPAN_S = 0.2
MODEL_ERROR_END_SPAN_S = 0.5
LOOP_GRID_POINTS = 201


# ---------------------------------------------------------------------------------------------
# helpers

#: samples a metric handles at a time where it can go piece by piece (1 M: 8 MB a float array)
_PIECE = 1 << 20


def _idx(t: float) -> int:
    return int(round(t / TS))


def _window(sig: np.ndarray, a: float, b: float) -> np.ndarray:
    i0, i1 = max(0, _idx(a)), min(len(sig), _idx(b))
    return sig[i0:i1] if i1 > i0 else sig[0:0]


def _valid(x: np.ndarray) -> np.ndarray:
    """Return the samples of ``x`` that are not NaN (LDV-invalid samples are NaN: skipped)."""
    x = np.asarray(x, dtype=float)
    return x[~np.isnan(x)]


def _stat(fn, x: np.ndarray) -> float:
    """``fn`` over the non-NaN samples of ``x``; NaN if there are none."""
    v = _valid(x)
    return float(fn(v)) if v.size else float("nan")


def _pp(x: np.ndarray) -> float:
    return _stat(lambda v: np.max(v) - np.min(v), x)


def _rms(x: np.ndarray) -> float:
    return _stat(lambda v: np.sqrt(np.mean(np.square(v))), x)


def as_spec(spec: Union[AnalysisSpec, Mapping]) -> AnalysisSpec:
    """Return an AnalysisSpec as is, a mapping through AnalysisSpec.from_dict (MetricsError)."""
    return spec if isinstance(spec, AnalysisSpec) else AnalysisSpec.from_dict(spec)


def loop_width_pct(input_signal: Sequence[float], output_signal: Sequence[float],
                   grid_points: int = LOOP_GRID_POINTS, central: float = 0.9) -> float:
    """
    Hysteresis loop width in % of the output peak-to-peak (definition in the module doc).

    NaN if the loop has no rising or no falling run covering the grid, or a flat output.
    """
    x = np.asarray(input_signal, dtype=float).ravel()
    y = np.asarray(output_signal, dtype=float).ravel()
    n = min(x.size, y.size)
    x, y = x[:n], y[:n]
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 4:
        return float("nan")
    lo, hi = float(x.min()), float(x.max())
    ypp = float(y.max() - y.min())
    if hi <= lo or ypp <= 0:
        return float("nan")
    # One definition of the loop width: the plant's calibration uses the same function.
    try:
        return plant_loop_width_pct(x, y, n_grid=grid_points, central=central)
    except ValueError:  # no rising or no falling branch over the grid
        return float("nan")


def model_error_db(model_error: np.ndarray, slider: np.ndarray) -> float:
    """10 log10(mean(e^2) / mean((s - mean s)^2)); NaN for empty or flat windows."""
    m = min(model_error.size, slider.size)
    ok = ~(np.isnan(model_error[:m]) | np.isnan(slider[:m]))
    if not np.any(ok):
        return float("nan")
    e, s = model_error[:m][ok], slider[:m][ok]
    den = float(np.mean(np.square(s - s.mean())))
    num = float(np.mean(np.square(e)))
    if den <= 0 or num <= 0:
        return float("nan") if den <= 0 else float("-inf")
    return 10.0 * math.log10(num / den)


def _revolutions(start_s: float, n: int) -> List[Tuple[int, int]]:
    """Contiguous one-revolution windows (sample ranges) from start_s that end inside n."""
    per, base = REV_S / TS, start_s / TS
    out = []
    j = 0
    while True:
        s, e = int(round(base + j * per)), int(round(base + (j + 1) * per))
        if e > n:
            return out
        out.append((s, e))
        j += 1


def convergence_unavailable(n_samples: int, control_start_s: float) -> Optional[str]:
    """Return why convergence_time_s cannot be evaluated on a run of n_samples, or None."""
    if not _revolutions(control_start_s, n_samples):
        return "the run ends before one revolution after control_start_s"
    if _idx(control_start_s) - max(0, _idx(control_start_s - CONVERGENCE_FREE_SPAN_S)) \
            < REV_S / TS:
        return "less than one revolution of free flight before control_start_s"
    return None


def convergence_time_s(fh: np.ndarray, setpoint_nm: float, control_start_s: float) -> float:
    """
    Time from switch-on until the flying height has settled at its setpoint; NaN if never.

    The run after ``control_start_s`` is cut into contiguous one-revolution windows (1/90 s).
    A window is *in band* when all three hold:

    1. at the setpoint: its mean flying height is within 5 % of the setpoint;
    2. variation reduced: its max - min is at most half the free flight's, the max - min over
       the 0.5 s before ``control_start_s``;
    3. settled: its rms(fh - setpoint) is below the larger of 1.5 x rms(fh - setpoint) over the
       last 0.5 s of the run and 0.1 x rms(fh - setpoint) over the 0.5 s before control (a run
       that keeps improving long after it reached the bands converged when it reached them).

    The run converged at the start t_c of the first window from which every later window is in
    band, provided that stretch lasts at least 0.2 s until the end of the run; the result is
    t_c - control_start_s. A run whose last windows are out of band (or in band for less than
    0.2 s) did not converge: NaN. NaN as well when it cannot be evaluated (see
    :func:`convergence_unavailable`).
    """
    fh = np.asarray(fh, dtype=float)
    n = fh.size
    if convergence_unavailable(n, control_start_s) is not None:
        return float("nan")
    err = fh - setpoint_nm
    free = _window(fh, control_start_s - CONVERGENCE_FREE_SPAN_S, control_start_s)
    variation_band = CONVERGENCE_VARIATION_FRACTION * _pp(free)
    mean_band = CONVERGENCE_MEAN_BAND_FRACTION * abs(setpoint_nm)
    settle_band = max(
        CONVERGENCE_SETTLE_FACTOR * _rms(_window(err, n * TS - CONVERGENCE_REFERENCE_S, n * TS)),
        CONVERGENCE_BEFORE_FRACTION * _rms(_window(err, control_start_s - CONVERGENCE_FREE_SPAN_S,
                                                   control_start_s)))
    revs = _revolutions(control_start_s, n)
    in_band = np.array([abs(_stat(np.mean, err[s:e])) <= mean_band
                        and _pp(fh[s:e]) <= variation_band
                        and _rms(err[s:e]) < settle_band
                        for s, e in revs])
    bad = np.flatnonzero(~in_band)
    first = 0 if bad.size == 0 else int(bad[-1]) + 1
    if first >= len(revs) or (revs[-1][1] - revs[first][0]) * TS < CONVERGENCE_HOLD_S - TS / 2:
        return float("nan")
    return revs[first][0] * TS - control_start_s


# ---------------------------------------------------------------------------------------------
# compute_metrics: one function per kind, plus the modelling error common to all

class _Results:
    """The metrics of one run as they are computed, and what could not be, with why."""

    def __init__(self, signals: Mapping[str, np.ndarray],
                 first_samples: Optional[Mapping[str, int]] = None, in_place: bool = False):
        #: topic -> sample of the first recorded element (0 unless the recording started late)
        self.first = {k: int(v) for k, v in (first_samples or {}).items() if int(v) > 0}
        self.sig = {}
        self._callers = set()  # topics whose array here is the caller's (not a copy)
        for k, v in signals.items():
            if v is None:
                continue
            x = np.asarray(v, dtype=float).ravel()
            k0 = self.first.get(k, 0)
            if k0 and x.size:  # element i is sample i: NaN before the first recorded sample
                x = np.concatenate([np.full(k0, np.nan), x])
            if np.may_share_memory(x, v):
                self._callers.add(k)
            self.sig[k] = x
        self.out: Dict[str, object] = {}
        self.missing: List[str] = []
        #: the accepted setpoints (sample, nm), if the caller has them
        self.setpoints: Optional[Sequence[Tuple[int, float]]] = None
        self.skipped = self._skip_ldv_invalid(in_place)

    def _skip_ldv_invalid(self, in_place: bool = False) -> int:
        """Set the LDV-derived samples the LDV flagged invalid to NaN; return how many."""
        v = self.sig.get(T.LDV_VALIDITY)
        if v is None or v.size == 0:
            return 0
        k0 = self.first.get(T.LDV_VALIDITY, 0)
        bad = np.flatnonzero(v[k0:] != 0.0) + k0  # NaN (no mask) counts as invalid too
        if bad.size == 0:
            return 0
        for topic in LDV_DERIVED_TOPICS:
            x = self.sig.get(topic)
            if x is not None and x.size:
                if topic in self._callers and not in_place:
                    x = x.copy()
                x[bad[bad < x.size]] = np.nan
                self.sig[topic] = x
        return int(bad.size)

    def recorded(self, topic: str) -> np.ndarray:
        """Return the recorded samples of a topic (without the late start's NaN prefix)."""
        return self.sig[topic][self.first.get(topic, 0):]

    def start(self, topics: Sequence[str]) -> int:
        """Return the first sample every one of ``topics`` has."""
        return max((self.first.get(t, 0) for t in topics), default=0)

    def need(self, keys: Sequence[str], topics: Sequence[str]) -> bool:
        absent = [t for t in topics if t not in self.sig or len(self.sig[t]) == 0]
        if absent:
            self.missing.append(f"{', '.join(keys)}: missing topic(s) {', '.join(absent)}")
            return False
        return True

    def inside(self, keys: Sequence[str], w: Tuple[float, float], topics: Sequence[str],
               label: str) -> bool:
        n = min(len(self.sig[t]) for t in topics)
        if _idx(w[0]) < 0 or _idx(w[1]) > n:
            self.missing.append(f"{', '.join(keys)}: {label} [{w[0]:g}, {w[1]:g}] s is outside "
                                f"the recorded {n * TS:g} s")
            return False
        k0 = self.start(topics)
        if _idx(w[0]) < k0:
            self.missing.append(f"{', '.join(keys)}: {label} [{w[0]:g}, {w[1]:g}] s begins "
                                f"before the recording (it starts at {k0 * TS:g} s)")
            return False
        return True


def _tracking(spec: AnalysisSpec, r: _Results) -> None:
    sig, out = r.sig, r.out
    tw = spec.tracking_window()
    se = T.AIC_SYSTEM_ERROR_NM
    keys = ["tracking_error_peak_nm", "tracking_error_rms_nm"]
    if r.need(keys, [se]):
        if r.inside(keys[:1], tw, [se], "tracking window"):
            out["tracking_error_peak_nm"] = _stat(np.max, np.abs(_window(sig[se], *tw)))
        rms_w = _window(sig[se], spec.control_start_s + TRACKING_SETTLE_S, len(sig[se]) * TS)
        if rms_w.size:
            out["tracking_error_rms_nm"] = _rms(rms_w)
        else:
            r.missing.append(f"tracking_error_rms_nm: run ends before control_start_s + "
                             f"{TRACKING_SETTLE_S:g} s")
    keys = ["tracking_error_vs_disk_peak_nm"]
    both = [T.LDV_SLIDER_NM, T.LDV_DISK_NM]
    if r.need(keys, both) and r.inside(keys, tw, both, "tracking window"):
        e = _window(sig[T.LDV_SLIDER_NM], *tw)
        dsk = _window(sig[T.LDV_DISK_NM], *tw)
        m = min(e.size, dsk.size)
        e = e[:m] - dsk[:m]
        out["tracking_error_vs_disk_peak_nm"] = _stat(np.max, np.abs(e - _stat(np.mean, e)))
    keys = ["disk_deformation_pp_nm", "tracking_error_pct"]
    if r.need(keys, [T.LDV_DISK_NM]):
        dw = (tw[0], max(tw[1], tw[0] + REV_S))
        if r.inside(keys, dw, [T.LDV_DISK_NM], "disk window"):
            x = _window(sig[T.LDV_DISK_NM], *dw)
            pp = _pp(x)
            out["disk_deformation_pp_nm"] = pp
            if "tracking_error_peak_nm" in out:
                out["tracking_error_pct"] = (out["tracking_error_peak_nm"] / pp * 100.0
                                             if pp > 0 else float("nan"))
            else:
                r.missing.append("tracking_error_pct: needs tracking_error_peak_nm")
    _tracking_repeatable(spec, r)
    _tracking_floor(spec, r)


def spindle_revolutions(index: np.ndarray, k: np.ndarray) -> Optional[np.ndarray]:
    """
    Return the revolution count at samples ``k`` (fractional), or None with fewer than 3 marks.

    A quadratic in the sample index fitted through the index marks at or after ``k[0]`` (mark
    i at revolution i): the marks fall on the sample grid, up to a sample late, and the fit
    averages that lateness out (a slow spin-up is the quadratic term).
    """
    marks = np.flatnonzero(index[k[0]:k[-1] + 1] > 0.5) + k[0]
    if marks.size < 3:
        return None
    x0, sc = float(k[0]), float(max(1, k[-1] - k[0]))
    coef = np.polyfit((marks - x0) / sc, np.arange(marks.size, dtype=float), 2)
    return np.polyval(coef, (k - x0) / sc)


def repeatable_part(e: np.ndarray, revs: np.ndarray, orders: int = REPEATABLE_ORDERS
                    ) -> np.ndarray:
    """Least-squares fit of a constant and spindle harmonics 1..orders of ``revs`` to ``e``."""
    theta = 2.0 * np.pi * revs
    cols = [np.ones_like(theta)]
    for h in range(1, orders + 1):
        cols += [np.cos(h * theta), np.sin(h * theta)]
    a = np.array(cols).T
    coef, *_ = np.linalg.lstsq(a, e, rcond=None)
    return a @ coef


def _tracking_repeatable(spec: AnalysisSpec, r: _Results) -> None:
    keys = ["tracking_repeatable_peak_nm"]
    se = T.AIC_SYSTEM_ERROR_NM
    if not r.need(keys, [se, T.SPINDLE_INDEX]):
        return
    a = spec.control_start_s + TRACKING_SETTLE_S
    n = min(len(r.sig[se]), len(r.sig[T.SPINDLE_INDEX]))
    k = np.arange(max(_idx(a), r.start([se, T.SPINDLE_INDEX])), n)
    revs = spindle_revolutions(r.sig[T.SPINDLE_INDEX], k) if k.size else None
    if revs is None or k.size < 4 * (2 * REPEATABLE_ORDERS + 1):
        r.missing.append(f"tracking_repeatable_peak_nm: too few samples or index marks from "
                         f"control_start_s + {TRACKING_SETTLE_S:g} s to the end")
        return
    e = r.sig[se][k]
    ok = np.isfinite(e)
    if T.LDV_VALIDITY in r.sig and len(r.sig[T.LDV_VALIDITY]) >= n:
        ok &= r.sig[T.LDV_VALIDITY][k] == 0
    if np.count_nonzero(ok) < 4 * (2 * REPEATABLE_ORDERS + 1):
        r.missing.append("tracking_repeatable_peak_nm: too few valid samples")
        return
    rep = repeatable_part(e[ok], revs[ok])
    r.out["tracking_repeatable_peak_nm"] = float(np.max(np.abs(rep)))


def _tracking_floor(spec: AnalysisSpec, r: _Results) -> None:
    floor = r.sig.get(FLUTTER_FLOOR)
    if floor is None:
        return  # only callers that replayed the plant have it (the sweep)
    tw = spec.tracking_window()
    keys = ["tracking_floor_peak_nm", "tracking_peak_over_floor"]
    if r.inside(keys, tw, [FLUTTER_FLOOR], "tracking window"):
        f = float(np.max(np.abs(_window(floor, *tw))))
        r.out["tracking_floor_peak_nm"] = f
        peak = r.out.get("tracking_error_peak_nm")
        if peak is not None:
            r.out["tracking_peak_over_floor"] = peak / f if f > 0 else float("nan")


def flutter_floor_nm(plant_params: Mapping, seed: int, drive_nm: np.ndarray,
                     slider_nm: np.ndarray) -> np.ndarray:
    """
    Return the flutter-only floor of a run: its true slider minus the flutter-free plant's.

    The same plant (``plant_params``, ``seed``: the scenario's plant parameters and seed) with
    ``nonrepeatable_pp_frac`` 0 replays the run's drive; the difference to the run's true slider
    ``slider_nm`` is the disk flutter the air bearing passed on to the slider (nm per sample).
    """
    from nfodd_plant_sim.plant import PlantSim, plant_config_from_mapping
    params = dict(plant_params)
    params["nonrepeatable_pp_frac"] = 0.0
    sim = PlantSim(plant_config_from_mapping(params), seed=int(seed) + C.SEED_OFFSET_PLANT)
    clean = sim.run(np.asarray(drive_nm, dtype=float))["slider_nm"]
    return np.asarray(slider_nm, dtype=float)[:clean.size] - clean


def _hysteresis(spec: AnalysisSpec, r: _Results) -> None:
    sig, out = r.sig, r.out
    ow = spec.open_window()
    keys = ["hysteresis_width_open_pct"]
    pair = [T.LDV_SLIDER_NM, T.PZT_DRIVE]
    if ow is None:
        r.missing.append("hysteresis_width_open_pct: scenario has no open-loop phase "
                         "(open_loop_start_s < open_loop_end_s, or hysteresis_window_open_s)")
    elif r.need(keys, pair) and r.inside(keys, ow, pair, "open-loop window"):
        out["hysteresis_width_open_pct"] = loop_width_pct(_window(sig[T.PZT_DRIVE], *ow),
                                                          _window(sig[T.LDV_SLIDER_NM], *ow))
    keys = ["hysteresis_width_aic_pct"]
    pair = [T.LDV_SLIDER_NM, T.AIC_COMMAND_NM]
    if r.need(keys, pair):
        n = min(len(sig[T.LDV_SLIDER_NM]), len(sig[T.AIC_COMMAND_NM]))
        aw = spec.aic_window(n * TS)
        if aw is None:
            r.missing.append("hysteresis_width_aic_pct: no AIC window (run too short after "
                             "control start)")
        elif r.inside(keys, aw, pair, "AIC window"):
            out["hysteresis_width_aic_pct"] = loop_width_pct(
                _window(reference_output(sig[T.AIC_COMMAND_NM][:n]), *aw),
                _window(sig[T.LDV_SLIDER_NM][:n], *aw))
    if "hysteresis_width_open_pct" in out and "hysteresis_width_aic_pct" in out:
        wo = out["hysteresis_width_open_pct"]
        out["hysteresis_reduction_pct"] = (100.0 * (1.0 - out["hysteresis_width_aic_pct"] / wo)
                                           if wo and math.isfinite(wo) else float("nan"))
    else:
        r.missing.append("hysteresis_reduction_pct: needs both loop widths")


def reference_output(command: np.ndarray) -> np.ndarray:
    """Return M x: the command delayed by the reference model's 20 samples (NaN before)."""
    d = C.REFERENCE_DELAY_SAMPLES
    mx = np.full(command.size, np.nan)
    mx[d:] = command[:command.size - d]
    return mx


def setpoint_over(setpoints: Optional[Sequence[Tuple[int, float]]], initial: float,
                  a: int, b: int) -> Tuple[Optional[float], str]:
    """
    Return the setpoint in force over samples [a, b) and "", or None and why not.

    ``setpoints``: the accepted (sample, nm) entries (each applies from its sample); None or
    empty: ``initial`` throughout. None when the setpoint changes inside the window.
    """
    current = float(initial)
    for k, v in sorted((int(k), float(v)) for k, v in setpoints or ()):
        if k <= a:
            current = v
        elif k < b and v != current:
            return None, (f"the setpoint changes inside the window ({current:g} -> {v:g} nm "
                          f"at {k * TS:g} s)")
    return current, ""


def _first_step(setpoints: Optional[Sequence[Tuple[int, float]]], initial: float,
                after: int) -> Optional[int]:
    """Return the sample of the first setpoint change after sample ``after``; None if none."""
    current = float(initial)
    for k, v in sorted((int(k), float(v)) for k, v in setpoints or ()):
        if k <= after:
            current = v
        elif v != current:
            return k
    return None


def _flying_height(spec: AnalysisSpec, r: _Results) -> None:
    sig, out = r.sig, r.out
    sp = float(spec.setpoint_nm)
    out["setpoint_nm"] = sp
    # each part of the run against the setpoint in force there (the accepted setpoints)
    wa = spec.after_window()
    sp_after, why_after = setpoint_over(r.setpoints, sp, _idx(wa[0]), _idx(wa[1]))
    if sp_after is not None and sp_after != sp:
        out["setpoint_after_nm"] = sp_after
    fh = T.LDV_FLYING_HEIGHT_NM
    for label, w, suffix in (("before window", spec.before_window(), "before"),
                             ("after window", spec.after_window(), "after")):
        keys = [f"fh_mean_{suffix}_nm", f"fh_pp_{suffix}_nm", f"fh_midrange_{suffix}_nm"]
        if r.need(keys, [fh]) and r.inside(keys, w, [fh], label):
            x = _window(sig[fh], *w)
            out[f"fh_mean_{suffix}_nm"] = _stat(np.mean, x)
            out[f"fh_pp_{suffix}_nm"] = _pp(x)
            out[f"fh_midrange_{suffix}_nm"] = _stat(lambda v: (np.max(v) + np.min(v)) / 2.0, x)
    key = "fh_measured_minus_true_after_nm"
    if r.need([key], [fh, T.PLANT_FLYING_HEIGHT_NM]) and \
            r.inside([key], wa, [fh, T.PLANT_FLYING_HEIGHT_NM], "after window"):
        out[key] = _stat(np.mean, _window(sig[fh], *wa) -
                         _window(sig[T.PLANT_FLYING_HEIGHT_NM], *wa))
    if "fh_pp_before_nm" in out and "fh_pp_after_nm" in out:
        ppb = out["fh_pp_before_nm"]
        out["fh_variation_reduction_pct"] = (100.0 * (1.0 - out["fh_pp_after_nm"] / ppb)
                                             if ppb > 0 else float("nan"))
    else:
        r.missing.append("fh_variation_reduction_pct: needs both windows")
    if "fh_mean_after_nm" in out and sp_after is not None:
        out["fh_mean_error_after_nm"] = out["fh_mean_after_nm"] - sp_after
    elif sp_after is None:
        r.missing.append(f"fh_mean_error_after_nm: {why_after}")
    else:
        r.missing.append("fh_mean_error_after_nm: needs fh_mean_after_nm")
    if r.need(["convergence_time_s"], [fh]):
        why = convergence_unavailable(len(sig[fh]), spec.control_start_s)
        free_from = max(0.0, spec.control_start_s - CONVERGENCE_FREE_SPAN_S)
        if not why and _idx(free_from) < r.start([fh]):
            why = (f"the recording starts at {r.start([fh]) * TS:g} s, after the free flight "
                   f"it compares with ({free_from:g} s)")
        # from switch-on to the first setpoint change (the steps have their own metrics)
        k_step = _first_step(r.setpoints, sp, _idx(spec.control_start_s))
        x = sig[fh] if k_step is None else sig[fh][:k_step]
        if not why and k_step is not None:
            why = convergence_unavailable(len(x), spec.control_start_s)
        if why:
            r.missing.append(f"convergence_time_s: {why}")
        else:
            out["convergence_time_s"] = convergence_time_s(x, sp, spec.control_start_s)
    if r.need(["landed_samples_before_takeoff"], [T.PLANT_FLYING_HEIGHT_NM]):
        fh_true = sig[T.PLANT_FLYING_HEIGHT_NM]
        k0 = takeoff_sample(fh_true)
        out["landed_samples_before_takeoff"] = float(
            np.count_nonzero(fh_true[:k0 if k0 is not None else fh_true.size] <= 0))


def _model_error(spec: AnalysisSpec, r: _Results) -> None:
    keys = ["model_error_db", "model_error_db_end"]
    pair = [T.AIC_MODEL_ERROR_NM, T.LDV_SLIDER_NM]
    if not r.need(keys, pair):
        return
    me, sl = r.sig[T.AIC_MODEL_ERROR_NM], r.sig[T.LDV_SLIDER_NM]
    n = min(len(me), len(sl))
    ident_end = spec.identification_end_s
    w = (ident_end - MODEL_ERROR_IDENT_SPAN_S, ident_end)
    if r.inside(keys[:1], w, pair, "identification window"):
        r.out["model_error_db"] = model_error_db(_window(me[:n], *w), _window(sl[:n], *w))
    w_end = (n * TS - MODEL_ERROR_END_SPAN_S, n * TS)
    if w_end[0] >= r.start(pair) * TS:
        r.out["model_error_db_end"] = model_error_db(_window(me[:n], *w_end),
                                                     _window(sl[:n], *w_end))
    else:
        r.missing.append("model_error_db_end: recording shorter than 0.5 s")


#: the per-sample topics measured by the LDV (or computed from its reading): their samples the
#: LDV flagged invalid (/nfodd/ldv/validity not 0: a dropout's held sample, a clipped one) are
#: skipped by every metric
LDV_DERIVED_TOPICS = (T.LDV_SLIDER_NM, T.LDV_DISK_NM, T.LDV_FLYING_HEIGHT_NM,
                      T.AIC_SYSTEM_ERROR_NM, T.AIC_MODEL_ERROR_NM)

#: metrics key -> bit of the LDV validity mask it counts
LDV_VALIDITY_KEYS = {
    "ldv_disk_dropout_samples": T.LDV_DISK_DROPOUT,
    "ldv_disk_clipped_samples": T.LDV_DISK_CLIPPED,
    "ldv_slider_dropout_samples": T.LDV_SLIDER_DROPOUT,
    "ldv_slider_clipped_samples": T.LDV_SLIDER_CLIPPED,
}


def _ldv_validity(r: _Results) -> None:
    """Count the invalid LDV samples, in all and per bit; nothing if the topic is absent."""
    v = r.sig.get(T.LDV_VALIDITY)
    if v is None or v.size == 0:
        return  # a bag from before the validity topic: nothing to say, nothing missing
    v = r.recorded(T.LDV_VALIDITY)
    invalid, per_bit = 0, dict.fromkeys(LDV_VALIDITY_KEYS, 0)
    for a in range(0, v.size, _PIECE):  # piece by piece: a long run's temporaries are bounded
        p = v[a:a + _PIECE]
        invalid += int(np.count_nonzero(p != 0.0))
        is_mask = np.isfinite(p) & (p >= 0.0) & (p < 16.0) & (p == np.floor(p))
        bits = np.where(is_mask, p, 0.0).astype(np.int64)
        for key, bit in LDV_VALIDITY_KEYS.items():
            per_bit[key] += int(np.count_nonzero(bits & bit))
    r.out["ldv_invalid_samples"] = float(invalid)
    for key in LDV_VALIDITY_KEYS:
        r.out[key] = float(per_bit[key])


def takeoff_sample(fh: np.ndarray) -> Optional[int]:
    """First sample of the first flight (h > 0) lasting TAKEOFF_MIN_FLIGHT_S; None if none."""
    need = int(round(TAKEOFF_MIN_FLIGHT_S / TS))
    flying = np.concatenate([[False], np.asarray(fh) > 0.0, [False]])
    d = np.diff(flying.astype(np.int8))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    long = np.flatnonzero(ends - starts >= need)
    return int(starts[long[0]]) if long.size else None


def supervisor_metrics(codes: np.ndarray, fh: Optional[np.ndarray] = None,
                       transitions: Optional[Sequence[Mapping]] = None,
                       first_sample: int = 0) -> Dict[str, object]:
    """
    Return the supervisor keys of the module docstring from the per-sample state codes.

    ``fh``: the true flying height (for ``contact_samples_after_takeoff``); ``transitions``:
    the supervisor's own record (``Supervisor.stats()["transitions"]``), whose reasons are
    attached to the changes of the codes at the same samples. ``first_sample``: the sample of
    ``codes[0]`` (a recording that started late); ``fh`` starts there too.
    """
    codes = np.asarray(codes, dtype=float)
    k_first = int(first_sample)
    out: Dict[str, object] = {}
    if codes.size == 0:
        return out
    reasons = {(int(t["sample"]), str(t["to"])): str(t["reason"]) for t in transitions or ()}

    def name(c) -> str:
        return STATE_NAMES.get(int(c), f"code {c:g}") if math.isfinite(c) else "invalid"

    # a hole in the recording (NaN: samples the recorder did not get) is no state: a change
    # is between two recorded samples, across any hole (the holes are the reader's warning)
    rec = np.flatnonzero(np.isfinite(codes))
    if rec.size == 0:
        return out
    vals = codes[rec]
    change = rec[np.flatnonzero(np.diff(vals) != 0) + 1]
    if vals[0] != 0.0:
        change = np.concatenate([[rec[0]], change])
    trs = []
    for k in change.tolist():
        st = name(codes[k])
        tr = {"t_s": round((k + k_first) * TS, 10), "state": st}
        if (k + k_first, st) in reasons:
            tr["reason"] = reasons[(k + k_first, st)]
        trs.append(tr)
    out["supervisor_final_state"] = name(vals[-1])
    out["supervisor_transitions"] = trs
    out["supervisor_reloads"] = float(sum(t["state"] == "reloading" for t in trs))
    retract = np.flatnonzero(codes >= 2.0)
    if retract.size:
        k_r = int(retract[0])
        ok_before = np.flatnonzero(codes[:k_r] == 0.0)
        k_start = int(ok_before[-1]) + 1 if ok_before.size else 0
        parked = np.flatnonzero(codes[k_r:] == 3.0)
        out["time_to_safe_state_s"] = (round((k_r + int(parked[0]) - k_start) * TS, 10)
                                       if parked.size else float("nan"))
    if fh is not None and len(fh):
        fh = np.asarray(fh, dtype=float)
        k0 = takeoff_sample(fh)
        out["contact_samples_after_takeoff"] = (float(np.count_nonzero(fh[k0:] <= 0.0))
                                                if k0 is not None else 0.0)
    return out


def supervisor_fault(metrics: Mapping) -> Optional[str]:
    """
    One line saying how a run ended in a fault, or None if it did not.

    A fault: the supervisor's final state is not ok, or it touched, or it retracted and did
    not reload (a retract that reloaded and ended ok is not a fault: :func:`supervisor_note`).
    """
    trs = metrics.get("supervisor_transitions") or []
    final = metrics.get("supervisor_final_state")
    bad = [t for t in trs if t["state"] in ("retracting", "parked", "contact")]
    if final in (None, "ok") and not any(t["state"] == "contact" for t in trs):
        return None
    parts = []
    for t in bad:
        what = {"retracting": "supervisor retracted", "parked": "head parked",
                "contact": "head touched the disk"}[t["state"]]
        why = f" ({t['reason']})" if t.get("reason") else ""
        parts.append(f"{what} at {t['t_s']:.4f} s{why}")
    if not bad:
        last = trs[-1] if trs else None
        parts.append(f"supervisor {final}" + (f" since {last['t_s']:.4f} s" if last else "")
                     + (f" ({last['reason']})" if last and last.get("reason") else ""))
    n = metrics.get("contact_samples_after_takeoff")
    if n:
        parts.append(f"{n:.0f} contact samples after take-off")
    return "; ".join(parts)


def aic_switched_off(controller_events: Sequence) -> Optional[str]:
    """
    One line saying the AIC switched itself off, or None if it did not.

    ``controller_events``: the inverse controller's guard actions as (sample, action, reason)
    (``InverseController.guard_events``); the action ``disable`` (its divergence guard, or an
    LDV dropout longer than its limit) leaves the head to the compensator loop: the run is
    degraded, not failed.
    """
    off = [ev for ev in controller_events if ev[1] == "disable"]
    if not off:
        return None
    k, _, reason = off[0]
    return f"AIC switched itself off at {int(k) * TS:.4f} s ({reason})"


def aic_degraded(metrics: Mapping) -> Optional[str]:
    """
    One line saying the AIC switched itself off, from the recorded guard actions, or None.

    ``metrics["aic_guard_actions"]`` (analyse.add_guard_metrics: the controller guard's topic
    of the bag, or the in-process run's same records): its first controller ``disable``.
    """
    off = [a for a in metrics.get("aic_guard_actions") or []
           if a["loop"] == "controller" and a["action"] == "disable"]
    if not off:
        return None
    return f"AIC switched itself off at {off[0]['t_s']:.4f} s ({off[0]['reason']})"


def aic_frozen(metrics: Mapping) -> Optional[str]:
    """
    One line saying the AIC ended the run frozen, from the recorded guard actions, or None.

    A frozen controller is not degraded (it drives on its last good weights, and a run whose
    loop stays stable there exits 0), but it stopped adapting: a tracking or flying-height
    figure of such a run is the last good weights', not the adaptive loop's. ``None`` unless
    ``metrics["aic_final_state"]`` is ``frozen``; the line names the last controller freeze.
    """
    if metrics.get("aic_final_state") != "frozen":
        return None
    frz = [a for a in metrics.get("aic_guard_actions") or []
           if a["loop"] == "controller" and a["action"] == "freeze"]
    if not frz:
        return "the AIC ended the run frozen (its adaptation stopped)"
    return (f"the AIC froze at {frz[-1]['t_s']:.4f} s and stayed frozen to the end "
            f"({frz[-1]['reason']}): the controller drove on its last good weights")


def supervisor_note(metrics: Mapping) -> Optional[str]:
    """One line on the reloads of a run that is no fault (None if it never reloaded)."""
    trs = metrics.get("supervisor_transitions") or []
    n = sum(t["state"] == "reloading" for t in trs)
    if not n or supervisor_fault(metrics) is not None:
        return None
    first = next(t for t in trs if t["state"] in ("retracting", "parked"))
    why = f" ({first['reason']})" if first.get("reason") else ""
    return (f"the supervisor retracted at {first['t_s']:.4f} s{why} and reloaded "
            f"{n} time(s); the run ended ok")


def _supervisor(r: _Results) -> None:
    keys = ["supervisor_final_state", "supervisor_transitions", "supervisor_reloads",
            "time_to_safe_state_s",
            "contact_samples_after_takeoff"]
    if r.need(keys, [T.PLANT_SUPERVISOR_STATE]):
        r.out.update(_supervisor_recorded(r))


def _supervisor_recorded(r: _Results, transitions=None) -> Dict[str, object]:
    """supervisor_metrics over the recorded supervisor codes (and true flying height)."""
    k0 = r.first.get(T.PLANT_SUPERVISOR_STATE, 0)
    fh = r.sig.get(T.PLANT_FLYING_HEIGHT_NM)
    if fh is not None:
        fh = fh[k0:]  # NaN where it was not recorded: neither flight nor contact
    return supervisor_metrics(r.recorded(T.PLANT_SUPERVISOR_STATE), fh, transitions, k0)


def _steps(spec: AnalysisSpec, r: _Results, setpoints) -> None:
    """Add the accepted setpoint changes and each step's settling time and overshoot."""
    keys = ["setpoint_steps", "setpoint_changes"]
    if setpoints is None:
        return  # the caller did not say (a bag without the topic says so itself)
    fh = T.LDV_FLYING_HEIGHT_NM if T.LDV_FLYING_HEIGHT_NM in r.sig else T.PLANT_FLYING_HEIGHT_NM
    if not r.need(keys, [fh]):
        return
    k0 = r.first.get(fh, 0)
    steps = step_metrics(r.recorded(fh), setpoints, k0)
    r.out["setpoint_changes"] = float(len(steps))
    r.out["setpoint_steps"] = steps
    if steps:  # the worst step as numbers (a sweep's columns)
        settle = [float(s["settling_time_s"]) for s in steps]
        done = [v for v in settle if math.isfinite(v)]
        r.out["step_settling_max_s"] = max(done) if len(done) == len(settle) else float("nan")
        r.out["steps_not_settled"] = float(len(settle) - len(done))
        over = [float(s["overshoot_pct"]) for s in steps if math.isfinite(s["overshoot_pct"])]
        r.out["step_overshoot_max_pct"] = max(over) if over else float("nan")


_BY_KIND: Dict[str, Callable[[AnalysisSpec, _Results], None]] = {
    "tracking": _tracking, "hysteresis": _hysteresis, "flying_height": _flying_height}


def json_safe(obj):
    """Convert metrics to JSON values: NaN and infinities to None (null), numpy scalars."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "item"):
        return json_safe(obj.item())
    return obj


def compute_metrics(spec: Union[AnalysisSpec, Mapping], signals: Mapping[str, np.ndarray],
                    transitions: Optional[Sequence[Mapping]] = None,
                    setpoints: Optional[Sequence[Tuple[int, float]]] = None,
                    first_samples: Optional[Mapping[str, int]] = None,
                    in_place: bool = False) -> Dict[str, object]:
    """
    Compute the figures of merit of one run (see the module docstring for every key).

    ``transitions``: the supervisor's own record with reasons (in-process runs), if any.
    ``setpoints``: the accepted setpoints as (sample, nm), for ``setpoint_steps``; None: not
    known (no ``setpoint_steps`` key, nothing in ``_missing``). ``first_samples``: topic -> the
    sample of its first element (a late recording; default 0). ``in_place``: the signals are
    the caller's to change (float64 arrays): their LDV-invalid samples are set to NaN in them
    instead of in copies (a long run's memory).
    """
    spec = as_spec(spec)
    r = _Results(signals, first_samples, in_place)
    r.setpoints = setpoints
    _BY_KIND[spec.kind](spec, r)
    if spec.kind == "flying_height":
        _steps(spec, r, setpoints)
    _model_error(spec, r)
    _ldv_validity(r)
    _supervisor(r)
    if transitions and "supervisor_transitions" in r.out:
        r.out.update(_supervisor_recorded(r, transitions))
    r.out["_missing"] = r.missing
    return r.out

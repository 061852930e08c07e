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
Safety supervisor of the drive electronics: keeps the slider off the disk.

It sits between the drive input (``/nfodd/pzt/drive``, the commanded bender displacement) and
the compensated PZT head loop, inside the plant side, and needs no other node. Per sample it

1. limits the drive command to the bender's range and its slew rate (counted);
2. watches the drive input: a missing or non-finite drive (in-process: the fault
   ``fault_drive_loss_at_s``; in the graph: the node's wall-clock timeout, calling
   :meth:`Supervisor.drive_missing` or ``step(k, None, ...)``) holds the last applied drive for
   ``drive_hold_s``, then retracts;
3. guards the gap: once the slider flies (armed), a gap at or below ``min_flying_height_nm``
   retracts at once, a gap below ``min_flying_height_nm + guard_margin_nm`` for
   ``guard_debounce_samples`` samples retracts, shorter dips make the state *degraded* and
   ``guard_dips_to_retract`` of them retract (the adaptive loop pushing the head down);
4. treats a drive at or beyond the range end, or slew-limited, for ``limit_retract_samples``
   consecutive samples as a run-away loop: retract;
5. retracts on a deterministic ramp: from the last applied drive to ``park_drive_nm`` at
   ``retract_rate_nm_per_s``; the drive input is ignored from then on;
6. reloads after a near-contact: a retract caused by the gap guard (a dip, the debounce, the
   floor or the time to contact; not a touch-down, a missing drive or a run-away drive, which
   stay latched until :meth:`Supervisor.reset`) is followed, once parked for
   ``reload_hold_s``, by a reload: the applied drive cross-fades from the park drive to the
   drive input, u = park + (j / n) (drive - park) for j = 1 .. n, n = ``reload_s`` / Ts, the
   range and slew limits and the gap guard acting all along (a near-contact during the reload
   retracts again). Then *degraded* until ``recover_s`` passes quietly. After ``max_reloads``
   reloads the next retract is latched.

The gap it watches is the plant's true flying height. On hardware this is the drive's own gap
signal (e.g. the near-field optical gap error signal), not the LDV of the experiment; it is
noise-free here, and the debounce is what keeps a noisy hardware gap signal from retracting on
a single sample.

States and their per-sample codes (:data:`STATE_CODES`): ``ok`` 0, ``degraded`` 1,
``retracting`` 2, ``parked`` 3, ``contact`` 4 (a touch-down while armed; latched, the ramp goes
on), ``reloading`` 5. A code at or above 2 (:data:`DRIVE_OVERRIDDEN_CODE`) means the supervisor,
not the drive input, sets the drive: the adaptive loop must not learn from those samples.
Every transition is recorded with its sample and reason. No randomness: the same inputs give
the same samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np

from nfodd_common import topics as T
from nfodd_common.constants import SAMPLE_PERIOD_S
from nfodd_common.kernels import njit
from nfodd_common.params import ConfigError, param
from nfodd_common.state import StateLayout, as_record, state_field

OK, DEGRADED, RETRACTING, PARKED, CONTACT = "ok", "degraded", "retracting", "parked", "contact"
RELOADING = "reloading"
#: State name -> the numeric code published per sample (Float64).
STATE_CODES = {OK: 0.0, DEGRADED: 1.0, RETRACTING: 2.0, PARKED: 3.0, CONTACT: 4.0,
               RELOADING: 5.0}
#: Codes at or above this: the supervisor overrides the drive input (nfodd_common.topics).
DRIVE_OVERRIDDEN_CODE = T.SUPERVISOR_DRIVE_OVERRIDDEN_CODE
#: Code -> state name.
STATE_NAMES = {int(v): k for k, v in STATE_CODES.items()}


@dataclass
class SupervisorConfig:
    """Drive-electronics supervisor (docs/plant.md section 9 justifies the defaults)."""

    supervisor_enabled: bool = param(
        True, "safety supervisor between the drive input and the head loop (false: the drive "
        "passes unchanged and nothing is guarded)")
    drive_range_nm: float = param(
        30000.0, "bender range: |drive| is limited to this (nm); 30 um = 6.7 V through G_p's "
        "4.453 um/V, 20 % above the 50 um p-p hysteresis experiment; at least 500 nm, the "
        "smallest park drive", 500.0, 1.0e6)
    drive_slew_limit_nm_per_s: float = param(
        5.0e7, "largest drive change per second (nm/s); 5e7 = 5000 nm per sample: a full "
        "60 um stroke takes 1.2 ms, about the compensated loop's time constant; at least 2e7 "
        "(2000 nm per sample): it caps the retract ramp too (the safety audit: 1e6 and 1e7 "
        "retracted too slowly from a start-up hop)", 2.0e7, 1.0e12)
    drive_hold_s: float = param(
        0.002, "watchdog: a missing drive holds the last applied drive this long, then the "
        "head retracts (s)", 0.0, 10.0)
    min_flying_height_nm: float = param(
        100.0, "armed gap at or below this retracts at once (nm); 100 = the film's "
        "glide height h_0; 50-500: a floor near 0 retracts only at touch-down, and the floor "
        "plus guard_margin_nm must lie below the head's flight (1550 nm nominal) or the gap "
        "guard never arms (the safety audit: touch-downs at 0.1 and at 10000 nm)", 50.0, 500.0)
    guard_margin_nm: float = param(
        100.0, "guard band above min_flying_height_nm: a gap inside it is a near-contact "
        "(nm); at most 500: a band reaching the head's flight never arms (the safety audit: a "
        "6.4 um band touched down)", 0.0, 500.0)
    guard_debounce_samples: int = param(
        3, "a near-contact lasting this many samples retracts; shorter ones are dips; at most "
        "20 (2 ms): a falling head crosses the band in a few samples, a longer debounce leaves "
        "it unguarded (the safety audit: 1018 samples touched down)", 1, 20)
    guard_time_to_contact_s: float = param(
        0.001, "an armed gap falling so fast that gap / fall rate stays below this for "
        "guard_debounce_samples samples retracts (s); the shipped runs never go below 2.2 ms",
        0.0, 1.0)
    guard_dips_to_retract: int = param(
        3, "near-contact dips (shorter than the debounce) while degraded that retract", 1, 10000)
    limit_retract_samples: int = param(
        10, "consecutive samples with the drive at its range end or slew-limited that retract "
        "(a run-away loop); at most 1000 (0.1 s): a longer count never retracts a run-away",
        1, 1000)
    takeoff_drive_limit_nm: float = param(
        5000.0, "until the gap guard arms (the slider flies clear of a disk at speed) |drive| "
        "is limited to this (nm): a larger drive lifts the slider off a slow disk and drops "
        "it faster than a retract can catch it (a 20 um rms training signal at start-up "
        "touched down 20 ms later); 5000 nm is above the shipped runs' largest drive before "
        "arming (4012 nm, seeds 1-50: their numbers do not change); 0 = no drive before arming",
        0.0, 5000.0)
    arm_s: float = param(
        0.02, "the gap guard arms once the gap stayed above the guard band this long "
        "(after take-off) (s); at most 0.1 s: the band and time-to-contact guards are off "
        "until then", 0.0, 0.1)
    recover_s: float = param(
        0.05, "degraded returns to ok after this long without a limit, dip or missing "
        "drive (s)", 0.0, 3600.0)
    park_drive_nm: float = param(
        10000.0, "retract target: drive of the park height (nm); +10 um lifts the mean gap by "
        "about 6.5 um; not negative: a retract lifts the head (a negative park drive pushes "
        "the slider onto the disk: -110 um parked it in contact), and at least 500 nm (a 2 nm "
        "park drive lifted nothing); at most 20 um: a higher park drops the head from tens of "
        "um at the reload (the safety audit: 47 and 146 um touched down)", 500.0, 20000.0)
    retract_rate_nm_per_s: float = param(
        5.0e7, "retract ramp rate towards park_drive_nm (nm/s), capped by the slew limit; "
        "5e7 = 5000 nm per sample (docs/plant.md section 9); at least 1e7 (1000 nm per sample, "
        "a 10 um park in 1 ms): a slower retract lands first (the safety audit: 1, 5e4 and 1e6 "
        "nm/s touched down)", 1.0e7, 1.0e12)

    max_reloads: int = param(
        3, "reloads after near-contact retracts (gap guard); the retract after the last one "
        "is latched; 0 = every retract is latched", 0, 1000)
    reload_hold_s: float = param(
        0.1, "a reloadable retract stays parked this long before the reload starts (s); 0.1 s "
        "= 9 revolutions at full speed", 0.0, 3600.0)
    reload_s: float = param(
        0.05, "reload: the applied drive cross-fades from park_drive_nm to the drive input over "
        "this long (s); 0.05 s: 10 um of park drive in 500 samples, the gap falls ~13 nm per "
        "sample, a 200 nm guard band is then 15 samples to contact; at least 0.05 s (at most "
        "40 nm per sample from a 20 um park): a reload over one sample dropped the head from "
        "44 um (the safety audit)", 0.05, 3600.0)

    def __post_init__(self):
        if abs(self.park_drive_nm) > self.drive_range_nm:
            raise ConfigError(f"park_drive_nm {self.park_drive_nm} is outside the drive range "
                              f"+-{self.drive_range_nm}")


@dataclass
class FaultConfig:
    """Faults injected into the plant side (tests and fault scenarios)."""

    fault_drive_loss_at_s: float = param(
        -1.0, "from this time on no valid drive reaches the drive electronics (s); "
        "negative = no fault", -1.0, 3600.0)

    def drive_loss_sample(self, ts: float = SAMPLE_PERIOD_S) -> Optional[int]:
        """First sample without a valid drive, or None."""
        if self.fault_drive_loss_at_s < 0.0:
            return None
        return int(round(self.fault_drive_loss_at_s / ts))


class Transition(NamedTuple):
    sample: int
    t_s: float
    from_state: str
    to_state: str
    reason: str


#: The supervisor's state that :func:`supervisor_quiet_step` steps (the rest is Python's).
SUPERVISOR_STATE = StateLayout("supervisor state", {
    "applied": "drive applied over the last sample (nm)",
    "armed": "sample the gap guard armed (-1: not armed)",
    "min_gap": "smallest gap while armed (nm; NaN: none)",
    "above": "consecutive samples with the gap above the guard band (arming)",
    "below": "consecutive armed samples inside the guard band",
    "fast": "consecutive armed samples with the time to contact below the limit",
    "missing": "consecutive missing drives", "limited": "consecutive limited samples",
    "quiet": "samples since the last degrading event",
    "h_prev": "gap of the previous sample (nm; NaN: none)",
    "seen": "1: the gap has been above the guard band (the floor guard before arming)"})
#: Its parameters (samples and nm, from :class:`SupervisorConfig`).
SUPERVISOR_PARAMS = StateLayout("supervisor parameters", {
    "gap_guard": "1: the gap is watched", "guard": "top of the guard band (nm)",
    "floor": "minimum flying height (nm)", "arm_n": "samples above the band that arm",
    "ttc_n": "time-to-contact limit (samples)", "debounce": "guard debounce (samples)",
    "hi": "upper drive range end (nm)", "lo": "lower drive range end (nm)",
    "slew": "largest drive change per sample (nm)",
    "recover_n": "quiet samples from degraded back to ok",
    "takeoff": "drive limit before arming (nm)"})
_S, _P = SUPERVISOR_STATE.dtype, SUPERVISOR_PARAMS.dtype


@njit
def supervisor_quiet_step(S, SP, k, drive_nm, gap_nm, has_gap, contact, code):
    """
    Sample k of :meth:`Supervisor.step` if it is a quiet one; else NaN and nothing changed.

    Quiet: state ok or degraded, not latched (the caller checks), a finite drive within the
    range and slew limits, no transition, no dip and no retract. Then the state is updated as
    the Python step updates it and the applied drive returned. Any other sample returns NaN
    before changing anything, and the caller runs :meth:`Supervisor.step_full`. ``S`` / ``SP``:
    :data:`SUPERVISOR_STATE` / :data:`SUPERVISOR_PARAMS`.
    """
    st = as_record(S, _S)
    pr = as_record(SP, _P)
    if code > 1.0 or not math.isfinite(drive_nm):
        return math.nan
    event = False
    above = st.above
    below = st.below
    fast = st.fast
    armed = st.armed
    min_gap = st.min_gap
    seen = st.seen
    watch = pr.gap_guard != 0.0 and has_gap
    if watch:
        h = gap_nm
        if armed < 0.0:
            if seen != 0.0 and (contact or h <= pr.floor):
                return math.nan  # the floor guard before arming (Python retracts)
            above = above + 1.0 if (h > pr.guard and not contact) else 0.0
            if above > 0.0:
                seen = 1.0
            if above >= pr.arm_n:
                armed = k
        else:
            if math.isnan(min_gap) or h < min_gap:
                min_gap = h
            if contact or h <= pr.floor:
                return math.nan
            fall = st.h_prev - h
            if fall > 0.0 and h < pr.ttc_n * fall:
                fast += 1.0
                if fast >= pr.debounce:
                    return math.nan
            else:
                fast = 0.0
            if h < pr.guard:
                below += 1.0
                if below >= pr.debounce or below == 1.0:
                    return math.nan
                event = True
            else:
                below = 0.0
    u = drive_nm
    if u >= pr.hi or u <= pr.lo:
        return math.nan
    if watch and armed < 0.0 and (u > pr.takeoff or u < -pr.takeoff):
        return math.nan  # limited before arming (Python counts it)
    du = u - st.applied
    if du > pr.slew or du < -pr.slew:
        return math.nan
    quiet = st.quiet
    if code == 1.0:
        quiet = 0.0 if event else quiet + 1.0
        if quiet >= pr.recover_n:
            return math.nan
    if watch:
        st.h_prev = gap_nm
        st.seen = seen
        st.above = above
        st.below = below
        st.fast = fast
        st.armed = armed
        st.min_gap = min_gap
    st.missing = 0.0
    st.limited = 0.0
    st.quiet = quiet
    st.applied = u
    return u


class Supervisor:
    """Per-sample supervisor; :meth:`step` returns the drive the head loop gets."""

    applied_nm = state_field("_rec", "applied", float)
    armed_sample = state_field("_rec", "armed", int, -1.0)
    min_gap_armed_nm = state_field("_rec", "min_gap", float, math.nan)
    _above = state_field("_rec", "above", int)
    _below = state_field("_rec", "below", int)
    _fast = state_field("_rec", "fast", int)
    _missing = state_field("_rec", "missing", int)
    _limited = state_field("_rec", "limited", int)
    _quiet = state_field("_rec", "quiet", int)
    _h_prev = state_field("_rec", "h_prev", float, math.nan)
    _seen = state_field("_rec", "seen", bool)

    def __init__(self, config: Optional[SupervisorConfig] = None, ts: float = SAMPLE_PERIOD_S,
                 gap_guard: bool = True):
        self.config = c = config if config is not None else SupervisorConfig()
        self.ts = ts
        self.enabled = c.supervisor_enabled
        self.gap_guard = gap_guard and c.supervisor_enabled
        self._hi = c.drive_range_nm
        self._lo = -c.drive_range_nm
        self._slew = c.drive_slew_limit_nm_per_s * ts
        self._ramp = min(c.retract_rate_nm_per_s * ts, self._slew)
        self._hold = int(round(c.drive_hold_s / ts))
        self._floor = c.min_flying_height_nm
        self._guard = c.min_flying_height_nm + c.guard_margin_nm
        self._arm_n = max(1, int(round(c.arm_s / ts)))
        self._ttc_n = c.guard_time_to_contact_s / ts  # in samples
        self._recover_n = int(round(c.recover_s / ts))
        self._reload_hold_n = int(round(c.reload_hold_s / ts))
        self._reload_n = max(1, int(round(c.reload_s / ts)))
        #: state and parameters of :func:`supervisor_quiet_step` (the plant's kernel steps
        #: them on its quiet samples; views of the plant's buffer there: :meth:`rebind`)
        self.rebind(SUPERVISOR_STATE.zeros(), np.array(
            [self.gap_guard, self._guard, self._floor, self._arm_n, self._ttc_n,
             c.guard_debounce_samples, self._hi, self._lo, self._slew, self._recover_n,
             c.takeoff_drive_limit_nm], dtype=float))
        self.reset()

    def rebind(self, S: np.ndarray, SP: np.ndarray) -> None:
        """Use ``S`` / ``SP`` (same values, e.g. views of a packed buffer) from now on."""
        self.S, self.SP = S, SP
        self._rec = SUPERVISOR_STATE.record(S)

    @property
    def quiet_ok(self) -> bool:
        """Whether the next sample may be a quiet one (:func:`supervisor_quiet_step`)."""
        return self.enabled and not self.latched

    def reset(self, applied_nm: float = 0.0) -> None:
        """Back to ok, unarmed, counters cleared; ``applied_nm`` is the drive now held."""
        self.state = OK
        self.code = STATE_CODES[OK]
        self.S[:] = 0.0
        self.applied_nm = applied_nm
        self.transitions: list[Transition] = []
        self.armed_sample: Optional[int] = None
        self.retract_sample: Optional[int] = None
        self.safe_sample: Optional[int] = None
        self.range_limited_samples = 0
        self.slew_limited_samples = 0
        self.takeoff_limited_samples = 0
        self.drive_missing_samples = 0
        self.guard_dips = 0
        self.contact_samples_armed = 0
        self.min_gap_armed_nm: Optional[float] = None
        self._above = 0       # consecutive samples with the gap above the guard band (arming)
        self._below = 0       # consecutive armed samples inside the guard band
        self._fast = 0        # consecutive armed samples with time-to-contact below the limit
        self._h_prev: Optional[float] = None
        self._seen = False    # the gap has been above the guard band (pre-arm floor guard)
        self._dips = 0        # dips in the current degraded episode
        self._limited = 0     # consecutive limited samples
        self._missing = 0     # consecutive missing drives
        self._quiet = 0       # samples since the last degrading event
        self._event = False   # a degrading event on this sample
        #: the supervisor sets the drive (retracting, parked, reloading)
        self.latched = False
        self._reloadable = False  # the current retract was a near-contact (gap guard)
        self._parked_k: Optional[int] = None  # sample the park drive was reached
        self._reload_j = 0    # reload: cross-fade step j of n
        self.reloads = 0
        self._resume_reload = False  # the current reload is a resume's (reload_now)

    # ------------------------------------------------------------------ transitions
    def _to(self, k: int, state: str, reason: str) -> None:
        if state == self.state:
            return
        self.transitions.append(Transition(k, k * self.ts, self.state, state, reason))
        self.state = state
        self.code = STATE_CODES[state]

    def _degrade(self, k: int, reason: str) -> None:
        self._event = True
        if self.state == OK:
            self._dips = 0
            self._to(k, DEGRADED, reason)

    def _retract(self, k: int, reason: str, near_contact: bool = False) -> None:
        """Retract (unless already retracting or parked); ``near_contact``: a reload may follow."""
        if not self.latched or self.state == RELOADING:
            self.latched = True
            self._reloadable = near_contact and self.reloads < self.config.max_reloads
            if self.retract_sample is None:
                self.retract_sample = k
            self._parked_k = None
            if not near_contact:
                why = "latched"
            elif self._reloadable:
                why = (f"reload {self.reloads + 1} of {self.config.max_reloads} after "
                       f"{self._reload_hold_n} parked samples")
            else:
                why = f"latched: {self.reloads} of {self.config.max_reloads} reloads used"
            self._to(k, RETRACTING, f"{reason}; {why}")

    def reload_now(self, k: int, reason: str) -> bool:
        """
        Reload the parked head from sample ``k`` on, whatever parked it.

        A live session resumes after a lost node: the drive input is back. Returns False, and
        changes nothing, unless the head is parked.

        The same cross-fade as a near-contact reload (limits and gap guard on); it does not
        count against ``max_reloads``.
        """
        if not self.enabled or self.state != PARKED:
            return False
        self._reload_j = 0
        self._below = self._fast = self._dips = 0
        self._resume_reload = True
        self._to(k, RELOADING, f"{reason}: reload over {self._reload_n} samples")
        return True

    # ------------------------------------------------------------------ per sample
    def drive_missing(self, k: int, gap_nm: Optional[float] = None,
                      contact: bool = False) -> float:
        """Sample k without a valid drive (e.g. the node's wall-clock timeout)."""
        return self.step(k, None, gap_nm, contact)

    def step(self, k: int, drive_nm: Optional[float], gap_nm: Optional[float] = None,
             contact: bool = False) -> float:
        """
        Supervise sample k; return the drive applied over [t_k, t_k+1).

        ``drive_nm`` is the drive input (None or non-finite = missing), ``gap_nm`` the gap at
        t_k (None: no gap signal, e.g. the head on the bench), ``contact`` whether the plant
        touched on [t_k-1, t_k]. A quiet sample is one compiled call
        (:func:`supervisor_quiet_step`), any other runs :meth:`step_full`.
        """
        if self.enabled and not self.latched and drive_nm is not None:
            u = supervisor_quiet_step(self.S, self.SP, int(k), float(drive_nm),
                                      0.0 if gap_nm is None else float(gap_nm),
                                      gap_nm is not None, bool(contact), self.code)
            if u == u:
                return u
        return self.step_full(k, drive_nm, gap_nm, contact)

    def step_full(self, k: int, drive_nm: Optional[float], gap_nm: Optional[float] = None,
                  contact: bool = False) -> float:
        """:meth:`step` in Python, for a sample that is not a quiet one (transitions, limits)."""
        if not self.enabled:
            if drive_nm is None or not math.isfinite(drive_nm):
                return self.applied_nm  # no supervisor: the D/A keeps its last value
            self.applied_nm = drive_nm
            return drive_nm
        self._event = False
        if self.gap_guard and gap_nm is not None:
            self._watch_gap(k, gap_nm, contact)
        last = self.applied_nm
        if self.latched:
            if (self.state == PARKED and self._reloadable
                    and k - self._parked_k >= self._reload_hold_n):
                self._reload_j = 0
                self._below = self._fast = self._dips = 0
                self.reloads += 1  # attempts: a reload cut short by a retract counts
                self._to(k, RELOADING, f"parked {k - self._parked_k} samples after a "
                         f"near-contact: reload {self.reloads} of {self.config.max_reloads} "
                         f"over {self._reload_n} samples")
            if self.state == RELOADING:
                return self._reload_step(k, drive_nm, last, gap_nm)
            if drive_nm is None or not math.isfinite(drive_nm):
                self.drive_missing_samples += 1
            return self._ramp_step(k, last)
        if drive_nm is None or not math.isfinite(drive_nm):
            self.drive_missing_samples += 1
            self._missing += 1
            if self._missing > self._hold:
                self._retract(k, f"no valid drive for {self._missing} samples "
                                 f"(hold {self._hold})")
                return self._ramp_step(k, last)
            self._degrade(k, "drive missing: holding the last drive")
            return last
        self._missing = 0
        u = self._takeoff_limit(drive_nm, gap_nm)
        limited = False
        if u >= self._hi or u <= self._lo:
            self.range_limited_samples += 1
            limited = True
            u = self._hi if u > self._hi else (self._lo if u < self._lo else u)
        du = u - last
        if du > self._slew or du < -self._slew:
            self.slew_limited_samples += 1
            limited = True
            u = last + (self._slew if du > 0 else -self._slew)
        if limited:
            self._limited += 1
            if self._limited >= self.config.limit_retract_samples:
                self._retract(k, f"drive limited (range or slew) for {self._limited} samples")
                return self._ramp_step(k, last)
            self._degrade(k, f"drive limited: {drive_nm:.0f} nm")
        else:
            self._limited = 0
        if self.state == DEGRADED:
            self._quiet = 0 if self._event else self._quiet + 1
            if self._quiet >= self._recover_n:
                self._to(k, OK, f"no limit, dip or missing drive for {self._quiet} samples")
        self.applied_nm = u
        return u

    def _takeoff_limit(self, drive_nm: float, gap_nm: Optional[float]) -> float:
        """Limit the drive input to +-takeoff_drive_limit_nm while the gap guard is unarmed."""
        lim = self.config.takeoff_drive_limit_nm
        if (self.gap_guard and gap_nm is not None and self.armed_sample is None
                and (drive_nm > lim or drive_nm < -lim)):
            self.takeoff_limited_samples += 1
            return lim if drive_nm > lim else -lim
        return drive_nm

    def _watch_gap(self, k: int, h: float, contact: bool) -> None:
        h_prev, self._h_prev = self._h_prev, h
        if self.armed_sample is None:
            if self._seen and (contact or h <= self._floor) and (
                    not self.latched or self.state == RELOADING):
                # the floor before arming: the slider flew above the guard band and comes
                # back down (a hop of the take-off driven by the drive input)
                self._retract(k, f"gap {h:.0f} nm at or below the minimum flying height "
                                 f"{self._floor:.0f} nm before the guard armed (take-off)",
                              near_contact=True)
                return
            # a gap the supervisor's park drive holds up is not a flight: it does not arm
            self._above = (self._above + 1 if (h > self._guard and not contact
                                               and not self.latched) else 0)
            if self._above > 0:
                self._seen = True
            if self._above >= self._arm_n:
                self.armed_sample = k
            return
        if self.min_gap_armed_nm is None or h < self.min_gap_armed_nm:
            self.min_gap_armed_nm = h
        if contact:
            self.contact_samples_armed += 1
            self._reloadable = False
            if self.state != CONTACT:
                self._retract(k, "touch-down")
                self._to(k, CONTACT, f"touch-down while armed (gap {h:.0f} nm)")
            return
        if self.latched and self.state != RELOADING:
            return
        if h <= self._floor:
            self._retract(k, f"gap {h:.0f} nm at or below the minimum flying height "
                             f"{self._floor:.0f} nm", near_contact=True)
            return
        fall = h_prev - h  # nm per sample (the noise-free gap: no filtering needed)
        if fall > 0.0 and h < self._ttc_n * fall:
            self._fast += 1
            if self._fast >= self.config.guard_debounce_samples:
                self._retract(k, f"gap {h:.0f} nm falling {fall:.0f} nm per sample: time to "
                                 f"contact {h / fall:.1f} samples", near_contact=True)
                return
        else:
            self._fast = 0
        if h < self._guard:
            self._below += 1
            if self._below >= self.config.guard_debounce_samples:
                self._retract(k, f"gap {h:.0f} nm below the guard {self._guard:.0f} nm for "
                                 f"{self._below} samples", near_contact=True)
            elif self._below == 1:
                self.guard_dips += 1
                self._degrade(k, f"near-contact dip: gap {h:.0f} nm")
                self._dips += 1
                if self._dips >= self.config.guard_dips_to_retract:
                    self._retract(k, f"{self._dips} near-contact dips: the loop pushes the head "
                                     "down", near_contact=True)
            else:
                self._event = True
        else:
            self._below = 0

    def _ramp_step(self, k: int, last: float) -> float:
        target = self.config.park_drive_nm
        d = target - last
        r = self._ramp
        u = target if -r <= d <= r else last + (r if d > 0 else -r)
        self.applied_nm = u
        if u == target:
            if self.safe_sample is None:
                self.safe_sample = k
            if self.state == RETRACTING:
                self._parked_k = k
                self._to(k, PARKED, f"park drive {target:.0f} nm reached")
        return u

    def _reload_step(self, k: int, drive_nm: Optional[float], last: float,
                     gap_nm: Optional[float] = None) -> float:
        """Reload: cross-fade from the park drive to the drive input, limits still on."""
        if drive_nm is None or not math.isfinite(drive_nm):
            self.drive_missing_samples += 1
            self._retract(k, "no valid drive during the reload")
            return self._ramp_step(k, last)
        drive_nm = self._takeoff_limit(drive_nm, gap_nm)
        n = self._reload_n
        self._reload_j += 1
        j = self._reload_j
        park = self.config.park_drive_nm
        u = drive_nm if j >= n else park + (j / n) * (drive_nm - park)
        if u >= self._hi or u <= self._lo:
            self.range_limited_samples += 1
            u = self._hi if u > self._hi else (self._lo if u < self._lo else u)
        du = u - last
        if du > self._slew or du < -self._slew:
            self.slew_limited_samples += 1
            u = last + (self._slew if du > 0 else -self._slew)
        self.applied_nm = u
        if j >= n:
            self.latched = self._reloadable = False
            self._dips = self._limited = self._missing = self._quiet = 0
            self._event = True
            what = ("resume reload" if self._resume_reload
                    else f"reload {self.reloads} of {self.config.max_reloads}")
            self._resume_reload = False
            self._to(k, DEGRADED, f"{what} complete: the drive input applies again")
        return u

    # ------------------------------------------------------------------ report
    def stats(self) -> dict:
        """Counters, the samples of arming / retract / safe state and every transition."""
        ts = self.ts

        def t(k):
            return None if k is None else k * ts

        return {
            "state": self.state,
            "transitions": [{"sample": tr.sample, "t_s": tr.t_s, "from": tr.from_state,
                             "to": tr.to_state, "reason": tr.reason} for tr in self.transitions],
            "armed_time_s": t(self.armed_sample),
            "retract_time_s": t(self.retract_sample),
            "safe_state_time_s": t(self.safe_sample),
            "range_limited_samples": self.range_limited_samples,
            "slew_limited_samples": self.slew_limited_samples,
            "takeoff_limited_samples": self.takeoff_limited_samples,
            "drive_missing_samples": self.drive_missing_samples,
            "guard_dips": self.guard_dips,
            "reloads": self.reloads,
            "contact_samples_armed": self.contact_samples_armed,
            "min_gap_armed_nm": self.min_gap_armed_nm,
        }

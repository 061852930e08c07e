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
Divergence guard of an adaptive filter loop: watch, freeze, fall back, off.

The guard sees, once per sample of the guarded loop, the norm of the filter's weights, the error
the filter adapts on and whether the drive was saturated. It keeps running baselines (exponential
averages over ``baseline_samples``) and trips when

* the weight norm exceeds ``weight_ratio`` x its baseline and ``weight_floor`` (a weight vector
  growing far beyond anything it converged to: the NLMS step is too large for the loop);
* the error energy, averaged over ``fast_samples``, exceeds ``error_ratio`` x its baseline and
  ``error_floor`` squared (the loop makes its own error grow);
* the drive was saturated for ``saturation_samples`` consecutive samples (counted in any case);
* a weight or the error is not finite.

The baseline comparisons only act once the guard is armed (``settle_samples`` after its start);
before, the weight norm is compared to ``weight_floor`` alone; saturation and non-finite values
act at once. The owner of the guard then

1. ``freeze``: stops adapting and restores its last good weights (the older of two snapshots
   taken every ``snapshot_samples`` while healthy, so the copy predates the divergence);
2. ``recovered``: if ``recover_samples`` later the error energy is back under its threshold and
   the drive is not saturated, it keeps driving with the frozen weights (adaptation stays off
   until a reset: a loop that diverged once would diverge again);
3. ``disable``: otherwise - or at once if the drive saturates again while frozen - the adaptive
   loop is switched off for good (the owner says what that means: for the inverse controller, its
   drive ramps to 0 and the head is left to the compensator loop).

Every action is an :class:`GuardEvent` (sample, action, reason) in :attr:`DivergenceGuard.events`
and the numeric :attr:`DivergenceGuard.state` (:data:`GUARD_CODES`) is available per sample. No
randomness and no clock: the same inputs give the same events in both backends.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional

import numpy as np
from scipy.linalg import blas

from nfodd_common.kernels import njit
from nfodd_common.state import StateLayout, as_record

_ddot = blas.ddot

#: Guard states and their numeric codes (for a per-sample or diagnostics output).
OK, FROZEN, OFF = "ok", "frozen", "off"
GUARD_CODES = {OK: 0.0, FROZEN: 1.0, OFF: 2.0}

#: Actions the owner of a guard takes.
FREEZE, RECOVERED, DISABLE = "freeze", "recovered", "disable"
#: The first record of a guard's event topic: its state at the start (not an action).
INITIAL = "initial"
#: The owner's loop was reset (its service) while the guard was frozen or off: it starts over.
RESET = "reset"
#: The guard's state after each action (the ``state`` of a recorded nfodd_interfaces/GuardEvent).
STATE_AFTER = {INITIAL: OK, FREEZE: FROZEN, RECOVERED: FROZEN, DISABLE: OFF, RESET: OK}


class GuardEvent(NamedTuple):
    """One guard action: the sample it was taken at, what and why."""

    sample: int
    action: str
    reason: str


#: A guard's state (:func:`guard_step`).
GUARD_STATE = StateLayout("guard state", {
    "state": "0 ok, 1 frozen, 2 off", "start": "first watched sample (-1: none yet)",
    "w_base": "weight-norm baseline", "e_base": "error-energy baseline",
    "e_base_set": "1: the error-energy baseline is set", "e_fast": "fast error energy",
    "sat_run": "consecutive saturated samples", "trip": "trip sample (-1: none)",
    "peak_w": "largest weight norm / threshold while armed",
    "peak_e": "largest error energy / threshold while armed",
    "pay": "the value the last action's reason quotes"})
#: A guard's parameters.
GUARD_PARAMS = StateLayout("guard parameters", {
    "enabled": "1: the guard watches", "settle": "settle_samples",
    "a_slow": "1 / baseline_samples", "a_fast": "1 / fast_samples",
    "w_ratio": "weight_ratio", "w_floor": "weight_floor", "e_ratio": "error_ratio",
    "e_floor": "error_floor", "sat": "saturation_samples", "recover": "recover_samples",
    "snap": "snapshot_samples"})
_GS, _GP = GUARD_STATE.dtype, GUARD_PARAMS.dtype
#: What :func:`guard_step` found: nothing, a snapshot due, or the action and its reason.
R_NONE, R_SNAP = 0, 1
R_TRIP_NONFINITE, R_TRIP_SAT, R_TRIP_WEIGHT, R_TRIP_ERROR, R_TRIP_FLOOR = 2, 3, 4, 5, 6
R_DIS_NONFINITE, R_DIS_SAT, R_DIS_NORECOVER, R_RECOVERED = 7, 8, 9, 10
_STATE_OF_CODE = {0.0: OK, 1.0: FROZEN, 2.0: OFF}


@njit
def _max(a, b):
    """Return Python's ``max(a, b)``: a unless b is larger."""
    return b if b > a else a


@njit
def guard_error_threshold(gs, gp):
    """Return the error-energy threshold: error_ratio x max(baseline, error_floor^2)."""
    s = as_record(gs, _GS)
    p = as_record(gp, _GP)
    base = s.e_base if s.e_base_set != 0.0 else 0.0
    return p.e_ratio * _max(base, p.e_floor * p.e_floor)


@njit
def guard_observe(gs, gp, error):
    """Feed the error of an unguarded sample to the baselines (while ok)."""
    s = as_record(gs, _GS)
    p = as_record(gp, _GP)
    if s.state == 0.0 and math.isfinite(error):
        e2 = error * error
        s.e_fast += (e2 - s.e_fast) * p.a_fast
        if s.e_base_set == 0.0:
            s.e_base = e2
            s.e_base_set = 1.0
        else:
            s.e_base += (e2 - s.e_base) * p.a_slow


@njit
def _guard_trip(gs, k, code):
    s = as_record(gs, _GS)
    s.trip = k
    s.sat_run = 0.0  # saturation on the last good weights counts afresh
    s.state = 1.0
    return code


@njit
def guard_step(gs, gp, k, weight_norm, error, saturated):
    """
    Watch sample k (the arithmetic of :meth:`DivergenceGuard.step`); return an R_* code.

    The state changes are made here (the state code included); the owner records the event
    (its reason quotes ``s.pay``) or, on R_SNAP, keeps a fallback snapshot.
    """
    s = as_record(gs, _GS)
    p = as_record(gp, _GP)
    if p.enabled == 0.0 or s.state == 2.0:
        return R_NONE
    if s.start < 0.0:
        s.start = k
    s.sat_run = s.sat_run + 1.0 if saturated else 0.0
    finite = math.isfinite(weight_norm) and math.isfinite(error)
    e2 = error * error if finite else math.inf
    if s.state == 1.0:
        e2c = 1e300 if 1e300 < e2 else e2
        s.e_fast += (e2c - s.e_fast) * p.a_fast
        if not finite:
            s.state = 2.0
            return R_DIS_NONFINITE
        if s.sat_run >= p.sat:
            s.pay = s.sat_run
            s.state = 2.0
            return R_DIS_SAT
        if s.trip >= 0.0 and k - int(s.trip) >= p.recover:
            thr = guard_error_threshold(gs, gp)
            s.pay = thr
            if s.e_fast > thr:
                s.state = 2.0
                return R_DIS_NORECOVER
            s.trip = -1.0
            return R_RECOVERED
        return R_NONE
    if not finite:
        return _guard_trip(gs, k, R_TRIP_NONFINITE)
    if s.sat_run >= p.sat:
        s.pay = s.sat_run
        return _guard_trip(gs, k, R_TRIP_SAT)
    s.e_fast += (e2 - s.e_fast) * p.a_fast
    start = int(s.start)
    if k - start >= p.settle:
        w_thr = _max(p.w_ratio * s.w_base, p.w_floor)
        e_thr = guard_error_threshold(gs, gp)
        s.peak_w = _max(s.peak_w, weight_norm / w_thr)
        s.peak_e = _max(s.peak_e, s.e_fast / e_thr)
        if weight_norm > w_thr:
            s.pay = w_thr
            return _guard_trip(gs, k, R_TRIP_WEIGHT)
        if s.e_fast > e_thr:
            s.pay = e_thr
            return _guard_trip(gs, k, R_TRIP_ERROR)
    elif weight_norm > p.w_floor:
        # not armed yet (no baseline): the floor alone
        return _guard_trip(gs, k, R_TRIP_FLOOR)
    # healthy: update the baselines; the owner keeps the fallback snapshots
    s.w_base += (weight_norm - s.w_base) * p.a_slow
    if s.e_base_set == 0.0:
        s.e_base = e2
        s.e_base_set = 1.0
    else:
        s.e_base += (e2 - s.e_base) * p.a_slow
    if (k - start) % int(p.snap) == 0:
        return R_SNAP
    return R_NONE


@njit
def guard_code(gs):
    """Return the guard's state code: 0 ok, 1 frozen, 2 off."""
    return as_record(gs, _GS).state


@njit
def guard_snapshot_due(gs, gp, k):
    """Return True if :func:`guard_step` of sample k keeps a fallback snapshot (while ok)."""
    s = as_record(gs, _GS)
    p = as_record(gp, _GP)
    return p.enabled != 0.0 and s.state == 0.0 and (
        s.start < 0.0 or (k - int(s.start)) % int(p.snap) == 0)


class DivergenceGuard:
    """
    Weight-norm, error-energy and saturation watchdogs of one adaptive loop.

    The per-sample arithmetic is :func:`guard_step` on the packed state ``gs`` and parameters
    ``gp`` (the owner's compiled kernel may call it directly); this class keeps the events,
    their reasons and the fallback snapshots.
    """

    def __init__(self, *, settle_samples: int, baseline_samples: int, fast_samples: int,
                 weight_ratio: float, weight_floor: float, error_ratio: float,
                 error_floor: float, saturation_samples: int, recover_samples: int,
                 snapshot_samples: int = 100, enabled: bool = True):
        self.enabled = bool(enabled)
        self.settle_samples = int(settle_samples)
        self._a_slow = 1.0 / max(1, int(baseline_samples))
        self._a_fast = 1.0 / max(1, int(fast_samples))
        self.weight_ratio = float(weight_ratio)
        self.weight_floor = float(weight_floor)
        self.error_ratio = float(error_ratio)
        self.error_floor = float(error_floor)
        self.saturation_samples = int(saturation_samples)
        self.recover_samples = int(recover_samples)
        self.snapshot_samples = max(1, int(snapshot_samples))
        self.gp = GUARD_PARAMS.zeros()
        p = GUARD_PARAMS.record(self.gp)
        p["enabled"], p["settle"] = self.enabled, self.settle_samples
        p["a_slow"], p["a_fast"] = self._a_slow, self._a_fast
        p["w_ratio"], p["w_floor"] = self.weight_ratio, self.weight_floor
        p["e_ratio"], p["e_floor"] = self.error_ratio, self.error_floor
        p["sat"], p["recover"] = float(self.saturation_samples), self.recover_samples
        p["snap"] = self.snapshot_samples
        self.gs = GUARD_STATE.zeros()
        self.events: list[GuardEvent] = []
        self.reset()

    @property
    def _s(self):
        """Return the state record over ``gs`` (the owner may rebind it to its buffer)."""
        return GUARD_STATE.record(self.gs)

    def set_fallbacks(self, good: list) -> None:
        """Replace the fallback snapshots: up to two (sample, payload), oldest first."""
        self._good = list(good)

    def reset(self) -> None:
        """Back to ok and unarmed, baselines and snapshots forgotten (events are kept)."""
        self.gs[:] = 0.0
        self._s["start"] = -1.0
        self._s["trip"] = -1.0
        self._good: list = []  # up to two (sample, payload) snapshots, oldest first

    def rewatch(self) -> None:
        """
        Watch again as from a start (if ok), the error-energy baseline seeded again.

        Unarmed until ``settle_samples`` after the next watched sample, the baseline seeded
        from that sample. For a loop that goes on after a gap in its samples (a live
        session's resume): the error energy right after it is the loop settling again, not a
        divergence. The weight-norm baseline, the fallback snapshots and the events are kept;
        a frozen or off guard stays so.
        """
        s = self._s
        if s["state"] != 0.0:
            return
        s["start"] = -1.0
        s["e_base_set"] = s["e_fast"] = s["sat_run"] = 0.0

    # ------------------------------------------------------------------ queries
    @property
    def state(self) -> str:
        """Return the state name (OK, FROZEN, OFF)."""
        return _STATE_OF_CODE[self._s["state"]]

    @state.setter
    def state(self, value: str) -> None:
        self._s["state"] = GUARD_CODES[value]

    @property
    def code(self) -> float:
        """Return the numeric state (0 ok, 1 frozen, 2 off)."""
        return float(self._s["state"])

    @property
    def peak_weight_ratio(self) -> float:
        """Return the largest weight norm / threshold seen while armed."""
        return float(self._s["peak_w"])

    @property
    def peak_error_ratio(self) -> float:
        """Return the largest error energy / threshold seen while armed."""
        return float(self._s["peak_e"])

    @property
    def adapting_allowed(self) -> bool:
        """Return False once the guard froze the loop."""
        return self._s["state"] == 0.0

    def armed(self, k: int) -> bool:
        """Return True once ``settle_samples`` passed since the guard started watching."""
        start = self._s["start"]
        return start >= 0.0 and k - int(start) >= self.settle_samples

    def snapshot_due(self, k: int) -> bool:
        """Return True if :meth:`step` of sample k keeps a fallback snapshot (while ok)."""
        start = self._s["start"]
        return self.enabled and self._s["state"] == 0.0 and (
            start < 0.0 or (k - int(start)) % self.snapshot_samples == 0)

    def last_good(self):
        """Return the payload to fall back to (the older snapshot), or None."""
        return self._good[0][1] if self._good else None

    # ------------------------------------------------------------------ per sample
    def observe_error(self, error: float) -> None:
        """Feed the error of a sample the loop is not guarded at (baseline only, while ok)."""
        guard_observe(self.gs, self.gp, float(error))

    def _error_threshold(self) -> float:
        return guard_error_threshold(self.gs, self.gp)

    def step(self, k: int, weight_norm: float, error: float, saturated: bool,
             snapshot=None) -> Optional[GuardEvent]:
        """
        Watch sample k of the guarded loop; returns the action to take now, or None.

        ``snapshot`` is a zero-argument callable returning a copy of the weights to keep as
        a fallback; it is called every ``snapshot_samples`` samples while the loop is healthy.
        """
        code = guard_step(self.gs, self.gp, int(k), float(weight_norm), float(error),
                          bool(saturated))
        return self.handle(code, k, weight_norm, snapshot)

    def handle(self, code: int, k: int, weight_norm: float, snapshot=None
               ) -> Optional[GuardEvent]:
        """Record the outcome ``code`` of :func:`guard_step` for sample k (event or snapshot)."""
        if code == R_NONE:
            return None
        if code == R_SNAP:
            if snapshot is not None:
                self._good.append((k, snapshot()))
                if len(self._good) > 2:
                    del self._good[0]
            return None
        gs = self._s
        pay = float(gs["pay"])
        e_fast = float(gs["e_fast"])
        if code == R_DIS_NONFINITE:
            return self._act(k, DISABLE, "non-finite weights or error while frozen")
        if code == R_DIS_SAT:
            return self._act(k, DISABLE, f"drive saturated for {int(pay)} samples "
                             "on the last good weights")
        if code == R_DIS_NORECOVER:
            return self._act(k, DISABLE, (
                f"no recovery within {self.recover_samples} samples: error energy "
                f"{e_fast:.4g} > {pay:.4g}"))
        if code == R_RECOVERED:
            return self._act(k, RECOVERED, (
                f"error energy {e_fast:.4g} <= {pay:.4g} on the last good "
                "weights; adaptation stays frozen"))
        if code == R_TRIP_NONFINITE:
            reason = "non-finite weights or error"
        elif code == R_TRIP_SAT:
            reason = f"drive saturated for {int(pay)} consecutive samples"
        elif code == R_TRIP_WEIGHT:
            reason = (f"weight norm {weight_norm:.4g} > {pay:.4g} "
                      f"({self.weight_ratio:g} x baseline {float(gs['w_base']):.4g})")
        elif code == R_TRIP_ERROR:
            reason = (f"error energy {e_fast:.4g} > {pay:.4g} "
                      f"({self.error_ratio:g} x baseline)")
        else:
            reason = (f"weight norm {weight_norm:.4g} > floor "
                      f"{self.weight_floor:.4g} while settling")
        good = f"last good weights of sample {self._good[0][0]}" if self._good else \
            "no good weights yet: zero weights"
        return self._act(k, FREEZE, f"{reason}; adaptation frozen, {good}")

    def _act(self, k: int, action: str, reason: str) -> GuardEvent:
        if action == DISABLE:
            self._s["state"] = 2.0
        ev = GuardEvent(int(k), action, reason)
        self.events.append(ev)
        return ev

    def force(self, k: int, action: str, reason: str) -> GuardEvent:
        """Record an action the owner took itself (a reset or a sensor fault), with its reason."""
        if action == FREEZE:
            self._s["trip"] = k
            self._s["state"] = 1.0
        return self._act(k, action, reason)


def carry_over(old: Optional["DivergenceGuard"], new: "DivergenceGuard", k: int,
               what: str) -> None:
    """
    Give a reset loop's new guard the old one's events; record the reset if it was not ok.

    A reset (the ``reset_controller`` / ``reset_model`` service) starts the guard over. If the
    old guard was frozen or off, a :data:`RESET` action at sample ``k`` (the first sample under
    the new guard) says so, so the recorded state (``/nfodd/aic/*_guard``) follows the loop's.
    """
    if old is None:
        return
    new.events = old.events
    if old.state != OK:
        new._act(k, RESET, f"{what} reset while the guard was {old.state}: the guard starts "
                 "over")


def initial_record(enabled: bool) -> tuple:
    """
    Return the first record of a guard's event topic: (0, INITIAL, OK, whether it watches).

    A record is (sample, action, state after the action, reason): what the nodes publish as
    nfodd_interfaces/GuardEvent and the in-process runner keeps, so both backends' bags agree.
    """
    why = "divergence guard on" if enabled else "divergence guard off (guard_enabled false)"
    return (0, INITIAL, OK, why)


def action_record(ev: GuardEvent) -> tuple:
    """Return the record of one action: (sample, action, state after it, reason)."""
    return (int(ev.sample), ev.action, STATE_AFTER[ev.action], ev.reason)


def weight_norm(w: np.ndarray) -> float:
    """Euclidean norm of a weight vector (one BLAS call)."""
    return math.sqrt(_ddot(w, w))

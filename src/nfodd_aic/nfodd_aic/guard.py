"""
Divergence guard of an adaptive filter loop (issue 9, section 2): watch, freeze, fall back, off.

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

_ddot = blas.ddot

#: Guard states and their numeric codes (for a per-sample or diagnostics output).
OK, FROZEN, OFF = "ok", "frozen", "off"
GUARD_CODES = {OK: 0.0, FROZEN: 1.0, OFF: 2.0}

#: Actions the owner of a guard takes.
FREEZE, RECOVERED, DISABLE = "freeze", "recovered", "disable"
#: The first record of a guard's event topic: its state at the start (not an action).
INITIAL = "initial"
#: The guard's state after each action (the ``state`` of a recorded nfodd_interfaces/GuardEvent).
STATE_AFTER = {INITIAL: OK, FREEZE: FROZEN, RECOVERED: FROZEN, DISABLE: OFF}


class GuardEvent(NamedTuple):
    """One guard action: the sample it was taken at, what and why."""

    sample: int
    action: str
    reason: str


class DivergenceGuard:
    """Weight-norm, error-energy and saturation watchdogs of one adaptive loop."""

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
        self.events: list[GuardEvent] = []
        self.reset()

    def reset(self) -> None:
        """Back to ok and unarmed, baselines and snapshots forgotten (events are kept)."""
        self.state = OK
        self._start: Optional[int] = None
        self._w_base = 0.0
        self._e_base: Optional[float] = None
        self._e_fast = 0.0
        self._sat_run = 0
        self._trip_sample: Optional[int] = None
        self._good: list = []  # up to two (sample, payload) snapshots, oldest first
        self.peak_weight_ratio = 0.0
        self.peak_error_ratio = 0.0

    # ------------------------------------------------------------------ queries
    @property
    def code(self) -> float:
        """Return the numeric state (0 ok, 1 frozen, 2 off)."""
        return GUARD_CODES[self.state]

    @property
    def adapting_allowed(self) -> bool:
        """Return False once the guard froze the loop."""
        return self.state == OK

    def armed(self, k: int) -> bool:
        """Return True once ``settle_samples`` passed since the guard started watching."""
        return self._start is not None and k - self._start >= self.settle_samples

    def snapshot_due(self, k: int) -> bool:
        """Return True if :meth:`step` of sample k keeps a fallback snapshot (while ok)."""
        return self.enabled and self.state == OK and (
            self._start is None or (k - self._start) % self.snapshot_samples == 0)

    def last_good(self):
        """Return the payload to fall back to (the older snapshot), or None."""
        return self._good[0][1] if self._good else None

    # ------------------------------------------------------------------ per sample
    def observe_error(self, error: float) -> None:
        """Feed the error of a sample the loop is not guarded at (baseline only, while ok)."""
        if self.state == OK and math.isfinite(error):
            self._track_error(error * error)

    def _track_error(self, e2: float) -> None:
        self._e_fast += (e2 - self._e_fast) * self._a_fast
        if self._e_base is None:
            self._e_base = e2
        else:
            self._e_base += (e2 - self._e_base) * self._a_slow

    def _error_threshold(self) -> float:
        base = self._e_base if self._e_base is not None else 0.0
        return self.error_ratio * max(base, self.error_floor * self.error_floor)

    def step(self, k: int, weight_norm: float, error: float, saturated: bool,
             snapshot=None) -> Optional[GuardEvent]:
        """
        Watch sample k of the guarded loop; returns the action to take now, or None.

        ``snapshot`` is a zero-argument callable returning a copy of the weights to keep as
        a fallback; it is called every ``snapshot_samples`` samples while the loop is healthy.
        """
        if not self.enabled or self.state == OFF:
            return None
        if self._start is None:
            self._start = k
        self._sat_run = self._sat_run + 1 if saturated else 0
        finite = math.isfinite(weight_norm) and math.isfinite(error)
        e2 = error * error if finite else math.inf
        if self.state == FROZEN:
            self._e_fast += (min(e2, 1e300) - self._e_fast) * self._a_fast
            if not finite:
                return self._act(k, DISABLE, "non-finite weights or error while frozen")
            if self._sat_run >= self.saturation_samples:
                return self._act(k, DISABLE, f"drive saturated for {self._sat_run} samples "
                                 "on the last good weights")
            if self._trip_sample is not None and k - self._trip_sample >= self.recover_samples:
                thr = self._error_threshold()
                if self._e_fast > thr:
                    return self._act(k, DISABLE, (
                        f"no recovery within {self.recover_samples} samples: error energy "
                        f"{self._e_fast:.4g} > {thr:.4g}"))
                self._trip_sample = None
                return self._act(k, RECOVERED, (
                    f"error energy {self._e_fast:.4g} <= {thr:.4g} on the last good "
                    "weights; adaptation stays frozen"))
            return None
        if not finite:
            return self._trip(k, "non-finite weights or error")
        if self._sat_run >= self.saturation_samples:
            return self._trip(k, f"drive saturated for {self._sat_run} consecutive samples")
        self._e_fast += (e2 - self._e_fast) * self._a_fast
        if self.armed(k):
            w_thr = max(self.weight_ratio * self._w_base, self.weight_floor)
            e_thr = self._error_threshold()
            self.peak_weight_ratio = max(self.peak_weight_ratio, weight_norm / w_thr)
            self.peak_error_ratio = max(self.peak_error_ratio, self._e_fast / e_thr)
            if weight_norm > w_thr:
                return self._trip(k, f"weight norm {weight_norm:.4g} > {w_thr:.4g} "
                                  f"({self.weight_ratio:g} x baseline {self._w_base:.4g})")
            if self._e_fast > e_thr:
                return self._trip(k, f"error energy {self._e_fast:.4g} > {e_thr:.4g} "
                                  f"({self.error_ratio:g} x baseline)")
        elif weight_norm > self.weight_floor:
            # not armed yet (no baseline): the floor alone
            return self._trip(k, f"weight norm {weight_norm:.4g} > floor "
                              f"{self.weight_floor:.4g} while settling")
        # healthy: update the baselines, keep the fallback snapshots
        self._w_base += (weight_norm - self._w_base) * self._a_slow
        if self._e_base is None:
            self._e_base = e2
        else:
            self._e_base += (e2 - self._e_base) * self._a_slow
        if snapshot is not None and (k - self._start) % self.snapshot_samples == 0:
            self._good.append((k, snapshot()))
            if len(self._good) > 2:
                del self._good[0]
        return None

    def _trip(self, k: int, reason: str) -> GuardEvent:
        self._trip_sample = k
        self._sat_run = 0  # saturation on the last good weights counts afresh
        self.state = FROZEN
        good = f"last good weights of sample {self._good[0][0]}" if self._good else \
            "no good weights yet: zero weights"
        return self._act(k, FREEZE, f"{reason}; adaptation frozen, {good}")

    def _act(self, k: int, action: str, reason: str) -> GuardEvent:
        if action == DISABLE:
            self.state = OFF
        ev = GuardEvent(int(k), action, reason)
        self.events.append(ev)
        return ev

    def force(self, k: int, action: str, reason: str) -> GuardEvent:
        """Record an action the owner took itself (a reset or a sensor fault), with its reason."""
        if action == FREEZE:
            self._trip_sample = k
            self.state = FROZEN
        return self._act(k, action, reason)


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

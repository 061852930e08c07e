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
Adaptive plant model P_hat(z): a 100-tap FIR identified by NLMS (paper section 3.1, eq. 40-41).

The modeler sees the drive u(k) that the D/A applied at sample k and the measured slider
displacement d(k) = y(k) + n(k) (eq. 4) and adapts P_hat to minimise e(k) = d(k) - y_hat(k)
(eq. 10). It identifies from the training signal first and keeps adapting during control
(section 3.2: "adaptation is still active").

Both u and d pass through the same DC blocker before the NLMS. Filtering input and output of an
LTI plant by the same filter leaves the plant unchanged, but it keeps the large constant parts
of d (the ~1.6 um the slider flies above the disk) and of u (the drive that sets the mean flying
height) out of the FIR, which has no bias tap and would otherwise bend its weights to fit an
offset that is a disturbance, not plant dynamics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from nfodd_common import constants as C
from nfodd_common.constants import (AIC_UNIT_NM, MODEL_COPY_PERIOD_SAMPLES, MODEL_TAPS,
                                    NLMS_ALPHA, NLMS_GAMMA)
from nfodd_common.kernels import dot, njit, pack_arrays, packed_field, view1, view2
from nfodd_common.params import param

from . import guard as G
from .nlms import NlmsFilter, TapDelayLine, nlms_apply, tdl_push


@dataclass
class ModelerConfig:
    """Adaptive modeler parameters (section 4: 100 weights, alpha 0.004, gamma 1)."""

    model_taps: int = param(
        MODEL_TAPS, "FIR length of the plant model P_hat (section 4: 100); at most "
        "MODEL_TAPS (100): the controller's filtered-x path holds a 100-tap model copy (a "
        "shorter model is that copy with zero tail taps)", 1, MODEL_TAPS, read_only=True)
    model_alpha: float = param(
        NLMS_ALPHA, "NLMS step numerator alpha of eq. 41 for P_hat", 0.0, 2.0)
    model_gamma: float = param(NLMS_GAMMA, "NLMS regulariser gamma of eq. 41 (um^2)", 0.0, 1.0e6)
    dc_block_hz: float = param(
        1.0, "corner of the DC blocker applied to u and d before the NLMS (Hz); 0 = off",
        0.0, 100.0)
    copy_period_samples: int = param(
        MODEL_COPY_PERIOD_SAMPLES,
        "a weight snapshot for the controller's model copy every N samples",
        1, 100000, read_only=True)
    guard_enabled: bool = param(
        True, "divergence guard of P_hat: freeze on the last good snapshot when the weights or "
        "the modelling error run away")
    guard_settle_s: float = param(
        1.0, "guard: its weight and error watchdogs arm this long after the first sample (s)",
        0.0, 3600.0)
    guard_baseline_s: float = param(
        0.5, "guard: time constant of the baselines of |P_hat| and the error energy (s)",
        1.0e-3, 3600.0)
    guard_fast_samples: int = param(
        20, "guard: averaging length of the error energy compared to its baseline (samples)",
        1, 100000)
    guard_weight_ratio: float = param(
        10.0, "guard: trip when |P_hat| exceeds this x its baseline (and the floor)", 1.5, 1.0e6)
    guard_weight_floor: float = param(
        1.0, "guard: |P_hat| below this never trips (um/um); the shipped runs converge to "
        "~0.13", 1.0e-6, 1.0e6)
    guard_error_ratio: float = param(
        100.0, "guard: trip when the error energy exceeds this x its baseline (and the floor "
        "squared)", 1.5, 1.0e9)
    guard_error_floor_nm: float = param(
        500.0, "guard: a modelling error rms below this never trips (nm)", 1.0, 1.0e6)
    guard_recover_samples: int = param(
        2000, "guard: samples on the last good weights before P_hat stays frozen for good",
        1, 10000000)


@njit
def dc_block(hp, x):
    """y(k) = x(k) - x(k-1) + r y(k-1); ``hp`` = (r, x1, y1) in place; r < 0: off (y = x)."""
    if hp[0] < 0.0:
        return x
    y = x - hp[1] + hp[0] * hp[2]
    hp[1] = x
    hp[2] = y
    return y


@njit
def modeler_step(hp, buf, st, w, u_um, d_um, valid, adapt, alpha, gamma, min_den):
    """
    One sample of P_hat (:meth:`AdaptiveModeler.step` before its guard); returns e(k) in um.

    ``hp`` rows: the DC blockers of u and d (:func:`dc_block`); ``buf``/``st``: the drive's
    tap-delay line (:func:`tdl_push`); ``w``: the weights, adapted in place if ``adapt``.
    An invalid sample bridges d by the prediction (e = 0, no adaptation).
    """
    p = tdl_push(buf, st, dc_block(hp[0], u_um))
    X = buf[p:p + w.size]
    if not valid:
        hp[1, 2] = dot(X, w)
        return 0.0
    d = dc_block(hp[1], d_um)
    e = d - dot(X, w)
    if adapt:
        nlms_apply(w, X, e, st[1], alpha, gamma, min_den)
    return e


@njit
def modeler_guarded(A, k, u_um, d_um, valid, adapting, alpha, gamma, min_den):
    """
    One sample of P_hat with its guard (:func:`modeler_step`, then :func:`guard.guard_step`).

    ``A``: the modeler's packed buffer (DC blockers, tap-delay line, weights, the guard's
    state and parameters). Adapts only while ``adapting`` and the guard is ok; a valid sample
    is watched by the guard. Returns (e(k) in um, the guard's R_* code, the weight norm).
    """
    hp, buf, st, w = view2(A, 0), view1(A, 1), view1(A, 2), view1(A, 3)
    gs, gp = view1(A, 4), view1(A, 5)
    e = modeler_step(hp, buf, st, w, u_um, d_um, valid,
                     valid and adapting and gs[G.S_STATE] == 0.0, alpha, gamma, min_den)
    if not valid:
        return e, G.R_NONE, 0.0
    wn = math.sqrt(dot(w, w))
    return e, G.guard_step(gs, gp, k, wn, e, False), wn


#: Layout of the modeler's packed counters: the last sample, the held samples still to come
#: after a supervisor override, the held and the invalid samples so far, whether it adapts and
#: the last modelling error (nm), and the guard's fallback snapshots kept in the buffer (A_GOOD):
#: how many (0 ... 2) and the sample of each, oldest first.
(M_K, M_HOLD_LEFT, M_HELD, M_INVALID, M_ADAPTING, M_LAST_E, M_GOOD_N, M_GOOD_K0,
 M_GOOD_K1) = range(9)
#: Index of the guard's two fallback snapshots (rows, oldest first) in the modeler's buffer.
A_GOOD = 8
#: Layout of the modeler's packed constants (its buffer's last array).
(MK_ALPHA, MK_GAMMA, MK_MIN_DEN, MK_TAPS, MK_COPY_PERIOD) = range(5)
#: Bits of the ``flags`` argument of :func:`modeler_sample`.
(MF_VALID, MF_OVERRIDDEN, MF_ADAPTING) = (1, 2, 4)


@njit
def modeler_sample(A, u_um, d_um, flags):
    """
    Run one sample of :meth:`AdaptiveModeler.step` (``A``: its packed buffer).

    ``flags``: the MF_* bits (valid, overridden, adapting); the NLMS constants, the taps and
    the copy period are the buffer's packed constants (MK_*): few arguments, each costs its
    conversion on every call.

    The bridging of supervisor-held samples (``overridden``: this sample and the ``taps``
    after the override ends) and the counters, then :func:`modeler_guarded`. Returns (e(k) in
    um, the guard's R_* code, the weight norm, k, whether a weight snapshot is due after k).
    """
    kc = view1(A, 7)
    alpha, gamma, min_den = kc[MK_ALPHA], kc[MK_GAMMA], kc[MK_MIN_DEN]
    taps, copy_period = int(kc[MK_TAPS]), int(kc[MK_COPY_PERIOD])
    valid, overridden = (flags & MF_VALID) != 0, (flags & MF_OVERRIDDEN) != 0
    adapting = (flags & MF_ADAPTING) != 0
    M = view1(A, 6)
    k = int(M[M_K]) + 1
    M[M_K] = k
    if overridden:
        M[M_HOLD_LEFT] = taps + 1
    if M[M_HOLD_LEFT] != 0.0:
        M[M_HOLD_LEFT] -= 1.0
        M[M_HELD] += 1.0
        valid = False
    elif not valid:
        M[M_INVALID] += 1.0
    e, code, wn = modeler_guarded(A, k, u_um, d_um, valid, adapting, alpha, gamma, min_den)
    return e, code, wn, k, (k + 1) % copy_period == 0


@njit
def modeler_fast(A, drive_nm, slider_meas_nm, flags):
    """
    Compute sample k of :meth:`AdaptiveModeler.step` (all of it but the guard's Python part).

    ``flags``: MF_VALID / MF_OVERRIDDEN (the adapting bit is the buffer's, M_ADAPTING).
    The guard's fallback snapshot (R_SNAP) is kept here, in the buffer (A_GOOD, as
    :meth:`DivergenceGuard.handle` keeps it: the last two, oldest first). Returns (e(k) in nm,
    the guard's R_* code, the weight norm, k, whether a weight snapshot is due after k); a
    code (a guard action) or a snapshot is the owner's to handle (:meth:`_after`).
    """
    M = view1(A, 6)
    if M[M_ADAPTING] != 0.0:
        flags |= MF_ADAPTING
    e, code, wn, k, snap = modeler_sample(A, drive_nm / AIC_UNIT_NM,
                                          slider_meas_nm / AIC_UNIT_NM, flags)
    if code == G.R_SNAP:
        good = view2(A, A_GOOD)
        w = view1(A, 3)
        n = int(M[M_GOOD_N])
        if n == 2:
            good[0, :] = good[1, :]
            M[M_GOOD_K0] = M[M_GOOD_K1]
            n = 1
        good[n, :] = w
        M[M_GOOD_K0 + n] = k
        M[M_GOOD_N] = n + 1
        code = G.R_NONE
    e_nm = e * AIC_UNIT_NM
    M[M_LAST_E] = e_nm
    return e_nm, code, wn, k, snap


class _DcBlocker:
    """y(k) = x(k) - x(k-1) + r y(k-1), a first-order high-pass with its zero at DC."""

    __slots__ = ("hp",)

    def __init__(self, corner_hz: float, ts: float, hp: Optional[np.ndarray] = None):
        #: packed (r, x1, y1) of :func:`dc_block` (r = -1: off)
        self.hp = np.zeros(3) if hp is None else hp
        self.hp[:] = (float(np.exp(-2.0 * np.pi * corner_hz * ts)) if corner_hz > 0 else -1.0,
                      0.0, 0.0)

    @property
    def r(self) -> Optional[float]:
        return float(self.hp[0]) if self.hp[0] >= 0.0 else None

    @property
    def y1(self) -> float:
        return float(self.hp[2])

    @y1.setter
    def y1(self, value: float) -> None:
        self.hp[2] = value

    def __call__(self, x: float) -> float:
        return dc_block(self.hp, float(x))


#: After a live session's resume the model is held (not adapted) this long from the first
#: flown sample while the head settles from the reload: the slider's settling is not in the
#: restarted regressor (flying-height defaults, seed 7, sensors restarted 1 s into control:
#: with 0.01 s the model's norm went 0.12 -> 0.19 -> 0.087 and the controller froze on the
#: collapsed copy; with 0.5 s or 1 s no guard action)
RESUME_HOLD_S = 0.5


class AdaptiveModeler:
    """P_hat(z): ``step(drive_nm, slider_meas_nm) -> model_error_nm`` once per sample."""

    k = packed_field("_M", M_K, int, doc="index of the last sample processed")
    _hold_left = packed_field("_M", M_HOLD_LEFT, int)
    held_samples = packed_field("_M", M_HELD, int)
    invalid_samples = packed_field("_M", M_INVALID, int)
    adapting = packed_field("_M", M_ADAPTING, bool, doc="P_hat adapts (while its guard is ok)")
    last_error_nm = packed_field("_M", M_LAST_E, float, doc="e(k) of the last sample (nm)")

    def __init__(self, config: Optional[ModelerConfig] = None, ts: float = 1.0e-4):
        self.config = config or ModelerConfig()
        self._ts = ts
        self.reset()

    def reset(self) -> None:
        """Forget the model (weights to zero) and the signal history."""
        c = self.config
        self.filter = NlmsFilter(c.model_taps, c.model_alpha, c.model_gamma)
        self._tdl = TapDelayLine(c.model_taps)
        self._hp = np.zeros((2, 3))
        self._hp_u = _DcBlocker(c.dc_block_hz, self._ts, self._hp[0])
        self._hp_d = _DcBlocker(c.dc_block_hz, self._ts, self._hp[1])
        self._kargs = None  # set below, with the guard's packed arrays
        self._M = np.zeros(M_GOOD_K1 + 1)  # packed counters (M_*), a view of the buffer below
        self.adapting = True
        self.k = -1  # index of the last sample processed
        self._snapshot: Optional[tuple[int, np.ndarray]] = None
        self._restart_signals = False  # resume(): restart_signals at the next flown sample
        self.last_error_nm = 0.0
        self.invalid_samples = 0
        self.held_samples = 0
        self._hold_left = 0
        old = getattr(self, "guard", None)
        self.guard = G.DivergenceGuard(
            settle_samples=C.samples(c.guard_settle_s),
            baseline_samples=C.samples(c.guard_baseline_s),
            fast_samples=c.guard_fast_samples, weight_ratio=c.guard_weight_ratio,
            weight_floor=c.guard_weight_floor, error_ratio=c.guard_error_ratio,
            error_floor=c.guard_error_floor_nm / AIC_UNIT_NM, saturation_samples=1 << 62,
            recover_samples=c.guard_recover_samples, snapshot_samples=c.copy_period_samples,
            enabled=c.guard_enabled)
        if old is not None:
            self.guard.events = old.events
        # the kernel's arrays in one buffer (kernels.pack_arrays); the attributes are views
        g, f = self.guard, self.filter
        A, v = pack_arrays([self._hp, self._tdl.buf, self._tdl.st, self.filter.w, g.gs, g.gp,
                            self._M, np.array([f.alpha, f.gamma, f.min_denominator,
                                               c.model_taps, c.copy_period_samples]),
                            np.zeros((2, c.model_taps))])
        self._hp, tb, ts_, self.filter._w, g.gs, g.gp, self._M, _, self._good = v
        self._hp_u.hp, self._hp_d.hp = self._hp[0], self._hp[1]
        self._tdl.rebind(tb, ts_)
        self._kargs = (A,)

    def reset_model(self) -> None:
        """
        Forget the model between two samples, as the ``reset_model`` service does.

        :meth:`reset`, but the sample count goes on: the snapshot schedule follows the sample
        index. During control the inverse controller does not take the collapsed copy and
        freezes on its old one (``InverseController``).
        """
        k, old = self.k, self.guard
        self.reset()
        self.k = k
        G.carry_over(old, self.guard, k + 1, "model")

    def resume(self, sample: int) -> None:
        """
        Continue at ``sample`` after a gap in the samples (a live session's resume).

        The weights go on (the plant did not change); the signal history starts over at the
        first sample the supervisor does not override (:meth:`restart_signals`): the DC
        blockers' memory is of samples before the gap, and a step from it would decay for
        ~1 / (2 pi dc_block_hz) and be fitted as plant (a fit the controller refuses as a
        collapsed model copy).
        """
        self.k = sample - 1  # the snapshot schedule follows the sample index
        self._restart_signals = True

    def restart_signals(self, drive_nm: float, slider_meas_nm: float) -> None:
        """
        Start the signal history over at this sample's values (called before its step).

        The DC blockers start at rest on the values (their outputs 0, no step), the drive's
        tap-delay line empty, and this sample and those of the next :data:`RESUME_HOLD_S`
        (at least ``model_taps``) are bridged (no adaptation) while the regressor fills and the
        head settles from the reload.
        """
        self._hp[0, 1:] = (drive_nm / AIC_UNIT_NM, 0.0)
        self._hp[1, 1:] = (slider_meas_nm / AIC_UNIT_NM, 0.0)
        self._tdl.reset()
        self._hold_left = max(self.config.model_taps + 1, round(RESUME_HOLD_S / self._ts))

    def load_weights(self, weights_um) -> None:
        """
        Start from the model ``weights_um`` (a copy of P_hat; longer: its first taps used).

        Between two samples, as :meth:`reset_model`; the signal history stays as it is.
        """
        w = np.asarray(weights_um, dtype=float)
        n = min(w.size, self.filter.w.size)
        self.filter.w[:] = 0.0
        self.filter.w[:n] = w[:n]

    @property
    def guard_events(self) -> list:
        """Every guard action so far: (sample, action, reason)."""
        return self.guard.events

    @property
    def guard_state(self) -> float:
        """Numeric guard state of the modeler: 0 ok, 1 frozen, 2 off (frozen for good)."""
        return self.guard.code

    def step(self, drive_nm: float, slider_meas_nm: float, valid: bool = True,
             drive_overridden: bool = False) -> float:
        """
        Process sample k: u(k) applied drive, d(k) measured slider; returns e(k) in nm.

        ``valid`` False (an LDV dropout or a clipped sample): no adaptation, and the slider
        is bridged by the model's prediction y_hat (so e(k) = 0 and the DC blocker carries on
        from y_hat instead of the bad value). ``drive_overridden`` True: the plant's safety
        supervisor, not ``drive_nm``, set the drive of sample k (retract, park, reload); that
        sample and the ``model_taps`` after the override ends (their regressor still holds
        drives that were not applied) are bridged the same way.
        """
        if self._restart_signals and not drive_overridden:
            self._restart_signals = False
            self.restart_signals(drive_nm, slider_meas_nm)
        e_nm, code, wn, k, snap = modeler_fast(
            self._kargs[0], float(drive_nm), float(slider_meas_nm),
            (MF_VALID if valid else 0) | (MF_OVERRIDDEN if drive_overridden else 0))
        if code or snap:
            self._after(code, k, wn, snap)
        return e_nm

    def _after(self, code: int, k: int, wn: float, snap: bool) -> None:
        """Run the Python part of sample k after :func:`modeler_fast` (guard action, snapshot)."""
        if code:
            guard = self.guard
            # the fallback snapshots modeler_fast kept, as the guard keeps them (oldest first)
            guard._good = [(int(self._M[M_GOOD_K0 + i]), self._good[i].copy())
                           for i in range(int(self._M[M_GOOD_N]))]
            ev = guard.handle(code, k, wn, self._weights_copy)
            if ev is not None and ev.action == G.FREEZE:
                good = guard.last_good()
                self.filter.w[:] = 0.0 if good is None else good
        if snap:
            self._snapshot = (k, self.filter.w.copy())

    def _weights_copy(self) -> np.ndarray:
        return self.filter.w.copy()

    def pop_snapshot(self) -> Optional[tuple[int, np.ndarray]]:
        """Return the (sample index, weights) snapshot of this sample, if one is due."""
        s, self._snapshot = self._snapshot, None
        return s

    @property
    def weights(self) -> np.ndarray:
        """P_hat impulse response, um of slider per um of drive."""
        return self.filter.w

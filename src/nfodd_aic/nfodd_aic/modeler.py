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

While a drive is in the model's memory (any of the last ``model_taps`` samples of u non-zero)
the NLMS step is eq. 41's. When the drive has stopped (the end of the training signal, free
flight before control) the DC-blocked regressor is the blocker's decaying memory of the last
drive: a small, nearly constant vector that carries no information about the plant; with eq. 41
alone (gamma >> X^T X there) NLMS fitted the slider's slow free-flight motion on it as DC gain
(flying-height-800 seed 1009: P_hat(1) 0.71 -> -2.80 within 0.5 s of the training's end, and the
controller then drove the head away). There the step is normalised by the larger of X^T X and
its running mean over ``model_energy_memory_s`` (taken while the drive was on, fading with that
time constant), so the blocker's memory moves the weights by its own small share of the energy
the identification had, and the model stays where the identification left it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from nfodd_common import constants as C
from nfodd_common.constants import (AIC_UNIT_NM, MODEL_COPY_PERIOD_SAMPLES, MODEL_TAPS,
                                    NLMS_ALPHA, NLMS_GAMMA)
from nfodd_common.kernels import dot, njit, view1, view2
from nfodd_common.params import param
from nfodd_common.state import StateLayout, array_slots, as_record, pack_named, record_view, \
    state_field

from . import guard as G
from .nlms import NlmsFilter, TapDelayLine, nlms_apply, tdl_energy, tdl_push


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
    model_energy_memory_s: float = param(
        1.0, "while no drive is in the model's memory (the last model_taps drives all 0), the "
        "NLMS step (eq. 41) is normalised by max(X^T X, its running mean over this time "
        "constant), so the DC blocker's fading memory of the last drive does not adapt P_hat "
        "with a 1/gamma step; longer than that memory (1 / (2 pi dc_block_hz)); 0 = eq. 41 "
        "throughout (s)", 0.0, 3600.0)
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


#: A DC blocker's state (:func:`dc_block`).
DC_BLOCKER = StateLayout("DC blocker", {
    "r": "pole (r < 0: off, y = x)", "x1": "x(k-1)", "y1": "y(k-1)"})
_HP = DC_BLOCKER.dtype


@njit
def dc_block(hp, x):
    """y(k) = x(k) - x(k-1) + r y(k-1); ``hp`` (:data:`DC_BLOCKER`) in place."""
    b = as_record(hp, _HP)
    if b.r < 0.0:
        return x
    y = x - b.x1 + b.r * b.y1
    b.x1 = x
    b.y1 = y
    return y


#: The step normaliser's state (:func:`modeler_step`).
STEP_NORM = StateLayout("modeler step normaliser", {
    "mean": "running mean of X^T X (um^2)",
    "rate": "its update factor 1 - exp(-Ts / model_energy_memory_s) (0: off, eq. 41 throughout)",
    "idle": "samples since the drive u was last non-zero"})
_PW = STEP_NORM.dtype


@njit
def modeler_step(hp_u, hp_d, buf, st, w, u_um, d_um, valid, adapt, alpha, gamma, min_den, pw):
    """
    One sample of P_hat (:meth:`AdaptiveModeler.step` before its guard); returns e(k) in um.

    ``hp_u`` / ``hp_d``: the DC blockers of u and d (:func:`dc_block`); ``buf``/``st``: the
    drive's tap-delay line (:func:`tdl_push`); ``w``: the weights, adapted in place if
    ``adapt``; ``pw``: the step normaliser (:data:`STEP_NORM`). The step is eq. 41's; once the
    last ``w.size`` drives were all 0, with max(X^T X, its running mean) for X^T X. An invalid
    sample bridges d by the prediction (e = 0, no adaptation).
    """
    p = tdl_push(buf, st, dc_block(hp_u, u_um))
    X = buf[p:p + w.size]
    energy = tdl_energy(st)
    n = as_record(pw, _PW)
    n.idle = 0.0 if u_um != 0.0 else n.idle + 1.0
    norm = energy
    if n.idle >= w.size and n.mean > energy:
        norm = n.mean  # no drive in the memory: the blocker's fading memory of the last one
    n.mean += (energy - n.mean) * n.rate
    if not valid:
        as_record(hp_d, _HP).y1 = dot(X, w)
        return 0.0
    d = dc_block(hp_d, d_um)
    e = d - dot(X, w)
    if adapt:
        nlms_apply(w, X, e, norm, alpha, gamma, min_den)
    return e


@njit
def modeler_guarded(A, k, u_um, d_um, valid, adapting, alpha, gamma, min_den):
    """
    One sample of P_hat with its guard (:func:`modeler_step`, then :func:`guard.guard_step`).

    ``A``: the modeler's packed buffer (DC blockers, tap-delay line, weights, the guard's
    state and parameters). Adapts only while ``adapting`` and the guard is ok; a valid sample
    is watched by the guard. Returns (e(k) in um, the guard's R_* code, the weight norm).
    """
    w = view1(A, MODELER.w)
    gs, gp = view1(A, MODELER.gs), view1(A, MODELER.gp)
    e = modeler_step(view1(A, MODELER.hp_u), view1(A, MODELER.hp_d), view1(A, MODELER.tbuf),
                     view1(A, MODELER.tst), w, u_um, d_um, valid,
                     valid and adapting and G.guard_code(gs) == 0.0, alpha, gamma, min_den,
                     view1(A, MODELER.pw))
    if not valid:
        return e, G.R_NONE, 0.0
    wn = math.sqrt(dot(w, w))
    return e, G.guard_step(gs, gp, k, wn, e, False), wn


#: The arrays of the modeler's packed buffer (:meth:`AdaptiveModeler.reset`): the DC blockers
#: of u and d, the drive's tap-delay line (buffer, state), the weights, the guard's state and
#: parameters, the counters (MODELER_STATE), the constants (MODELER_CONST), the guard's two
#: fallback snapshots (rows, oldest first) and the step normaliser (STEP_NORM).
MODELER = array_slots("ModelerArrays", "hp_u", "hp_d", "tbuf", "tst", "w", "gs", "gp", "m",
                      "kc", "good", "pw")
#: The modeler's counters.
MODELER_STATE = StateLayout("modeler state", {
    "k": "the last sample", "hold_left": "held samples still to come after a supervisor override",
    "held": "held samples so far", "invalid": "invalid samples so far",
    "adapting": "1: P_hat adapts (while its guard is ok)",
    "last_e": "the last modelling error (nm)",
    "good_n": "fallback snapshots kept (0 ... 2)",
    ("good_k", 2): "the sample of each fallback snapshot, oldest first"})
_M = MODELER_STATE.dtype
#: The modeler's constants.
MODELER_CONST = StateLayout("modeler constants", {
    "alpha": "model_alpha", "gamma": "model_gamma", "min_den": "NLMS minimum denominator",
    "taps": "model_taps", "copy_period": "copy_period_samples"})
_MK = MODELER_CONST.dtype
#: Bits of the ``flags`` argument of :func:`modeler_sample`.
MF_VALID, MF_OVERRIDDEN, MF_ADAPTING = 1, 2, 4


@njit
def modeler_sample(A, u_um, d_um, flags):
    """
    Run one sample of :meth:`AdaptiveModeler.step` (``A``: its packed buffer).

    ``flags``: the MF_* bits (valid, overridden, adapting); the NLMS constants, the taps and
    the copy period are the buffer's constants (MODELER_CONST): few arguments, each costs its
    conversion on every call.

    The bridging of supervisor-held samples (``overridden``: this sample and the ``taps``
    after the override ends) and the counters, then :func:`modeler_guarded`. Returns (e(k) in
    um, the guard's R_* code, the weight norm, k, whether a weight snapshot is due after k).
    """
    kc = record_view(A, MODELER.kc, _MK)
    alpha, gamma, min_den = kc.alpha, kc.gamma, kc.min_den
    taps, copy_period = int(kc.taps), int(kc.copy_period)
    valid, overridden = (flags & MF_VALID) != 0, (flags & MF_OVERRIDDEN) != 0
    adapting = (flags & MF_ADAPTING) != 0
    m = record_view(A, MODELER.m, _M)
    k = int(m.k) + 1
    m.k = k
    if overridden:
        m.hold_left = taps + 1
    if m.hold_left != 0.0:
        m.hold_left -= 1.0
        m.held += 1.0
        valid = False
    elif not valid:
        m.invalid += 1.0
    e, code, wn = modeler_guarded(A, k, u_um, d_um, valid, adapting, alpha, gamma, min_den)
    return e, code, wn, k, (k + 1) % copy_period == 0


@njit
def modeler_fast(A, drive_nm, slider_meas_nm, flags):
    """
    Compute sample k of :meth:`AdaptiveModeler.step` (all of it but the guard's Python part).

    ``flags``: MF_VALID / MF_OVERRIDDEN (the adapting bit is the counters' ``adapting``).
    The guard's fallback snapshot (R_SNAP) is kept here, in the buffer (``good``, as
    :meth:`DivergenceGuard.handle` keeps it: the last two, oldest first). Returns (e(k) in nm,
    the guard's R_* code, the weight norm, k, whether a weight snapshot is due after k); a
    code (a guard action) or a snapshot is the owner's to handle
    (:meth:`AdaptiveModeler.finish_sample`).
    """
    m = record_view(A, MODELER.m, _M)
    if m.adapting != 0.0:
        flags |= MF_ADAPTING
    e, code, wn, k, snap = modeler_sample(A, drive_nm / AIC_UNIT_NM,
                                          slider_meas_nm / AIC_UNIT_NM, flags)
    if code == G.R_SNAP:
        good = view2(A, MODELER.good)
        w = view1(A, MODELER.w)
        n = int(m.good_n)
        if n == 2:
            good[0, :] = good[1, :]
            m.good_k[0] = m.good_k[1]
            n = 1
        good[n, :] = w
        m.good_k[n] = k
        m.good_n = n + 1
        code = G.R_NONE
    e_nm = e * AIC_UNIT_NM
    m.last_e = e_nm
    return e_nm, code, wn, k, snap


class _DcBlocker:
    """y(k) = x(k) - x(k-1) + r y(k-1), a first-order high-pass with its zero at DC."""

    __slots__ = ("hp",)

    def __init__(self, corner_hz: float, ts: float, hp: Optional[np.ndarray] = None):
        #: the state of :func:`dc_block` (DC_BLOCKER; r = -1: off)
        self.hp = DC_BLOCKER.zeros() if hp is None else hp
        self.hp[:] = 0.0
        DC_BLOCKER.record(self.hp)["r"] = (float(np.exp(-2.0 * np.pi * corner_hz * ts))
                                           if corner_hz > 0 else -1.0)

    @property
    def r(self) -> Optional[float]:
        r = float(DC_BLOCKER.record(self.hp)["r"])
        return r if r >= 0.0 else None

    @property
    def y1(self) -> float:
        return float(DC_BLOCKER.record(self.hp)["y1"])

    @y1.setter
    def y1(self, value: float) -> None:
        DC_BLOCKER.record(self.hp)["y1"] = value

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

    k = state_field("_m", "k", int, doc="index of the last sample processed")
    _hold_left = state_field("_m", "hold_left", int)
    held_samples = state_field("_m", "held", int)
    invalid_samples = state_field("_m", "invalid", int)
    adapting = state_field("_m", "adapting", bool, doc="P_hat adapts (while its guard is ok)")
    last_error_nm = state_field("_m", "last_e", float, doc="e(k) of the last sample (nm)")

    def __init__(self, config: Optional[ModelerConfig] = None, ts: float = 1.0e-4):
        self.config = config or ModelerConfig()
        self._ts = ts
        self.reset()

    def reset(self) -> None:
        """Forget the model (weights to zero) and the signal history."""
        c = self.config
        self.filter = NlmsFilter(c.model_taps, c.model_alpha, c.model_gamma)
        self._tdl = TapDelayLine(c.model_taps)
        self._hp_u = _DcBlocker(c.dc_block_hz, self._ts)
        self._hp_d = _DcBlocker(c.dc_block_hz, self._ts)
        self._kargs = None  # set below, with the guard's packed arrays
        self._M = MODELER_STATE.zeros()  # the counters, a view of the buffer below
        self._m = MODELER_STATE.record(self._M)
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
        kc = MODELER_CONST.zeros()
        kr = MODELER_CONST.record(kc)
        kr["alpha"], kr["gamma"], kr["min_den"] = f.alpha, f.gamma, f.min_denominator
        kr["taps"], kr["copy_period"] = c.model_taps, c.copy_period_samples
        A, v = pack_named(MODELER, dict(
            hp_u=self._hp_u.hp, hp_d=self._hp_d.hp, tbuf=self._tdl.buf, tst=self._tdl.st,
            w=self.filter.w, gs=g.gs, gp=g.gp, m=self._M, kc=kc,
            good=np.zeros((2, c.model_taps)), pw=self._step_norm()))
        g.gs, g.gp, self._M, self._good = v["gs"], v["gp"], v["m"], v["good"]
        self._m = MODELER_STATE.record(self._M)
        self.filter.rebind(v["w"])
        self._hp_u.hp, self._hp_d.hp = v["hp_u"], v["hp_d"]
        self._tdl.rebind(v["tbuf"], v["tst"])
        self._kargs = (A,)

    def _step_norm(self) -> np.ndarray:
        """Return the step normaliser's initial state (:data:`STEP_NORM`): no energy seen yet."""
        pw = STEP_NORM.zeros()
        mem = self.config.model_energy_memory_s
        STEP_NORM.record(pw)["rate"] = -math.expm1(-self._ts / mem) if mem > 0.0 else 0.0
        return pw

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
        for blocker, x in ((self._hp_u, drive_nm), (self._hp_d, slider_meas_nm)):
            rec = DC_BLOCKER.record(blocker.hp)
            rec["x1"], rec["y1"] = x / AIC_UNIT_NM, 0.0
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
            self.finish_sample(code, k, wn, snap)
        return e_nm

    @property
    def packed(self) -> np.ndarray:
        """Return the packed buffer :func:`modeler_fast` steps (the attributes are its views)."""
        return self._kargs[0]

    def finish_sample(self, code: int, k: int, wn: float, snap: bool) -> None:
        """Run the Python part of sample k after :func:`modeler_fast` (guard action, snapshot)."""
        if code:
            guard = self.guard
            # the fallback snapshots modeler_fast kept, as the guard keeps them (oldest first)
            m = self._m
            guard.set_fallbacks([(int(m["good_k"][i]), self._good[i].copy())
                                 for i in range(int(m["good_n"]))])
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

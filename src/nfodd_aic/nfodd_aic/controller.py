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
Adaptive inverse controller C_hat(z) trained by filtered-x NLMS (paper section 3.2, figure 4).

Per sample k the controller

1. forms the command x(k): the slider displacement wanted 20 samples later, i.e. the disk
   surface one reference delay ahead plus the flying-height setpoint. The disk's runout repeats
   once per revolution, so "20 samples ahead" is read from the previous revolution (the
   *revolution preview*, aligned by the spindle index with a fractional, non-integer period of
   ~111.11 samples; by default a per-angle average over a few revolutions, the repeatable
   part). Following the live disk measurement through M(z) = z^-20 instead would lag the disk
   by 2 ms = 65 degrees at 90 Hz and could not hold the flying height;
2. computes u = C_hat x (eq. 38-39), the drive the D/A applies at sample k + L (L = the outer
   loop's pipeline latency, ``DRIVE_LATENCY_SAMPLES``);
3. filters x through the model copy P_hat (figure 4, lower part) and delays it by L, giving the
   filtered regressor X'(k); the system error e_s(k) = M x(k) - d(k) = x(k-20) - d(k)
   trains C_hat by NLMS with the same alpha and gamma as the modeler (section 4):
   W_c += alpha / (gamma + X'^T X') e_s X'.

Units: topics in nm, filters in um (``AIC_UNIT_NM``), so gamma = 1 is a small regulariser.

Operating phases by the sample j = k + L the drive is for: identification (training signal),
open-loop excitation (hysteresis experiments: the command drives the PZT directly, no AIC),
control (C_hat drives), otherwise the drive is 0 (free flight).

This module holds the class; its configuration is :mod:`nfodd_aic.controller_config`, its
per-sample kernels and their layouts :mod:`nfodd_aic.controller_kernels`, the harmonic assist
:mod:`nfodd_aic.harmonic` and the revolution preview :mod:`nfodd_aic.preview`.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.state import pack_named, state_field

from . import guard as G
from .controller_config import (ControllerConfig, HARMONIC_GAIN_ESTIMATES, MODES, first_sample_at,
                                setpoint_schedule_samples)
from .controller_kernels import (CTRL, CTRL_CONST, CTRL_DECLINED, CTRL_GUARD, CTRL_SCALARS,
                                 CTRL_STATE, GOOD_THIS, NEED_DROPOUT, NEED_PHASE, NEED_REFUSE_COPY,
                                 NEED_TRAINING, PENDING_MAX, PHASE_CODES, PHASES, Q_NONE,
                                 controller_fast, controller_queue, controller_refuse_copy,
                                 controller_resume, push_good)
from .harmonic import HARMONIC_CHANNEL, HARMONIC_WEIGHTS, set_harmonic_gains
from .nlms import NlmsFilter, TapDelayLine
from .preview import RevolutionPreview
from .training import TrainingConfig, TrainingSignal


class InverseController:
    """
    C_hat(z) with its filtered-x training; ``step`` once per sample.

    Every sample is the compiled :func:`controller_fast` on the packed state; Python does only
    what is not per-sample, when the kernel asks for it: the phase's span, a training block, a
    guard event and its action, a refused model copy, the harmonic gains of a new model copy.
    """

    k = state_field("_q", "k", int, doc="index of the last sample processed")
    _hold_left = state_field("_q", "hold_left", int)
    held_samples = state_field("_q", "held", int)
    invalid_samples = state_field("_q", "invalid", int)
    _invalid_run = state_field("_q", "invalid_run", int)
    _last_disk_nm = state_field("_q", "last_disk", float)
    _last_slider_nm = state_field("_q", "last_slider", float)
    _fh_avg = state_field("_q", "fh_avg", float)
    _tracking_gap_nm = state_field("_q", "track_gap", float, math.nan)
    setpoint_nm = state_field("_q", "setpoint", float, doc="flying-height setpoint (nm)")
    _ph_lo = state_field("_q", "ph_lo", int)
    _ph_hi = state_field("_q", "ph_hi", int)
    _harm_stale = state_field("_q", "harm_stale", bool)
    _ramping = state_field("_q", "ramping", bool)
    last_drive_nm = state_field("_q", "last_drive", float, doc="the last drive (nm)")
    last_system_error_nm = state_field("_q", "last_es", float,
                                       doc="system error of the last sample (nm)")
    drive_limited_samples = state_field("_q", "limited", int)

    @property
    def _ph_val(self) -> str:
        return PHASES[int(self._q["ph_code"])]

    @_ph_val.setter
    def _ph_val(self, phase: str) -> None:
        self._q["ph_code"] = PHASE_CODES[phase]

    @property
    def control_enabled(self) -> bool:
        """AIC drives the PZT once control_start_s is reached (a run-time switch)."""
        return self._control_enabled

    @control_enabled.setter
    def control_enabled(self, value: bool) -> None:
        self._control_enabled = bool(value)
        self._q["ph_hi"] = 0.0  # the phase's span is looked up again

    @property
    def identification_forced(self) -> Optional[bool]:
        """Force (True) or suppress (False) the identification phase; None: the schedule."""
        return self._identification_forced

    @identification_forced.setter
    def identification_forced(self, value: Optional[bool]) -> None:
        self._identification_forced = value
        self._q["ph_hi"] = 0.0  # the phase's span is looked up again

    def __init__(self, config: Optional[ControllerConfig] = None, seed: int = 0):
        self.config = config or ControllerConfig()
        if self.config.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.config.mode!r}")
        if self.config.harmonic_gain_estimate not in HARMONIC_GAIN_ESTIMATES:
            raise ValueError(f"harmonic_gain_estimate must be one of {HARMONIC_GAIN_ESTIMATES}, "
                             f"got {self.config.harmonic_gain_estimate!r}")
        #: the timed setpoint changes: [(first sample, setpoint_nm)] (the runners apply them)
        self.setpoint_schedule = setpoint_schedule_samples(self.config.setpoint_schedule)
        if self.setpoint_schedule and self.config.mode != "flying_height":
            raise ValueError("setpoint_schedule is for flying_height mode, "
                             f"not {self.config.mode}")
        self._seed = seed
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        c = self.config
        self._F = CTRL_SCALARS.zeros()  # scalars of controller_step
        self._f = CTRL_SCALARS.record(self._F)
        keep = getattr(self, "last_drive_nm", 0.0)  # reset_controller ramps from it
        self._P = CTRL_STATE.zeros()  # per-sample state
        self._q = CTRL_STATE.record(self._P)
        self._q["last_drive"] = keep
        self._q["next_due"] = Q_NONE
        self._q["hyst"] = c.mode == "hysteresis"
        self._q["amp"] = c.hysteresis_amplitude_nm
        self._q["freq"] = c.hysteresis_frequency_hz
        self._q["drop_limit"] = c.dropout_limit_samples
        self._q["sp_rate"] = c.setpoint_rate_nm_per_s * C.SAMPLE_PERIOD_S
        self._q["tracking"] = c.mode == "tracking"
        self._q["track_from"] = first_sample_at(c.control_start_s)
        self._q["model_ratio"] = c.guard_model_ratio if c.guard_enabled else 0.0
        # the queued model copies (queue_model_weights): a ring, packed for controller_fast
        self._pend_w = np.zeros(PENDING_MAX * C.MODEL_TAPS)  # slot i: [i * taps, (i + 1) * taps)
        self._pend_k = np.zeros(PENDING_MAX)
        self.reset_controller()
        self.model_copy = np.zeros(C.MODEL_TAPS)
        self._x_tdl = TapDelayLine(max(c.controller_taps, C.MODEL_TAPS,
                                       c.reference_delay_samples + 1))
        self._preview = RevolutionPreview(c.reference_delay_samples, c.preview_average_revs,
                                          smoothing_revs=c.preview_smoothing_revs)
        self._training = TrainingSignal(
            TrainingConfig(kind=c.training_kind, rms_nm=c.training_rms_nm,
                           band_high_hz=c.training_band_hz,
                           duration_s=max(c.identification_end_s, 1e-4)),
            seed=self._seed)
        self.setpoint_nm = c.setpoint_nm
        self._q["gap"] = c.setpoint_nm  # no ramp at the start
        self.control_enabled = c.control_enabled
        self.identification_forced = None  # None: follow the schedule
        self._tracking_gap_nm: Optional[float] = None
        self._fh_avg = 0.0
        self._f["disk_avg"] = 0.0
        self._f["model_sum"] = 0.0
        self._xac_tdl = TapDelayLine(max(c.controller_taps, C.MODEL_TAPS))
        self._kargs = None
        self.k = -1
        self.drive_limited_samples = 0
        self._last_disk_nm = 0.0
        self._last_slider_nm = 0.0
        self._invalid_run = 0
        self.invalid_samples = 0
        self.held_samples = 0
        self._hold_left = 0
        self._ph_lo = self._ph_hi = 0  # the phase's span (_phase_span): none yet
        self._ph_val = "idle"

    def reset_controller(self) -> None:
        """Forget C_hat (weights to zero) and its filtered-x history."""
        c = self.config
        self.filter = NlmsFilter(c.controller_taps, c.controller_alpha, c.controller_gamma)
        self._xf_tdl = TapDelayLine(c.controller_taps)
        # the filtered-x and bias references delayed by the latency (rings at ``fifo_pos``)
        self._fifo_x = np.zeros(c.drive_latency_samples)
        self._fifo_dc = np.zeros(c.drive_latency_samples)
        self._f["fifo_pos"] = 0.0
        self.dc_weight = 0.0
        n = c.harmonic_orders
        # per order: weights, response and step (harmonic_step), data estimate
        self._harm = np.zeros((n, HARMONIC_CHANNEL.size))
        self.harmonic_weights = self._harm[:, HARMONIC_WEIGHTS]
        self._harm_orders = np.arange(1, n + 1, dtype=float)
        # the guard's fallback snapshots (rows: the two kept, this sample's; _good_row)
        self._good = np.zeros((3, c.controller_taps + 1 + 2 * n))
        self._q["good_n"] = 0.0
        self._kargs = None
        self._harm_stale = True  # recompute P_hat's gain at the harmonics before the next use
        self.last_system_error_nm = 0.0
        # the divergence guard starts over (its event list is kept across resets)
        old = getattr(self, "guard", None)
        self.guard = G.DivergenceGuard(
            settle_samples=C.samples(c.guard_settle_s),
            baseline_samples=C.samples(c.guard_baseline_s),
            fast_samples=c.guard_fast_samples, weight_ratio=c.guard_weight_ratio,
            weight_floor=c.guard_weight_floor, error_ratio=c.guard_error_ratio,
            error_floor=c.guard_error_floor_nm / C.AIC_UNIT_NM,
            saturation_samples=c.guard_saturation_samples,
            recover_samples=c.guard_recover_samples, enabled=c.guard_enabled)
        G.carry_over(old, self.guard, getattr(self, "k", -1) + 1, "controller")
        # ramp the drive from where it is (a reset or a guard action must not step it)
        self._ramping = getattr(self, "last_drive_nm", 0.0) != 0.0
        self.last_drive_nm = getattr(self, "last_drive_nm", 0.0)

    def resume(self, sample: int) -> None:
        """
        Go on at ``sample`` after a gap in the samples (a live session's resume).

        C_hat, its model copy and the bias and harmonic channels go on (the plant did not
        change); the divergence guard watches again as from a switch-on
        (:meth:`DivergenceGuard.rewatch`: armed ``guard_settle_s`` after the first sample it
        watches, the error-energy baseline from there), since the loop settles again after the
        reload (a 16 x baseline error energy froze it 180 samples after a reload otherwise).
        The supervisor's reload itself is not watched (``drive_overridden``).
        """
        self.guard.rewatch()

    @property
    def guard_events(self) -> list:
        """Every guard action so far: (sample, action, reason)."""
        return self.guard.events

    @property
    def guard_state(self) -> float:
        """Numeric guard state of the control loop: 0 ok, 1 frozen, 2 off."""
        return self.guard.code

    @property
    def dc_weight(self) -> float:
        """Weight of the bias channel (um of drive per um of its reference)."""
        return float(self._f["dc_weight"])

    @dc_weight.setter
    def dc_weight(self, value: float) -> None:
        self._f["dc_weight"] = value

    @property
    def _disk_avg(self) -> float:
        return float(self._f["disk_avg"])

    def _kernel_args(self) -> tuple:
        pv = self._preview
        c = self.config
        f = self.filter
        hyst = c.mode == "hysteresis"
        kc = CTRL_CONST.zeros()
        k = CTRL_CONST.record(kc)
        k["use_pv"], k["preview"], k["split"] = not hyst, c.preview, c.split_dc
        k["bias"] = c.split_dc and not hyst
        k["ref_delay"], k["latency"] = c.reference_delay_samples, c.drive_latency_samples
        k["unit"], k["dc_ref"] = C.AIC_UNIT_NM, c.dc_reference_um
        k["alpha"], k["gamma"], k["min_den"] = f.alpha, f.gamma, f.min_denominator
        k["harmonics"], k["limit"] = c.harmonic_orders > 0, c.drive_limit_nm
        k["ramp"], k["slew"] = c.guard_ramp_nm_per_sample, c.guard_slew_nm
        g = self.guard
        xt, xa, xf = self._x_tdl, self._xac_tdl, self._xf_tdl
        tr = self._training
        A, v = pack_named(CTRL, dict(
            f=self._F, pv=pv.pv, marks=pv.marks, pvbuf=pv.buf, xbuf=xt.buf, xst=xt.st,
            abuf=xa.buf, ast=xa.st, fbuf=xf.buf, fst=xf.st, fifo_x=self._fifo_x,
            fifo_dc=self._fifo_dc, mc=self.model_copy, w=f.w, harm=self._harm, kc=kc, gs=g.gs,
            gp=g.gp, q=self._P, tblk=tr.blk, tst=tr.tst, pend_w=self._pend_w,
            pend_k=self._pend_k, good=self._good))
        # from here on every part of the state is a view of A (the kernel's one argument)
        self._F, self._P = v["f"], v["q"]
        self._f, self._q = CTRL_SCALARS.record(self._F), CTRL_STATE.record(self._P)
        pv.pv, pv.marks, pv.buf = v["pv"], v["marks"], v["pvbuf"]
        self._fifo_x, self._fifo_dc, self.model_copy = v["fifo_x"], v["fifo_dc"], v["mc"]
        f.rebind(v["w"])
        self._harm, g.gs, g.gp = v["harm"], v["gs"], v["gp"]
        tr.blk, tr.tst = v["tblk"], v["tst"]
        self._pend_w, self._pend_k, self._good = v["pend_w"], v["pend_k"], v["good"]
        xt.rebind(v["xbuf"], v["xst"])
        xa.rebind(v["abuf"], v["ast"])
        xf.rebind(v["fbuf"], v["fst"])
        self.harmonic_weights = self._harm[:, HARMONIC_WEIGHTS]
        return (A,)

    def _snapshot(self):
        return (self.filter.w.copy(), self.dc_weight, [list(w) for w in self.harmonic_weights])

    def _restore(self, good) -> None:
        if good is None:
            self.filter.w[:] = 0.0
            self.dc_weight = 0.0
            self.harmonic_weights[:] = 0.0
            return
        w, dc, harm = good
        self.filter.w[:] = w
        self.dc_weight = dc
        for dst, src in zip(self.harmonic_weights, harm):
            dst[0], dst[1] = src

    def freeze(self, reason: str) -> None:
        """
        Stop adapting C_hat (weights kept), recorded as a guard event with ``reason``.

        The weights do not change, so the drive goes on without a step and is not ramped: the
        ramp limits the drive itself (``guard_ramp_nm_per_sample``, 50 nm), while the drive
        follows the runout at several hundred nm per sample, so a ramp here held it back
        and dropped the head (flying-height-1650 seed 3, model reset at 3.5 s: 1617 nm -> 777
        nm; at 2.6 s: 1400 -> 550 nm).
        """
        if self.guard.state == G.OK:
            self.guard.force(self.k, G.FREEZE, reason)

    def initial_drives(self) -> list[float]:
        """Drives of samples 0 .. L-1, before any measurement exists (the pipeline's fill)."""
        return [0.0] * self.config.drive_latency_samples

    def queue_model_weights(self, sample_index: int, weights_um: np.ndarray) -> None:
        """
        Queue a P_hat snapshot taken after ``sample_index``.

        It becomes the model copy before sample ``sample_index + MODEL_COPY_LATENCY_SAMPLES``
        (a fixed, deterministic schedule). A model shorter than ``MODEL_TAPS`` (the modeler's
        ``model_taps``) is the same FIR with zero tail taps.
        """
        if self._kargs is None:
            self._kargs = self._kernel_args()
        w = np.ascontiguousarray(weights_um, dtype=float)
        if not controller_queue(self._kargs[0], int(sample_index), w):
            raise RuntimeError(f"inverse controller: more than {PENDING_MAX} model copies queued "
                               "(the modeler's snapshots are not being taken)")

    def set_setpoint(self, height_nm: float) -> tuple[bool, str]:
        """Validate and apply a flying-height setpoint; the old one stays if refused."""
        try:
            h = float(height_nm)
        except (TypeError, ValueError):
            return False, f"setpoint {height_nm!r} is not a number"
        if not math.isfinite(h):
            return False, f"setpoint {h} nm is not finite"
        if not (C.SETPOINT_MIN_NM <= h <= C.SETPOINT_MAX_NM):
            return False, (f"setpoint {h:g} nm is outside "
                           f"[{C.SETPOINT_MIN_NM:g}, {C.SETPOINT_MAX_NM:g}] nm")
        why = self.setpoint_refusal(h)
        if why:
            return False, why
        old = float(self._q["gap"])
        self.setpoint_nm = h
        if self.config.mode != "flying_height" or old == h:
            return True, f"flying-height setpoint {h:g} nm"
        ramp_s = abs(h - old) / self.config.setpoint_rate_nm_per_s
        return True, f"flying-height setpoint {h:g} nm (a {ramp_s:.3g} s ramp from {old:g} nm)"

    @property
    def ripple_rms_nm(self) -> float:
        """
        Return the rms of the system error about its mean under control (nm; 0 before).

        The variation the loop leaves (runout residual, flutter, noise) over the last ~0.1 s
        (``RIPPLE_SAMPLES``), without the slowly varying part (a setpoint ramp's lag).
        """
        f = self._f
        var = float(f["es_sq"]) - float(f["es_mean"]) ** 2
        return math.sqrt(var) * C.AIC_UNIT_NM if var > 0.0 else 0.0

    def setpoint_refusal(self, h: float) -> str:
        """
        Return why the AIC cannot fly setpoint ``h`` now (one line with the recovery), or "".

        Refused: while the guard has frozen or switched off the AIC (it would not act on the
        setpoint: ``reset_controller`` starts it over), while control is disabled
        (``enable_control``), and a setpoint whose flight, less 3 x the rms of the system error
        about its mean under control (:attr:`ripple_rms_nm`), would fall below
        ``setpoint_floor_nm``.
        """
        c = self.config
        if c.mode != "flying_height":
            return f"mode {c.mode}: the setpoint is not used (flying_height mode only)"
        g = self.guard
        if g.state != G.OK:
            last = g.events[-1] if g.events else None
            since = f" since sample {last.sample} ({last.action}: {last.reason})" if last else ""
            what = "switched the AIC off" if g.state == G.OFF else "frozen the AIC"
            return (f"the divergence guard has {what}{since}; call "
                    f"{T.RESET_CONTROLLER} to start the AIC over, then set the setpoint")
        if not self.control_enabled:
            return (f"control is disabled (control_enabled false): call {T.ENABLE_CONTROL} "
                    "with data true (or set control_enabled true) first")
        ripple = 0.0
        if self.phase(self.k + c.drive_latency_samples) == "control":
            ripple = 3.0 * self.ripple_rms_nm
        if h - ripple < c.setpoint_floor_nm:
            extra = f" - 3 x the {ripple / 3.0:.3g} nm rms ripple" if ripple else ""
            return (f"setpoint {h:g} nm{extra} is below setpoint_floor_nm "
                    f"{c.setpoint_floor_nm:g} nm (the plant supervisor's near-contact band): "
                    "the runout would touch down")
        return ""

    # ------------------------------------------------------------------ phases
    def phase(self, j: int) -> str:
        """Phase of the drive for sample ``j``: identifying, free or controlling."""
        c = self.config
        t = j * C.SAMPLE_PERIOD_S
        ident = c.identification_start_s <= t < c.identification_end_s
        if self.identification_forced is not None:
            ident = self.identification_forced
        if ident:
            return "identify"
        if c.mode == "hysteresis" and c.open_loop_start_s <= t < c.open_loop_end_s:
            return "open_loop"
        if self.control_enabled and t >= c.control_start_s:
            return "control"
        return "idle"

    def _phase_span(self, j: int) -> str:
        """
        Return :meth:`phase` of ``j`` and remember the samples around j that share it.

        The phase changes only where j * SAMPLE_PERIOD_S crosses one of the schedule's times
        (found with the same product and comparison as :meth:`phase`), so ``step`` looks it
        up while j stays between two such samples and the switches are unchanged.
        """
        c = self.config
        ph = self.phase(j)
        lo, hi = -1, 1 << 62
        for x in (c.identification_start_s, c.identification_end_s, c.open_loop_start_s,
                  c.open_loop_end_s, c.control_start_s):
            b = first_sample_at(x)
            if b <= j:
                lo = max(lo, b)
            else:
                hi = min(hi, b)
        self._ph_lo, self._ph_hi, self._ph_val = lo, hi, ph
        return ph

    # ------------------------------------------------------------------ per sample
    def step(self, k: int, disk_meas_nm: float, slider_meas_nm: float, spindle_index: float,
             validity: int = 0, drive_overridden: bool = False) -> tuple:
        """
        Process the measurements of sample k.

        ``validity`` is the LDV's bit mask of the sample (``nfodd_common.topics``: disk or
        slider dropout / clipped; 0 = both valid). An invalid sample does not adapt anything;
        a bad disk sample is bridged by the revolution preview's prediction, a bad slider
        sample by the last valid one; more than ``dropout_limit_samples`` in a row switch AIC
        off. ``drive_overridden`` True: the plant's safety supervisor, not this controller, set
        the applied drive of sample k (retract, park, reload): nothing adapts and the guard
        does not watch on that sample and the ``MODEL_TAPS`` after the override ends (the
        plant's memory of drives that were not the controller's); the drive is computed as
        usual. Returns ``(drive_nm, command_nm, system_error_nm, phase)``: ``drive_nm`` is for
        sample k + L; command and system error are the values of sample k.
        """
        if self._kargs is None:
            self._kargs = self._kernel_args()
        A = self._kargs[0]
        q = self._q
        while True:
            if q["resume"]:
                # NEED_HARMONIC: a new model copy's response at the harmonics, at this
                # sample's period (the command part of the sample ran), then the drive part
                if self._preview.ready:
                    self._harmonic_gains()
                st, drive, x_nm, es_nm, ph, code, wn = controller_resume(A, int(k))
            else:
                st, drive, x_nm, es_nm, ph, code, wn = controller_fast(
                    A, int(k), float(disk_meas_nm), float(slider_meas_nm),
                    float(spindle_index), int(validity), bool(drive_overridden))
            if st != CTRL_DECLINED:
                break
            self._act_on(int(code), int(k), int(validity))
        if st == CTRL_GUARD:
            self.apply_guard_code(k, code, wn)
        return drive, x_nm, es_nm, PHASES[int(ph)]

    def _act_on(self, need: int, k: int, validity: int) -> None:
        """Take the action a sample :func:`controller_fast` declined needs (its NEED_* code)."""
        if need == NEED_PHASE:
            self._phase_span(k + self.config.drive_latency_samples)
        elif need == NEED_TRAINING:
            self._training.refill()
        elif need == NEED_DROPOUT:
            n = int(self._q["invalid_run"]) + 1
            self.guard.force(k, G.DISABLE, f"LDV invalid for {n} samples (mask {validity}): "
                             "AIC off, drive ramps to 0")
            self._ramping = True
        elif need == NEED_REFUSE_COPY:
            old, new = controller_refuse_copy(self._kargs[0])
            if self.guard.state == G.OK:
                self.guard.force(k, G.FREEZE, f"model copy norm fell from {old:.4g} to "
                                 f"{new:.4g} (model reset?): old copy kept, adaptation frozen")

    @property
    def packed(self) -> Optional[np.ndarray]:
        """Return the packed buffer :func:`controller_fast` steps (None before the first step)."""
        return None if self._kargs is None else self._kargs[0]

    def apply_guard_code(self, k: int, code: int, wn: float, pre=None) -> None:
        """
        Record the guard's R_* ``code`` of sample k and act on it (fall back, ramp).

        ``wn``: the weight norm the guard saw; ``pre``: this sample's fallback snapshot taken
        before its update (:meth:`_snapshot`), kept on R_SNAP (None: the compiled sample kept it).
        """
        guard = self.guard
        q, good = self._q, self._good
        if code == G.R_SNAP:
            if pre is not None:  # kept in the packed rows, as controller_fast keeps it
                w, dc, harm = pre
                good[GOOD_THIS, :w.size] = w
                good[GOOD_THIS, w.size] = dc
                good[GOOD_THIS, w.size + 1:] = np.asarray(harm, dtype=float).ravel()
                push_good(self._P, good, int(k))
            return
        # the fallback snapshots, as the guard keeps them (oldest first; _snapshot's form)
        nw = self.filter.w.size
        guard.set_fallbacks([(int(q["good_k"][i]),
                              (good[i, :nw].copy(), float(good[i, nw]),
                               [list(good[i, nw + 1 + 2 * j:nw + 3 + 2 * j])
                                for j in range(self._harm.shape[0])]))
                             for i in range(int(q["good_n"]))])
        ev = guard.handle(code, k, wn, None)
        if ev is not None and ev.action == G.FREEZE:
            self._restore(guard.last_good())
            self._ramping = True
        elif ev is not None and ev.action == G.DISABLE:
            self._ramping = True

    def _harmonic_gains(self) -> None:
        """Set the harmonic channels' response and steps from the model copy in use."""
        self._harm_stale = False
        set_harmonic_gains(self._harm, self.model_copy, self._harm_orders,
                           self._preview.period_samples, self.config)

    @property
    def weights(self) -> np.ndarray:
        """C_hat impulse response (um of drive per um of command)."""
        return self.filter.w

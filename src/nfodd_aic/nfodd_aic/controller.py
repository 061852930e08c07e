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

Size (over 500 lines, on purpose): the configuration, the per-sample numba kernels and the class
of the one inverse controller. The kernels' packed layouts (``F_*``, ``K_*``, ``STAGE_*``) are
written by the class and read by the kernels, so they stay in one file; the revolution preview
is its own module (:mod:`nfodd_aic.preview`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.constants import AIC_UNIT_NM
from nfodd_common.kernels import dot, njit, pack_arrays, view1, view2
from nfodd_common.params import param

from . import guard as G
from .nlms import NlmsFilter, TapDelayLine, nlms_apply, tdl_push
from .preview import PV_MARKS, PV_PERIOD, RevolutionPreview, pv_ahead, pv_angle, pv_push
from .training import TrainingConfig, TrainingSignal

MODES = ("flying_height", "tracking", "hysteresis")
#: LDV validity bits (nfodd_common.topics) of the disk resp. the slider measurement.
DISK_BAD = T.LDV_DISK_DROPOUT | T.LDV_DISK_CLIPPED
SLIDER_BAD = T.LDV_SLIDER_DROPOUT | T.LDV_SLIDER_CLIPPED


@dataclass
class ControllerConfig:
    """Inverse controller parameters (section 3.2 and 4)."""

    mode: str = param(
        "flying_height",
        "command: flying_height (disk + setpoint), tracking (disk + gap held at control start) "
        "or hysteresis (sine, disk ignored)")
    setpoint_nm: float = param(
        1650.0, "flying-height setpoint (nm)", C.SETPOINT_MIN_NM, C.SETPOINT_MAX_NM,
        read_only=False)  # applied at run time (inverse_controller_node)
    controller_taps: int = param(C.CONTROLLER_TAPS, "FIR length of C_hat", 1, 2000, read_only=True)
    controller_alpha: float = param(
        C.NLMS_ALPHA, "NLMS alpha of the filtered-x update (section 4: as the model)", 0.0, 2.0)
    controller_gamma: float = param(
        C.NLMS_GAMMA, "NLMS gamma of the filtered-x update (um^2)", 0.0, 1.0e6)
    reference_delay_samples: int = param(
        C.REFERENCE_DELAY_SAMPLES, "reference model M(z) = z^-n (section 4: 20)",
        0, 99, read_only=True)
    drive_latency_samples: int = param(
        C.DRIVE_LATENCY_SAMPLES,
        "samples between the measurement a drive is computed from and the sample it is applied "
        "at", 1, 100, read_only=True)
    identification_start_s: float = param(0.0, "training signal from (s)", 0.0, 3600.0)
    identification_end_s: float = param(
        2.0, "training signal until (s); paper: 0-2 s", 0.0, 3600.0)
    control_start_s: float = param(
        6.0, "AIC takes the PZT at (s); paper: 2 s (tracking), 6 s (flying height)", 0.0, 3600.0)
    control_enabled: bool = param(True, "AIC drives the PZT once control_start_s is reached",
                                  read_only=False)  # applied at run time (inverse_controller_node)
    split_dc: bool = param(
        True, "train C_hat on the command's variation and give the drive's constant part a "
        "separate one-weight NLMS channel on a constant reference (a bias; not in hysteresis "
        "mode, whose sine has no constant part); False = the paper's single FIR on x")
    dc_reference_um: float = param(
        1.0, "split_dc: the bias channel's constant reference (um); its weight is the bias drive "
        "per um of reference, so its step does not depend on where the LDV's zero puts the "
        "command's mean", 0.01, 100.0)
    harmonic_orders: int = param(
        0, "spindle-synchronous assist beside the FIR: cancel the residual at harmonics 1..n of "
        "the spindle by a 2-weight filtered-x NLMS each, normalised by the model's gain there "
        "(0 = off, the paper's FIR alone)", 0, 40)
    harmonic_alpha: float = param(0.004, "NLMS alpha of each harmonic channel", 0.0, 1.0)
    harmonic_gain_floor: float = param(
        0.1,
        "a harmonic channel's step is normalised by max(|G_h|, floor x max_h |G_h|)^2: orders "
        "where the model is weak (and least trustworthy) adapt slower instead of with a huge "
        "step", 0.0, 1.0)
    preview: bool = param(
        True, "lead the command by the reference delay using the previous revolution")
    preview_average_revs: int = param(
        16, "revolutions averaged for the spindle period estimate", 1, 1000)
    preview_smoothing_revs: float = param(
        4.0, "revolution preview: time constant (revolutions) of the per-angle average of the "
        "disk measurement the command is read from; 1 = the previous revolution alone; more "
        "keeps non-repeatable runout and sensor dropouts out of the command", 1.0, 1000.0)
    training_kind: str = param("noise", "training signal: noise (band-limited) or prbs")
    training_rms_nm: float = param(
        1000.0, "training signal rms (nm); at most 5000 (the 50 um hysteresis bench run's): a "
        "larger one spans several flying heights and, in flight, pushed the slider into the "
        "disk faster than a retract lifts it (the safety audit: 20 um rms touched down)",
        0.0, 5000.0)
    training_band_hz: float = param(
        500.0,
        "training noise upper band edge (Hz); the compensated head has ~120 Hz bandwidth, so "
        "power above ~500 Hz is wasted against the disturbance", 10.0, 4500.0)
    drive_limit_nm: float = param(
        30000.0, "PZT amplifier range: |drive| is limited to this (nm)", 1.0, 1.0e6)
    hysteresis_amplitude_nm: float = param(
        25000.0, "hysteresis mode: sine amplitude (nm); 25000 = 50 um pp", 0.0, 1.0e6)
    hysteresis_frequency_hz: float = param(
        1.0, "hysteresis mode: sine frequency (Hz)", 0.01, 1000.0)
    open_loop_start_s: float = param(
        0.0, "hysteresis mode: command drives the PZT directly from (s)", 0.0, 3600.0)
    open_loop_end_s: float = param(
        0.0, "hysteresis mode: ... until (s); equal to start = no open-loop phase", 0.0, 3600.0)
    guard_enabled: bool = param(
        True, "divergence guard of the control loop (README, adaptive loop guard): freeze, fall "
        "back to the last good weights, then AIC off; false = the unguarded paper loop")
    guard_settle_s: float = param(
        0.1, "guard: weight and error watchdogs arm this long after control starts (s); "
        "saturation and a weight norm above floor x ratio act at once", 0.0, 3600.0)
    guard_baseline_s: float = param(
        0.5, "guard: time constant of the running baselines of weight norm and error energy "
        "(s)", 1.0e-3, 3600.0)
    guard_fast_samples: int = param(
        20, "guard: averaging length of the error energy compared to its baseline (samples)",
        1, 100000)
    guard_weight_ratio: float = param(
        10.0, "guard: trip when |W_c| exceeds this x its baseline (and the floor)", 1.5, 1.0e6)
    guard_weight_floor: float = param(
        0.5, "guard: |W_c| below this never trips (um/um); the shipped runs converge to ~0.1",
        1.0e-6, 1.0e6)
    guard_error_ratio: float = param(
        16.0, "guard: trip when the error energy exceeds this x its baseline (and the floor "
        "squared)", 1.5, 1.0e9)
    guard_error_floor_nm: float = param(
        200.0, "guard: an error rms below this never trips (nm)", 1.0, 1.0e6)
    guard_saturation_samples: int = param(
        5, "guard: consecutive drive samples at drive_limit_nm or slew-limited that trip (the "
        "plant's supervisor retracts after 10)", 1, 100000)
    guard_slew_nm: float = param(
        5000.0, "guard: a drive step of this or more per sample counts as slew-limited (nm; "
        "the supervisor's default slew limit x Ts)", 1.0, 1.0e6)
    guard_recover_samples: int = param(
        2000, "guard: samples on the last good weights to bring the error back before AIC is "
        "switched off", 1, 10000000)
    guard_ramp_nm_per_sample: float = param(
        50.0, "after a guard action or a reset the drive moves at most this per sample (nm): "
        "a ramp, never a step; AIC off ramps the drive to 0; 50 nm = 0.5 um/ms, slow enough "
        "for the supervisor's 1 ms time-to-contact guard", 1.0, 1.0e6)
    guard_model_ratio: float = param(
        0.5, "during control a model copy whose norm falls below this x the copy in use (a "
        "reset model) is not taken and the controller freezes on the old one", 0.0, 1.0)
    dropout_limit_samples: int = param(
        50, "consecutive invalid LDV samples bridged (no adaptation); a longer dropout is a "
        "fault: AIC off, drive ramped to 0", 1, 1000000)


#: Layout of the controller's packed scalars (:func:`controller_step`).
(F_DISK_AVG, F_DC_WEIGHT, F_E_S, F_XF_DC, F_FIFO_POS, F_X, F_MODEL_SUM, F_READY) = range(8)
#: Stages of :func:`controller_step`: the command and filtered-x part, the adaptive drive.
STAGE_COMMAND, STAGE_DRIVE = 1, 2
#: Layout of the controller's packed constants (:func:`controller_step`).
(K_USE_PV, K_PREVIEW, K_SPLIT, K_BIAS, K_REF_DELAY, K_LATENCY, K_UNIT, K_DC_REF, K_ALPHA,
 K_GAMMA, K_MIN_DEN, K_HARMONICS, K_LIMIT, K_RAMP, K_SLEW) = range(15)


@njit
def controller_step(F, pv, marks, pvbuf, xbuf, xst, abuf, ast, fbuf, fst, fifo, mc, w, harm,
                    kc, stage, k, disk_meas_nm, slider_meas_nm, index_pulse, x_ac_in, gap_nm,
                    adapt):
    """
    Compute the per-sample arithmetic of :meth:`InverseController.step` (one call per sample).

    ``stage`` & STAGE_COMMAND: command x(k) (``use_pv``: from the revolution preview, disk
    measurement and ``gap_nm``, else ``x_ac_in``), the tap-delay lines, the filtered-x
    regressor (P_hat copy ``mc``, delayed by the latency through ``fifo``) and e_s(k).
    ``stage`` & STAGE_DRIVE: the adaptive drive (um) with C_hat (``w``), the bias channel and
    the harmonic channels (``harm`` rows: w_cos, w_sin, |G_h|, arg G_h, mu_h), each adapted on
    e_s if ``adapt``. ``kc``: the packed constants (K_*). Returns (drive_um, x_um, e_s_um);
    drive is 0 without STAGE_DRIVE.
    """
    n_c = w.size
    use_pv, preview, split = kc[K_USE_PV] != 0.0, kc[K_PREVIEW] != 0.0, kc[K_SPLIT] != 0.0
    bias, harmonics = kc[K_BIAS] != 0.0, kc[K_HARMONICS] != 0.0
    ref_delay, latency = int(kc[K_REF_DELAY]), int(kc[K_LATENCY])
    unit, dc_ref = kc[K_UNIT], kc[K_DC_REF]
    alpha, gamma, min_den = kc[K_ALPHA], kc[K_GAMMA], kc[K_MIN_DEN]
    if stage & STAGE_COMMAND:
        if use_pv:
            pv_push(pv, marks, pvbuf, k, disk_meas_nm, index_pulse)
            if preview and pv[PV_MARKS] >= 2:
                disk_ahead = pv_ahead(pv, pvbuf, k)
            else:
                disk_ahead = disk_meas_nm
            # ~0.1 s mean disk position
            F[F_DISK_AVG] += (disk_meas_nm - F[F_DISK_AVG]) * 1.0e-3
            x_ac = (disk_ahead - F[F_DISK_AVG]) / unit
            x_dc = (F[F_DISK_AVG] + gap_nm) / unit
        else:
            x_ac = x_ac_in
            x_dc = 0.0
        x = x_ac + x_dc
        F[F_X] = x
        p = tdl_push(xbuf, xst, x)
        e_s = xbuf[p + ref_delay] - slider_meas_nm / unit  # M x(k) = x(k - 20)
        F[F_E_S] = e_s
        if split:
            p = tdl_push(abuf, ast, x_ac)
            xa = abuf[p:p + mc.size]
        else:
            xa = xbuf[p:p + mc.size]
        # filtered-x regressor: P_hat copy on the FIR's input, delayed by the latency
        i = int(F[F_FIFO_POS])
        xf = fifo[0, i]
        fifo[0, i] = dot(mc, xa)
        tdl_push(fbuf, fst, xf)
        if bias:
            # the bias channel's constant reference r: P_hat r = P_hat(1) r (model DC gain)
            F[F_XF_DC] = fifo[1, i]
            fifo[1, i] = F[F_MODEL_SUM] * dc_ref
        F[F_FIFO_POS] = (i + 1) % latency
        F[F_READY] = pv[PV_MARKS] >= 2
    e_s = F[F_E_S]
    drive = 0.0
    if stage & STAGE_DRIVE:
        p = int(fst[0])
        if adapt:
            nlms_apply(w, fbuf[p:p + n_c], e_s, fst[1], alpha, gamma, min_den)
        p = int(ast[0]) if split else int(xst[0])
        drive = dot(abuf[p:p + n_c] if split else xbuf[p:p + n_c], w)
        if bias:
            xf_dc = F[F_XF_DC]
            if adapt:
                den = gamma + xf_dc * xf_dc
                if den > 0.0:
                    F[F_DC_WEIGHT] += alpha * e_s * xf_dc / den
            drive += F[F_DC_WEIGHT] * dc_ref
        if harmonics and F[F_READY] != 0.0:
            drive += harmonic_step(harm, pv, k, e_s if adapt else 0.0, latency)
    return drive, F[F_X], e_s


#: Index of each array in the controller's packed buffer (:meth:`InverseController._pack`).
(A_F, A_PV, A_MARKS, A_PVBUF, A_XBUF, A_XST, A_ABUF, A_AST, A_FBUF, A_FST, A_FIFO, A_MC, A_W,
 A_HARM, A_KC, A_GS, A_GP) = range(17)


@njit
def controller_step_packed(A, stage, k, disk_meas_nm, slider_meas_nm, index_pulse, x_ac_in,
                           gap_nm, adapt):
    """:func:`controller_step` on the arrays packed in ``A`` (the controller's _kernel_args)."""
    return controller_step(
        view1(A, A_F), view1(A, A_PV), view1(A, A_MARKS), view1(A, A_PVBUF), view1(A, A_XBUF),
        view1(A, A_XST), view1(A, A_ABUF), view1(A, A_AST), view1(A, A_FBUF), view1(A, A_FST),
        view2(A, A_FIFO), view1(A, A_MC), view1(A, A_W), view2(A, A_HARM), view1(A, A_KC),
        stage, k, disk_meas_nm, slider_meas_nm, index_pulse, x_ac_in, gap_nm, adapt)


#: Bits of the ``flags`` argument of :func:`controller_sample_packed` (besides the STAGE_* bits).
(FL_ADAPT, FL_CONTROL, FL_DRIVES, FL_WATCH, FL_INDEX, FL_RAMPING) = (4, 8, 16, 32, 64, 128)


@njit
def controller_sample_packed(A, flags, k, disk_meas_nm, slider_meas_nm, x_ac_in, gap_nm,
                             other_nm, prev_nm):
    """
    Run one sample of the controller: the kernel, then the drive and the guard.

    (:func:`controller_step_packed`, :func:`controller_finish_packed`.) ``flags``: the stage
    bits and the FL_* bits (few arguments: each costs its conversion on every call); the drive
    limit, ramp and slew are the packed constants K_LIMIT, K_RAMP, K_SLEW. Returns (drive_nm,
    x_um, e_s_um, limited, ramping, the guard's R_* code, the weight norm it saw).
    """
    kc = view1(A, A_KC)
    drive_um, x, e_s = controller_step_packed(
        A, flags & (STAGE_COMMAND | STAGE_DRIVE), k, disk_meas_nm, slider_meas_nm,
        (flags & FL_INDEX) != 0, x_ac_in, gap_nm, (flags & FL_ADAPT) != 0)
    drive, limited, ramping, code, wn = controller_finish_packed(
        A, k, drive_um, e_s, (flags & FL_CONTROL) != 0, (flags & FL_DRIVES) != 0, other_nm,
        prev_nm, (flags & FL_RAMPING) != 0, (flags & FL_WATCH) != 0, kc[K_LIMIT], kc[K_RAMP],
        kc[K_SLEW])
    return drive, x, e_s, limited, ramping, code, wn


@njit
def controller_finish_packed(A, k, drive_um, e_s, control, drives, other_nm, prev_nm, ramping,
                             watch, limit_nm, ramp_nm, slew_nm):
    """
    Finish the drive of :meth:`InverseController.step` after the kernel, and step its guard.

    ``control``: the control phase (the drive is C_hat's, 0 if not ``drives``), else the
    phase's own drive ``other_nm`` (training, open-loop sine or 0). Limits the drive to
    ``limit_nm``, ramps it from ``prev_nm`` (at most ``ramp_nm`` per sample) while
    ``ramping`` or the guard is off, then on a ``watch`` sample steps the guard (control) or
    feeds it the error (otherwise). Returns (drive_nm, limited, ramping, R_* code, weight norm).
    """
    drive = drive_um * AIC_UNIT_NM if control and drives else (0.0 if control else other_nm)
    limited = False
    if drive > limit_nm or drive < -limit_nm:
        drive = limit_nm if drive > 0 else -limit_nm
        limited = True
    gs = view1(A, A_GS)
    gp = view1(A, A_GP)
    if ramping or gs[G.S_STATE] == 2.0:
        # a ramp from the last drive, never a step (after a reset or a guard action)
        if drive > prev_nm + ramp_nm:
            drive = prev_nm + ramp_nm
        elif drive < prev_nm - ramp_nm:
            drive = prev_nm - ramp_nm
        else:
            ramping = False
    code = G.R_NONE
    wn = 0.0
    if control and watch:
        slewed = drive - prev_nm >= slew_nm or prev_nm - drive >= slew_nm
        w = view1(A, A_W)
        wn = math.sqrt(dot(w, w))
        code = G.guard_step(gs, gp, k, wn, e_s, limited or slewed)
    elif watch:
        G.guard_observe(gs, gp, e_s)
    return drive, limited, ramping, code, wn


@njit
def harmonic_step(harm, pv, k, e_s, latency):
    """
    Spindle-synchronous assist: adapt the channels on e_s(k), return their drive for k + L.

    Each order h drives a_h cos(h theta) + b_h sin(h theta) at the spindle angle theta of the
    sample the drive is applied at; its filtered reference is the same pair shifted by the
    model copy's response G_h at that frequency (the plant seen by the drive), and the NLMS
    step is normalised by |G_h|^2, so every order converges at about the same rate - unlike
    one FIR over the whole command, whose normalisation the once-around dominates.
    """
    theta_k = pv_angle(pv, k)
    theta_j = theta_k + 2.0 * math.pi * latency / pv[PV_PERIOD]
    drive = 0.0
    for i in range(harm.shape[0]):
        h = i + 1
        # filtered references: the response at sample k to unit cos / sin channels
        step = harm[i, 4] * e_s * harm[i, 2]
        ph = h * theta_k + harm[i, 3]
        harm[i, 0] += step * math.cos(ph)
        harm[i, 1] += step * math.sin(ph)
        drive += harm[i, 0] * math.cos(h * theta_j) + harm[i, 1] * math.sin(h * theta_j)
    return drive


def _first_sample_at(t_s: float) -> int:
    """Return the first sample j >= 0 with j * SAMPLE_PERIOD_S >= t_s (phase's product)."""
    if not t_s > 0.0:
        return 0
    j = int(math.ceil(t_s / C.SAMPLE_PERIOD_S))
    while j > 0 and (j - 1) * C.SAMPLE_PERIOD_S >= t_s:
        j -= 1
    while j * C.SAMPLE_PERIOD_S < t_s:
        j += 1
    return j


class InverseController:
    """C_hat(z) with its filtered-x training; ``step`` once per sample."""

    def __init__(self, config: Optional[ControllerConfig] = None, seed: int = 0):
        self.config = config or ControllerConfig()
        if self.config.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.config.mode!r}")
        self._seed = seed
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        c = self.config
        self._F = np.zeros(8)  # packed scalars of controller_step (F_*)
        self.reset_controller()
        self.model_copy = np.zeros(C.MODEL_TAPS)
        self._pending: list[tuple[int, np.ndarray]] = []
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
        self.control_enabled = c.control_enabled
        self.identification_forced: Optional[bool] = None  # None: follow the schedule
        self._tracking_gap_nm: Optional[float] = None
        self._fh_avg = 0.0
        self._F[F_DISK_AVG] = 0.0
        self._F[F_MODEL_SUM] = 0.0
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
        self._ph_forced = self._ph_enabled = None

    def reset_controller(self) -> None:
        """Forget C_hat (weights to zero) and its filtered-x history."""
        c = self.config
        self.filter = NlmsFilter(c.controller_taps, c.controller_alpha, c.controller_gamma)
        self._xf_tdl = TapDelayLine(c.controller_taps)
        # the filtered-x and bias references delayed by the latency (a ring, F_FIFO_POS)
        self._fifo = np.zeros((2, c.drive_latency_samples))
        self._F[F_FIFO_POS] = 0.0
        self.dc_weight = 0.0
        n = c.harmonic_orders
        # per order: (cos, sin) weights (um), |G_h|, arg G_h and the NLMS step (harmonic_step)
        self._harm = np.zeros((n, 5))
        self.harmonic_weights = self._harm[:, 0:2]
        self._harm_orders = np.arange(1, n + 1, dtype=float)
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
        return float(self._F[F_DC_WEIGHT])

    @dc_weight.setter
    def dc_weight(self, value: float) -> None:
        self._F[F_DC_WEIGHT] = value

    @property
    def _disk_avg(self) -> float:
        return float(self._F[F_DISK_AVG])

    def _kernel_args(self) -> tuple:
        pv = self._preview
        c = self.config
        f = self.filter
        hyst = c.mode == "hysteresis"
        kc = np.array([not hyst, c.preview, c.split_dc, c.split_dc and not hyst,
                       c.reference_delay_samples, c.drive_latency_samples, C.AIC_UNIT_NM,
                       c.dc_reference_um, f.alpha, f.gamma, f.min_denominator,
                       c.harmonic_orders > 0, c.drive_limit_nm, c.guard_ramp_nm_per_sample,
                       c.guard_slew_nm], dtype=float)
        g = self.guard
        xt, xa, xf = self._x_tdl, self._xac_tdl, self._xf_tdl
        A, v = pack_arrays([self._F, pv.pv, pv.marks, pv.buf, xt.buf, xt.st, xa.buf, xa.st,
                            xf.buf, xf.st, self._fifo, self.model_copy, f.w, self._harm, kc,
                            g.gs, g.gp])
        # from here on every part of the state is a view of A (the kernel's one argument)
        (self._F, pv.pv, pv.marks, pv.buf, xtb, xts, xab, xas, xfb, xfs, self._fifo,
         self.model_copy, f._w, self._harm, _, g.gs, g.gp) = v
        xt.rebind(xtb, xts)
        xa.rebind(xab, xas)
        xf.rebind(xfb, xfs)
        self.harmonic_weights = self._harm[:, 0:2]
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
        w = np.array(weights_um, dtype=float)
        if w.size < C.MODEL_TAPS:
            w = np.concatenate((w, np.zeros(C.MODEL_TAPS - w.size)))
        self._pending.append((sample_index + C.MODEL_COPY_LATENCY_SAMPLES, w))

    def _take_model_copy(self, k: int, w: np.ndarray) -> None:
        """Use a new model copy, unless it collapsed during control (a reset model)."""
        c = self.config
        if (c.guard_enabled and c.guard_model_ratio > 0.0
                and self.phase(k + c.drive_latency_samples) == "control"
                and self.guard.state != G.OFF):
            old = G.weight_norm(self.model_copy)
            new = G.weight_norm(w)
            if old > 0.0 and not new >= c.guard_model_ratio * old:
                self.freeze(f"model copy norm fell from {old:.4g} to {new:.4g} (model reset?): "
                            "old copy kept, adaptation frozen")
                return
        self.model_copy[:] = w  # in place: the kernel's argument
        self._F[F_MODEL_SUM] = float(self.model_copy.sum())  # once per copy, not per sample
        self._harm_stale = True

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
        self.setpoint_nm = h
        return True, f"flying-height setpoint {h:g} nm"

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
            b = _first_sample_at(x)
            if b <= j:
                lo = max(lo, b)
            else:
                hi = min(hi, b)
        self._ph_lo, self._ph_hi, self._ph_val = lo, hi, ph
        self._ph_forced, self._ph_enabled = self.identification_forced, self.control_enabled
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
        c = self.config
        self.k = k
        unit = C.AIC_UNIT_NM
        valid = True
        held = False
        if drive_overridden:
            self._hold_left = C.MODEL_TAPS + 1
        if self._hold_left:
            # the supervisor drove the head (e.g. parked, the slider LDV out of range): these
            # samples are not the controller's loop and no LDV dropout episode either
            self._hold_left -= 1
            self.held_samples += 1
            held = True
            self._invalid_run = 0
        if validity:
            valid = False
            if not held:
                self._invalid_run += 1
            self.invalid_samples += 1
            if validity & DISK_BAD:
                disk_meas_nm = (self._preview.predict(k) if self._preview.ready
                                else self._last_disk_nm)
            if validity & SLIDER_BAD:
                slider_meas_nm = self._last_slider_nm
            if self._invalid_run == c.dropout_limit_samples + 1 and self.guard.state != G.OFF:
                self.guard.force(k, G.DISABLE, f"LDV invalid for {self._invalid_run} samples "
                                 f"(mask {int(validity)}): AIC off, drive ramps to 0")
                self._ramping = True
        else:
            self._invalid_run = 0
            self._last_disk_nm = disk_meas_nm
            self._last_slider_nm = slider_meas_nm
            fh = slider_meas_nm - disk_meas_nm
            self._fh_avg += (fh - self._fh_avg) * 0.01  # ~10 ms average of the gap (tracking)
        watch = valid and not held  # adapt and guard on this sample
        while self._pending and self._pending[0][0] <= k:
            self._take_model_copy(k, self._pending.pop(0)[1])

        # 1. command x(k) (um), as a slowly varying part x_dc and the variation x_ac
        hyst = c.mode == "hysteresis"
        x_ac = gap = 0.0
        if hyst:
            x_ac = c.hysteresis_amplitude_nm * math.sin(
                2.0 * math.pi * c.hysteresis_frequency_hz
                * (k + c.reference_delay_samples) * C.SAMPLE_PERIOD_S) / unit
        elif c.mode == "tracking":
            if self._tracking_gap_nm is None and k * C.SAMPLE_PERIOD_S >= c.control_start_s:
                self._tracking_gap_nm = self._fh_avg
            gap = self._tracking_gap_nm if self._tracking_gap_nm is not None else self._fh_avg
        else:
            gap = self.setpoint_nm
        j = k + c.drive_latency_samples
        if (self._ph_lo <= j < self._ph_hi and self._ph_forced == self.identification_forced
                and self._ph_enabled == self.control_enabled):
            phase = self._ph_val
        else:
            phase = self._phase_span(j)
        guard = self.guard
        g_state = guard.gs[G.S_STATE]  # 0 ok, 1 frozen, 2 off
        control = phase == "control"
        drives = control and g_state != 2.0
        # 3. (control) train C_hat on the system error (fig. 4), then drive with it
        adapt = drives and watch and g_state == 0.0
        # the fallback copy is taken before this sample's update
        pre = self._snapshot() if adapt and guard.snapshot_due(k) else None
        if self._kargs is None:
            self._kargs = self._kernel_args()
        # (hysteresis mode: a command without a constant part, the bench sine: no bias channel)
        # one draw per sample, whatever the phase: the same sequence in every run
        training = self._training.step()
        if phase == "identify":
            other = training
        elif phase == "open_loop":
            other = c.hysteresis_amplitude_nm * math.sin(
                2.0 * math.pi * c.hysteresis_frequency_hz * j * C.SAMPLE_PERIOD_S)
        else:
            other = 0.0
        A = self._kargs[0]
        stage = STAGE_COMMAND | STAGE_DRIVE if drives else STAGE_COMMAND
        index = spindle_index > 0.5
        if drives and c.harmonic_orders and self._harm_stale:
            # a new model copy: its response at the harmonics, at the period of this sample
            controller_step_packed(A, STAGE_COMMAND, k, float(disk_meas_nm),
                                   float(slider_meas_nm), index, x_ac, float(gap), adapt)
            if self._preview.ready:
                self._harmonic_gains()
            stage = STAGE_DRIVE
        flags = (stage | (FL_ADAPT if adapt else 0) | (FL_CONTROL if control else 0)
                 | (FL_DRIVES if drives else 0) | (FL_WATCH if watch else 0)
                 | (FL_INDEX if index else 0) | (FL_RAMPING if self._ramping else 0))
        drive, x, e_s, limited, self._ramping, code, wn = controller_sample_packed(
            A, flags, k, float(disk_meas_nm), float(slider_meas_nm), x_ac, float(gap), other,
            self.last_drive_nm)
        if limited:
            self.drive_limited_samples += 1
        if code:
            ev = guard.handle(code, k, wn, None if pre is None else (lambda: pre))
            if ev is not None and ev.action == G.FREEZE:
                self._restore(guard.last_good())
                self._ramping = True
            elif ev is not None and ev.action == G.DISABLE:
                self._ramping = True
        self.last_drive_nm = drive
        self.last_system_error_nm = e_s * unit
        return drive, x * unit, e_s * unit, phase

    def _harmonic_gains(self) -> None:
        """P_hat copy's response G_h at the harmonics and the channels' NLMS steps."""
        c = self.config
        w = self.model_copy
        g = np.exp(-1j * np.outer(2.0 * math.pi * self._harm_orders
                                  / self._preview.period_samples, np.arange(w.size))) @ w
        mag = np.abs(g)
        floor = c.harmonic_gain_floor * mag.max()
        self._harm[:, 2] = mag
        self._harm[:, 3] = np.angle(g)
        self._harm[:, 4] = c.harmonic_alpha / (1e-12 + np.maximum(mag, floor) ** 2)
        self._harm_stale = False

    @property
    def weights(self) -> np.ndarray:
        """C_hat impulse response (um of drive per um of command)."""
        return self.filter.w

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
from nfodd_common.kernels import dot, njit, np_sum, pack_arrays, packed_field, view1, view2
from nfodd_common.params import param

from . import guard as G
from .nlms import NlmsFilter, TapDelayLine, nlms_apply, tdl_push
from .preview import (PV_MARKS, PV_PERIOD, RevolutionPreview, pv_ahead, pv_angle, pv_predict,
                      pv_push)
from .training import TrainingConfig, TrainingSignal

MODES = ("flying_height", "tracking", "hysteresis")
#: Values of ``harmonic_gain_estimate``.
HARMONIC_GAIN_ESTIMATES = ("model", "data")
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
    setpoint_schedule: tuple = param(
        (), "flying_height mode: timed setpoint changes, pairs [time_s, setpoint_nm] in "
        "increasing time (a flat list t0, sp0, t1, sp1, ... as a ROS double array; a scenario "
        "file may write [[7.0, 3000], [9.0, 300]]); each is applied before its first sample "
        "as a service call would be (refused ones are logged and leave no change)")
    setpoint_rate_nm_per_s: float = param(
        20000.0, "flying_height mode: a setpoint change reaches the command as a ramp of at "
        "most this rate (nm/s), never a step (a step is a step of the system error: 1350 nm "
        "tripped the guard's error watch); 20000 = 2 nm per sample, a 2850 nm step in 0.14 s, "
        "which the bias channel follows within a few hundred nm", 1.0, 1.0e9)
    setpoint_floor_nm: float = param(
        200.0, "flying_height mode: a setpoint change is refused when setpoint - 3 x the "
        "rms of the system error about its mean (the ripple the loop leaves, over ~0.1 s "
        "under control) would fall below this (nm); 200 = the "
        "plant supervisor's default min_flying_height_nm + guard_margin_nm, its near-contact "
        "band: keep it at least there (scenarios are checked), or an accepted setpoint is a "
        "retract", 0.0, 3000.0)
    split_dc: bool = param(
        True, "train C_hat on the command's variation and give the drive's constant part a "
        "separate one-weight NLMS channel on a constant reference (a bias; not in hysteresis "
        "mode, whose sine has no constant part); False = the paper's single FIR on x")
    dc_reference_um: float = param(
        1.0, "split_dc: the bias channel's constant reference (um); its weight is the bias "
        "drive per um of reference, so its step does not depend on where the LDV's zero puts "
        "the command's mean; with 1 um its filtered reference (the model's DC gain, 0.2-0.9) "
        "is small against controller_gamma and the bias follows at a rate that goes with the "
        "gain squared (~50 ms at 1650 nm, ~0.5 s near 150 nm); 10 um normalises the step "
        "(the same rate at every height: the setpoint-steps scenario) but follows a wrong "
        "model DC gain 10x faster too (flying-height-1650 seed 1009 diverged)", 0.01, 100.0)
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
    harmonic_gain_estimate: str = param(
        "model",
        "the plant response G_h a harmonic channel's filtered reference and step use: model "
        "(the P_hat copy's response at the order, recomputed for every new copy) or data (the "
        "copy's response as the prior, within +-floor x max_h |G_h|, combined with G_h "
        "measured from the error's response to the drive's changes, revolution by revolution: "
        "Delta e_h = -G_h Delta u_h, where the repeatable disturbance cancels)")
    harmonic_estimate_noise_nm: float = param(
        3.0, "harmonic_gain_estimate data: rms of the per-revolution change of the error's "
        "phasor at an order when the drive does not change (nm; flutter and sensor noise)",
        0.01, 1.0e4)
    harmonic_estimate_transient: float = param(
        0.5, "harmonic_gain_estimate data: a revolution pair's noise at an order also counts "
        "this share of the change of the error at the other orders and of its mean (rms): "
        "after a large change of the drive the response is not yet the steady G_h U_h (the "
        "head loop settles in ~2 revolutions) and its transient leaks into every order", 0.0,
        100.0)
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


def setpoint_schedule_samples(schedule) -> list[tuple[int, float]]:
    """
    Return ``setpoint_schedule`` (flat or pairs) as [(first sample, setpoint_nm)], checked.

    Raises ValueError (one line) for an odd count, a time not after the one before (or not
    above 0) and a setpoint outside the declared range.
    """
    from nfodd_common.params import number_list
    flat = number_list("setpoint_schedule", schedule)
    if len(flat) % 2:
        raise ValueError(f"setpoint_schedule: {len(flat)} numbers, not [time_s, setpoint_nm] "
                         "pairs")
    out: list[tuple[int, float]] = []
    last = 0.0
    for i in range(0, len(flat), 2):
        t, v = flat[i], flat[i + 1]
        where = f"setpoint_schedule entry {i // 2 + 1} [{t:g}, {v:g}]"
        if not t > last:
            raise ValueError(f"{where}: time {t:g} s must be after "
                             f"{'the previous entry' if out else '0 s'}")
        if not (C.SETPOINT_MIN_NM <= v <= C.SETPOINT_MAX_NM):
            raise ValueError(f"{where}: setpoint {v:g} nm is outside "
                             f"[{C.SETPOINT_MIN_NM:g}, {C.SETPOINT_MAX_NM:g}] nm")
        out.append((_first_sample_at(t), v))
        last = t
    return out


#: Layout of the controller's packed scalars (:func:`controller_step`; the last two: the
#: system error's running mean and mean square under control, :func:`controller_finish_packed`).
(F_DISK_AVG, F_DC_WEIGHT, F_E_S, F_XF_DC, F_FIFO_POS, F_X, F_MODEL_SUM, F_READY, F_ES_MEAN,
 F_ES_SQ) = range(10)
F_SIZE = F_ES_SQ + 1
#: time constant of that running mean and mean square (samples): 0.1 s, 9 revolutions
RIPPLE_SAMPLES = 1000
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
            drive += harmonic_step(harm, pv, k, e_s, adapt, latency, drive)
    return drive, F[F_X], e_s


#: Index of each array in the controller's packed buffer (:meth:`InverseController._pack`):
#: ... the guard's state and parameters, the per-sample state of :meth:`InverseController.step`
#: (Q_*) and the training signal's block and position (training.TrainingSignal).
(A_F, A_PV, A_MARKS, A_PVBUF, A_XBUF, A_XST, A_ABUF, A_AST, A_FBUF, A_FST, A_FIFO, A_MC, A_W,
 A_HARM, A_KC, A_GS, A_GP, A_Q, A_TBLK, A_TST, A_PEND_W, A_PEND_K, A_GOOD) = range(23)
#: ... then the queued model copies (a ring of PENDING_MAX weight vectors and the samples they
#: fall due) and the guard's fallback snapshots (rows 0, 1: the last two, oldest first; row 2:
#: this sample's, taken before its update), each row C_hat's weights, the bias weight and the
#: harmonic channels' (cos, sin) weights. A copy falls due MODEL_COPY_LATENCY_SAMPLES after
#: its snapshot and the modeler may snapshot every sample (``copy_period_samples`` 1): up to
#: that many + 1 are queued (16 overflowed at a copy period below 7: the safety property test).
PENDING_MAX = C.MODEL_COPY_LATENCY_SAMPLES + 1
#: Layout of the controller's packed per-sample state (A_Q; properties of the class keep the
#: attribute names): the last sample, the held samples to come after a supervisor override,
#: the held and invalid samples, the current invalid run, the last valid disk and slider
#: measurements, the gap average, the tracking gap (NaN: not taken yet), the setpoint, the
#: phase's span [lo, hi) of drive samples and its PH_* code, the sample the first queued model
#: copy falls due (Q_NONE: none), the harmonic gains stale, ramping, the last drive, the last
#: system error (nm), the drive-limited samples; then the configuration the compiled sample
#: needs: whether it may run (not hysteresis mode, noise training), tracking mode, and the
#: first sample of control_start_s (the tracking gap is taken there); the queued model copies'
#: ring (head, count), guard_model_ratio (0: no check), the fallback snapshots kept (0 ... 2) and
#: the sample of each; hysteresis mode, its sine's amplitude and frequency, and
#: dropout_limit_samples; the flying-height gap the command uses now (the setpoint's ramp,
#: :func:`setpoint_ramp`) and its rate (nm per sample).
(Q_K, Q_HOLD_LEFT, Q_HELD, Q_INVALID, Q_INVALID_RUN, Q_LAST_DISK, Q_LAST_SLIDER, Q_FH_AVG,
 Q_TRACK_GAP, Q_SETPOINT, Q_PH_LO, Q_PH_HI, Q_PH_CODE, Q_NEXT_DUE, Q_HARM_STALE, Q_RAMPING,
 Q_LAST_DRIVE, Q_LAST_ES, Q_LIMITED, Q_FAST_OK, Q_TRACKING, Q_TRACK_FROM, Q_PEND_HEAD, Q_PEND_N,
 Q_MODEL_RATIO, Q_GOOD_N, Q_GOOD_K0, Q_GOOD_K1, Q_HYST, Q_AMP, Q_FREQ, Q_DROP_LIMIT, Q_GAP,
 Q_SP_RATE) = range(34)
Q_SIZE = Q_SP_RATE + 1
Q_NONE = 1.0e18
#: Phases of :meth:`InverseController.phase` and their codes (Q_PH_CODE).
PHASES = ("identify", "open_loop", "control", "idle")
PH_IDENTIFY, PH_OPEN_LOOP, PH_CONTROL, PH_IDLE = 0.0, 1.0, 2.0, 3.0
_PHASE_CODES = {p: float(i) for i, p in enumerate(PHASES)}
#: What :func:`controller_fast` did: declined (nothing changed), the whole sample, or all but
#: the guard's action (its R_* code is for :meth:`InverseController._guard_action`).
CTRL_DECLINED, CTRL_DONE, CTRL_GUARD = 0, 1, 2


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
        # the ripple the loop leaves (InverseController.ripple_rms_nm): its mean is removed,
        # so a setpoint ramp's lag is not ripple
        F = view1(A, A_F)
        F[F_ES_MEAN] += (e_s - F[F_ES_MEAN]) * (1.0 / RIPPLE_SAMPLES)
        F[F_ES_SQ] += (e_s * e_s - F[F_ES_SQ]) * (1.0 / RIPPLE_SAMPLES)
    elif watch:
        G.guard_observe(gs, gp, e_s)
    return drive, limited, ramping, code, wn


#: Columns of a harmonic channel's row (``harm``, :func:`harmonic_step`): the weights (um), the
#: response G_h the channel uses (magnitude, phase) and its NLMS step; then, for
#: ``harmonic_gain_estimate: data``, G_h (re, im), the model copy's G_h and its variance (the
#: prior), the data's information sums (b = sum conj(x) y / s^2, I = sum |x|^2 / s^2), the
#: error's and the drive's phasor sums of the open revolution, the drive's phasor of the last
#: closed revolution and the previous (error, drive) pair. Per channel set, in row 0 only: the
#: sample count of the open revolution, its length, the flags (error block clean, drive block
#: ready, previous pair held, drive blocks complete), the noise variance, the transient share,
#: alpha, the floor ratio, the data switch and the error's sum and previous mean (its DC part).
(H_WC, H_WS, H_MAG, H_ARG, H_MU, H_G_RE, H_G_IM, H_M_RE, H_M_IM, H_M_VAR, H_B_RE, H_B_IM,
 H_INFO, H_EACC_RE, H_EACC_IM, H_UACC_RE, H_UACC_IM, H_U_RE, H_U_IM, H_EP_RE, H_EP_IM, H_UP_RE,
 H_UP_IM, H_COUNT, H_BLOCK, H_E_OK, H_U_READY, H_PAIRED, H_U_FULL, H_NOISE, H_TRANSIENT,
 H_ALPHA, H_FLOOR, H_DATA, H_EACC_DC, H_EP_DC) = range(36)
HARM_COLUMNS = 36
#: data estimate: a revolution pair is used only if its error change exceeds this x the noise
ESTIMATE_GATE = 2.0


@njit
def controller_fast(A, k, disk_meas_nm, slider_meas_nm, spindle_index, validity, overridden):
    """
    Run the common sample of :meth:`InverseController.step` compiled, or decline it untouched.

    Declines (CTRL_DECLINED, nothing changed) when the sample needs the Python step: a
    supervisor override or the held samples after one, an LDV-invalid run reaching its limit,
    a model copy the guard refuses (or two falling due at once), the edge of the phase's span,
    the tracking gap being taken, stale harmonic gains, a training block to refill, or PRBS
    training. A model copy falling due and the guard's
    fallback snapshot are taken here as the Python step takes them. Else it runs the whole
    sample (prologue, :func:`controller_sample_packed`, counters) and returns CTRL_DONE, or
    CTRL_GUARD when the guard reported an action (:meth:`InverseController._guard_action`
    records it). Returns (status, drive_nm, command_nm, system_error_nm, PH_* code, R_* code,
    weight norm).
    """
    Q = view1(A, A_Q)
    kc = view1(A, A_KC)
    j = k + int(kc[K_LATENCY])
    if (Q[Q_FAST_OK] == 0.0 or overridden or Q[Q_HOLD_LEFT] != 0.0
            or not (Q[Q_PH_LO] <= j < Q[Q_PH_HI])):
        return CTRL_DECLINED, 0.0, 0.0, 0.0, 0.0, G.R_NONE, 0.0
    valid = validity == 0
    gs = view1(A, A_GS)
    if not valid and Q[Q_INVALID_RUN] + 1.0 == Q[Q_DROP_LIMIT] + 1.0 and gs[G.S_STATE] != 2.0:
        return CTRL_DECLINED, 0.0, 0.0, 0.0, 0.0, G.R_NONE, 0.0  # the guard.force of a fault
    tracking = Q[Q_TRACKING] != 0.0
    if tracking and math.isnan(Q[Q_TRACK_GAP]) and k >= Q[Q_TRACK_FROM]:
        return CTRL_DECLINED, 0.0, 0.0, 0.0, 0.0, G.R_NONE, 0.0
    tst = view1(A, A_TST)
    tblk = view1(A, A_TBLK)
    pos = int(tst[0])
    if pos >= tblk.size:
        return CTRL_DECLINED, 0.0, 0.0, 0.0, 0.0, G.R_NONE, 0.0
    gp = view1(A, A_GP)
    g_state = gs[G.S_STATE]
    phase = Q[Q_PH_CODE]
    control = phase == PH_CONTROL
    drives = control and g_state != 2.0
    adapt = drives and valid and g_state == 0.0
    snap = adapt and gp[G.P_ENABLED] != 0.0 and (
        gs[G.S_START] < 0.0 or (k - int(gs[G.S_START])) % int(gp[G.P_SNAP]) == 0)
    take = Q[Q_NEXT_DUE] <= k  # a model copy falls due (InverseController._take_model_copy)
    if take:
        pk = view1(A, A_PEND_K)
        head = int(Q[Q_PEND_HEAD])
        if Q[Q_PEND_N] > 1.0 and pk[(head + 1) % pk.size] <= k:
            return CTRL_DECLINED, 0.0, 0.0, 0.0, 0.0, G.R_NONE, 0.0
        ratio = Q[Q_MODEL_RATIO]
        if ratio > 0.0 and control and g_state != 2.0:
            mc = view1(A, A_MC)
            new_w = view1(A, A_PEND_W)[head * mc.size:(head + 1) * mc.size]
            if model_copy_collapsed(mc, new_w, ratio)[0]:
                return CTRL_DECLINED, 0.0, 0.0, 0.0, 0.0, G.R_NONE, 0.0
    if drives and kc[K_HARMONICS] != 0.0 and (Q[Q_HARM_STALE] != 0.0 or take):
        return CTRL_DECLINED, 0.0, 0.0, 0.0, 0.0, G.R_NONE, 0.0
    if take:
        pk = view1(A, A_PEND_K)
        head = int(Q[Q_PEND_HEAD])
        mc = view1(A, A_MC)
        mc[:] = view1(A, A_PEND_W)[head * mc.size:(head + 1) * mc.size]
        view1(A, A_F)[F_MODEL_SUM] = np_sum(mc)
        Q[Q_HARM_STALE] = 1.0
        head = (head + 1) % pk.size
        Q[Q_PEND_HEAD] = head
        Q[Q_PEND_N] -= 1.0
        Q[Q_NEXT_DUE] = pk[head] if Q[Q_PEND_N] > 0.0 else Q_NONE
    good = view2(A, A_GOOD)
    if snap:
        # the fallback copy is taken before this sample's update (InverseController._snapshot)
        _good_row(A, good[2])
    # a sample not held: what the Python step does on it
    Q[Q_K] = k
    if valid:
        Q[Q_INVALID_RUN] = 0.0
        Q[Q_LAST_DISK] = disk_meas_nm
        Q[Q_LAST_SLIDER] = slider_meas_nm
        fh = slider_meas_nm - disk_meas_nm
        Q[Q_FH_AVG] += (fh - Q[Q_FH_AVG]) * 0.01
    else:
        Q[Q_INVALID_RUN] += 1.0
        Q[Q_INVALID] += 1.0
        if validity & DISK_BAD:
            pv = view1(A, A_PV)
            disk_meas_nm = (pv_predict(pv, view1(A, A_PVBUF), k) if pv[PV_MARKS] >= 2
                            else Q[Q_LAST_DISK])
        if validity & SLIDER_BAD:
            slider_meas_nm = Q[Q_LAST_SLIDER]
    x_ac = 0.0
    if Q[Q_HYST] != 0.0:
        x_ac = Q[Q_AMP] * math.sin(2.0 * math.pi * Q[Q_FREQ] * (k + int(kc[K_REF_DELAY]))
                                   * C.SAMPLE_PERIOD_S) / AIC_UNIT_NM
        gap = 0.0
    elif tracking:
        gap = Q[Q_FH_AVG] if math.isnan(Q[Q_TRACK_GAP]) else Q[Q_TRACK_GAP]
    else:
        gap = setpoint_ramp(Q)
    training = tblk[pos]  # one draw per sample, whatever the phase
    tst[0] = pos + 1
    tst[1] += 1.0
    if phase == PH_IDENTIFY:
        other = training
    elif phase == PH_OPEN_LOOP:
        other = Q[Q_AMP] * math.sin(2.0 * math.pi * Q[Q_FREQ] * j * C.SAMPLE_PERIOD_S)
    else:
        other = 0.0
    flags = STAGE_COMMAND | STAGE_DRIVE if drives else STAGE_COMMAND
    if adapt:
        flags |= FL_ADAPT
    if control:
        flags |= FL_CONTROL
    if drives:
        flags |= FL_DRIVES
    if valid:
        flags |= FL_WATCH
    if spindle_index > 0.5:
        flags |= FL_INDEX
    if Q[Q_RAMPING] != 0.0:
        flags |= FL_RAMPING
    drive, x, e_s, limited, ramping, code, wn = controller_sample_packed(
        A, flags, k, disk_meas_nm, slider_meas_nm, x_ac, gap, other, Q[Q_LAST_DRIVE])
    if code == G.R_SNAP:
        _push_good(Q, good, k)
        code = G.R_NONE
    if limited:
        Q[Q_LIMITED] += 1.0
    Q[Q_RAMPING] = 1.0 if ramping else 0.0
    Q[Q_LAST_DRIVE] = drive
    es_nm = e_s * AIC_UNIT_NM
    Q[Q_LAST_ES] = es_nm
    return (CTRL_GUARD if code != G.R_NONE else CTRL_DONE), drive, x * AIC_UNIT_NM, es_nm, \
        phase, code, wn


@njit
def setpoint_ramp(Q):
    """
    Move the command's flying-height gap one sample towards the setpoint; return it (nm).

    The gap (Q_GAP) follows a setpoint change as a ramp of at most Q_SP_RATE nm per sample,
    so the reference model's output never steps: a step of the setpoint was a step of the
    system error (1350 nm tripped the guard's error watch 28 samples later), while a ramp is
    followed by the bias channel within its lag.
    """
    gap = Q[Q_GAP]
    target = Q[Q_SETPOINT]
    if gap == target:
        return gap
    rate = Q[Q_SP_RATE]
    if target > gap + rate:
        gap += rate
    elif target < gap - rate:
        gap -= rate
    else:
        gap = target
    Q[Q_GAP] = gap
    return gap


@njit
def controller_queue(A, sample_index, w):
    """
    Queue a P_hat snapshot (:meth:`InverseController.queue_model_weights`) compiled.

    Returns False, queueing nothing, when the ring is full (the Python method raises then).
    """
    Q = view1(A, A_Q)
    pk = view1(A, A_PEND_K)
    n = int(Q[Q_PEND_N])
    if n == pk.size:
        return False
    slot = (int(Q[Q_PEND_HEAD]) + n) % pk.size
    pw = view1(A, A_PEND_W)
    n_w = view1(A, A_MC).size  # MODEL_TAPS: a shorter model is the same FIR with zero taps
    pw[slot * n_w:slot * n_w + w.size] = w
    pw[slot * n_w + w.size:(slot + 1) * n_w] = 0.0
    pk[slot] = sample_index + C.MODEL_COPY_LATENCY_SAMPLES
    Q[Q_PEND_N] = n + 1
    Q[Q_NEXT_DUE] = pk[int(Q[Q_PEND_HEAD])]
    return True


@njit
def model_copy_collapsed(old_w, new_w, ratio):
    """
    Return (collapsed, |old|, |new|) of a new model copy against the copy in use.

    Collapsed: its norm fell below ``ratio`` x the old one's (a reset model), which the
    controller refuses during control (compiled and Python step alike).
    """
    old = math.sqrt(dot(old_w, old_w))
    new = math.sqrt(dot(new_w, new_w))
    return old > 0.0 and not new >= ratio * old, old, new


@njit
def _good_row(A, row):
    """Copy C_hat's weights, the bias weight and the harmonic weights into ``row``."""
    w = view1(A, A_W)
    n = w.size
    row[:n] = w
    row[n] = view1(A, A_F)[F_DC_WEIGHT]
    harm = view2(A, A_HARM)
    for i in range(harm.shape[0]):
        row[n + 1 + 2 * i] = harm[i, 0]
        row[n + 2 + 2 * i] = harm[i, 1]


@njit
def _push_good(Q, good, k):
    """Keep row 2 of ``good`` as the newest fallback snapshot, of sample k (the last two)."""
    n = int(Q[Q_GOOD_N])
    if n == 2:
        good[0, :] = good[1, :]
        Q[Q_GOOD_K0] = Q[Q_GOOD_K1]
        n = 1
    good[n, :] = good[2, :]
    Q[Q_GOOD_K0 + n] = k
    Q[Q_GOOD_N] = n + 1


@njit
def harmonic_step(harm, pv, k, e_s, adapt, latency, base_drive):
    """
    Spindle-synchronous assist: adapt the channels on e_s(k), return their drive for k + L.

    Each order h drives a_h cos(h theta) + b_h sin(h theta) at the spindle angle theta of the
    sample the drive is applied at; its filtered reference is the same pair shifted by the
    plant response G_h at that frequency (the plant seen by the drive), and the NLMS step is
    normalised by |G_h|^2, so every order converges at about the same rate - unlike one FIR
    over the whole command, whose normalisation the once-around dominates. Nothing adapts
    unless ``adapt``. ``base_drive``: the rest of this sample's drive (FIR and bias), which
    with the channels' gives the drive whose phasors the data estimate needs
    (:func:`harmonic_estimate`).
    """
    theta_k = pv_angle(pv, k)
    theta_j = theta_k + 2.0 * math.pi * latency / pv[PV_PERIOD]
    es = e_s if adapt else 0.0
    drive = 0.0
    for i in range(harm.shape[0]):
        h = i + 1
        # filtered references: the response at sample k to unit cos / sin channels
        step = harm[i, H_MU] * es * harm[i, H_MAG]
        ph = h * theta_k + harm[i, H_ARG]
        harm[i, H_WC] += step * math.cos(ph)
        harm[i, H_WS] += step * math.sin(ph)
        drive += harm[i, H_WC] * math.cos(h * theta_j) + harm[i, H_WS] * math.sin(h * theta_j)
    if harm.shape[0] and harm[0, H_DATA] != 0.0:
        harmonic_estimate(harm, theta_k, theta_j, e_s, adapt, latency, base_drive + drive,
                          pv[PV_PERIOD])
    return drive


@njit
def harmonic_estimate(harm, theta_k, theta_j, e_s, adapt, latency, drive, period):
    """
    Estimate each order's plant response G_h from the data, one revolution at a time.

    Per order, the phasors over a revolution of the system error, E_h = 2/N sum e_s(k)
    exp(-i h theta_k), and of the drive applied over the same samples, U_h (``drive`` is for
    sample k + L, so its revolution closes L samples earlier), obey E_h = D_h - G_h U_h with
    D_h the repeatable disturbance's part. Between two revolutions D_h cancels:
    E_h' - E_h = -G_h (U_h' - U_h): each such pair x = U_h' - U_h, y = E_h - E_h' adds to
    the least-squares sums b += conj(x) y / s^2, I += |x|^2 / s^2 (complex scalar; the prior is
    the model copy's G_h, :func:`harmonic_steps`). s^2 is the steady noise (H_NOISE) plus
    H_TRANSIENT^2 x the change of the error at the other orders and of its mean. A pair whose
    change |y| is within 2 x the noise is skipped, and a revolution with a sample that did not
    adapt (invalid LDV, frozen) is not paired, nor one after a change of the revolution's
    length (``period``, in samples: the spindle speeds up). After each revolution the
    channels' |G_h|, arg G_h and steps are recomputed (the floor as in model mode, on the
    largest |G_h|).
    """
    n = harm.shape[0]
    c1, s1 = math.cos(theta_k), math.sin(theta_k)
    cj1, sj1 = math.cos(theta_j), math.sin(theta_j)
    ck, sk, cj, sj = c1, s1, cj1, sj1
    for i in range(n):
        # cos / sin of h theta by rotation (h = i + 1)
        harm[i, H_EACC_RE] += e_s * ck
        harm[i, H_EACC_IM] -= e_s * sk
        harm[i, H_UACC_RE] += drive * cj
        harm[i, H_UACC_IM] -= drive * sj
        ck, sk = ck * c1 - sk * s1, ck * s1 + sk * c1
        cj, sj = cj * cj1 - sj * sj1, cj * sj1 + sj * cj1
    harm[0, H_EACC_DC] += e_s
    if not adapt:
        harm[0, H_E_OK] = 0.0
    harm[0, H_COUNT] += 1.0
    count, block = harm[0, H_COUNT], harm[0, H_BLOCK]
    scale = 2.0 / block
    if count == block - latency:
        # the drive's revolution that is applied over the error's open revolution
        for i in range(n):
            harm[i, H_U_RE] = harm[i, H_UACC_RE] * scale
            harm[i, H_U_IM] = harm[i, H_UACC_IM] * scale
            harm[i, H_UACC_RE] = harm[i, H_UACC_IM] = 0.0
        harm[0, H_U_READY] = harm[0, H_U_FULL]  # the first drive block after switch-on is short
        harm[0, H_U_FULL] = 1.0
    if count < block:
        return
    ok = harm[0, H_E_OK] != 0.0 and harm[0, H_U_READY] != 0.0
    # a pair's noise at order h: the phasors' steady noise, plus a share of the change of the
    # error at the other orders and of its mean: a drive that changed leaves a transient (the
    # head loop settles in ~2 revolutions) that is not yet G U and leaks into every order
    dc = harm[0, H_EACC_DC] / block
    d0 = 2.0 * (dc - harm[0, H_EP_DC])  # on the phasors' scale
    change = d0 * d0
    for i in range(n):
        harm[i, H_EACC_RE] *= scale
        harm[i, H_EACC_IM] *= scale
        dr, di = harm[i, H_EACC_RE] - harm[i, H_EP_RE], harm[i, H_EACC_IM] - harm[i, H_EP_IM]
        change += dr * dr + di * di
    harm[0, H_EP_DC] = dc
    harm[0, H_EACC_DC] = 0.0
    k2 = harm[0, H_TRANSIENT] * harm[0, H_TRANSIENT]
    gate = ESTIMATE_GATE * ESTIMATE_GATE * harm[0, H_NOISE]
    for i in range(n):
        er, ei = harm[i, H_EACC_RE], harm[i, H_EACC_IM]
        harm[i, H_EACC_RE] = harm[i, H_EACC_IM] = 0.0
        ur, ui = harm[i, H_U_RE], harm[i, H_U_IM]
        xr, xi = ur - harm[i, H_UP_RE], ui - harm[i, H_UP_IM]
        yr, yi = harm[i, H_EP_RE] - er, harm[i, H_EP_IM] - ei  # -(E' - E) = G (U' - U)
        # a change within the noise is skipped: there the drive's change is the channel's
        # answer to the noise of E itself, which would bias G_h (closed-loop identification)
        if ok and harm[0, H_PAIRED] != 0.0 and yr * yr + yi * yi > gate:
            noise = harm[0, H_NOISE] + k2 * max(0.0, change - (yr * yr + yi * yi))
            harm[i, H_B_RE] += (xr * yr + xi * yi) / noise
            harm[i, H_B_IM] += (xr * yi - xi * yr) / noise
            harm[i, H_INFO] += (xr * xr + xi * xi) / noise
        harm[i, H_EP_RE], harm[i, H_EP_IM] = er, ei
        harm[i, H_UP_RE], harm[i, H_UP_IM] = ur, ui
    # the next revolution's length from the spindle's period now; while it changes (spin-up)
    # the disturbance D_h is not the same from one revolution to the next: no pair across it
    block_next = float(math.floor(period + 0.5))
    harm[0, H_PAIRED] = 1.0 if ok and block_next == block else 0.0
    harm[0, H_BLOCK] = block_next
    harm[0, H_COUNT] = 0.0
    harm[0, H_E_OK] = 1.0
    harm[0, H_U_READY] = 0.0
    harmonic_steps(harm)


@njit
def harmonic_steps(harm):
    """
    Set each channel's G_h, |G_h|, arg G_h and NLMS step (data mode).

    G_h = (G_m / V_m + b) / (1 / V_m + I): the model copy's G_m with variance V_m as the prior,
    combined with the least-squares information of the revolution pairs (b, I); an order the
    data has not seen follows the model copy, as in model mode.
    """
    top = 0.0
    for i in range(harm.shape[0]):
        v = harm[i, H_M_VAR]
        den = 1.0 + v * harm[i, H_INFO]
        harm[i, H_G_RE] = (harm[i, H_M_RE] + v * harm[i, H_B_RE]) / den
        harm[i, H_G_IM] = (harm[i, H_M_IM] + v * harm[i, H_B_IM]) / den
        harm[i, H_MAG] = math.hypot(harm[i, H_G_RE], harm[i, H_G_IM])
        harm[i, H_ARG] = math.atan2(harm[i, H_G_IM], harm[i, H_G_RE])
        top = max(top, harm[i, H_MAG])
    floor = harm[0, H_FLOOR] * top
    for i in range(harm.shape[0]):
        m = max(harm[i, H_MAG], floor)
        harm[i, H_MU] = harm[0, H_ALPHA] / (1e-12 + m * m)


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
    """
    C_hat(z) with its filtered-x training; ``step`` once per sample.

    A sample is one compiled call (:func:`controller_fast`) when it is a common one; the rest
    (invalid or held samples, model copies, phase edges, guard snapshots and actions) runs the
    Python step below on the same packed state.
    """

    k = packed_field("_P", Q_K, int, doc="index of the last sample processed")
    _hold_left = packed_field("_P", Q_HOLD_LEFT, int)
    held_samples = packed_field("_P", Q_HELD, int)
    invalid_samples = packed_field("_P", Q_INVALID, int)
    _invalid_run = packed_field("_P", Q_INVALID_RUN, int)
    _last_disk_nm = packed_field("_P", Q_LAST_DISK, float)
    _last_slider_nm = packed_field("_P", Q_LAST_SLIDER, float)
    _fh_avg = packed_field("_P", Q_FH_AVG, float)
    _tracking_gap_nm = packed_field("_P", Q_TRACK_GAP, float, math.nan)
    setpoint_nm = packed_field("_P", Q_SETPOINT, float, doc="flying-height setpoint (nm)")
    _ph_lo = packed_field("_P", Q_PH_LO, int)
    _ph_hi = packed_field("_P", Q_PH_HI, int)
    _harm_stale = packed_field("_P", Q_HARM_STALE, bool)
    _ramping = packed_field("_P", Q_RAMPING, bool)
    last_drive_nm = packed_field("_P", Q_LAST_DRIVE, float, doc="the last drive (nm)")
    last_system_error_nm = packed_field("_P", Q_LAST_ES, float,
                                        doc="system error of the last sample (nm)")
    drive_limited_samples = packed_field("_P", Q_LIMITED, int)

    @property
    def _ph_val(self) -> str:
        return PHASES[int(self._P[Q_PH_CODE])]

    @_ph_val.setter
    def _ph_val(self, phase: str) -> None:
        self._P[Q_PH_CODE] = _PHASE_CODES[phase]

    @property
    def control_enabled(self) -> bool:
        """AIC drives the PZT once control_start_s is reached (a run-time switch)."""
        return self._control_enabled

    @control_enabled.setter
    def control_enabled(self, value: bool) -> None:
        self._control_enabled = bool(value)
        self._P[Q_PH_HI] = 0.0  # the phase's span is looked up again

    @property
    def identification_forced(self) -> Optional[bool]:
        """Force (True) or suppress (False) the identification phase; None: the schedule."""
        return self._identification_forced

    @identification_forced.setter
    def identification_forced(self, value: Optional[bool]) -> None:
        self._identification_forced = value
        self._P[Q_PH_HI] = 0.0  # the phase's span is looked up again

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
        self._F = np.zeros(F_SIZE)  # packed scalars of controller_step (F_*)
        keep = getattr(self, "last_drive_nm", 0.0)  # reset_controller ramps from it
        self._P = np.zeros(Q_SIZE)  # packed per-sample state (Q_*)
        self._P[Q_LAST_DRIVE] = keep
        self._P[Q_NEXT_DUE] = Q_NONE
        self._P[Q_FAST_OK] = c.training_kind == "noise"
        self._P[Q_HYST] = c.mode == "hysteresis"
        self._P[Q_AMP] = c.hysteresis_amplitude_nm
        self._P[Q_FREQ] = c.hysteresis_frequency_hz
        self._P[Q_DROP_LIMIT] = c.dropout_limit_samples
        self._P[Q_SP_RATE] = c.setpoint_rate_nm_per_s * C.SAMPLE_PERIOD_S
        self._P[Q_TRACKING] = c.mode == "tracking"
        self._P[Q_TRACK_FROM] = _first_sample_at(c.control_start_s)
        self._P[Q_MODEL_RATIO] = c.guard_model_ratio if c.guard_enabled else 0.0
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
        self._P[Q_GAP] = c.setpoint_nm  # no ramp at the start
        self.control_enabled = c.control_enabled
        self.identification_forced = None  # None: follow the schedule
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
        # per order: weights, response and step (harmonic_step), data estimate (H_* columns)
        self._harm = np.zeros((n, HARM_COLUMNS))
        self.harmonic_weights = self._harm[:, 0:2]
        self._harm_orders = np.arange(1, n + 1, dtype=float)
        # the guard's fallback snapshots (rows: the two kept, this sample's; _good_row)
        self._good = np.zeros((3, c.controller_taps + 1 + 2 * n))
        self._P[Q_GOOD_N] = 0.0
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
        tr = self._training
        A, v = pack_arrays([self._F, pv.pv, pv.marks, pv.buf, xt.buf, xt.st, xa.buf, xa.st,
                            xf.buf, xf.st, self._fifo, self.model_copy, f.w, self._harm, kc,
                            g.gs, g.gp, self._P, tr.blk, tr.tst, self._pend_w, self._pend_k,
                            self._good])
        # from here on every part of the state is a view of A (the kernel's one argument)
        (self._F, pv.pv, pv.marks, pv.buf, xtb, xts, xab, xas, xfb, xfs, self._fifo,
         self.model_copy, f._w, self._harm, _, g.gs, g.gp, self._P, tr.blk, tr.tst,
         self._pend_w, self._pend_k, self._good) = v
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
        P = self._P
        n = int(P[Q_PEND_N])
        if n == PENDING_MAX:
            raise RuntimeError(f"inverse controller: more than {PENDING_MAX} model copies queued "
                               "(the modeler's snapshots are not being taken)")
        slot = (int(P[Q_PEND_HEAD]) + n) % PENDING_MAX
        n_w = C.MODEL_TAPS
        w = np.asarray(weights_um, dtype=float)
        self._pend_w[slot * n_w:slot * n_w + w.size] = w
        self._pend_w[slot * n_w + w.size:(slot + 1) * n_w] = 0.0  # a shorter model: zero taps
        self._pend_k[slot] = sample_index + C.MODEL_COPY_LATENCY_SAMPLES
        P[Q_PEND_N] = n + 1
        P[Q_NEXT_DUE] = self._pend_k[int(P[Q_PEND_HEAD])]

    def _take_model_copy(self, k: int, w: np.ndarray) -> None:
        """Use a new model copy, unless it collapsed during control (a reset model)."""
        c = self.config
        if (c.guard_enabled and c.guard_model_ratio > 0.0
                and self.phase(k + c.drive_latency_samples) == "control"
                and self.guard.state != G.OFF):
            collapsed, old, new = model_copy_collapsed(self.model_copy, w, c.guard_model_ratio)
            if collapsed:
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
        why = self.setpoint_refusal(h)
        if why:
            return False, why
        old = float(self._P[Q_GAP])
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
        F = self._F
        var = float(F[F_ES_SQ]) - float(F[F_ES_MEAN]) ** 2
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
        if self._kargs is not None:
            st, drive, x_nm, es_nm, ph, code, wn = controller_fast(
                self._kargs[0], int(k), float(disk_meas_nm), float(slider_meas_nm),
                float(spindle_index), int(validity), bool(drive_overridden))
            if st != CTRL_DECLINED:
                if st == CTRL_GUARD:
                    self._guard_action(k, code, wn, None)
                return drive, x_nm, es_nm, PHASES[int(ph)]
        return self._python_step(k, disk_meas_nm, slider_meas_nm, spindle_index, validity,
                                 drive_overridden)

    def _python_step(self, k, disk_meas_nm, slider_meas_nm, spindle_index, validity,
                     drive_overridden) -> tuple:
        """Run a sample :func:`controller_fast` declines (the reference of its compiled path)."""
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
        P = self._P
        while P[Q_PEND_N] > 0 and self._pend_k[int(P[Q_PEND_HEAD])] <= k:
            head = int(P[Q_PEND_HEAD])
            w = self._pend_w[head * C.MODEL_TAPS:(head + 1) * C.MODEL_TAPS].copy()
            P[Q_PEND_HEAD] = head = (head + 1) % PENDING_MAX
            P[Q_PEND_N] -= 1
            P[Q_NEXT_DUE] = self._pend_k[head] if P[Q_PEND_N] > 0 else Q_NONE
            self._take_model_copy(k, w)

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
            gap = None  # the setpoint's ramp, below (after the fallback snapshot)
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
        if gap is None:
            gap = setpoint_ramp(self._P)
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
            self._guard_action(k, code, wn, pre)
        self.last_drive_nm = drive
        self.last_system_error_nm = e_s * unit
        return drive, x * unit, e_s * unit, phase

    def _guard_action(self, k: int, code: int, wn: float, pre) -> None:
        """Record the guard's R_* ``code`` of sample k and act on it (fall back, ramp)."""
        guard = self.guard
        P, good = self._P, self._good
        if code == G.R_SNAP:
            if pre is not None:  # kept in the packed rows, as controller_fast keeps it
                w, dc, harm = pre
                good[2, :w.size] = w
                good[2, w.size] = dc
                good[2, w.size + 1:] = np.asarray(harm, dtype=float).ravel()
                n = int(P[Q_GOOD_N])
                if n == 2:
                    good[0] = good[1]
                    P[Q_GOOD_K0] = P[Q_GOOD_K1]
                    n = 1
                good[n] = good[2]
                P[Q_GOOD_K0 + n] = k
                P[Q_GOOD_N] = n + 1
            return
        # the fallback snapshots, as the guard keeps them (oldest first; _snapshot's form)
        nw = self.filter.w.size
        guard._good = [(int(P[Q_GOOD_K0 + i]),
                        (good[i, :nw].copy(), float(good[i, nw]),
                         [list(good[i, nw + 1 + 2 * j:nw + 3 + 2 * j])
                          for j in range(self._harm.shape[0])]))
                       for i in range(int(P[Q_GOOD_N]))]
        ev = guard.handle(code, k, wn, None)
        if ev is not None and ev.action == G.FREEZE:
            self._restore(guard.last_good())
            self._ramping = True
        elif ev is not None and ev.action == G.DISABLE:
            self._ramping = True

    def _harmonic_gains(self) -> None:
        """
        P_hat copy's response G_h at the harmonics and the channels' NLMS steps.

        ``harmonic_gain_estimate: data``: the copy's response is the prior of each order's
        estimate, combined with what the revolution pairs measured so far
        (:func:`harmonic_estimate`, :func:`harmonic_steps`). Its variance is (floor x max_h
        |G_h|)^2 at every order: an FIR identified from broadband training has about the same
        absolute error at every frequency, and the floor is that error's size, so the prior
        holds the strong once-around within ~10-20 % and leaves the weak orders (3 and up,
        |G_h| near or below the floor) to the data. (A prior of 100 % at every order let the
        first, transient revolutions after switch-on turn the once-around's phase:
        flying-height-800 seeds 34 and 50 went into the supervisor's retract.)
        """
        c = self.config
        hm = self._harm
        w = self.model_copy
        g = np.exp(-1j * np.outer(2.0 * math.pi * self._harm_orders
                                  / self._preview.period_samples, np.arange(w.size))) @ w
        mag = np.abs(g)
        floor = c.harmonic_gain_floor * mag.max()
        self._harm_stale = False
        if c.harmonic_gain_estimate != "data":
            hm[:, H_MAG] = mag
            hm[:, H_ARG] = np.angle(g)
            hm[:, H_MU] = c.harmonic_alpha / (1e-12 + np.maximum(mag, floor) ** 2)
            return
        hm[:, H_M_RE], hm[:, H_M_IM] = g.real, g.imag
        hm[:, H_M_VAR] = floor ** 2
        if hm[0, H_DATA] == 0.0:
            # the first copy under control: the revolutions start here
            hm[0, H_BLOCK] = float(round(self._preview.period_samples))
            hm[0, H_COUNT] = hm[0, H_U_READY] = hm[0, H_PAIRED] = hm[0, H_U_FULL] = 0.0
            hm[0, H_E_OK] = 1.0
            hm[0, H_NOISE] = (c.harmonic_estimate_noise_nm / C.AIC_UNIT_NM) ** 2
            hm[0, H_TRANSIENT] = c.harmonic_estimate_transient
            hm[0, H_ALPHA], hm[0, H_FLOOR] = c.harmonic_alpha, c.harmonic_gain_floor
            hm[0, H_DATA] = 1.0
        harmonic_steps(hm)

    @property
    def weights(self) -> np.ndarray:
        """C_hat impulse response (um of drive per um of command)."""
        return self.filter.w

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
Per-sample numba kernels of the adaptive inverse controller (:class:`InverseController`).

:func:`controller_fast` runs a common sample on the controller's packed buffer (one argument):
the command and filtered-x regressor (:func:`controller_step`), the drive and the guard
(:func:`controller_finish_packed`), the queued model copies (:func:`controller_queue`) and the
guard's fallback snapshots. The layouts of the buffer are declared here, beside the kernels
that read them; :mod:`nfodd_aic.controller` packs it and runs what the kernels decline.
"""

from __future__ import annotations

import math

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.constants import AIC_UNIT_NM
from nfodd_common.kernels import dot, njit, np_sum, view1, view2

from . import guard as G
from .harmonic import harmonic_step
from .nlms import nlms_apply, tdl_push
from .preview import PV_MARKS, pv_ahead, pv_predict, pv_push

#: LDV validity bits (nfodd_common.topics) of the disk resp. the slider measurement.
DISK_BAD = T.LDV_DISK_DROPOUT | T.LDV_DISK_CLIPPED
SLIDER_BAD = T.LDV_SLIDER_DROPOUT | T.LDV_SLIDER_CLIPPED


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
PHASE_CODES = {p: float(i) for i, p in enumerate(PHASES)}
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

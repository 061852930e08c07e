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
from nfodd_common.state import StateLayout, array_slots, as_record, as_records, record_view

from . import guard as G
from .harmonic import HARMONIC_CHANNEL, harmonic_step
from .nlms import nlms_apply, tdl_energy, tdl_pos, tdl_push
from .preview import pv_ahead, pv_predict, pv_push, pv_ready
from .training import training_exhausted, training_take

#: LDV validity bits (nfodd_common.topics) of the disk resp. the slider measurement.
DISK_BAD = T.LDV_DISK_DROPOUT | T.LDV_DISK_CLIPPED
SLIDER_BAD = T.LDV_SLIDER_DROPOUT | T.LDV_SLIDER_CLIPPED


#: The controller's scalars (:func:`controller_step`, :func:`controller_finish_packed`).
CTRL_SCALARS = StateLayout("controller scalars", {
    "disk_avg": "~0.1 s mean disk position (nm)",
    "dc_weight": "bias channel's weight",
    "e_s": "system error e_s(k) (um)",
    "xf_dc": "bias channel's filtered reference, delayed",
    "fifo_pos": "position in the latency FIFOs",
    "x": "command x(k) (um)",
    "model_sum": "sum of the model copy's taps (its DC gain)",
    "ready": "1: the preview has a period fit",
    "es_mean": "running mean of e_s under control (RIPPLE_SAMPLES)",
    "es_sq": "running mean square of e_s under control",
})
_F = CTRL_SCALARS.dtype
#: time constant of that running mean and mean square (samples): 0.1 s, 9 revolutions
RIPPLE_SAMPLES = 1000
#: Stages of :func:`controller_step`: the command and filtered-x part, the adaptive drive.
STAGE_COMMAND, STAGE_DRIVE = 1, 2
#: The controller's constants (:func:`controller_step`).
CTRL_CONST = StateLayout("controller constants", {
    "use_pv": "1: command from the preview and the disk (not hysteresis mode)",
    "preview": "1: revolution preview on",
    "split": "1: split_dc",
    "bias": "1: the bias channel (split_dc, not hysteresis mode)",
    "ref_delay": "reference_delay_samples",
    "latency": "drive_latency_samples",
    "unit": "AIC_UNIT_NM",
    "dc_ref": "dc_reference_um",
    "alpha": "controller_alpha",
    "gamma": "controller_gamma",
    "min_den": "NLMS minimum denominator",
    "harmonics": "1: harmonic channels on",
    "limit": "drive_limit_nm",
    "ramp": "guard_ramp_nm_per_sample",
    "slew": "guard_slew_nm",
})
_K = CTRL_CONST.dtype
_H = HARMONIC_CHANNEL.dtype


@njit
def controller_step(fa, pv, marks, pvbuf, xbuf, xst, abuf, ast, fbuf, fst, fifo_x, fifo_dc, mc,
                    w, harm, kc, stage, k, disk_meas_nm, slider_meas_nm, index_pulse, x_ac_in,
                    gap_nm, adapt):
    """
    Compute the per-sample arithmetic of :meth:`InverseController.step` (one call per sample).

    ``stage`` & STAGE_COMMAND: command x(k) (``use_pv``: from the revolution preview, disk
    measurement and ``gap_nm``, else ``x_ac_in``), the tap-delay lines, the filtered-x
    regressor (P_hat copy ``mc``, delayed by the latency through ``fifo_x``; the bias
    channel's reference through ``fifo_dc``) and e_s(k).
    ``stage`` & STAGE_DRIVE: the adaptive drive (um) with C_hat (``w``), the bias channel and
    the harmonic channels (``harm``: HARMONIC_CHANNEL rows), each adapted on e_s if ``adapt``.
    ``fa``: the scalars (CTRL_SCALARS), ``kc``: the constants (CTRL_CONST). Returns (drive_um,
    x_um, e_s_um); drive is 0 without STAGE_DRIVE.
    """
    f = as_record(fa, _F)
    kk = as_record(kc, _K)
    n_c = w.size
    use_pv, preview, split = kk.use_pv != 0.0, kk.preview != 0.0, kk.split != 0.0
    bias, harmonics = kk.bias != 0.0, kk.harmonics != 0.0
    ref_delay, latency = int(kk.ref_delay), int(kk.latency)
    unit, dc_ref = kk.unit, kk.dc_ref
    alpha, gamma, min_den = kk.alpha, kk.gamma, kk.min_den
    if stage & STAGE_COMMAND:
        if use_pv:
            pv_push(pv, marks, pvbuf, k, disk_meas_nm, index_pulse)
            if preview and pv_ready(pv):
                disk_ahead = pv_ahead(pv, pvbuf, k)
            else:
                disk_ahead = disk_meas_nm
            # ~0.1 s mean disk position
            f.disk_avg += (disk_meas_nm - f.disk_avg) * 1.0e-3
            x_ac = (disk_ahead - f.disk_avg) / unit
            x_dc = (f.disk_avg + gap_nm) / unit
        else:
            x_ac = x_ac_in
            x_dc = 0.0
        x = x_ac + x_dc
        f.x = x
        p = tdl_push(xbuf, xst, x)
        e_s = xbuf[p + ref_delay] - slider_meas_nm / unit  # M x(k) = x(k - 20)
        f.e_s = e_s
        if split:
            p = tdl_push(abuf, ast, x_ac)
            xa = abuf[p:p + mc.size]
        else:
            xa = xbuf[p:p + mc.size]
        # filtered-x regressor: P_hat copy on the FIR's input, delayed by the latency
        i = int(f.fifo_pos)
        xf = fifo_x[i]
        fifo_x[i] = dot(mc, xa)
        tdl_push(fbuf, fst, xf)
        if bias:
            # the bias channel's constant reference r: P_hat r = P_hat(1) r (model DC gain)
            f.xf_dc = fifo_dc[i]
            fifo_dc[i] = f.model_sum * dc_ref
        f.fifo_pos = (i + 1) % latency
        f.ready = pv_ready(pv)
    e_s = f.e_s
    drive = 0.0
    if stage & STAGE_DRIVE:
        p = tdl_pos(fst)
        if adapt:
            nlms_apply(w, fbuf[p:p + n_c], e_s, tdl_energy(fst), alpha, gamma, min_den)
        p = tdl_pos(ast) if split else tdl_pos(xst)
        drive = dot(abuf[p:p + n_c] if split else xbuf[p:p + n_c], w)
        if bias:
            xf_dc = f.xf_dc
            if adapt:
                den = gamma + xf_dc * xf_dc
                if den > 0.0:
                    f.dc_weight += alpha * e_s * xf_dc / den
            drive += f.dc_weight * dc_ref
        if harmonics and f.ready != 0.0:
            drive += harmonic_step(harm, pv, k, e_s, adapt, latency, drive)
    return drive, f.x, e_s


#: The arrays of the controller's packed buffer (:meth:`InverseController._kernel_args`): its
#: scalars (CTRL_SCALARS), the revolution preview's state, marks and buffer, the tap-delay lines
#: of the command, of its variation and of the filtered regressor (buffer, state), the latency
#: FIFOs of the filtered-x and the bias references, the model copy, C_hat's weights, the
#: harmonic channels (HARMONIC_CHANNEL rows), the constants (CTRL_CONST), the guard's state and
#: parameters, the per-sample state (CTRL_STATE) and the training signal's block and position
#: (training.TrainingSignal) ...
CTRL = array_slots("ControllerArrays", "f", "pv", "marks", "pvbuf", "xbuf", "xst", "abuf", "ast",
                   "fbuf", "fst", "fifo_x", "fifo_dc", "mc", "w", "harm", "kc", "gs", "gp", "q",
                   "tblk", "tst", "pend_w", "pend_k", "good")
#: ... then the queued model copies (a ring of PENDING_MAX weight vectors and the samples they
#: fall due) and the guard's fallback snapshots (rows 0, 1: the last two, oldest first; row 2:
#: this sample's, taken before its update), each row C_hat's weights, the bias weight and the
#: harmonic channels' (cos, sin) weights. A copy falls due MODEL_COPY_LATENCY_SAMPLES after
#: its snapshot and the modeler may snapshot every sample (``copy_period_samples`` 1): up to
#: that many + 1 are queued (16 overflowed at a copy period below 7: the safety property test).
PENDING_MAX = C.MODEL_COPY_LATENCY_SAMPLES + 1
#: The controller's per-sample state (CTRL.q; properties of the class keep the attribute
#: names), then the configuration the compiled sample needs.
CTRL_STATE = StateLayout("controller state", {
    "k": "the last sample",
    "hold_left": "held samples to come after a supervisor override",
    "held": "held samples",
    "invalid": "LDV-invalid samples",
    "invalid_run": "the current invalid run",
    "last_disk": "last valid disk measurement (nm)",
    "last_slider": "last valid slider measurement (nm)",
    "fh_avg": "~10 ms gap average (nm; tracking)",
    "track_gap": "tracking gap (nm; NaN: not taken yet)",
    "setpoint": "flying-height setpoint (nm)",
    "ph_lo": "first drive sample of the phase's span",
    "ph_hi": "end of the phase's span (0: look it up)",
    "ph_code": "the phase's PH_* code",
    "next_due": "sample the first queued model copy falls due (Q_NONE: none)",
    "harm_stale": "1: the harmonic gains are stale",
    "ramping": "1: the drive ramps",
    "last_drive": "the last drive (nm)",
    "last_es": "the last system error (nm)",
    "limited": "drive-limited samples",
    "fast_ok": "1: the compiled sample may run (noise training)",
    "tracking": "1: tracking mode",
    "track_from": "first sample of control_start_s (the tracking gap is taken there)",
    "pend_head": "queued model copies' ring: head",
    "pend_n": "queued model copies' ring: count",
    "model_ratio": "guard_model_ratio (0: no check)",
    "good_n": "fallback snapshots kept (0 ... 2)",
    ("good_k", 2): "the sample of each fallback snapshot",
    "hyst": "1: hysteresis mode",
    "amp": "hysteresis sine amplitude (nm)",
    "freq": "hysteresis sine frequency (Hz)",
    "drop_limit": "dropout_limit_samples",
    "gap": "flying-height gap the command uses now (nm; the setpoint's ramp)",
    "sp_rate": "setpoint ramp rate (nm per sample)",
})
_Q = CTRL_STATE.dtype
#: The row of ``good`` that holds this sample's snapshot, taken before its update (rows 0, 1:
#: the two kept, oldest first).
GOOD_THIS = 2
Q_NONE = 1.0e18
#: Phases of :meth:`InverseController.phase` and their codes (Q_PH_CODE).
PHASES = ("identify", "open_loop", "control", "idle")
PH_IDENTIFY, PH_OPEN_LOOP, PH_CONTROL, PH_IDLE = 0.0, 1.0, 2.0, 3.0
PHASE_CODES = {p: float(i) for i, p in enumerate(PHASES)}
#: What :func:`controller_fast` did: declined (nothing changed), the whole sample, or all but
#: the guard's action (its R_* code is for :meth:`InverseController.apply_guard_code`).
CTRL_DECLINED, CTRL_DONE, CTRL_GUARD = 0, 1, 2


@njit
def controller_step_packed(A, stage, k, disk_meas_nm, slider_meas_nm, index_pulse, x_ac_in,
                           gap_nm, adapt):
    """:func:`controller_step` on the arrays packed in ``A`` (the controller's _kernel_args)."""
    return controller_step(
        view1(A, CTRL.f), view1(A, CTRL.pv), view1(A, CTRL.marks), view1(A, CTRL.pvbuf),
        view1(A, CTRL.xbuf), view1(A, CTRL.xst), view1(A, CTRL.abuf), view1(A, CTRL.ast),
        view1(A, CTRL.fbuf), view1(A, CTRL.fst),
        view1(A, CTRL.fifo_x), view1(A, CTRL.fifo_dc), view1(A, CTRL.mc), view1(A, CTRL.w),
        view2(A, CTRL.harm), view1(A, CTRL.kc),
        stage, k, disk_meas_nm, slider_meas_nm, index_pulse, x_ac_in, gap_nm, adapt)


#: Bits of the ``flags`` argument of :func:`controller_sample_packed` (besides the STAGE_* bits).
FL_ADAPT, FL_CONTROL, FL_DRIVES, FL_WATCH, FL_INDEX, FL_RAMPING = 4, 8, 16, 32, 64, 128


@njit
def controller_sample_packed(A, flags, k, disk_meas_nm, slider_meas_nm, x_ac_in, gap_nm,
                             other_nm, prev_nm):
    """
    Run one sample of the controller: the kernel, then the drive and the guard.

    (:func:`controller_step_packed`, :func:`controller_finish_packed`.) ``flags``: the stage
    bits and the FL_* bits (few arguments: each costs its conversion on every call); the drive
    limit, ramp and slew are the constants ``limit``, ``ramp``, ``slew``. Returns (drive_nm,
    x_um, e_s_um, limited, ramping, the guard's R_* code, the weight norm it saw).
    """
    kk = record_view(A, CTRL.kc, _K)
    drive_um, x, e_s = controller_step_packed(
        A, flags & (STAGE_COMMAND | STAGE_DRIVE), k, disk_meas_nm, slider_meas_nm,
        (flags & FL_INDEX) != 0, x_ac_in, gap_nm, (flags & FL_ADAPT) != 0)
    drive, limited, ramping, code, wn = controller_finish_packed(
        A, k, drive_um, e_s, (flags & FL_CONTROL) != 0, (flags & FL_DRIVES) != 0, other_nm,
        prev_nm, (flags & FL_RAMPING) != 0, (flags & FL_WATCH) != 0, kk.limit, kk.ramp,
        kk.slew)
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
    gs = view1(A, CTRL.gs)
    gp = view1(A, CTRL.gp)
    if ramping or G.guard_code(gs) == 2.0:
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
        w = view1(A, CTRL.w)
        wn = math.sqrt(dot(w, w))
        code = G.guard_step(gs, gp, k, wn, e_s, limited or slewed)
        # the ripple the loop leaves (InverseController.ripple_rms_nm): its mean is removed,
        # so a setpoint ramp's lag is not ripple
        f = record_view(A, CTRL.f, _F)
        f.es_mean += (e_s - f.es_mean) * (1.0 / RIPPLE_SAMPLES)
        f.es_sq += (e_s * e_s - f.es_sq) * (1.0 / RIPPLE_SAMPLES)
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
    CTRL_GUARD when the guard reported an action (:meth:`InverseController.apply_guard_code`
    records it). Returns (status, drive_nm, command_nm, system_error_nm, PH_* code, R_* code,
    weight norm).
    """
    Q = view1(A, CTRL.q)
    q = as_record(Q, _Q)
    kk = record_view(A, CTRL.kc, _K)
    valid = validity == 0
    if _declines(A, q, kk, k, valid, overridden):
        return CTRL_DECLINED, 0.0, 0.0, 0.0, 0.0, G.R_NONE, 0.0
    j = k + int(kk.latency)
    gs = view1(A, CTRL.gs)
    g_state = G.guard_code(gs)
    phase = q.ph_code
    control = phase == PH_CONTROL
    drives = control and g_state != 2.0
    adapt = drives and valid and g_state == 0.0
    snap = adapt and G.guard_snapshot_due(gs, view1(A, CTRL.gp), k)
    if q.next_due <= k:
        _take_model_copy(A, q)
    good = view2(A, CTRL.good)
    if snap:
        # the fallback copy is taken before this sample's update (InverseController._snapshot)
        _good_row(A, good[GOOD_THIS])
    # a sample not held: what the Python step does on it
    q.k = k
    disk_meas_nm, slider_meas_nm = _measurements(A, q, k, validity, disk_meas_nm,
                                                 slider_meas_nm)
    x_ac, gap = _command_input(Q, q, kk, k)
    training = training_take(view1(A, CTRL.tblk), view1(A, CTRL.tst))  # one draw per sample
    if phase == PH_IDENTIFY:
        other = training
    elif phase == PH_OPEN_LOOP:
        other = q.amp * math.sin(2.0 * math.pi * q.freq * j * C.SAMPLE_PERIOD_S)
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
    if q.ramping != 0.0:
        flags |= FL_RAMPING
    drive, x, e_s, limited, ramping, code, wn = controller_sample_packed(
        A, flags, k, disk_meas_nm, slider_meas_nm, x_ac, gap, other, q.last_drive)
    if code == G.R_SNAP:
        push_good(Q, good, k)
        code = G.R_NONE
    if limited:
        q.limited += 1.0
    q.ramping = 1.0 if ramping else 0.0
    q.last_drive = drive
    es_nm = e_s * AIC_UNIT_NM
    q.last_es = es_nm
    return (CTRL_GUARD if code != G.R_NONE else CTRL_DONE), drive, x * AIC_UNIT_NM, es_nm, \
        phase, code, wn


@njit
def _declines(A, q, kk, k, valid, overridden):
    """Return True if :func:`controller_fast` declines sample k (see there; nothing changed)."""
    j = k + int(kk.latency)
    if q.fast_ok == 0.0 or overridden or q.hold_left != 0.0 or not (q.ph_lo <= j < q.ph_hi):
        return True
    g_state = G.guard_code(view1(A, CTRL.gs))
    if not valid and q.invalid_run + 1.0 == q.drop_limit + 1.0 and g_state != 2.0:
        return True  # the guard.force of a fault
    if q.tracking != 0.0 and math.isnan(q.track_gap) and k >= q.track_from:
        return True  # the tracking gap is taken
    if training_exhausted(view1(A, CTRL.tblk), view1(A, CTRL.tst)):
        return True
    control = q.ph_code == PH_CONTROL
    take = q.next_due <= k  # a model copy falls due (InverseController._take_model_copy)
    if take:
        pk = view1(A, CTRL.pend_k)
        head = int(q.pend_head)
        if q.pend_n > 1.0 and pk[(head + 1) % pk.size] <= k:
            return True
        ratio = q.model_ratio
        if ratio > 0.0 and control and g_state != 2.0:
            mc = view1(A, CTRL.mc)
            new_w = view1(A, CTRL.pend_w)[head * mc.size:(head + 1) * mc.size]
            if model_copy_collapsed(mc, new_w, ratio)[0]:
                return True
    drives = control and g_state != 2.0
    return drives and kk.harmonics != 0.0 and (q.harm_stale != 0.0 or take)


@njit
def _take_model_copy(A, q):
    """Make the first queued model copy the one in use (its harmonic gains go stale)."""
    pk = view1(A, CTRL.pend_k)
    head = int(q.pend_head)
    mc = view1(A, CTRL.mc)
    mc[:] = view1(A, CTRL.pend_w)[head * mc.size:(head + 1) * mc.size]
    record_view(A, CTRL.f, _F).model_sum = np_sum(mc)
    q.harm_stale = 1.0
    head = (head + 1) % pk.size
    q.pend_head = head
    q.pend_n -= 1.0
    q.next_due = pk[head] if q.pend_n > 0.0 else Q_NONE


@njit
def _measurements(A, q, k, validity, disk_meas_nm, slider_meas_nm):
    """Count sample k's validity and bridge an invalid measurement; return (disk, slider) nm."""
    if validity == 0:
        q.invalid_run = 0.0
        q.last_disk = disk_meas_nm
        q.last_slider = slider_meas_nm
        fh = slider_meas_nm - disk_meas_nm
        q.fh_avg += (fh - q.fh_avg) * 0.01
        return disk_meas_nm, slider_meas_nm
    q.invalid_run += 1.0
    q.invalid += 1.0
    if validity & DISK_BAD:
        pv = view1(A, CTRL.pv)
        disk_meas_nm = (pv_predict(pv, view1(A, CTRL.pvbuf), k) if pv_ready(pv)
                        else q.last_disk)
    if validity & SLIDER_BAD:
        slider_meas_nm = q.last_slider
    return disk_meas_nm, slider_meas_nm


@njit
def _command_input(Q, q, kk, k):
    """Return (x_ac, gap_nm) of sample k: the hysteresis sine (um), else the command's gap."""
    if q.hyst != 0.0:
        x_ac = q.amp * math.sin(2.0 * math.pi * q.freq * (k + int(kk.ref_delay))
                                * C.SAMPLE_PERIOD_S) / AIC_UNIT_NM
        return x_ac, 0.0
    if q.tracking != 0.0:
        return 0.0, (q.fh_avg if math.isnan(q.track_gap) else q.track_gap)
    return 0.0, setpoint_ramp(Q)


@njit
def setpoint_ramp(Q):
    """
    Move the command's flying-height gap one sample towards the setpoint; return it (nm).

    ``Q``: the CTRL_STATE array. The gap (``gap``) follows a setpoint change as a ramp of at
    most ``sp_rate`` nm per sample,
    so the reference model's output never steps: a step of the setpoint was a step of the
    system error (1350 nm tripped the guard's error watch 28 samples later), while a ramp is
    followed by the bias channel within its lag.
    """
    q = as_record(Q, _Q)
    gap = q.gap
    target = q.setpoint
    if gap == target:
        return gap
    rate = q.sp_rate
    if target > gap + rate:
        gap += rate
    elif target < gap - rate:
        gap -= rate
    else:
        gap = target
    q.gap = gap
    return gap


@njit
def controller_queue(A, sample_index, w):
    """
    Queue a P_hat snapshot (:meth:`InverseController.queue_model_weights`) compiled.

    Returns False, queueing nothing, when the ring is full (the Python method raises then).
    """
    q = record_view(A, CTRL.q, _Q)
    pk = view1(A, CTRL.pend_k)
    n = int(q.pend_n)
    if n == pk.size:
        return False
    slot = (int(q.pend_head) + n) % pk.size
    pw = view1(A, CTRL.pend_w)
    n_w = view1(A, CTRL.mc).size  # MODEL_TAPS: a shorter model is the same FIR with zero taps
    pw[slot * n_w:slot * n_w + w.size] = w
    pw[slot * n_w + w.size:(slot + 1) * n_w] = 0.0
    pk[slot] = sample_index + C.MODEL_COPY_LATENCY_SAMPLES
    q.pend_n = n + 1
    q.next_due = pk[int(q.pend_head)]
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
    w = view1(A, CTRL.w)
    n = w.size
    row[:n] = w
    row[n] = record_view(A, CTRL.f, _F).dc_weight
    ch = as_records(view2(A, CTRL.harm), _H)
    for i in range(ch.shape[0]):
        row[n + 1 + 2 * i] = ch[i].wc
        row[n + 2 + 2 * i] = ch[i].ws


@njit
def push_good(Q, good, k):
    """Keep row GOOD_THIS of ``good`` as the newest fallback snapshot, of sample k (two kept)."""
    q = as_record(Q, _Q)
    n = int(q.good_n)
    if n == 2:
        good[0, :] = good[1, :]
        q.good_k[0] = q.good_k[1]
        n = 1
    good[n, :] = good[GOOD_THIS, :]
    q.good_k[n] = k
    q.good_n = n + 1

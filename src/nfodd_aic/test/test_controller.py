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
nfodd_aic.controller: the filtered-x inverse controller in closed loop with known plants.

Filtered-x inversion, the model copy's latency, setpoint validation and ramp, the phase schedule,
the drive limit, the harmonic assist and the bias channel, and the LDV validity argument. Every
expectation is computed independently of the code under test: the plants are simulated here by
their own difference equations (checked against scipy.signal.lfilter), frequency responses come
from scipy.signal.freqz, reference signals are written out analytically.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest
from scipy import signal

from nfodd_aic import guard as G
from nfodd_aic.controller import ControllerConfig, InverseController
from nfodd_aic.modeler import AdaptiveModeler
from nfodd_aic.training import TrainingConfig, TrainingSignal
from nfodd_common import constants as C
from nfodd_common import topics as T

TS = C.SAMPLE_PERIOD_S
L = C.DRIVE_LATENCY_SAMPLES
M_DELAY = C.REFERENCE_DELAY_SAMPLES

# Plant A: 2-sample delay, a zero and a pole (b0 = 0: u(k) does not show in y(k), as PlantSim).
PLANT_A = (np.array([0.0, 0.0, 0.5, 0.3]), np.array([1.0, -0.6]))


def _resonant_plant(f0_hz=300.0, zeta=0.3, delay=3):
    """2nd-order resonance at f0 with unit DC gain behind a pure delay of ``delay`` samples."""
    wn = 2 * math.pi * f0_hz
    r = math.exp(-zeta * wn * TS)
    th = wn * TS * math.sqrt(1 - zeta ** 2)
    a = np.array([1.0, -2 * r * math.cos(th), r * r])
    b = np.zeros(delay + 1)
    b[delay] = a.sum()
    return b, a


PLANT_B = _resonant_plant()


class DiffEqPlant:
    """y(k) = sum_i b_i u(k-i) - sum_{i>=1} a_i y(k-i), one sample per step (b_0 must be 0)."""

    def __init__(self, b, a):
        b = np.asarray(b, float) / a[0]
        a = np.asarray(a, float) / a[0]
        assert b[0] == 0.0, "the runner's plant contract: drive(k) first shows at k+1"
        self.b = b.tolist()
        self.a = a[1:].tolist()
        self.u = deque([0.0] * len(self.b), maxlen=len(self.b))
        self.y = deque([0.0] * max(1, len(self.a)), maxlen=max(1, len(self.a)))

    def step(self, u):
        self.u.appendleft(float(u))
        y = (sum(bi * ui for bi, ui in zip(self.b, self.u))
             - sum(ai * yi for ai, yi in zip(self.a, self.y)))
        self.y.appendleft(y)
        return y


def impulse_response(b, a, n=C.MODEL_TAPS):
    imp = np.zeros(n)
    imp[0] = 1.0
    return signal.lfilter(b, a, imp)


@pytest.mark.parametrize("plant", [PLANT_A, PLANT_B], ids=["A", "B"])
def test_diffeq_plant_matches_lfilter(plant):
    b, a = plant
    u = np.random.default_rng(3).standard_normal(500)
    p = DiffEqPlant(b, a)
    y = np.array([p.step(v) for v in u])
    np.testing.assert_allclose(y, signal.lfilter(b, a, u), rtol=1e-12, atol=1e-12)
    # the truncated impulse response used as the model copy captures the plant
    assert np.abs(impulse_response(b, a, 400)[C.MODEL_TAPS:]).max() < 1e-2


def run_sine_loop(b, a, f_hz, n, model_w, amp_nm=1000.0, **cfg):
    # The controller in hysteresis mode (sine command, disk ignored) closed around a DiffEqPlant
    # exactly as inprocess.run_inprocess closes it (drive FIFO seeded with initial_drives()).
    ctrl = InverseController(ControllerConfig(mode="hysteresis", hysteresis_amplitude_nm=amp_nm,
                                              hysteresis_frequency_hz=f_hz,
                                              identification_end_s=0.0,
                                              control_start_s=0.0, **cfg))
    # the snapshot "taken at sample -latency" is the model copy from sample 0 on
    ctrl.queue_model_weights(-C.MODEL_COPY_LATENCY_SAMPLES, model_w)
    plant = DiffEqPlant(b, a)
    drives = deque(ctrl.initial_drives())
    y = np.empty(n)
    es = np.empty(n)
    cmd = np.empty(n)
    for k in range(n):
        u = drives.popleft()
        y[k] = plant.step(u)
        drive, cmd[k], es[k], phase = ctrl.step(k, 0.0, y[k], 0.0)
        assert phase == "control"
        drives.append(drive)
    return ctrl, y, es, cmd


N_LOOP = 6000


TAIL = 2000


@pytest.mark.parametrize("plant,f_hz", [(PLANT_A, 250.0), (PLANT_B, 300.0)],
                         ids=["A-250Hz", "B-300Hz"])
def test_filtered_x_inverts_known_plant(plant, f_hz):
    b, a = plant
    ctrl, y, es, cmd = run_sine_loop(b, a, f_hz, N_LOOP, impulse_response(b, a))
    k = np.arange(N_LOOP)
    w = 2 * math.pi * f_hz * TS
    # x(k) is the wanted slider position 20 samples later, so M x(k) = x(k - 20) = A sin(w k)
    np.testing.assert_allclose(cmd, 1000.0 * np.sin(w * (k + M_DELAY)), atol=1e-9)
    ref = 1000.0 * np.sin(w * k)
    err = ref - y
    # the reported system error is M x - d (zero history before sample 20)
    np.testing.assert_allclose(es[M_DELAY:], err[M_DELAY:], atol=1e-6)
    rms_ref = np.sqrt(np.mean(ref[-TAIL:] ** 2))
    rms_err = np.sqrt(np.mean(err[-TAIL:] ** 2))
    assert rms_err < 0.02 * rms_ref, (rms_err, rms_ref)
    # it converged (error fell by a large factor from the first 500 samples)
    assert rms_err < 0.01 * np.sqrt(np.mean(err[:500] ** 2))
    assert ctrl.drive_limited_samples == 0

    # Widrow: y = P z^-L C x, so the converged cascade P(e^jw) C(e^jw) e^{-jwL} = e^{-jw 20}
    # at the command frequency (C's weights are newest-sample first: C(z) = sum w_n z^-n).
    c_w = np.sum(ctrl.weights * np.exp(-1j * w * np.arange(ctrl.weights.size)))
    _, p_w = signal.freqz(b, a, worN=[w])
    cascade = p_w[0] * c_w * np.exp(-1j * w * L)
    assert abs(cascade - np.exp(-1j * w * M_DELAY)) < 0.02, cascade
    # ... which is not what an inverse without the latency would give (the test can tell)
    assert abs(p_w[0] * c_w - np.exp(-1j * w * M_DELAY)) > 0.5


@pytest.mark.parametrize("plant,f_hz", [(PLANT_A, 250.0), (PLANT_B, 300.0)],
                         ids=["A-250Hz", "B-300Hz"])
def test_filtered_x_with_sign_flipped_model_diverges(plant, f_hz):
    """A model copy with a 180 degree phase error turns the gradient step uphill."""
    b, a = plant
    h = impulse_response(b, a)
    _, y_good, _, _ = run_sine_loop(b, a, f_hz, N_LOOP, h)
    # the unguarded loop (the divergence guard would freeze it: asserted below)
    ctrl, y_bad, _, _ = run_sine_loop(b, a, f_hz, N_LOOP, -h, guard_enabled=False)
    ref = 1000.0 * np.sin(2 * math.pi * f_hz * TS * np.arange(N_LOOP))
    rms_ref = np.sqrt(np.mean(ref[-TAIL:] ** 2))
    rms_good = np.sqrt(np.mean((ref - y_good)[-TAIL:] ** 2))
    rms_bad = np.sqrt(np.mean((ref - y_bad)[-TAIL:] ** 2))
    assert rms_bad > rms_ref  # worse than doing nothing
    assert rms_bad > 1000 * rms_good
    # the weights ran away until the drive hit the amplifier limit
    assert ctrl.drive_limited_samples > 0
    # with the divergence guard (default on) the same loop is frozen and then switched off
    guarded, y_g, _, _ = run_sine_loop(b, a, f_hz, N_LOOP, -h)
    assert [e.action for e in guarded.guard_events] == ["freeze", "recovered"]
    assert "error energy" in guarded.guard_events[0].reason
    assert guarded.drive_limited_samples == 0
    # (a slow divergence inflates the error baseline: frozen at ~4.5 x the error of doing
    # nothing, far below the unguarded run; see the report)
    assert np.sqrt(np.mean((ref - y_g)[-TAIL:] ** 2)) < rms_bad


def test_model_copy_takes_effect_after_copy_latency():
    ctrl = InverseController(ControllerConfig(mode="hysteresis", identification_end_s=0.0,
                                              control_start_s=0.0))
    w = np.linspace(1.0, 0.0, C.MODEL_TAPS)
    ctrl.queue_model_weights(0, w)
    for k in range(C.MODEL_COPY_LATENCY_SAMPLES):
        ctrl.step(k, 0.0, 0.0, 0.0)
        assert not ctrl.model_copy.any(), k
    ctrl.step(C.MODEL_COPY_LATENCY_SAMPLES, 0.0, 0.0, 0.0)
    np.testing.assert_array_equal(ctrl.model_copy, w)
    w[:] = 0.0  # the queued copy is the controller's own
    assert ctrl.model_copy.any()


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), -5, 0, 1e9, "abc",
                                 None])
def test_set_setpoint_refuses(bad):
    ctrl = InverseController()
    assert ctrl.set_setpoint(1234.0)[0]
    ok, msg = ctrl.set_setpoint(bad)
    assert ok is False
    assert isinstance(msg, str) and msg
    assert ctrl.setpoint_nm == 1234.0


@pytest.mark.parametrize("good", [800, 1650.0, "800"])
def test_set_setpoint_accepts(good):
    ctrl = InverseController()
    ok, msg = ctrl.set_setpoint(good)
    assert ok is True and isinstance(msg, str)
    assert ctrl.setpoint_nm == float(good)


def test_setpoint_moves_command_as_a_ramp():
    """Flying-height mode: the command is the disk (ahead) plus the setpoint, reached as a ramp."""
    rate_nm_per_s = 20000.0  # the default setpoint_rate_nm_per_s: 2 nm per sample
    ctrl = InverseController(ControllerConfig(mode="flying_height", control_start_s=100.0,
                                              preview=False))
    assert ctrl.config.setpoint_rate_nm_per_s == rate_nm_per_s
    for k in range(100):
        _, cmd, _, _ = ctrl.step(k, 0.0, 0.0, 0.0)
    assert cmd == pytest.approx(1650.0)
    ok, msg = ctrl.set_setpoint(800)
    assert ok and "ramp" in msg, msg
    cmds = [ctrl.step(100 + i, 0.0, 0.0, 0.0)[1] for i in range(500)]
    per_sample = rate_nm_per_s * C.SAMPLE_PERIOD_S
    n_ramp = math.ceil((1650.0 - 800.0) / per_sample)  # 425 samples
    assert cmds[0] == pytest.approx(1650.0 - per_sample)
    assert np.allclose(np.diff(cmds[:n_ramp]), -per_sample)
    assert cmds[n_ramp - 1] == pytest.approx(800.0) and min(cmds) == pytest.approx(800.0)
    assert np.allclose(cmds[n_ramp - 1:], 800.0)


def test_setpoint_refused_while_the_aic_cannot_act_on_it():
    from nfodd_aic import guard as G
    from nfodd_common import topics as T
    ctrl = InverseController(ControllerConfig(mode="flying_height"))
    # control switched off: the recovery is enable_control
    ctrl.control_enabled = False
    ok, msg = ctrl.set_setpoint(1200.0)
    assert not ok and T.ENABLE_CONTROL in msg and ctrl.setpoint_nm == 1650.0
    ctrl.control_enabled = True
    # the guard switched the AIC off: the recovery is reset_controller
    ctrl.guard.force(5, G.DISABLE, "test: no recovery")
    ok, msg = ctrl.set_setpoint(1200.0)
    assert not ok and T.RESET_CONTROLLER in msg and "no recovery" in msg, msg
    ctrl.reset_controller()
    assert ctrl.set_setpoint(1200.0)[0]
    # into the supervisor's near-contact band (setpoint_floor_nm): refused with the reason
    ok, msg = ctrl.set_setpoint(150.0)
    assert not ok and "setpoint_floor_nm" in msg and ctrl.setpoint_nm == 1200.0
    # a mode that does not use the setpoint does not accept one
    ok, msg = InverseController(ControllerConfig(mode="tracking")).set_setpoint(1200.0)
    assert not ok and "tracking" in msg


def test_phase_schedule():
    ident_end, ctrl_start, n = 0.2, 0.3, 4000
    cfg = ControllerConfig(mode="hysteresis", hysteresis_amplitude_nm=1000.0,
                           hysteresis_frequency_hz=50.0,
                           identification_end_s=ident_end, control_start_s=ctrl_start)
    seed = 7
    ctrl = InverseController(cfg, seed=seed)
    modeler = AdaptiveModeler()
    plant = DiffEqPlant(*PLANT_A)
    drives_fifo = deque(ctrl.initial_drives())
    applied = np.empty(n)
    computed = {}  # sample j -> drive computed for it
    phases = {}
    expected_ctrl = {}
    xs = []
    for k in range(n):
        u = drives_fifo.popleft()
        applied[k] = u
        y = plant.step(u)
        modeler.step(u, y)
        snap = modeler.pop_snapshot()
        if snap is not None:
            ctrl.queue_model_weights(*snap)
        drive, cmd, _, phase = ctrl.step(k, 0.0, y, 0.0)
        xs.append(cmd / C.AIC_UNIT_NM)
        j = k + L
        computed[j], phases[j] = drive, phase
        # controller output = C_hat x: weights after this sample's update, newest command first
        hist = np.array(xs[::-1][:C.CONTROLLER_TAPS])
        expected_ctrl[j] = float(np.dot(ctrl.weights[:hist.size], hist)) * C.AIC_UNIT_NM
        drives_fifo.append(drive)
    # the applied drive of sample j is the one computed for j (L samples earlier); 0 .. L-1 are 0
    assert not applied[:L].any()
    np.testing.assert_array_equal(applied[L:], [computed[j] for j in range(L, n)])

    i_end, c_start = int(round(ident_end / TS)), int(round(ctrl_start / TS))
    assert all(phases[j] == "identify" for j in range(L, i_end))
    assert all(phases[j] == "idle" for j in range(i_end, c_start))
    assert all(phases[j] == "control" for j in range(c_start, n))

    train = applied[L:i_end]
    assert np.all(train != 0.0)
    rms = np.sqrt(np.mean(train ** 2))
    assert 0.75 * cfg.training_rms_nm < rms < 1.25 * cfg.training_rms_nm
    # ... and it is the configured training generator's sequence, sample j - L for drive j
    ref = TrainingSignal(TrainingConfig(kind=cfg.training_kind, rms_nm=cfg.training_rms_nm,
                                        band_high_hz=cfg.training_band_hz, duration_s=ident_end),
                         seed=seed).generate(i_end - L)
    np.testing.assert_array_equal(train, ref)

    assert not applied[i_end:c_start].any()

    ctl = applied[c_start:]
    assert np.sqrt(np.mean(ctl ** 2)) > 10.0  # the controller drives
    np.testing.assert_allclose(ctl, [expected_ctrl[j] for j in range(c_start, n)], rtol=1e-9,
                               atol=1e-9)


def test_control_disabled_and_forced_identification():
    cfg = ControllerConfig(mode="hysteresis", identification_end_s=0.0, control_start_s=0.0,
                           control_enabled=False)
    ctrl = InverseController(cfg)
    ctrl.queue_model_weights(-C.MODEL_COPY_LATENCY_SAMPLES, impulse_response(*PLANT_A))
    out = [ctrl.step(k, 0.0, 0.0, 0.0) for k in range(200)]
    assert all(o[3] == "idle" and o[0] == 0.0 for o in out)
    ctrl.identification_forced = True
    out = [ctrl.step(k, 0.0, 0.0, 0.0) for k in range(200, 400)]
    assert all(o[3] == "identify" for o in out)
    assert np.all(np.array([o[0] for o in out]) != 0.0)


def test_drive_limit():
    cfg = ControllerConfig(mode="hysteresis", identification_end_s=0.0, open_loop_start_s=0.0,
                           open_loop_end_s=1.0, control_start_s=1.0,
                           hysteresis_amplitude_nm=25000.0,
                           hysteresis_frequency_hz=100.0, drive_limit_nm=10000.0)
    ctrl = InverseController(cfg)
    d = np.array([ctrl.step(k, 0.0, 0.0, 0.0)[0] for k in range(200)])
    j = np.arange(200) + L
    want = np.clip(25000.0 * np.sin(2 * math.pi * 100.0 * j * TS), -10000.0, 10000.0)
    np.testing.assert_allclose(d, want, atol=1e-9)
    assert ctrl.drive_limited_samples == int(np.count_nonzero(np.abs(25000.0 * np.sin(
        2 * math.pi * 100.0 * j * TS)) > 10000.0))


def run_tracking_loop(b, a, n, harmonic_orders, amps_nm=(1000.0, 400.0, 150.0, 50.0),
                      model_delay=0, gain_estimate="model", ctrl_out=None):
    # Tracking a multi-harmonic 'disk' (non-integer 111.11-sample revolution, index pulses on the
    # nearest sample) with the true plant's impulse response as the model copy (delayed by
    # ``model_delay`` samples: a model with a phase error growing with frequency).
    per = C.SAMPLES_PER_REV
    k = np.arange(n + 200)
    disk = sum(A * np.sin(2 * np.pi * (h + 1) * k / per + h) for h, A in enumerate(amps_nm))
    marks = set(int(round(m * per)) for m in range(int(n / per) + 3))
    ctrl = InverseController(ControllerConfig(mode="tracking", identification_end_s=0.0,
                                              control_start_s=0.05,
                                              harmonic_orders=harmonic_orders,
                                              harmonic_gain_estimate=gain_estimate))
    if ctrl_out is not None:
        ctrl_out.append(ctrl)
    model = np.r_[np.zeros(model_delay), impulse_response(b, a)][:C.MODEL_TAPS]
    ctrl.queue_model_weights(-C.MODEL_COPY_LATENCY_SAMPLES, model)
    plant = DiffEqPlant(b, a)
    drives = deque(ctrl.initial_drives())
    es = np.empty(n)
    for i in range(n):
        y = plant.step(drives.popleft())
        drive, _, es[i], _ = ctrl.step(i, float(disk[i]), y, 1.0 if i in marks else 0.0)
        drives.append(drive)
    return es, float(np.ptp(disk[:n]))


def test_harmonic_assist_cancels_weak_harmonics():
    # One NLMS FIR over a command dominated by its once-around converges on the weaker harmonics
    # only slowly; per-order normalised channels take them out within a fraction of a second.
    n = 12000
    es_fir, pp = run_tracking_loop(*PLANT_B, n, harmonic_orders=0)
    es_h, _ = run_tracking_loop(*PLANT_B, n, harmonic_orders=4)
    tail = slice(n - 2000, n)
    rms_fir, rms_h = es_fir[tail].std(), es_h[tail].std()
    assert rms_h < rms_fir / 5, (rms_fir, rms_h)
    assert np.abs(es_h[tail]).max() < 0.05 * pp  # the paper's band: 5 % of the deformation


def test_harmonic_channels_with_a_model_phase_error_beyond_90_degrees():
    # A model copy 8 samples late is 104 degrees off at the 4th harmonic (78 at the 3rd): a
    # filtered-x channel whose model is more than 90 degrees off moves its weights away from the
    # solution, and with the model's G_h (``harmonic_gain_estimate: model``) the loop diverges.
    # With ``data`` each channel's G_h is estimated from the error's response to the drive's
    # changes between revolutions, and the loop converges as with the true model.
    n = 12000
    b, a = PLANT_B
    tail = slice(n - 2000, n)
    es_m, pp = run_tracking_loop(b, a, n, harmonic_orders=4, model_delay=8)
    ctrls = []
    es_d, _ = run_tracking_loop(b, a, n, harmonic_orders=4, model_delay=8, gain_estimate="data",
                                ctrl_out=ctrls)
    es_ok, _ = run_tracking_loop(b, a, n, harmonic_orders=4, gain_estimate="data")
    assert np.abs(es_m[tail]).max() > 0.25 * pp, np.abs(es_m[tail]).max()  # today's variant fails
    assert np.abs(es_d[tail]).max() < 0.05 * pp, np.abs(es_d[tail]).max()
    assert np.abs(es_ok[tail]).max() < 0.05 * pp
    # the estimates the channels ended on moved from the model copy's G_h towards the truth,
    # into the channels' convergence region (phase error well within 90 degrees) at every order
    ctrl = ctrls[0]
    w_h = 2 * np.pi * np.arange(1, 5) / ctrl._preview.period_samples
    _, g_true = signal.freqz(b, a, worN=w_h)
    _, g_model = signal.freqz(ctrl.model_copy, 1.0, worN=w_h)
    g_est = ctrl._harm[:, 2] * np.exp(1j * ctrl._harm[:, 3])
    err_est = np.abs(np.degrees(np.angle(g_est / g_true)))
    err_model = np.abs(np.degrees(np.angle(g_model / g_true)))
    assert err_model[3] > 90.0, err_model
    assert np.all(err_est < 60.0), err_est
    assert np.all(err_est < err_model), (err_est, err_model)


def test_harmonic_gain_estimate_is_checked():
    with pytest.raises(ValueError, match="harmonic_gain_estimate"):
        InverseController(ControllerConfig(harmonic_orders=2, harmonic_gain_estimate="true"))


@pytest.mark.parametrize("disk_offset_nm", [-800.0, -790.0, 0.0, 3000.0])
def test_dc_channel_reaches_setpoint_wherever_the_disk_sits(disk_offset_nm):
    # The slider flies at h_free = 1550 nm above the disk with zero drive; the setpoint is 800 nm.
    # The drive's constant part that gets there (-750 nm through a unit-DC-gain plant) has nothing
    # to do with where the LDV's zero puts the disk: at -800 nm the command's mean (disk +
    # setpoint) is 0 um, and a DC weight multiplying it could do nothing at all.
    b, a = PLANT_B
    h_free, setpoint = 1550.0, 800.0
    per = C.SAMPLES_PER_REV
    marks = set(int(math.ceil(m * per)) for m in range(200))
    # control from 0.6 s: the controller's 0.1 s mean of the disk position has settled by then
    cfg = ControllerConfig(mode="flying_height", setpoint_nm=setpoint, identification_end_s=0.0,
                           control_start_s=0.6)
    ctrl = InverseController(cfg)
    ctrl.queue_model_weights(-C.MODEL_COPY_LATENCY_SAMPLES, impulse_response(b, a))
    plant = DiffEqPlant(b, a)
    drives = deque(ctrl.initial_drives())
    n = 12000
    fh = np.empty(n)
    for k in range(n):
        slider = disk_offset_nm + h_free + plant.step(drives.popleft())
        fh[k] = slider - disk_offset_nm
        drives.append(ctrl.step(k, disk_offset_nm, slider, 1.0 if k in marks else 0.0)[0])
    # within 20 nm of the setpoint 0.35 s after switch-on, and staying there
    assert np.all(np.abs(fh[9500:] - setpoint) < 20.0), (fh[9500], fh[-1])
    assert abs(fh[-1000:].mean() - setpoint) < 2.0


def _ctrl(**kw):
    base = dict(identification_end_s=0.0, control_start_s=0.0, harmonic_orders=2,
                guard_enabled=True)
    base.update(kw)
    c = InverseController(ControllerConfig(**base))
    c.queue_model_weights(-100, np.r_[np.zeros(10), 0.5, np.zeros(89)])
    return c


def _disk(k):
    return 300.0 * np.sin(2 * np.pi * k / 111.11)


def _index(k):
    return 1.0 if int(k / 111.11) != int((k - 1) / 111.11) else 0.0


def test_validity_zero_is_todays_behaviour_bit_for_bit():
    a, b = _ctrl(), _ctrl()
    ma, mb = AdaptiveModeler(), AdaptiveModeler()
    for k in range(3000):
        s = 1600.0 + 0.3 * _disk(k)
        assert a.step(k, _disk(k), s, _index(k)) == b.step(k, _disk(k), s, _index(k), 0)
        assert ma.step(10.0 * np.sin(k), s) == mb.step(10.0 * np.sin(k), s, valid=True)
    assert np.array_equal(a.weights, b.weights) and np.array_equal(ma.weights, mb.weights)


def test_invalid_samples_do_not_adapt_and_short_dropouts_are_bridged():
    c = _ctrl()
    for k in range(2000):
        c.step(k, _disk(k), 1600.0 + 0.3 * _disk(k), _index(k))
    w, dc = c.weights.copy(), c.dc_weight
    harm = [list(h) for h in c.harmonic_weights]
    ref = _ctrl()
    for k in range(2000):
        ref.step(k, _disk(k), 1600.0 + 0.3 * _disk(k), _index(k))
    for k in range(2000, 2030):  # a 30-sample dropout of both beams (held garbage values)
        out = c.step(k, -5e4, 9e4, _index(k), validity=T.LDV_DISK_DROPOUT
                     | T.LDV_SLIDER_DROPOUT)
        assert np.isfinite(out[0])
    assert np.array_equal(c.weights, w) and c.dc_weight == dc
    assert [list(h) for h in c.harmonic_weights] == harm
    assert c.invalid_samples == 30 and c.guard_events == []
    # the bridged disk is the revolution preview's prediction: the command stays near the
    # one computed from the true disk
    cmd_bridged = c.step(2030, _disk(2030), 1600.0, _index(2030))[1]
    for k in range(2000, 2031):
        cmd_true = ref.step(k, _disk(k), 1600.0 + 0.3 * _disk(k), _index(k))[1]
    assert abs(cmd_bridged - cmd_true) < 30.0
    m = AdaptiveModeler()
    for k in range(500):
        m.step(100.0 * np.sin(0.3 * k), 50.0 * np.sin(0.3 * (k - 3)))
    w = m.weights.copy()
    assert m.step(100.0, 1e6, valid=False) == 0.0  # bridged by y_hat: no error, no update
    assert np.array_equal(m.weights, w) and m.invalid_samples == 1


def test_long_dropout_is_a_fault_aic_off_drive_ramps_to_zero():
    c = _ctrl(dropout_limit_samples=20, guard_ramp_nm_per_sample=50.0)
    for k in range(2000):
        d = c.step(k, _disk(k), 1600.0 + 0.3 * _disk(k), _index(k))[0]
    assert abs(d) > 100.0  # the bias drive, for the ramp to have something to do
    drives = [c.step(k, 0.0, 0.0, _index(k), validity=T.LDV_SLIDER_CLIPPED)[0]
              for k in range(2000, 2000 + 200)]
    assert [e.action for e in c.guard_events] == [G.DISABLE]
    assert c.guard_events[0].sample == 2020 and "LDV invalid for 21" in c.guard_events[0].reason
    assert np.abs(np.diff(drives[20:])).max() <= 50.0 + 1e-9  # from the fault on: a ramp
    # valid data again: AIC stays off, the drive reaches 0 and stays there
    for k in range(2200, 2400):
        d = c.step(k, _disk(k), 1600.0 + 0.3 * _disk(k), _index(k))[0]
    assert d == 0.0 and c.guard_state == 2.0

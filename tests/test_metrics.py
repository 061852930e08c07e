"""compute_metrics on synthetic signals with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nfodd_bringup.analysis_spec import AnalysisSpec
from nfodd_bringup.metrics import (MetricsError, compute_metrics, convergence_time_s,
                                   default_aic_window, loop_width_pct, model_error_db)
from nfodd_common import topics as T

from waveforms import TS, play, t_axis  # tests/waveforms.py

TRACKING = {"name": "tracking", "kind": "tracking"}
HYSTERESIS = {"name": "hysteresis", "kind": "hysteresis"}


def flying_height(setpoint_nm, **kw):
    return dict({"name": "fh", "kind": "flying_height", "setpoint_nm": setpoint_nm,
                 "control_start_s": 6.0}, **kw)


# ---------------------------------------------------------------------------------------------
# loop width

@pytest.mark.parametrize("amp,r", [(1000.0, 50.0), (25000.0, 2000.0), (2500.0, 10.0)])
def test_loop_width_of_play_operator(amp, r):
    t = t_axis(0.5)
    x = amp * np.sin(2 * np.pi * 10 * t)
    y = play(x, r)
    # after the first cycle: rising branch x - r, falling x + r -> width 2r, pp = 2A - 2r
    expected = 2 * r / (2 * amp - 2 * r) * 100
    assert loop_width_pct(x[1000:], y[1000:]) == pytest.approx(expected, rel=1e-6)


def test_loop_width_zero_for_a_line_and_scale_invariant():
    t = t_axis(0.3)
    x = np.sin(2 * np.pi * 20 * t)
    assert loop_width_pct(x, 3 * x + 7) == pytest.approx(0.0, abs=1e-9)
    y = play(x, 0.1)
    assert loop_width_pct(x, y) == pytest.approx(loop_width_pct(5 * x, 2 * y), rel=1e-9)


def test_loop_width_of_phase_lag_ellipse():
    # y = sin(wt - phi) vs x = sin(wt): vertical width at x=0 is 2 sin(phi), pp 2
    t = t_axis(0.2)
    phi = 0.3
    x = np.sin(2 * np.pi * 10 * t)
    y = np.sin(2 * np.pi * 10 * t - phi)
    assert loop_width_pct(x, y) == pytest.approx(np.sin(phi) * 100, rel=1e-3)


def test_loop_width_undefined_cases():
    assert math.isnan(loop_width_pct(np.linspace(0, 1, 100), np.linspace(0, 1, 100)))  # no fall
    assert math.isnan(loop_width_pct(np.ones(100), np.arange(100.0)))


# ---------------------------------------------------------------------------------------------
# tracking

def test_tracking_metrics_known_values():
    t = t_axis(3.0)
    disk = 1000 * np.sin(2 * np.pi * 90 * t)           # 2 um pp deformation
    err = 40 * np.sin(2 * np.pi * 900 * t)             # system error, peak 40
    err[int(2.47 / TS)] = -50.0                         # the peak in the window
    slider = disk + 30000 + 25 * np.cos(2 * np.pi * 450 * t)
    sig = {T.AIC_SYSTEM_ERROR_NM: err, T.LDV_DISK_NM: disk, T.LDV_SLIDER_NM: slider,
           T.AIC_MODEL_ERROR_NM: 0.01 * slider - 0.01 * slider.mean(),
           T.PLANT_SUPERVISOR_STATE: np.zeros(t.size), T.SPINDLE_INDEX: _index_marks(t, 90.0)}
    m = compute_metrics(dict(TRACKING, control_start_s=2.0), sig)
    # 900 Hz is the spindle's 10th harmonic: all of the error from 2.5 s on repeats
    assert m["tracking_repeatable_peak_nm"] == pytest.approx(40.0, rel=1e-2)
    assert m["tracking_error_peak_nm"] == pytest.approx(50.0)
    assert m["disk_deformation_pp_nm"] == pytest.approx(2000.0, rel=1e-4)
    assert m["tracking_error_pct"] == pytest.approx(2.5, rel=1e-4)
    assert m["tracking_error_vs_disk_peak_nm"] == pytest.approx(25.0, abs=0.1)
    assert m["tracking_error_rms_nm"] == pytest.approx(40 / math.sqrt(2), rel=1e-2)
    assert m["_missing"] == []
    assert m["supervisor_final_state"] == "ok" and m["supervisor_transitions"] == []
    # the override of the window moves the peak
    m2 = compute_metrics(dict(TRACKING, tracking_window_s=[2.48, 2.5]), sig)
    assert m2["tracking_error_peak_nm"] == pytest.approx(40.0, rel=1e-3)
    # a window shorter than one revolution is extended to one revolution for the disk pp
    m3 = compute_metrics(dict(TRACKING, tracking_window_s=[2.45, 2.451]), sig)
    assert m3["disk_deformation_pp_nm"] == pytest.approx(2000.0, rel=1e-3)
    # the default window follows the control start: 0.45-0.5 s after it (fig. 10: 2.45-2.5 s)
    m4 = compute_metrics(dict(TRACKING, control_start_s=1.96), sig)
    assert m4["tracking_error_peak_nm"] == pytest.approx(40.0, rel=1e-3)  # 2.41-2.46 s


def _index_marks(t, rev_hz, phase=0.3):
    """1.0 on the first sample at or after each revolution start (as the plant's index)."""
    rev = np.floor(t * rev_hz + phase)
    out = np.zeros(t.size)
    out[1:][np.diff(rev) > 0] = 1.0
    return out


def test_tracking_repeatable_part_separates_spindle_harmonics_from_noise():
    # 5 nm at the 3rd and 2 nm at the 15th spindle harmonic (not on the sample grid: the
    # revolution is 111.11 samples) under 8 nm rms of broadband noise and a 200 nm spike the LDV
    # flagged; the repeatable part's peak is the harmonics' (about 7 nm), not the noise's. The
    # fit takes up sigma sqrt(41 / 5000) = 0.7 nm rms of the noise (41 regressors, 0.5 s)
    t = t_axis(3.0)
    rev_hz = 90.0
    theta = 2 * np.pi * (t * rev_hz + 0.3)
    rep = 5.0 * np.cos(3 * theta + 0.4) + 2.0 * np.sin(15 * theta)
    noise = np.random.default_rng(3).standard_normal(t.size) * 8.0
    err = rep + noise
    valid = np.zeros(t.size)
    err[int(2.7 / TS):int(2.7 / TS) + 3] = 200.0
    valid[int(2.7 / TS):int(2.7 / TS) + 3] = T.LDV_SLIDER_DROPOUT
    sig = {T.AIC_SYSTEM_ERROR_NM: err, T.SPINDLE_INDEX: _index_marks(t, rev_hz),
           T.LDV_VALIDITY: valid}
    m = compute_metrics(dict(TRACKING, control_start_s=2.0), sig)
    true_peak = np.max(np.abs(rep[int(2.5 / TS):]))
    assert m["tracking_repeatable_peak_nm"] == pytest.approx(true_peak, abs=2.0)
    assert m["tracking_error_peak_nm"] > 20.0  # the noise's peak, not the repeatable part's
    # without index marks there is no angle: not computed, and said why
    m2 = compute_metrics(dict(TRACKING, control_start_s=2.0),
                         {T.AIC_SYSTEM_ERROR_NM: err, T.SPINDLE_INDEX: np.zeros(t.size)})
    assert "tracking_repeatable_peak_nm" not in m2
    assert any(s.startswith("tracking_repeatable_peak_nm") for s in m2["_missing"])


def test_tracking_peak_over_the_flutter_floor():
    from nfodd_bringup.metrics import FLUTTER_FLOOR
    t = t_axis(3.0)
    err = np.zeros(t.size)
    err[int(2.47 / TS)] = 36.0
    floor = np.zeros(t.size)
    floor[int(2.46 / TS)] = -30.0
    floor[int(2.6 / TS)] = 90.0  # outside the tracking window
    m = compute_metrics(TRACKING, {T.AIC_SYSTEM_ERROR_NM: err, FLUTTER_FLOOR: floor})
    assert m["tracking_floor_peak_nm"] == pytest.approx(30.0)
    assert m["tracking_peak_over_floor"] == pytest.approx(1.2)
    # without the floor (a caller that did not replay the plant) neither key, and no complaint
    m2 = compute_metrics(TRACKING, {T.AIC_SYSTEM_ERROR_NM: err})
    assert "tracking_peak_over_floor" not in m2
    assert not any("floor" in s for s in m2["_missing"])


def test_missing_topics_are_reported_not_raised():
    t = t_axis(3.0)
    m = compute_metrics(TRACKING, {T.LDV_DISK_NM: np.sin(t)})
    assert "tracking_error_peak_nm" not in m and "disk_deformation_pp_nm" in m
    assert any(T.AIC_SYSTEM_ERROR_NM in s for s in m["_missing"])
    assert any("model_error_db" in s for s in m["_missing"])
    short = compute_metrics(TRACKING, {T.AIC_SYSTEM_ERROR_NM: np.zeros(100)})
    assert any("outside" in s for s in short["_missing"])


@pytest.mark.parametrize("spec", [{"name": "tracking"}, {"name": "x", "kind": "nonsense"},
                                  {"name": "flying-height-800", "kind": "flying_height"},
                                  dict(TRACKING, tracking_window_s=[2.5, 2.4])])
def test_unusable_spec_raises(spec):
    """No kind (a name says nothing), an unknown kind, no setpoint, a reversed window."""
    with pytest.raises(MetricsError):
        compute_metrics(spec, {})


# ---------------------------------------------------------------------------------------------
# hysteresis

def test_hysteresis_metrics_from_play_operators():
    t = t_axis(6.0)
    amp = 25000.0
    x = amp * np.sin(2 * np.pi * 5 * t)
    n = t.size
    # open loop phase [0.5, 1.5] s: slider = play(drive, 2000)
    drive = x.copy()
    slider = play(drive, 2000.0)
    # AIC phase after 2 s: the command leads by 20 samples; slider = play(M x, 200)
    cmd = x.copy()
    mx = np.concatenate([np.full(20, 0.0), cmd[:-20]])
    aic = play(mx, 200.0)
    slider[int(2.0 / TS):] = aic[int(2.0 / TS):]
    sig = {T.PZT_DRIVE: drive, T.LDV_SLIDER_NM: slider, T.AIC_COMMAND_NM: cmd}
    sc = dict(HYSTERESIS, control_start_s=2.0, open_loop_start_s=0.5, open_loop_end_s=1.5)
    m = compute_metrics(sc, sig)
    w_open = 2 * 2000 / (2 * amp - 2 * 2000) * 100
    w_aic = 2 * 200 / (2 * amp - 2 * 200) * 100
    assert m["hysteresis_width_open_pct"] == pytest.approx(w_open, rel=1e-6)
    assert m["hysteresis_width_aic_pct"] == pytest.approx(w_aic, rel=1e-6)
    assert m["hysteresis_reduction_pct"] == pytest.approx(100 * (1 - w_aic / w_open), rel=1e-6)
    assert n  # silence linters
    # with the sine's frequency the first cycle is skipped: the same width on a later window
    m2 = compute_metrics(dict(sc, open_loop_end_s=2.0, hysteresis_frequency_hz=5.0), sig)
    assert m2["hysteresis_width_open_pct"] == pytest.approx(w_open, rel=1e-6)


def test_default_aic_window():
    assert default_aic_window(2.0, 6.0, (0.5, 1.5)) == (5.0, 6.0)
    assert default_aic_window(2.0, 6.0, (5.0, 6.0)) == (4.0, 5.0)
    assert default_aic_window(2.0, 4.0, (3.0, 3.2)) == (3.2, 4.0)
    assert default_aic_window(2.0, 2.2, None) is None


def test_hysteresis_without_open_loop_window_is_missing():
    t = t_axis(3.0)
    s = np.sin(2 * np.pi * 5 * t)
    m = compute_metrics(HYSTERESIS, {T.PZT_DRIVE: s, T.LDV_SLIDER_NM: s, T.AIC_COMMAND_NM: s})
    assert "hysteresis_width_open_pct" not in m
    assert "hysteresis_width_aic_pct" in m
    assert any("open_loop" in x for x in m["_missing"])


# ---------------------------------------------------------------------------------------------
# flying height

def fh_signal(seconds=12.0, t_conv=9.0, before=(2250.0, 750.0), after=(1650.0, 250.0)):
    t = t_axis(seconds)
    b = before[0] + before[1] * np.sin(2 * np.pi * 90 * t)
    a = after[0] + after[1] * np.sin(2 * np.pi * 90 * t)
    return t, np.where(t < t_conv, b, a)


def test_flying_height_metrics():
    t, fh = fh_signal()
    plant = fh.copy()
    plant[:50] = 0.0  # 5 ms on the disk, then the flight (take-off: 10 ms above 0)
    plant[300:305] = -3.0  # five samples of contact after take-off: not landed
    m = compute_metrics(flying_height(1650.0),
                        {T.LDV_FLYING_HEIGHT_NM: fh, T.PLANT_FLYING_HEIGHT_NM: plant})
    assert m["setpoint_nm"] == 1650.0
    assert m["fh_mean_before_nm"] == pytest.approx(2250.0, abs=1.0)
    assert m["fh_pp_before_nm"] == pytest.approx(1500.0, rel=1e-3)
    assert m["fh_midrange_before_nm"] == pytest.approx(2250.0, abs=1.0)
    assert m["fh_mean_after_nm"] == pytest.approx(1650.0, abs=1.0)
    assert m["fh_pp_after_nm"] == pytest.approx(500.0, rel=1e-3)
    assert m["fh_variation_reduction_pct"] == pytest.approx(100 * (1 - 500 / 1500), rel=1e-3)
    assert m["fh_mean_error_after_nm"] == pytest.approx(0.0, abs=1.0)
    # the step is at 9.0 s = 6 s + 270 revolutions: converged after 3.0 s
    assert m["convergence_time_s"] == pytest.approx(3.0, abs=1e-9)
    assert m["landed_samples_before_takeoff"] == 50.0
    # another setpoint, windows overridden: settled 850 nm above it, so not converged
    m2 = compute_metrics(flying_height(800.0, window_before_s=[1, 1.1], window_after_s=[11, 11.1]),
                         {T.LDV_FLYING_HEIGHT_NM: fh})
    assert m2["setpoint_nm"] == 800.0
    assert m2["fh_mean_error_after_nm"] == pytest.approx(850.0, abs=1.0)
    assert math.isnan(m2["convergence_time_s"])
    assert any("landed_samples_before_takeoff" in x for x in m2["_missing"])
    # the default windows follow the control start (paper: 5-5.1 s and 9-9.1 s for 6 s)
    m3 = compute_metrics(flying_height(1650.0, control_start_s=4.5), {T.LDV_FLYING_HEIGHT_NM: fh})
    assert m3["fh_mean_before_nm"] == pytest.approx(2250.0, abs=1.0)  # 3.5-3.6 s
    assert m3["fh_mean_after_nm"] == pytest.approx(2250.0, abs=1.0)   # 7.5-7.6 s: not yet


def test_convergence_not_evaluable_is_missing_not_null():
    _, fh = fh_signal(seconds=6.005)  # control at 6 s: no full revolution after it
    m = compute_metrics(flying_height(1650.0), {T.LDV_FLYING_HEIGHT_NM: fh})
    assert "convergence_time_s" not in m
    assert any(s.startswith("convergence_time_s:") for s in m["_missing"])


def test_convergence_time_between_window_boundaries():
    t, fh = fh_signal(t_conv=7.5)
    # 1.5 s after 6.0 is 135 revolutions exactly
    assert convergence_time_s(fh, 1650.0, 6.0) == pytest.approx(1.5, abs=1e-9)
    t, fh = fh_signal(t_conv=7.505)  # inside revolution 135: the next window start counts
    assert convergence_time_s(fh, 1650.0, 6.0) == pytest.approx(round(136 / 90 / TS) * TS,
                                                                abs=1e-9)


def settling(t, t_settle, level_nm, pp_nm, free_nm=(1600.0, 1150.0), t_ctrl=6.0):
    """Free flight (mean, pp) until t_ctrl, then a linear move to (level, pp) by t_settle."""
    frac = np.clip((t - t_ctrl) / (t_settle - t_ctrl), 0.0, 1.0)
    mean = free_nm[0] + frac * (level_nm - free_nm[0])
    pp = free_nm[1] + frac * (pp_nm - free_nm[1])
    return mean + pp / 2 * np.sin(2 * np.pi * 90 * t)


@pytest.mark.parametrize("level_nm,pp_nm,converged", [
    (800.0, 100.0, True),      # at the setpoint, variation -91 %
    (1418.0, 112.0, False),    # the flying-height-800 run of seed 13: settled 618 nm high
    (830.0, 100.0, True),      # 3.75 % high: inside the 5 % band
    (850.0, 100.0, False),     # 6.25 % high
    (800.0, 700.0, False),     # at the setpoint, but the variation only -39 %
])
def test_convergence_needs_setpoint_and_reduced_variation(level_nm, pp_nm, converged):
    """Before, the band came from the run's own end: a run settled anywhere had converged."""
    t = t_axis(10.0)
    got = convergence_time_s(settling(t, 7.0, level_nm, pp_nm), 800.0, 6.0)
    if converged:
        # in band from the revolution where the ramp comes within the bands: before 7 s
        assert 0.0 < got <= 1.0 + 1 / 90
    else:
        assert math.isnan(got)


def test_convergence_needs_the_band_held_to_the_end():
    t = t_axis(10.0)
    fh = settling(t, 7.0, 800.0, 100.0)
    late = fh.copy()
    late[t >= 9.9] += 300.0  # leaves the band in the last 0.1 s: did not stay converged
    assert math.isnan(convergence_time_s(late, 800.0, 6.0))
    free, settled = settling(t, 7.0, 1600.0, 1150.0), settling(t, 7.0, 800.0, 100.0)
    only_end = np.where(t < 9.9, free, settled)  # in band for the last 0.1 s only
    assert math.isnan(convergence_time_s(only_end, 800.0, 6.0))
    step = np.where(t < 9.7, free, settled)  # 0.3 s: 333 revolutions after 6 s
    assert convergence_time_s(step, 800.0, 6.0) == pytest.approx(round(333 / 90 / TS) * TS,
                                                                 abs=1e-9)


# ---------------------------------------------------------------------------------------------
# modelling error

def test_model_error_db():
    t = t_axis(4.0)
    slider = 5000 + 1000 * np.sin(2 * np.pi * 90 * t)
    me = 10 * np.sin(2 * np.pi * 90 * t)  # 40 dB below the slider's variation
    m = compute_metrics(TRACKING, {T.AIC_MODEL_ERROR_NM: me, T.LDV_SLIDER_NM: slider})
    assert m["model_error_db"] == pytest.approx(-40.0, abs=0.01)
    assert m["model_error_db_end"] == pytest.approx(-40.0, abs=0.01)
    me2 = me.copy()
    me2[int(3.5 / TS):] *= 10
    m = compute_metrics(dict(TRACKING, identification_end_s=1.5),
                        {T.AIC_MODEL_ERROR_NM: me2, T.LDV_SLIDER_NM: slider})
    assert m["model_error_db"] == pytest.approx(-40.0, abs=0.01)
    assert m["model_error_db_end"] == pytest.approx(-20.0, abs=0.01)
    assert math.isnan(model_error_db(np.zeros(0), np.zeros(0)))


def test_convergence_band_is_at_least_a_tenth_of_the_error_before_control():
    """A run that settles at 6.5 s and keeps improving afterwards converged at 6.5 s, not when
    it reached its final, much smaller error (8 s)."""
    t = np.arange(int(10.0 / TS)) * TS
    amp = np.where(t < 6.5, 500.0, np.where(t < 8.0, 20.0, 2.0))  # rms 354 -> 14 -> 1.4
    fh = 1650.0 + amp * np.sin(2 * np.pi * 90.0 * t)
    got = convergence_time_s(fh, 1650.0, 6.0)
    # revolution windows of 1/90 s from 6 s: window 45 starts at 6.5 s, the first clean one
    assert got == pytest.approx(round(45 / 90 / TS) * TS, abs=2 * TS)


# ---------------------------------------------------------------------------------------------
# LDV validity counts

def test_ldv_validity_counts_per_bit_and_absent_topic_is_no_error():
    t = t_axis(1.0)
    sig = {T.LDV_FLYING_HEIGHT_NM: 1650 + 10 * np.sin(2 * np.pi * 90 * t)}
    mask = np.zeros(t.size)
    mask[10:20] = 1.0    # disk dropout: 10
    mask[30:33] = 2.0    # disk clipped: 3
    mask[40:47] = 4.0    # slider dropout: 7
    mask[50:55] = 12.0   # slider dropout and clipped: 5
    mask[60] = np.nan    # not a mask: invalid, no bit
    spec = flying_height(1650.0, control_start_s=0.5)
    m = compute_metrics(spec, dict(sig, **{T.LDV_VALIDITY: mask}))
    assert m["ldv_invalid_samples"] == 10 + 3 + 7 + 5 + 1
    assert (m["ldv_disk_dropout_samples"], m["ldv_disk_clipped_samples"],
            m["ldv_slider_dropout_samples"], m["ldv_slider_clipped_samples"]) == (10, 3, 12, 5)
    old = compute_metrics(spec, sig)  # a bag from before the validity topic
    assert not [k for k in old if k.startswith("ldv_")]
    assert not [s for s in old["_missing"] if "ldv_" in s or T.LDV_VALIDITY in s]
    assert set(m) - set(old) == {"ldv_invalid_samples", "ldv_disk_dropout_samples",
                                 "ldv_disk_clipped_samples", "ldv_slider_dropout_samples",
                                 "ldv_slider_clipped_samples"}


# safety supervisor section (codes: 0 ok, 1 degraded, 2 retracting, 3 parked, 4 contact)

def _codes(*runs):
    return np.concatenate([np.full(n, float(c)) for c, n in runs])


def test_supervisor_metrics_from_the_state_column():
    from nfodd_bringup.metrics import supervisor_fault
    from nfodd_bringup.report import metrics_rows
    # ok 1000 samples, degraded 20, ok 30 (recovered), degraded 15, retracting 3, parked to the end
    codes = _codes((0, 1000), (1, 20), (0, 30), (1, 15), (2, 3), (3, 932))
    fh = np.full(codes.size, 1500.0)
    fh[:200] = 0.0          # resting, then flying from sample 200 (take-off: 100 samples flight)
    fh[205] = -1.0          # a skid 5 samples in: not yet taken off (flight shorter than 10 ms)
    fh[600:603] = -2.0      # three contact samples after take-off
    m = compute_metrics(flying_height(1650.0, control_start_s=0.05),
                        {T.LDV_FLYING_HEIGHT_NM: fh, T.PLANT_FLYING_HEIGHT_NM: fh,
                         T.PLANT_SUPERVISOR_STATE: codes})
    assert m["supervisor_final_state"] == "parked"
    assert m["supervisor_transitions"] == [
        {"t_s": 0.1, "state": "degraded"}, {"t_s": 0.102, "state": "ok"},
        {"t_s": 0.105, "state": "degraded"}, {"t_s": 0.1065, "state": "retracting"},
        {"t_s": 0.1068, "state": "parked"}]
    # from the start of the episode that retracted (0.105 s) to parked (0.1068 s)
    assert m["time_to_safe_state_s"] == pytest.approx(0.0018, abs=1e-12)
    assert m["contact_samples_after_takeoff"] == 3.0
    line = supervisor_fault(m)
    assert line == ("supervisor retracted at 0.1065 s; head parked at 0.1068 s; "
                    "3 contact samples after take-off")
    rows = {r[0]: r[3] for r in metrics_rows(AnalysisSpec.from_dict(flying_height(1650.0)), m)}
    assert rows["supervisor_final_state"] == "parked"
    assert rows["supervisor_transitions"].endswith("0.1065 s retracting; 0.1068 s parked")
    assert rows["time_to_safe_state_s"] == "0.0018"


def test_supervisor_reasons_and_no_fault():
    from nfodd_bringup.metrics import supervisor_fault
    codes = _codes((0, 50), (1, 10), (2, 2), (3, 8))
    trs = [{"sample": 50, "to": "degraded", "reason": "drive missing"},
           {"sample": 60, "to": "retracting", "reason": "no valid drive for 11 samples"},
           {"sample": 62, "to": "parked", "reason": "park drive reached"}]
    m = compute_metrics(TRACKING, {T.PLANT_SUPERVISOR_STATE: codes}, transitions=trs)
    assert [t.get("reason") for t in m["supervisor_transitions"]] == [
        "drive missing", "no valid drive for 11 samples", "park drive reached"]
    assert supervisor_fault(m) == ("supervisor retracted at 0.0060 s (no valid drive for 11 "
                                   "samples); head parked at 0.0062 s (park drive reached)")
    never = compute_metrics(TRACKING, {T.PLANT_SUPERVISOR_STATE: _codes((0, 70), (2, 30))})
    assert never["time_to_safe_state_s"] != never["time_to_safe_state_s"]  # NaN: never parked
    assert never["supervisor_final_state"] == "retracting"
    ok = compute_metrics(TRACKING, {T.PLANT_SUPERVISOR_STATE: _codes((0, 50), (1, 5), (0, 5))})
    assert ok["supervisor_final_state"] == "ok" and "time_to_safe_state_s" not in ok
    assert supervisor_fault(ok) is None  # a degraded episode that recovered is no fault
    stuck = compute_metrics(TRACKING, {T.PLANT_SUPERVISOR_STATE: _codes((0, 50), (1, 5))})
    assert supervisor_fault(stuck) == "supervisor degraded since 0.0050 s"
    missing = compute_metrics(TRACKING, {})
    assert "supervisor_final_state" not in missing
    assert any(s.startswith("supervisor_final_state") for s in missing["_missing"])

"""Setpoint steps (settling, overshoot), late and partial bags, the live status core.

Known answers are computed here from the responses' formulas, not by the code under test.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from nfodd_aic.status import LiveStatus, status_phase
from nfodd_bringup import analyse
from nfodd_bringup.bag import BagWriter, read_bag
from nfodd_bringup.inprocess import run_inprocess
from nfodd_bringup.recording import write_inprocess_bag
from nfodd_bringup.scenarios import Scenario, load_scenario
from nfodd_bringup.steps import (REV_SAMPLES, SETTLING_BAND_FRACTION, revolution_mean,
                                 setpoint_steps, step_metrics)
from nfodd_common import constants as C
from nfodd_common import topics as T

TS = C.SAMPLE_PERIOD_S


def _runout(n, amp=300.0):
    return amp * np.sin(2 * np.pi * C.SPINDLE_HZ * np.arange(n) * TS)


# ---------------------------------------------------------------------------------- steps
def test_first_order_step_settles_when_theory_says():
    tau_s, k_step, n = 0.02, 5000, 15000
    old, new = 1650.0, 1200.0
    k = np.arange(n)
    fh = np.where(k < k_step, old, new + (old - new) * np.exp(-(k - k_step) * TS / tau_s))
    fh = fh + _runout(n)
    (st,) = step_metrics(fh, [(0, old), (k_step, new)])
    # the centred mean over m samples of exp(-j/T) is exp(-k/T) * sinh(m/2T) / (m sinh(1/2T)):
    # the error of the mean reaches 5 % of the step at tau ln(20 g)
    m, T_ = REV_SAMPLES, tau_s / TS
    g = math.sinh(m / (2 * T_)) / (m * math.sinh(1 / (2 * T_)))
    expected = tau_s * math.log(g / SETTLING_BAND_FRACTION)
    assert st["t_s"] == pytest.approx(k_step * TS)
    assert st["settling_time_s"] == pytest.approx(expected, abs=2 * TS)
    assert st["overshoot_pct"] == pytest.approx(0.0, abs=0.1)  # a first order never overshoots
    assert st["from_nm"] == old and st["to_nm"] == new


@pytest.mark.parametrize("zeta", [0.2, 0.5])
def test_second_order_overshoot_and_peak_time(zeta):
    fn_hz, k_step, n = 5.0, 2000, 12000
    old, new = 800.0, 1300.0
    wn = 2 * np.pi * fn_hz
    wd = wn * math.sqrt(1 - zeta ** 2)
    t = (np.arange(n) - k_step) * TS
    resp = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2)
                                         * np.sin(wd * t))
    fh = np.where(t < 0, old, old + (new - old) * resp) + _runout(n)
    (st,) = step_metrics(fh, [(0, old), (k_step, new)])
    expected_pct = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))
    # a one-revolution mean (11 ms) over a 5 Hz oscillation flattens its peak by < 0.3 %
    assert st["overshoot_pct"] == pytest.approx(expected_pct, rel=0.01, abs=0.1)
    assert st["overshoot_nm"] == pytest.approx(expected_pct / 100 * 500.0, rel=0.01, abs=0.5)
    assert st["peak_time_s"] == pytest.approx(math.pi / wd, abs=1e-3)
    assert math.isfinite(st["settling_time_s"]) and st["settling_time_s"] > st["peak_time_s"] \
        or expected_pct <= 100 * SETTLING_BAND_FRACTION


def test_step_that_never_reaches_the_band_is_not_settled():
    n, k_step = 8000, 1000
    fh = np.where(np.arange(n) < k_step, 1650.0, 1500.0)  # stops 150 nm short of 1200
    (st,) = step_metrics(fh, [(0, 1650.0), (k_step, 1200.0)])
    assert math.isnan(st["settling_time_s"])
    assert st["overshoot_pct"] == 0.0


def test_steps_are_the_changes_repeats_and_late_starts_are_not():
    changes = [(9000, 1400.0), (0, 1650.0), (100, 1650.0), (5000, 1200.0)]
    initial, steps = setpoint_steps(changes)
    assert initial == 1650.0
    assert steps == [(5000, 1650.0, 1200.0), (9000, 1200.0, 1400.0)]
    initial, steps = setpoint_steps(changes, first_sample=6000)
    assert initial == 1200.0 and steps == [(9000, 1200.0, 1400.0)]
    # the interval of a step ends at the next one
    fh = np.full(12000, 1650.0)
    fh[5000:9000] = 1200.0
    fh[9000:] = 1400.0
    sts = step_metrics(fh, changes)
    assert [s["to_nm"] for s in sts] == [1200.0, 1400.0]
    # a step only half a revolution in: the mean jumps in about one revolution
    assert all(0 < s["settling_time_s"] <= REV_SAMPLES * TS for s in sts)


def test_revolution_mean_removes_the_runout():
    x = 1000.0 + _runout(5000)
    m = revolution_mean(x)
    ok = np.isfinite(m)
    assert ok.sum() == 5000 - REV_SAMPLES + 1
    # 111 samples against a 111.11-sample revolution: < 0.5 % of the runout is left
    assert np.max(np.abs(m[ok] - 1000.0)) < 0.005 * 300.0


def test_a_short_ldv_dropout_does_not_restart_the_settling():
    # an exponential step with the runout; 4 samples blanked (LDV-invalid) after it settled
    n, k_step = 12000, 2000
    fh = _fh_run(n, k_step)
    clean = step_metrics(fh, [(0, 1650.0), (k_step, 1200.0)])[0]["settling_time_s"]
    # tau 20 ms, band 5 % of the step: ln(20) tau = 60 ms, within one revolution's mean
    assert 0.05 <= clean <= 0.06 + REV_SAMPLES * TS
    dropped = fh.copy()
    dropped[k_step + 6000:k_step + 6004] = np.nan
    assert step_metrics(dropped, [(0, 1650.0), (k_step, 1200.0)])[0]["settling_time_s"] == clean
    # a hole of half a revolution is no mean: the settling is measured after it
    holed = fh.copy()
    holed[k_step + 6000:k_step + 6000 + REV_SAMPLES // 2] = np.nan
    assert step_metrics(holed, [(0, 1650.0), (k_step, 1200.0)])[0]["settling_time_s"] > 0.6


# ---------------------------------------------------------------------------------- bags
def _fh_run(n, k_step, old=1650.0, new=1200.0, tau_s=0.02):
    k = np.arange(n)
    fh = np.where(k < k_step, old, new + (old - new) * np.exp(-(k - k_step) * TS / tau_s))
    return fh + _runout(n)


def _late_bag(path, k0, n, k_step, topics=None):
    """A bag as `ros2 bag record --use-sim-time` of some topics started at sample k0."""
    full = _fh_run(k0 + n, k_step)
    cols = {T.LDV_FLYING_HEIGHT_NM: full[k0:], T.PLANT_FLYING_HEIGHT_NM: full[k0:] - 1.0,
            T.PLANT_SUPERVISOR_STATE: np.zeros(n)}
    if topics is not None:
        cols = {t: v for t, v in cols.items() if t in topics}
    with BagWriter(path, custom_data={}) as w:
        w.write_float64_block(k0, cols)
        # what the latched topic gives a late recorder: the history, before its first sample
        w.write_event(T.ACCEPTED_SETPOINT, T.SETPOINT_TYPE, 0, setpoint_nm=1650.0,
                      source="initial")
        w.write_event(T.ACCEPTED_SETPOINT, T.SETPOINT_TYPE, k_step, setpoint_nm=1200.0,
                      source="service")
    return full


def test_late_partial_bag_is_analysed_with_reasons(tmp_path, capsys):
    k0, n, k_step = 30000, 40000, 45000  # from 3 s, a step at 4.5 s; control on at 6 s
    full = _late_bag(tmp_path / "late", k0, n, k_step)
    jf = tmp_path / "m.json"
    rc = analyse.main([str(tmp_path / "late"), "--scenario", "flying-height-1650",
                       "--json", str(jf)])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "Traceback" not in out + err
    doc = json.loads(jf.read_text())
    m, why = doc["metrics"], doc["not_computed"]
    # the before window (5-5.1 s) is recorded, the model error topics are not
    assert m["fh_mean_before_nm"] == pytest.approx(float(np.mean(full[50000:51000])))
    assert "missing topic" in why["model_error_db"]
    assert T.AIC_MODEL_ERROR_NM in why["model_error_db"]
    # the step is found at its sample although the bag starts later than the first setpoint
    (st,) = m["setpoint_steps"]
    assert st["t_s"] == pytest.approx(k_step * TS) and st["to_nm"] == 1200.0
    assert 0.05 < st["settling_time_s"] < 0.07  # tau ln 20 = 60 ms (checked above exactly)
    assert m["supervisor_final_state"] == "ok" and m["supervisor_transitions"] == []
    # one line per metric not computed, in the table too (a long cell wraps onto the
    # continuation lines below its row, whose metric cell is blank)
    cells = []
    for ln in out.splitlines():
        parts = ln.split(" | ")
        if len(parts) != 3:
            continue
        if parts[0].strip() or not cells:
            cells.append(parts[2].strip())
        else:
            cells[-1] += " " + parts[2].strip()
    for key, reason in why.items():
        assert any(c.startswith(f"not computed: {reason}") for c in cells), key
    assert "starts late: first sample 30000" in err


def test_late_bag_windows_before_the_recording_say_so(tmp_path, capsys):
    k0, n, k_step = 56000, 30000, 60000  # starts after the before window and 5.5 s
    _late_bag(tmp_path / "late", k0, n, k_step, topics={T.LDV_FLYING_HEIGHT_NM})
    jf = tmp_path / "m.json"
    assert analyse.main([str(tmp_path / "late"), "--scenario", "flying-height-1650",
                         "--json", str(jf), "--quiet"]) == 0
    why = json.loads(jf.read_text())["not_computed"]
    assert "begins before the recording (it starts at 5.6 s)" in why["fh_mean_before_nm"]
    assert "recording starts at 5.6 s" in why["convergence_time_s"]
    assert T.PLANT_FLYING_HEIGHT_NM in why["landed_samples_before_takeoff"]
    assert T.PLANT_SUPERVISOR_STATE in why["supervisor_final_state"]


def test_bag_without_accepted_setpoints_says_so(tmp_path, capsys):
    with BagWriter(tmp_path / "old", custom_data={}) as w:
        w.write_float64_block(0, {T.LDV_FLYING_HEIGHT_NM: _fh_run(20000, 10000)})
    jf = tmp_path / "m.json"
    assert analyse.main([str(tmp_path / "old"), "--scenario", "flying-height-1650",
                         "--json", str(jf), "--quiet"]) == 0
    doc = json.loads(jf.read_text())
    assert T.ACCEPTED_SETPOINT in doc["not_computed"]["setpoint_steps"]
    assert "setpoint_steps" not in doc["metrics"]


def test_wall_clock_log_times_are_one_line(tmp_path, capsys):
    with BagWriter(tmp_path / "wall", custom_data={}) as w:
        w.add_topic(T.LDV_FLYING_HEIGHT_NM, T.FLOAT64_TYPE)
        for i in range(10):  # receive times as ros2 bag record without --use-sim-time
            w.write_float64(T.LDV_FLYING_HEIGHT_NM, 17_000_000_000_000 + 1000 * i, 1650.0)
    rc = analyse.main([str(tmp_path / "wall"), "--scenario", "flying-height-1650"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("error: ") and "--use-sim-time" in err


def test_no_report_option(tmp_path, capsys):
    _late_bag(tmp_path / "b", 0, 20000, 10000)
    assert analyse.main([str(tmp_path / "b"), "--scenario", "flying-height-1650",
                         "--no-report"]) == 0
    assert analyse.main([str(tmp_path / "b"), "--no-report", "--report",
                         str(tmp_path / "r")]) == 2  # one or the other
    assert not (tmp_path / "r").exists()
    assert "--no-report" in capsys.readouterr().err


def _block_settling(fh, k_step, k_end, new, band):
    """Independent estimate: one-revolution blocks after the step; first of the in-band tail."""
    blocks = [(s, s + REV_SAMPLES) for s in range(k_step, k_end - REV_SAMPLES + 1, REV_SAMPLES)]
    inb = [abs(float(np.mean(fh[a:b])) - new) <= band for a, b in blocks]
    last_out = max((i for i, ok in enumerate(inb) if not ok), default=-1)
    return (blocks[last_out + 1][0] - k_step) * TS if last_out + 1 < len(blocks) else math.nan


def test_real_run_with_a_mid_run_setpoint_change(tmp_path, capsys):
    scn = load_scenario("flying-height-1650", seed=3, duration_s=3.2)
    params = {k: dict(v) for k, v in scn.params.items()}
    # control after a 1 s identification (as tests/test_graph.py's mid-run change does)
    params["inverse_controller"].update(identification_end_s=1.0, control_start_s=1.1)
    scn = Scenario(name=scn.name, seed=3, duration_s=3.2, params=params)
    k_step = 20000
    res = run_inprocess(scn, commands=[(k_step, "setpoint_nm", 1200.0),
                                       (k_step + 100, "setpoint_nm", float("nan"))])
    assert res.events[T.ACCEPTED_SETPOINT] == [(0, 1650.0, "initial"),
                                               (k_step, 1200.0, "schedule")]  # nan refused
    write_inprocess_bag(res, tmp_path / "bag")
    data = read_bag(tmp_path / "bag")
    assert T.ACCEPTED_SETPOINT in data.topics and T.CONTROL_ENABLED in data.topics
    jf = tmp_path / "m.json"
    assert analyse.main([str(tmp_path / "bag"), "--json", str(jf), "--report",
                         str(tmp_path / "rep")]) == 0
    m = json.loads(jf.read_text())["metrics"]
    (st,) = m["setpoint_steps"]
    assert st["t_s"] == pytest.approx(2.0) and (st["from_nm"], st["to_nm"]) == (1650.0, 1200.0)
    fh = res.signals[T.LDV_FLYING_HEIGHT_NM]
    expected = _block_settling(fh, k_step, len(fh), 1200.0, SETTLING_BAND_FRACTION * 450.0)
    assert math.isfinite(expected), "the run did not settle: the test needs a longer run"
    assert st["settling_time_s"] == pytest.approx(expected, abs=2 * REV_SAMPLES * TS)
    assert 0.0 <= st["overshoot_pct"] < 20.0
    assert [e["source"] for e in m["accepted_setpoints"]] == ["initial", "schedule"]
    assert m["control_enabled_changes"] == [{"t_s": 0.0, "enabled": True, "source": "initial"}]
    assert (tmp_path / "rep" / "fig_setpoint_steps.png").stat().st_size > 2000
    assert "setpoint step 1" in capsys.readouterr().out


# ---------------------------------------------------------------------------------- status
def test_live_status_over_the_last_revolution():
    rng = np.random.default_rng(4)
    L = 3
    st = LiveStatus(rev_samples=111, model_taps=8, drive_latency_samples=L)
    w = np.array([0.5, -0.2, 0.1, 0.0, 0.05, 0.0, 0.0, 0.02])
    n = 1000
    drives = rng.normal(0, 1000, n)  # drive computed at k, applied at k + L
    applied = np.concatenate([np.zeros(L), drives])[:n]
    noise = rng.normal(0, 7.0, n)
    slider = 20000 + np.convolve(applied, w)[:n] + noise
    disk = 18000 + 400 * np.sin(np.arange(n) * 0.3)
    for k in range(n):
        st.push(k, disk[k], slider[k], k != n - 5, drives[k])
    s = st.summary(w)
    ok = np.arange(n - 111, n) != n - 5
    fh = (slider - disk)[n - 111:][ok]
    assert s["sample_index"] == n
    assert s["flying_height_mean_nm"] == pytest.approx(fh.mean())
    assert s["flying_height_pp_nm"] == pytest.approx(fh.max() - fh.min())
    # the model explains everything but the noise: the error is the noise's (means removed)
    e = noise[n - 111:] - noise[n - 111:].mean()
    assert s["model_error_rms_nm"] == pytest.approx(float(np.sqrt(np.mean(e[ok] ** 2))),
                                                    rel=0.05)
    assert math.isnan(LiveStatus().summary()["flying_height_mean_nm"])
    assert status_phase("control", guard_off=True) == "fault"
    assert status_phase("identify", guard_off=False) == "identifying"
    assert status_phase("idle", guard_off=False) == "free"


# ------------------------------------------------------------------ segments of a schedule
def test_after_window_is_measured_against_the_setpoint_in_force_there():
    from nfodd_bringup.analysis_spec import AnalysisSpec
    from nfodd_bringup.metrics import compute_metrics
    spec = AnalysisSpec(name="steps", kind="flying_height", identification_end_s=2.0,
                        control_start_s=6.0, duration_s=10.0, setpoint_nm=1650.0)
    a, b = spec.after_window()
    n = C.samples(10.0)
    k_step = int(round((a - 1.0) / TS))  # a step 1 s before the after window
    fh = np.where(np.arange(n) < k_step, 1650.0, 1200.0) + 3.0  # 3 nm above either setpoint
    sig = {T.LDV_FLYING_HEIGHT_NM: fh, T.PLANT_FLYING_HEIGHT_NM: fh}
    m = compute_metrics(spec, sig, setpoints=[(0, 1650.0), (k_step, 1200.0)])
    assert m["setpoint_nm"] == 1650.0 and m["setpoint_after_nm"] == 1200.0
    assert m["fh_mean_error_after_nm"] == pytest.approx(3.0)
    (st,) = m["setpoint_steps"]
    assert st["to_nm"] == 1200.0 and m["step_settling_max_s"] == st["settling_time_s"]
    # without the accepted setpoints: against the scenario's
    m = compute_metrics(spec, sig)
    assert m["fh_mean_error_after_nm"] == pytest.approx(1200.0 + 3.0 - 1650.0)
    # a step inside the after window: no single setpoint to compare with, and it says so
    k_in = int(round((a + b) / 2 / TS))
    m = compute_metrics(spec, sig, setpoints=[(0, 1650.0), (k_step, 1200.0), (k_in, 900.0)])
    assert "fh_mean_error_after_nm" not in m
    assert any(x.startswith("fh_mean_error_after_nm: the setpoint changes inside")
               for x in m["_missing"]), m["_missing"]

"""The properties docs/tracking-floor.md rests on.

(a) The ±20 nm late tracking target is out of reach because of the disk flutter: the slider's
response to the flutter alone exceeds 20 nm peak over 1 s, and the flutter cannot be predicted
across the loop's latency; what the controller can act on (the repeatable part) is small.
(b) The 5 um hysteresis loop: the paper's gamma = 1 um^2 slows its convergence; the shipped
scenario's gamma = 0.01 um^2 closes it.
"""

import dataclasses

import numpy as np
import pytest

from nfodd_bringup.inprocess import run_inprocess
from nfodd_bringup.metrics import compute_metrics
from nfodd_bringup.scenarios import load_scenario
from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_plant_sim.disk import Disk, DiskConfig
from nfodd_plant_sim.plant import PlantSim, plant_config_from_mapping

ONE_S = int(round(1.0 / C.SAMPLE_PERIOD_S))


def _slider_nm(seed, flutter_frac, n):
    cfg = plant_config_from_mapping({"nonrepeatable_pp_frac": flutter_frac,
                                     "spinup_profile": "none"})
    plant = PlantSim(cfg, seed=seed + C.SEED_OFFSET_PLANT)
    return np.array([plant.step(0.0).slider_nm for _ in range(n)])


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_slider_response_to_flutter_alone_exceeds_20nm(seed):
    # the same disk, drive and seed with and without flutter: the difference of the true
    # slider position is the flutter passed on by the air bearing, no controller involved
    n = ONE_S + ONE_S // 2
    moved = (_slider_nm(seed, 0.03, n) - _slider_nm(seed, 0.0, n))[ONE_S // 2:]
    assert moved.std() > 5.0
    assert np.max(np.abs(moved)) > 20.0
    # and it is the flutter, not a numerical difference: without flutter both runs agree
    assert np.array_equal(_slider_nm(seed, 0.0, 1000), _slider_nm(seed, 0.0, 1000))


def _predictor_leaves(f, h, lags=64):
    """Std of the least-squares h-step linear predictor's error / std of f (fit 1st half)."""
    k = np.arange(lags - 1, f.size - h)
    past = np.array([f[k - j] for j in range(lags)]).T
    future = f[k + h]
    half = k.size // 2
    coef, *_ = np.linalg.lstsq(past[:half], future[:half], rcond=None)
    return np.std(future[half:] - past[half:] @ coef) / np.std(future[half:])


def test_flutter_cannot_be_predicted_across_the_loop_latency():
    # the disk's non-repeatable part, as the plant makes it (at full speed from the start)
    disk = Disk(DiskConfig(spinup_profile="none"), np.random.default_rng(1))
    flutter = []
    for _ in range(4 * ONE_S):
        d_um, _, theta, _ = disk.step()
        flutter.append(d_um - disk.runout_um(theta))
    flutter = np.array(flutter) * 1e3
    assert 8.0 < flutter.std() < 12.0  # 3 % of 2 um as ~6 sigma p-p: 10 nm rms
    # the drive computed from sample k acts at k + L, then one sample of ZOH: whatever a
    # controller knows at k (the flutter's whole past here), what it can cancel is the
    # (L + 1)-step prediction. For white noise through the 150-1500 Hz band-pass the optimal
    # predictor leaves sqrt(sum_{j<h} psi_j^2 / sum psi_j^2) = 0.974 at h = 11
    assert _predictor_leaves(flutter, C.DRIVE_LATENCY_SAMPLES + 1) > 0.95
    # the same predictor one step ahead works (theory 0.21): the bound is the latency's
    assert _predictor_leaves(flutter, 1) < 0.4


def test_tracking_late_error_is_flutter_not_repeatable():
    scn = load_scenario("tracking", seed=1, duration_s=4.0)
    s = run_inprocess(scn).signals
    k1 = int(round((scn.analysis_spec().control_start_s + 1.0) / C.SAMPLE_PERIOD_S))
    e = s[T.AIC_SYSTEM_ERROR_NM][k1:]
    ok = s[T.LDV_VALIDITY][k1:] == 0
    assert np.max(np.abs(e[ok])) > 20.0  # the floor: the issue's ±20 nm does not hold
    # what does hold late in the run: the paper's ±50 nm, an rms of the flutter's size (the
    # flutter alone moves the slider by 5-10 nm rms, test above), far below the FIR alone's
    late_rms = float(np.sqrt(np.mean(e[ok] ** 2)))
    assert np.max(np.abs(e[ok])) < 50.0 and late_rms < 10.0
    fir = load_scenario("tracking", seed=1, duration_s=4.0)
    fir.params["inverse_controller"]["harmonic_orders"] = 0
    e_fir = run_inprocess(fir).signals[T.AIC_SYSTEM_ERROR_NM][k1:]
    assert float(np.sqrt(np.mean(e_fir[ok] ** 2))) > 5.0 * late_rms  # 128 vs 7.7 nm (seed 1)
    # the spindle-synchronous part (harmonics 1-50 on the spindle angle) is what the
    # controller can cancel: it is small
    plant = scn.node_params("plant_sim")
    wf = plant.get("spindle_rpm", C.SPINDLE_RPM) / 60.0 * 2.0 * np.pi
    tau = plant.get("spinup_time_s", DiskConfig().spinup_time_s)
    assert plant.get("spinup_profile", DiskConfig().spinup_profile) == "first_order"
    t = np.arange(k1, k1 + e.size) * C.SAMPLE_PERIOD_S
    theta = wf * (t - tau * (1.0 - np.exp(-t / tau)))  # 'first_order' spin-up, closed form
    cols = [np.ones_like(theta)]
    for order in range(1, 51):
        cols += [np.cos(order * theta), np.sin(order * theta)]
    a = np.array(cols).T[ok]
    coef, *_ = np.linalg.lstsq(a, e[ok], rcond=None)
    repeatable = a @ coef
    assert np.max(np.abs(repeatable)) < 10.0
    assert np.std(e[ok] - repeatable) > 5.0


def _hysteresis_5um(**controller):
    scn = load_scenario("hysteresis-5um")
    scn.params.setdefault("inverse_controller", {}).update(controller)
    r = run_inprocess(scn)
    return compute_metrics(scn.analysis_spec(), r.signals)


def test_5um_loop_closes_with_the_stroke_scaled_gamma():
    m = _hysteresis_5um()
    assert m["hysteresis_width_open_pct"] > 5.0
    assert m["hysteresis_width_aic_pct"] < 1.0
    assert m["hysteresis_reduction_pct"] >= 90.0


def test_5um_loop_with_the_papers_gamma_is_still_closing_at_14s():
    m = _hysteresis_5um(controller_gamma=1.0)
    assert m["hysteresis_width_aic_pct"] > 1.5
    assert m["hysteresis_reduction_pct"] < 90.0
    # and it is closing: the loop narrows from window to window (8.95 / 5.98 / 3.73 / 1.80 %
    # over 6-7, 8-9, 10-11, 13-14 s on the shipped seed) and is already well below open loop
    assert m["hysteresis_reduction_pct"] > 60.0
    scn = load_scenario("hysteresis-5um")
    scn.params.setdefault("inverse_controller", {}).update(controller_gamma=1.0)
    sig = run_inprocess(scn).signals
    spec = scn.analysis_spec()
    widths = [compute_metrics(dataclasses.replace(spec, hysteresis_window_aic_s=w), sig)
              ["hysteresis_width_aic_pct"] for w in ((6.0, 7.0), (8.0, 9.0), (10.0, 11.0),
                                                     (13.0, 14.0))]
    assert all(a > 1.2 * b for a, b in zip(widths, widths[1:])), widths
    assert widths[-1] == pytest.approx(m["hysteresis_width_aic_pct"], rel=1e-12)

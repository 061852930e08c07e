"""
P_hat after the drive stops: the NLMS step normalised by the regressor's running energy.

When the training signal ends, the modeler's DC-blocked regressor is the blocker's decaying
memory of the last drive: small and nearly constant, no information about the plant. With
eq. 41 alone (gamma >> X^T X there) NLMS fitted the slider's slow free-flight motion on it as
DC gain; flying-height-800 seed 1009 ran away that way (P_hat(1) 0.71 -> -2.80 within 0.5 s
of the training's end). While no drive is in its memory the modeler normalises the step by
max(X^T X, its running mean over ``model_energy_memory_s``); ``model_energy_memory_s: 0`` is
eq. 41 throughout, the old behaviour, which these tests run too so that each can fail.

1. the core on a synthetic plant (DC gain 0.7, runout, a free-flight settling of 300 nm
   after the training): the DC gain stays put, and eq. 41 alone reproduces the drift;
2. the run that diverged (flying-height-800, seed 1009): the model's DC gain stays, the
   head reaches the setpoint and the verdict is ok; with eq. 41 alone it diverges and the
   verdict is not ok (never exit 0);
3. a short identification (0.7 s, 0.45 s of it in flight; control at 0.8 s) flies on seeds
   1-6 without the supervisor acting: the normaliser does not starve it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import signal

from nfodd_aic.modeler import AdaptiveModeler, ModelerConfig
from nfodd_common import constants as C
from nfodd_common import topics as T
from conditions import short_scenario  # tests/conditions.py

FS = C.SAMPLE_RATE_HZ
DC_GAIN = 0.7  # the synthetic plant's; the simulated head's identified one is 0.64-0.79


def _synthetic_dc_gains(memory_s: float, seed: int) -> tuple:
    """P_hat(1) at the end of a 2 s training and after 0.5 s of no drive (synthetic plant)."""
    rng = np.random.default_rng(seed)
    n_train, n_idle = C.samples(2.0), C.samples(0.5)
    b, a = signal.butter(4, 500.0 / (FS / 2))
    noise = signal.lfilter(b, a, rng.standard_normal(n_train))
    u = np.concatenate([1000.0 * noise / noise.std(), np.zeros(n_idle)])  # nm, 1 um rms
    h = DC_GAIN * signal.firwin(20, 200.0 / (FS / 2))  # low-pass FIR, DC gain 0.7
    y = np.convolve(u, np.concatenate([[0.0, 0.0], h]))[:u.size]  # behind a 2-sample delay
    t = np.arange(u.size) / FS
    runout = 500.0 * np.sin(2 * np.pi * 90.0 * t)
    # the slider settles 300 nm once the training's drive stops (the air bearing's shift)
    settle = np.where(t >= 2.0, 300.0 * (1.0 - np.exp(-(t - 2.0) / 0.1)), 0.0)
    d = 1600.0 + y + runout + settle + 3.0 * rng.standard_normal(u.size)
    m = AdaptiveModeler(ModelerConfig(model_energy_memory_s=memory_s))
    for k in range(n_train):
        m.step(u[k], d[k])
    trained = float(m.weights.sum())
    for k in range(n_train, u.size):
        m.step(u[k], d[k])
    return trained, float(m.weights.sum())


def test_dc_gain_stays_put_when_the_drive_stops_and_eq41_alone_drifts():
    shipped = ModelerConfig().model_energy_memory_s
    assert shipped > 1.0 / (2 * np.pi * ModelerConfig().dc_block_hz)  # past the blocker's memory
    drift_eq41, idle_eq41 = [], []
    for seed in range(6):
        trained, idle = _synthetic_dc_gains(shipped, seed)
        assert abs(trained - DC_GAIN) < 0.1, (seed, trained)  # identified as well as before
        assert abs(idle - trained) < 0.1, (seed, trained, idle)  # measured: <= 0.04
        trained0, idle0 = _synthetic_dc_gains(0.0, seed)
        assert abs(trained0 - DC_GAIN) < 0.1, (seed, trained0)
        drift_eq41.append(idle0 - trained0)
        idle_eq41.append(idle0)
    # eq. 41 alone: the faded regressor moved the DC gain by 0.9-2.3, two seeds' sign flipped
    assert max(abs(x) for x in drift_eq41) > 1.0, drift_eq41
    assert min(idle_eq41) < 0.0, idle_eq41


def _run_800(seed: int, **modeler):
    from nfodd_bringup.inprocess import run_inprocess
    from nfodd_bringup.scenarios import load_scenario
    scn = load_scenario("flying-height-800", seed=seed)
    params = {k: dict(v) for k, v in scn.params.items()}
    params.setdefault("adaptive_modeler", {}).update(modeler)
    scn = dataclasses.replace(scn, params=params)
    return scn, run_inprocess(scn)


@pytest.mark.parametrize("memory_s", [None, 0.0], ids=["shipped", "eq41-alone"])
def test_seed_1009_that_ran_away_stays_put_and_the_verdict_tells_the_difference(memory_s):
    from nfodd_bringup.verdict import judge, record_from_result
    scn, r = _run_800(1009, **({} if memory_s is None else {"model_energy_memory_s": memory_s}))
    idx, w = r.weights[T.MODEL_WEIGHTS]
    t = idx * C.SAMPLE_PERIOD_S
    dc = w.sum(axis=1)
    at_end_of_training = dc[np.argmin(np.abs(t - 2.0))]
    free = dc[(t >= 2.0) & (t < 6.0)]  # free flight: no drive
    out = judge(scn.analysis_spec(), record_from_result(r))
    m = out.metrics
    if memory_s is None:
        assert 0.6 < at_end_of_training < 0.8
        assert np.abs(free - at_end_of_training).max() < 0.15  # measured: 0.08
        assert abs(m["fh_mean_error_after_nm"]) <= 20.0
        assert m["fh_variation_reduction_pct"] >= 80.0
        assert m["contact_samples_after_takeoff"] == 0
        assert (out.status, out.exit_code) == ("ok", 0), out.lines
    else:
        # the old behaviour: the DC gain flipped in free flight and the run diverged
        assert free.min() < 0.0 < at_end_of_training
        assert out.exit_code != 0 and out.status != "ok", out.lines


@pytest.mark.parametrize("seed", range(1, 7))
def test_a_short_identification_flies_without_the_supervisor(seed):
    """0.7 s of training (take-off at ~0.25 s), control from 0.8 s: no retract, no dive."""
    from nfodd_bringup.inprocess import run_inprocess
    from nfodd_plant_sim.plant import plant_config_from_mapping
    scn = short_scenario(2.0, seed=seed, identification_end_s=0.7, control_start_s=0.8)
    r = run_inprocess(scn)
    sup = plant_config_from_mapping({}).supervisor
    fh = r.signals[T.PLANT_FLYING_HEIGHT_NM][C.samples(0.8):]
    assert not r.signals[T.PLANT_SUPERVISOR_STATE].any()  # it never had to act
    assert fh.min() > sup.min_flying_height_nm + sup.guard_margin_nm + 200.0  # 553-845 nm
    assert abs(fh[-C.samples(0.5):].mean() - 1650.0) < 0.05 * 1650.0

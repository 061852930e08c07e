"""Tests of the nfodd_plant_sim physics core (pure Python, no ROS)."""

import math

import numpy as np
import pytest

from nfodd_common.constants import SAMPLES_PER_REV, SPINDLE_HZ
from nfodd_common.params import ConfigError
from nfodd_plant_sim.disk import Disk, DiskConfig
from nfodd_plant_sim.head import (COMPENSATOR_CORRECTED, COMPENSATOR_PAPER, GP_DEN_Z_PAPER,
                                  GP_NUM_Z_PAPER, HEAD_RESONANCES_RAD_S, HeadConfig, HeadLoop,
                                  analyse_compensator, closed_loop_block, head_dc_gain_um_per_v,
                                  head_discrete, loop_analysis, round_sig)
from nfodd_plant_sim.hysteresis import (HysteresisConfig, PrandtlIshlinskii,
                                        amplitude_for_output_pp, loop_width_pct)
from nfodd_plant_sim.plant import (PlantConfig, PlantSample, PlantSim, hysteresis_experiment,
                                   plant_config_from_mapping, plant_config_to_mapping)


# --- head: eq. 1 -> eq. 2 ---------------------------------------------------------------
def test_zoh_of_eq1_matches_eq2_to_printed_digits():
    b, a = head_discrete()
    assert b[0] == 0.0
    assert [round_sig(x) for x in b[1:]] == list(GP_NUM_Z_PAPER)
    assert [round_sig(x) for x in a] == list(GP_DEN_Z_PAPER)


def test_head_dc_gain():
    b, a = head_discrete()
    assert head_dc_gain_um_per_v() == pytest.approx(4.4534, abs=1e-4)
    # ZOH keeps the DC gain
    assert np.sum(b) / np.sum(a) == pytest.approx(head_dc_gain_um_per_v(), rel=1e-9)


# --- compensator eq. 3 analysis ------------------------------------------------------------
def test_paper_compensator_has_no_integrator():
    an = analyse_compensator(COMPENSATOR_PAPER)
    assert not an["has_integrator"]
    assert an["pole_nearest_one"] == pytest.approx(0.99, abs=1e-9)
    assert an["dc_gain"] == pytest.approx(66.56, abs=0.01)
    real_poles = sorted(p["z"].real for p in an["poles"] if abs(p["z"].imag) < 1e-12)
    assert real_poles == pytest.approx([0.9, 0.98, 0.99], abs=1e-9)


def test_paper_notches_sit_on_the_head_resonances():
    an = analyse_compensator(COMPENSATOR_PAPER)
    notch = sorted(z["wn_rad_s"] for z in an["zeros"] if abs(z["z"].imag) > 1e-9)
    assert len(notch) == 2
    for wn, res in zip(notch, HEAD_RESONANCES_RAD_S):
        assert abs(wn - res) / res < 0.03
    # and on the identified G_p poles (2055 and 10013 rad/s) within 0.5 %
    gp_poles = sorted(abs(p) for p in np.roots([1.0, 1203.0, 1.047e8, 2.657e10, 4.235e14])
                      if p.imag > 0)
    for wn, wp in zip(notch, gp_poles):
        assert abs(wn - wp) / wp < 0.005
    # the lightly damped complex pole pair cancels G_p's anti-resonance (3256 rad/s)
    cpx = [p for p in an["poles"] if abs(p["z"].imag) > 1e-9]
    assert len(cpx) == 1 and cpx[0]["wn_rad_s"] == pytest.approx(3256.0, rel=0.005)
    assert cpx[0]["zeta"] < 0.03


def test_paper_loop_is_stable_but_has_poor_margins():
    la = loop_analysis(COMPENSATOR_PAPER)
    assert la["stable"]
    assert la["phase_margin_deg"] < 10.0
    assert la["gain_margin_db"] < 6.0
    assert la["closed_loop_dc_gain"] == pytest.approx(296.4 / 297.4, abs=2e-4)


def test_corrected_loop_integrator_and_margins():
    an = analyse_compensator(COMPENSATOR_CORRECTED)
    assert an["has_integrator"]
    la = loop_analysis(COMPENSATOR_CORRECTED)
    assert la["stable"]
    assert la["phase_margin_deg"] > 30.0
    assert la["gain_margin_db"] > 20.0
    assert la["closed_loop_dc_gain"] == 1.0
    assert la["bandwidth_hz"] > SPINDLE_HZ  # covers the runout fundamental


def test_default_plant_loop_is_stable():
    cfg = PlantConfig()
    assert cfg.head.compensator == "corrected" and cfg.head.head_loop == "closed"
    from nfodd_plant_sim.head import COMPENSATORS
    assert loop_analysis(COMPENSATORS[cfg.head.compensator])["stable"]


@pytest.mark.parametrize("comp", [COMPENSATOR_PAPER, COMPENSATOR_CORRECTED])
def test_per_sample_loop_matches_lfilter(comp):
    loop = HeadLoop(HeadConfig(compensator=comp.name), hysteresis=None)
    r = np.random.default_rng(3).standard_normal(3000)
    y = []
    for x in r:
        y.append(loop.displacement_um())
        loop.step(float(x))
    assert np.max(np.abs(np.array(y) - closed_loop_block(r, comp))) < 1e-6


# --- hysteresis ----------------------------------------------------------------------------
def _pi_default():
    return PrandtlIshlinskii.calibrated(HysteresisConfig(), 25.0 / head_dc_gain_um_per_v())


def test_loop_width_measure():
    t = np.linspace(0, 2, 4001)
    x = np.sin(2 * np.pi * t)
    assert loop_width_pct(x, 3 * x) == pytest.approx(0.0, abs=1e-9)
    # ellipse y = sin(wt - phi): vertical width at x=0 is 2 sin(phi), p-p 2
    phi = 0.1
    assert loop_width_pct(x, np.sin(2 * np.pi * t - phi)) == pytest.approx(100 * math.sin(phi),
                                                                           rel=0.01)


def test_hysteresis_50um_calibrated_to_15pct():
    h = _pi_default()
    a = 25.0 / head_dc_gain_um_per_v()
    k = np.arange(30000)
    v = a * np.sin(2 * np.pi * k * 1e-4)
    y = h.run(v)[10000:] * head_dc_gain_um_per_v()
    assert np.ptp(y) == pytest.approx(50.0, rel=1e-6)  # secant gain 1 at the reference loop
    assert loop_width_pct(v[10000:], y) == pytest.approx(15.0, abs=1.5)


def test_hysteresis_5um_loop_visibly_hysteretic():
    h = _pi_default()
    g = head_dc_gain_um_per_v()
    a5 = amplitude_for_output_pp(h, 5.0 / g)
    k = np.arange(30000)
    v = a5 * np.sin(2 * np.pi * k * 1e-4)
    y = h.run(v)[10000:] * g
    assert np.ptp(y) == pytest.approx(5.0, rel=1e-3)
    assert 3.0 < loop_width_pct(v[10000:], y) < 15.0


def test_pi_inverse_undoes_hysteresis():
    h = _pi_default()
    hi = h.inverse()
    v = 4.0 * np.sin(np.linspace(0, 12 * np.pi, 5000)) * np.linspace(0.2, 1.0, 5000)
    assert np.max(np.abs(hi.run(h.run(v)) - v)) < 1e-9


def test_open_loop_plant_shows_15pct_and_closed_loop_removes_it():
    opened = hysteresis_experiment(50.0, {"head_loop": "open"}, cycles=2)
    closed = hysteresis_experiment(50.0, {"head_loop": "closed"}, cycles=2)
    assert opened["slider_width_pct"] == pytest.approx(15.0, abs=1.5)
    assert closed["slider_width_pct"] < 2.0


# --- disk ----------------------------------------------------------------------------------
def test_spindle_index_at_90hz():
    disk = Disk(DiskConfig(spinup_profile="none"), np.random.default_rng(0))
    n = 20000
    idx = np.array([disk.step()[3] for _ in range(n)])
    pos = np.flatnonzero(idx == 1.0)
    assert set(np.unique(idx)) <= {0.0, 1.0}
    assert len(pos) == pytest.approx(n / SAMPLES_PER_REV, abs=1)
    assert np.mean(np.diff(pos)) == pytest.approx(SAMPLES_PER_REV, abs=0.02)
    assert set(np.diff(pos)) <= {111, 112}


def test_disk_runout_amplitude_and_geometry():
    disk = Disk(DiskConfig(spinup_profile="none", nonrepeatable_pp_frac=0.0),
                np.random.default_rng(5))
    d = np.array([disk.step()[0] for _ in range(2000)])
    assert np.ptp(d) == pytest.approx(2.0, rel=0.02)
    th = np.linspace(0, 2 * np.pi, 50)
    assert [disk.runout_um(x) for x in th] == pytest.approx(
        [disk.runout_um(x + 2 * np.pi) for x in th], abs=1e-12)


# --- air bearing / plant -------------------------------------------------------------------
@pytest.fixture(scope="module")
def spinup():
    sim = PlantSim(seed=0)
    return sim, sim.run(np.zeros(25000))


def test_takeoff_during_spinup(spinup):
    sim, r = spinup
    assert r["contact"][0] and r["flying_height_nm"][0] <= 0.0  # starts resting on the disk
    assert sim.takeoff_time_s is not None and 0.2 <= sim.takeoff_time_s <= 0.35
    assert sim.first_touchdown_time_s is None  # flies clear once airborne


def test_free_flying_height_at_full_speed(spinup):
    _, r = spinup
    m = r["t_s"] >= 2.0
    fh = r["flying_height_nm"][m]
    assert fh.min() > 700.0 and fh.max() < 2500.0
    assert 800.0 < np.ptp(fh) < 1600.0  # only partly follows the 2 um runout
    assert not r["contact"][m].any()
    pos = np.flatnonzero(r["spindle_index"][m] == 1.0)
    assert np.mean(np.diff(pos)) == pytest.approx(SAMPLES_PER_REV, rel=0.01)  # 99.3-99.8 % speed


def test_bender_has_flying_height_authority():
    cfg = {"spinup_profile": "none"}
    base = PlantSim(plant_config_from_mapping(cfg), seed=0).run(np.zeros(6000))
    up = PlantSim(plant_config_from_mapping(cfg), seed=0).run(np.full(6000, 1000.0))
    gain = np.mean(up["flying_height_nm"][3000:] - base["flying_height_nm"][3000:]) / 1000.0
    assert 0.4 < gain < 1.0


def test_forced_contact_is_reported_not_clipped():
    # the plant physics alone: the safety supervisor would retract before this touch-down
    sim = PlantSim(plant_config_from_mapping({"spinup_profile": "none",
                                              "supervisor_enabled": False}), seed=0)
    sim.run(np.zeros(2000))
    assert sim.contact_samples == 0 or sim.takeoff_time_s is not None
    before = sim.contact_samples
    r = sim.run(np.full(3000, -15000.0))  # k_s x 15 um beats the film lift at h = 0
    assert r["contact"].any()
    assert sim.contact_samples > before
    assert sim.first_touchdown_time_s is not None
    assert r["flying_height_nm"].min() < 0.0  # penetration shows: nothing is clipped
    assert np.all(r["contact"][r["flying_height_nm"] <= 0.0])


def test_determinism():
    a = PlantSim(seed=7).run(np.linspace(0, 500, 3000))
    b = PlantSim(seed=7).run(np.linspace(0, 500, 3000))
    c = PlantSim(seed=8).run(np.linspace(0, 500, 3000))
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["disk_nm"], c["disk_nm"])


def test_step_contract_drive_shows_next_sample():
    cfg = plant_config_from_mapping({"spinup_profile": "none"})
    s1, s2 = PlantSim(cfg, seed=1), PlantSim(cfg, seed=1)
    k0 = 500
    out1, out2 = [], []
    for k in range(k0 + 3):
        out1.append(s1.step(0.0))
        out2.append(s2.step(1000.0 if k == k0 else 0.0))
    assert isinstance(out1[0], PlantSample)
    assert out1[:k0 + 1] == out2[:k0 + 1]  # sample k0 was taken before drive(k0) acted
    assert out2[k0 + 1].head_nm != out1[k0 + 1].head_nm
    assert out2[k0 + 1].slider_nm != out1[k0 + 1].slider_nm
    assert out2[k0 + 1].pzt_voltage_v != out1[k0 + 1].pzt_voltage_v


def test_config_from_flat_dotted_and_nested_mapping():
    cfg = plant_config_from_mapping({"spinup_time_s": 0.5, "air_bearing.preload_mn": 1.0,
                                     "head": {"compensator": "paper"}})
    assert cfg.disk.spinup_time_s == 0.5 and cfg.air_bearing.preload_mn == 1.0
    assert cfg.head.compensator == "paper"
    flat = plant_config_to_mapping(cfg)
    assert plant_config_from_mapping(flat) == cfg
    with pytest.raises(ConfigError):
        plant_config_from_mapping({"no_such_field": 1})
    with pytest.raises(ConfigError):
        plant_config_from_mapping({"disk.preload_mn": 1.0})
    with pytest.raises(ConfigError):
        plant_config_from_mapping({"compensator": "pid"})
    with pytest.raises(ConfigError):
        plant_config_from_mapping({"imprecision_pct": 500.0})

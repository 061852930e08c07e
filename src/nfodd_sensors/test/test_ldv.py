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

"""Tests of the dual LDV + A/D model (nfodd_sensors.ldv)."""

import dataclasses

import numpy as np
import pytest

from nfodd_common import topics as T
from nfodd_common.constants import SAMPLE_PERIOD_S
from nfodd_common.params import ConfigError
from nfodd_sensors.ldv import (DualLdv, DualLdvConfig, Ldv, LdvConfig, describe_dual_ldv_config,
                               dual_ldv_config_from_mapping, dual_ldv_config_to_mapping)

# Every imperfection off: the instrument must then return the truth.
IDEAL = dict(velocity_range_m_per_s=0.0, decoder_bandwidth_hz=0.0,
             velocity_noise_um_per_s_rms=0.0, integrator_leak_hz=0.0, zero_at_start=False,
             displacement_noise_nm_rms=0.0, displacement_range_nm=0.0, antialias_cutoff_hz=0.0,
             adc_bits=0, dropout_probability=0.0)


def ideal(**overrides) -> LdvConfig:
    return LdvConfig(**{**IDEAL, **overrides})


def runout(n, amp_nm=1000.0, seed=0):
    """Disk-like test signal: 90 Hz runout with harmonics plus a little broadband motion."""
    t = np.arange(n) * SAMPLE_PERIOD_S
    rng = np.random.default_rng(seed)
    return (amp_nm * np.sin(2 * np.pi * 90 * t + 0.3)
            + 0.3 * amp_nm * np.sin(2 * np.pi * 270 * t + 1.0)
            + 0.05 * amp_nm * np.sin(2 * np.pi * 1234 * t) + 5.0 * rng.standard_normal(n))


def measure(ldv, true):
    """Step one beam through a record: (readings, per-sample dropout flags, saturated flags)."""
    out, drop, sat = [], [], []
    for v in np.asarray(true, dtype=float).tolist():
        out.append(ldv.step(v))
        drop.append(ldv.dropout)
        sat.append(ldv.saturated)
    return np.array(out), np.array(drop, dtype=bool), np.array(sat, dtype=bool)


def readings(ldv, true):
    return measure(ldv, true)[0]


def measure_dual(dual, disk, slider):
    """Step both beams through a record: arrays (disk_meas_nm, slider_meas_nm, fh_meas_nm)."""
    rows = [dual.step(d, s) for d, s in zip(np.asarray(disk, dtype=float).tolist(),
                                            np.asarray(slider, dtype=float).tolist())]
    return tuple(np.array(c) for c in zip(*rows))


def test_ideal_instrument_returns_truth():
    x = runout(5000) + 2500.0
    out = readings(Ldv(ideal(), seed=1), x)
    np.testing.assert_allclose(out, x, rtol=0, atol=1e-9)


def test_zero_at_start_reads_offset_then_changes():
    x = runout(2000) + 1800.0
    out = readings(Ldv(ideal(zero_at_start=True, zero_offset_nm=7.0), seed=1), x)
    np.testing.assert_allclose(out, x - x[0] + 7.0, rtol=0, atol=1e-9)
    assert out[0] == 7.0


def test_fast_decoder_is_its_group_delay():
    # 20 kHz decoder: in band a pure delay of sqrt(2)/(2 pi 20 kHz) = 11.25 us, unit gain
    n = 40000
    t = np.arange(n) * SAMPLE_PERIOD_S
    f = 300.0
    x = 1000.0 * np.sin(2 * np.pi * f * t)
    out = readings(Ldv(ideal(decoder_bandwidth_hz=20000.0), 0), x)
    tau = np.sqrt(2) / (2 * np.pi * 20000.0)
    expected = 1000.0 * np.sin(2 * np.pi * f * (t - tau))
    assert np.max(np.abs(out[1000:] - expected[1000:])) < 0.2
    assert np.max(np.abs(out[1000:] - x[1000:])) > 15.0


def test_decoder_and_antialias_filters_only_lag_slow_signals():
    # With the filters on but noise/quantisation/dropout off, a 90 Hz signal comes through with
    # the small in-band lag of the two low-passes and no drift (unity DC gain).
    n = 20000
    t = np.arange(n) * SAMPLE_PERIOD_S
    x = 1000.0 * np.sin(2 * np.pi * 90 * t) + 500.0
    cfg = ideal(decoder_bandwidth_hz=4000.0, antialias_cutoff_hz=3000.0, antialias_order=4)
    out = readings(Ldv(cfg, 0), x)
    err = out[2000:] - x[2000:]
    # group delay of the two filters ~ 0.6 + 1.7 samples
    # -> |err| <= 2 pi 90 * 1000 nm * 2.3e-4 s = 130 nm
    assert np.max(np.abs(err)) < 150.0
    assert abs(np.mean(err)) < 1.0  # no drift / DC error
    assert np.max(np.abs(err)) > 10.0  # the filters do something


def test_displacement_noise_rms_matches_config():
    sigma = 3.0
    x = runout(40000)
    out = readings(Ldv(ideal(displacement_noise_nm_rms=sigma), seed=4), x)
    err = out - x
    n = err.size
    # sample std of Gaussian noise has relative std ~ 1/sqrt(2n) = 0.35 %; allow 5 sigma
    assert abs(np.std(err) / sigma - 1.0) < 5.0 / np.sqrt(2 * n)
    assert abs(np.mean(err)) < 5.0 * sigma / np.sqrt(n)
    # white: lag-1 autocorrelation ~ 0
    assert abs(np.corrcoef(err[:-1], err[1:])[0, 1]) < 5.0 / np.sqrt(n)


def test_velocity_noise_rms_matches_config_and_random_walks():
    sigma_um_s = 200.0
    x = runout(40000)
    ldv = Ldv(ideal(velocity_noise_um_per_s_rms=sigma_um_s), seed=5)
    err = readings(ldv, x) - x
    v_err_um_s = np.diff(err) / SAMPLE_PERIOD_S * 1e-3
    n = v_err_um_s.size
    assert abs(np.std(v_err_um_s) / sigma_um_s - 1.0) < 5.0 / np.sqrt(2 * n)
    # integrated white velocity noise is a random walk: displacement error std grows ~ sqrt(k)
    walk = sigma_um_s * 1e3 * SAMPLE_PERIOD_S * np.sqrt(x.size)
    assert 0.05 * walk < np.max(np.abs(err)) < 5.0 * walk


def test_leaky_integrator_bounds_the_random_walk():
    sigma_um_s = 200.0
    x = np.zeros(200000)
    free = readings(Ldv(ideal(velocity_noise_um_per_s_rms=sigma_um_s), seed=6), x)
    leaky = ideal(velocity_noise_um_per_s_rms=sigma_um_s, integrator_leak_hz=1.0)
    leak = readings(Ldv(leaky, seed=6), x)
    # OU stationary std = s / sqrt(1 - a^2), s = per-sample increment std
    s = sigma_um_s * 1e3 * SAMPLE_PERIOD_S
    a = np.exp(-2 * np.pi * 1.0 * SAMPLE_PERIOD_S)
    expected = s / np.sqrt(1 - a * a)
    assert abs(np.std(leak[50000:]) / expected - 1.0) < 0.3
    assert np.std(free) > 2.0 * np.std(leak)


def test_quantisation_step_and_grid():
    bits, fs_nm = 12, 10000.0
    ldv = Ldv(ideal(adc_bits=bits, adc_full_scale_nm=fs_nm), seed=0)
    q = 2 * fs_nm / 2 ** bits
    assert ldv.quantisation_step_nm == pytest.approx(q, rel=0, abs=0)
    x = runout(10000, amp_nm=3000.0)
    out = readings(ldv, x)
    codes = out / q
    np.testing.assert_array_equal(codes, np.round(codes))  # on the grid
    assert np.max(np.abs(out - x)) <= q / 2 + 1e-9  # nearest level
    assert np.unique(out).size > 100  # really quantised, not constant
    # error of a busy signal ~ uniform: rms q / sqrt(12)
    assert abs(np.std(out - x) / (q / np.sqrt(12)) - 1.0) < 0.1


def test_adc_overrange_clips_and_flags():
    bits, fs_nm = 16, 1000.0
    ldv = Ldv(ideal(adc_bits=bits, adc_full_scale_nm=fs_nm), seed=0)
    q = 2 * fs_nm / 2 ** bits
    x = runout(3000, amp_nm=2000.0)
    out, _, saturated = measure(ldv, x)
    assert out.max() == pytest.approx((2 ** (bits - 1) - 1) * q, abs=1e-12)
    assert out.min() == pytest.approx(-(2 ** (bits - 1)) * q, abs=1e-12)
    over = (np.round(x / q) > 2 ** (bits - 1) - 1) | (np.round(x / q) < -(2 ** (bits - 1)))
    np.testing.assert_array_equal(saturated, over)
    assert ldv.adc_overrange_count == over.sum() > 0


def test_displacement_range_saturation_clips_and_flags():
    r = 1500.0
    ldv = Ldv(ideal(displacement_range_nm=r), seed=0)
    x = runout(4000, amp_nm=2000.0)
    out = np.array([ldv.step(float(v)) for v in x])
    np.testing.assert_allclose(out, np.clip(x, -r, r), atol=1e-9)
    assert out.max() == r and out.min() == -r
    assert ldv.range_saturation_count == np.sum(np.abs(x) > r) > 0
    assert ldv.saturation_count == ldv.range_saturation_count
    # the per-sample flag follows the clipping
    ldv2 = Ldv(ideal(displacement_range_nm=r), seed=0)
    flags = []
    for v in x:
        ldv2.step(float(v))
        flags.append(ldv2.saturated)
    np.testing.assert_array_equal(np.array(flags), np.abs(x) > r)


def test_velocity_range_limits_slew_and_flags():
    vmax = 0.01  # m/s -> 1000 nm per sample
    ldv = Ldv(ideal(velocity_range_m_per_s=vmax), seed=0)
    x = np.concatenate((np.zeros(10), np.full(10, 5000.0), np.zeros(10)))  # 5 um jumps
    out, _, saturated = measure(ldv, x)
    dmax = vmax * 1e9 * SAMPLE_PERIOD_S
    assert np.max(np.abs(np.diff(out))) <= dmax + 1e-9
    assert out[10] == pytest.approx(dmax)
    assert ldv.velocity_saturation_count == 2  # one sample at each jump
    np.testing.assert_array_equal(np.flatnonzero(saturated), [10, 20])


def test_dropout_rate_and_hold():
    p, lmax = 0.01, 4
    n = 200000
    x = runout(n)
    ldv = Ldv(ideal(dropout_probability=p, dropout_max_samples=lmax), seed=9)
    out, drop, _ = measure(ldv, x)
    onsets = np.flatnonzero(drop & ~np.concatenate(([False], drop[:-1])))
    assert ldv.dropout_count >= onsets.size  # back-to-back dropouts merge in the mask
    free = n - drop.sum()
    # onsets per sample outside a dropout ~ Binomial(free, p)
    assert abs(ldv.dropout_count - p * free) < 5 * np.sqrt(p * free)
    mean_len = (lmax + 1) / 2
    assert abs(drop.sum() / ldv.dropout_count - mean_len) < 0.1
    assert drop.sum() == ldv.dropout_samples
    # held: every dropout sample repeats the last good sample; good samples are the truth
    for i in np.flatnonzero(drop):
        j = i
        while drop[j]:
            j -= 1
        assert out[i] == out[j]
    np.testing.assert_allclose(out[~drop], x[~drop], atol=1e-9)
    assert not drop[0]  # never during the calibration sample


def test_dropout_losing_motion_leaves_offset():
    x = 0.5 * np.arange(20000.0)  # steady motion, 0.5 nm per sample
    ldv = Ldv(ideal(dropout_probability=0.002, dropout_max_samples=3, dropout_loses_motion=True),
              seed=2)
    out = readings(ldv, x)
    lost = 0.5 * ldv.dropout_samples
    assert ldv.dropout_samples > 0
    assert out[-1] == pytest.approx(x[-1] - lost, abs=1e-6)


def test_flying_height_is_beam1_minus_beam2():
    n = 5000
    disk = runout(n, seed=1)
    slider = disk + 1500.0 + 100.0 * np.sin(np.arange(n) * 0.01)
    dual = DualLdv(DualLdvConfig(), seed=3)  # defaults: noise, quantisation, dropout on
    d, s, fh = measure_dual(dual, disk, slider)
    np.testing.assert_array_equal(fh, s - d)
    dual2 = DualLdv(DualLdvConfig(), seed=3)
    for k in range(200):
        dm, sm, f = dual2.step(float(disk[k]), float(slider[k]))
        assert f == sm - dm
    # with both beams ideal the measured flying height is the true one
    ideal_dual = DualLdv(DualLdvConfig(slider=ideal(), disk=ideal()), seed=0)
    _, _, fh_ideal = measure_dual(ideal_dual, disk, slider)
    np.testing.assert_allclose(fh_ideal, slider - disk, atol=1e-9)


def test_determinism_for_a_seed():
    n = 20000
    disk = runout(n)
    slider = disk + 1500.0
    cfg = dual_ldv_config_from_mapping({"dropout_probability": 1e-3,
                                        "velocity_noise_um_per_s_rms": 10.0})
    a = measure_dual(DualLdv(cfg, seed=11), disk, slider)
    b = measure_dual(DualLdv(cfg, seed=11), disk, slider)
    c = measure_dual(DualLdv(cfg, seed=12), disk, slider)
    for u, v in zip(a, b):
        np.testing.assert_array_equal(u, v)
    assert not np.array_equal(a[0], c[0])
    # beams are independent streams
    assert not np.array_equal(a[0] - disk, a[1] - slider)
    # reset replays
    dual = DualLdv(cfg, seed=11)
    measure_dual(dual, disk[:100], slider[:100])
    dual.reset()
    np.testing.assert_array_equal(measure_dual(dual, disk, slider)[2], a[2])


def test_counters_match_the_per_sample_flags():
    # every imperfection on at once: the counters are the per-sample flags summed
    n = 12000
    disk = runout(n, amp_nm=1200.0)
    slider = disk + 300.0 * np.cos(np.arange(n) * 0.003)
    cfg = dual_ldv_config_from_mapping({
        "dropout_probability": 3e-3, "antialias_cutoff_hz": 2500.0, "antialias_order": 3,
        "velocity_noise_um_per_s_rms": 80.0, "slider_dropout_loses_motion": True,
        "disk_integrator_leak_hz": 0.5, "adc_bits": 12, "velocity_range_m_per_s": 0.003,
        "displacement_range_nm": 1400.0, "disk_zero_at_start": False})
    dual = DualLdv(cfg, seed=21)
    flags = {b: ([], []) for b in ("disk", "slider")}
    for d, s in zip(disk.tolist(), slider.tolist()):
        dual.step(d, s)
        for name in flags:
            beam = getattr(dual, name)
            flags[name][0].append(beam.dropout)
            flags[name][1].append(beam.saturated)
    st = dual.status()
    for name, (drop, sat) in flags.items():
        assert st[name]["samples"] == n
        assert st[name]["dropout_samples"] == sum(drop) > 0
        assert st[name]["saturation_count"] == sum(sat) > 0
        assert st[name]["saturation_count"] <= (st[name]["velocity_saturation_count"]
                                                + st[name]["range_saturation_count"]
                                                + st[name]["adc_overrange_count"])
        onsets = sum(1 for k in range(1, n) if drop[k] and not drop[k - 1])
        assert 0 < onsets <= st[name]["dropout_count"]  # back-to-back dropouts merge


def test_config_mapping_scheme():
    cfg = dual_ldv_config_from_mapping({"adc_bits": 14, "slider_adc_bits": 18,
                                        "disk_dropout_probability": 0.0})
    assert cfg.slider.adc_bits == 18 and cfg.disk.adc_bits == 14
    assert cfg.disk.dropout_probability == 0.0
    assert cfg.slider.dropout_probability == LdvConfig().dropout_probability
    # prefixed wins regardless of order
    cfg2 = dual_ldv_config_from_mapping({"slider_adc_bits": 18, "adc_bits": 14})
    assert cfg2.slider.adc_bits == 18
    nested = dual_ldv_config_from_mapping({"slider": {"adc_bits": 10}})
    assert nested.slider.adc_bits == 10
    # round trip
    assert dual_ldv_config_from_mapping(dual_ldv_config_to_mapping(cfg)) == cfg
    with pytest.raises(ConfigError):
        dual_ldv_config_from_mapping({"slider_no_such_field": 1.0})
    with pytest.raises(ConfigError):
        dual_ldv_config_from_mapping({"adc_bits": 99})
    with pytest.raises(ConfigError):
        dual_ldv_config_from_mapping({"disk_dropout_probability": "often"})
    names = {d["name"] for d in describe_dual_ldv_config()}
    assert names == set(dual_ldv_config_to_mapping(DualLdvConfig()))
    # every field carries a description with a range or a bool
    for f in dataclasses.fields(LdvConfig):
        assert f.metadata["description"]


def test_default_config_is_realistic():
    # defaults: the displacement noise floor dominates; 16-bit, +/-10 um A/D; small dropout rate
    cfg = DualLdvConfig()
    assert cfg.slider.adc_bits == 16 and cfg.slider.adc_full_scale_nm == 10000.0
    assert 0.0 < cfg.slider.dropout_probability < 1e-3
    x = runout(20000)
    dual = DualLdv(cfg, seed=0)
    d, drop, _ = measure(dual.disk, x)
    err = d - (x - x[0])
    good = ~drop
    # 1 nm rms noise + the 20 kHz decoder's 11 us lag (4.6 nm rms on 1 um at 90 Hz + harmonics)
    assert 3.0 < np.std(err[good][100:]) < 8.0


# ---------------------------------------------------------------------------------------------
# validity: the per-sample bit mask DualLdv.last_validity (published on /nfodd/ldv/validity)

# The contract of nfodd_common.topics, spelled out: bit 0/1 disk dropout/clipped, 2/3 slider.
DISK_DROPOUT, DISK_CLIPPED, SLIDER_DROPOUT, SLIDER_CLIPPED = 1, 2, 4, 8


def test_validity_bits_are_the_topic_contract():
    assert (T.LDV_DISK_DROPOUT, T.LDV_DISK_CLIPPED, T.LDV_SLIDER_DROPOUT,
            T.LDV_SLIDER_CLIPPED) == (DISK_DROPOUT, DISK_CLIPPED, SLIDER_DROPOUT, SLIDER_CLIPPED)


def measure_dual_validity(dual, disk, slider):
    """Step both beams: (disk_meas_nm, slider_meas_nm, validity masks) as arrays."""
    d_out, s_out, masks = [], [], []
    for d, s in zip(np.asarray(disk, dtype=float).tolist(),
                    np.asarray(slider, dtype=float).tolist()):
        dm, sm, _ = dual.step(d, s)
        d_out.append(dm)
        s_out.append(sm)
        masks.append(dual.last_validity)
    return np.array(d_out), np.array(s_out), np.array(masks)


def held(out):
    """Return the samples that repeat the previous one (an ideal beam's dropout, moving target)."""
    return np.concatenate(([False], out[1:] == out[:-1]))


@pytest.mark.parametrize("dropout_beam", ["disk", "slider"])
def test_validity_flags_every_held_sample_and_every_clipped_one(dropout_beam):
    # one beam ideal but for long dropouts, the other ideal but for a saturating output range
    r = 1500.0
    n = 30000
    clip_beam = "slider" if dropout_beam == "disk" else "disk"
    cfg = DualLdvConfig(**{dropout_beam: ideal(dropout_probability=2e-3, dropout_max_samples=300),
                           clip_beam: ideal(displacement_range_nm=r)})
    disk = runout(n, amp_nm=2000.0, seed=1)  # continuous + noise: no two samples alike
    slider = runout(n, amp_nm=2000.0, seed=2) + 200.0
    d_out, s_out, mask = measure_dual_validity(DualLdv(cfg, seed=5), disk, slider)
    truth = {"disk": disk, "slider": slider}
    out = {"disk": d_out, "slider": s_out}
    bits = {"disk": (DISK_DROPOUT, DISK_CLIPPED), "slider": (SLIDER_DROPOUT, SLIDER_CLIPPED)}
    drop_bit = bits[dropout_beam][0]
    clip_bit = bits[clip_beam][1]
    # only the two bits that can occur occur
    assert set(np.unique(mask)) <= {0, drop_bit, clip_bit, drop_bit | clip_bit}
    # dropout: exactly the held samples (the reading repeats, the truth moved on)
    hold = held(out[dropout_beam])
    assert hold.sum() > 1000  # long dropouts really happened
    np.testing.assert_array_equal((mask & drop_bit) != 0, hold)
    assert np.all(out[dropout_beam][hold] != truth[dropout_beam][hold])
    np.testing.assert_allclose(out[dropout_beam][~hold], truth[dropout_beam][~hold], atol=1e-9)
    # clipped: exactly the samples whose truth is beyond the range
    beyond = np.abs(truth[clip_beam]) > r
    assert beyond.sum() > 1000
    np.testing.assert_array_equal((mask & clip_bit) != 0, beyond)
    # valid samples are the others
    np.testing.assert_array_equal(mask == 0, ~hold & ~beyond)


@pytest.mark.parametrize("stage", ["velocity", "range", "adc"])
def test_validity_clipped_for_every_saturating_stage(stage):
    n = 4000
    slider = runout(n, amp_nm=2000.0, seed=3)
    disk = runout(n, amp_nm=200.0, seed=4)
    if stage == "velocity":
        slider = np.concatenate((np.zeros(10), np.full(10, 5000.0), np.zeros(10)))
        disk = np.zeros(slider.size)
        beam = ideal(velocity_range_m_per_s=0.01)  # 1000 nm per sample
        expected = np.zeros(slider.size, dtype=bool)
        expected[[10, 20]] = True  # the two 5 um jumps
    elif stage == "range":
        beam = ideal(displacement_range_nm=1000.0)
        expected = np.abs(slider) > 1000.0
    else:
        bits, fs_nm = 16, 1000.0
        beam = ideal(adc_bits=bits, adc_full_scale_nm=fs_nm)
        codes = np.round(slider / (2 * fs_nm / 2 ** bits))
        expected = (codes > 2 ** (bits - 1) - 1) | (codes < -(2 ** (bits - 1)))
    cfg = DualLdvConfig(slider=beam, disk=ideal())
    _, _, mask = measure_dual_validity(DualLdv(cfg, seed=0), disk, slider)
    assert expected.sum() > 0
    np.testing.assert_array_equal(mask, np.where(expected, SLIDER_CLIPPED, 0))


def test_validity_of_a_clipped_dropout_has_both_bits_and_matches_the_counters():
    # one beam with everything at once: a held sample can be clipped too (the decoder runs on)
    n = 20000
    disk = runout(n, amp_nm=2000.0, seed=6)
    cfg = DualLdvConfig(disk=ideal(displacement_range_nm=1500.0, dropout_probability=5e-3,
                                   dropout_max_samples=50), slider=ideal())
    dual = DualLdv(cfg, seed=8)
    _, _, mask = measure_dual_validity(dual, disk, np.zeros(n))
    beyond = np.abs(disk) > 1500.0
    np.testing.assert_array_equal((mask & DISK_CLIPPED) != 0, beyond)
    assert np.count_nonzero(mask & DISK_DROPOUT) == dual.disk.dropout_samples > 0
    assert np.count_nonzero(mask == DISK_DROPOUT | DISK_CLIPPED) > 0
    assert not np.any(mask & (SLIDER_DROPOUT | SLIDER_CLIPPED))
    # reset: valid again, and the same masks replay
    dual.reset()
    assert dual.last_validity == 0
    np.testing.assert_array_equal(measure_dual_validity(dual, disk, np.zeros(n))[2], mask)

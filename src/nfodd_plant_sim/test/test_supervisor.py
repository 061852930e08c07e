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

"""nfodd_plant_sim.supervisor: the supervisor on its own and inside PlantSim."""

import numpy as np
import pytest

from nfodd_common import topics as T
from nfodd_common.params import ConfigError
from nfodd_plant_sim.plant import FIELD_SECTION, PlantSim, plant_config_from_mapping
from nfodd_plant_sim.supervisor import (STATE_CODES, STATE_NAMES, FaultConfig, Supervisor,
                                        SupervisorConfig)

TS = 1e-4


def sup(**kw):
    """Make a supervisor whose every relevant number the test states itself."""
    base = dict(drive_range_nm=1000.0, drive_slew_limit_nm_per_s=1e12, drive_hold_s=0.0005,
                min_flying_height_nm=100.0, guard_margin_nm=100.0, guard_debounce_samples=3,
                guard_time_to_contact_s=0.001, guard_dips_to_retract=3, limit_retract_samples=4,
                arm_s=0.001, recover_s=0.001, park_drive_nm=900.0,
                retract_rate_nm_per_s=2e6)
    base.update(kw)
    # the config built directly: these small, readable numbers (200 nm per sample ramps,
    # 5-sample reloads) lie below some declared ranges, which are what a user may set
    return Supervisor(SupervisorConfig(**base), TS)


def seq(s, items, k0=0):
    """Step (drive, gap) pairs; returns applied drives and state names per sample."""
    out, states = [], []
    for i, (u, h) in enumerate(items):
        out.append(s.step(k0 + i, u, h))
        states.append(s.state)
    return out, states


def to_states(s):
    return [(t.sample, t.to_state) for t in s.transitions]


def arm(s, n=10, h=1500.0):
    """Fly above the guard band until armed (arm_s = 1 ms = 10 samples)."""
    seq(s, [(0.0, h)] * n)
    assert s.armed_sample == n - 1


# ------------------------------------------------------------------------------ limits
def test_in_range_drive_passes_unchanged():
    s = Supervisor(SupervisorConfig(), TS)
    drives = [0.0, 123.456789, -4000.0, 999.0, 0.1, -0.1, 4000.0, 8999.9, 13999.0]
    out, states = seq(s, [(u, None) for u in drives])
    assert out == drives  # bit-exact: the same floats
    assert set(states) == {"ok"} and s.transitions == []
    assert s.range_limited_samples == s.slew_limited_samples == 0


def test_range_limit_clips_and_counts():
    s = sup()
    out, states = seq(s, [(500.0, None), (1500.0, None), (-2500.0, None), (200.0, None)])
    assert out == [500.0, 1000.0, -1000.0, 200.0]
    assert s.range_limited_samples == 2
    assert to_states(s) == [(1, "degraded")]
    assert "limited" in s.transitions[0].reason


def test_slew_limit_ramps_and_counts():
    s = sup(drive_slew_limit_nm_per_s=2e6)  # 200 nm per sample
    out, _ = seq(s, [(700.0, None)] * 5)
    assert out == [200.0, 400.0, 600.0, 700.0, 700.0]
    assert s.slew_limited_samples == 3 and s.range_limited_samples == 0
    assert s.state == "degraded"
    # recover_s = 1 ms = 10 quiet samples (3, 4, ..., 12): back to ok on sample 12
    seq(s, [(700.0, None)] * 11, k0=5)
    assert to_states(s) == [(0, "degraded"), (12, "ok")]


def test_drive_at_range_end_too_long_retracts_on_a_ramp():
    s = sup()
    out, _ = seq(s, [(-5000.0, None)] * 4 + [(0.0, None)] * 6)
    # limited on samples 0..3: retract on the 4th (limit_retract_samples = 4), from the last
    # applied -1000 nm towards +900 at 200 nm per sample: -800, ..., 800, 900
    assert out[:3] == [-1000.0] * 3
    assert out[3:] == [-800.0, -600.0, -400.0, -200.0, 0.0, 200.0, 400.0]
    out2, _ = seq(s, [(0.0, None)] * 3, k0=10)
    assert out2 == [600.0, 800.0, 900.0]
    assert to_states(s) == [(0, "degraded"), (3, "retracting"), (12, "parked")]
    assert s.retract_sample == 3 and s.safe_sample == 12
    # latched: the drive input is ignored from now on
    assert seq(s, [(-700.0, None)] * 3, k0=13)[0] == [900.0] * 3


# ------------------------------------------------------------------------------ watchdog
def test_watchdog_holds_then_retracts_then_parks():
    s = sup()
    seq(s, [(300.0, None)] * 10)
    out, _ = seq(s, [(None, None)] * 12, k0=10)
    # hold 0.5 ms = 5 samples at 300 nm, then retract from 300 at 200 nm/sample to 900
    assert out == [300.0] * 5 + [500.0, 700.0, 900.0, 900.0, 900.0, 900.0, 900.0]
    assert to_states(s) == [(10, "degraded"), (15, "retracting"), (17, "parked")]
    assert s.drive_missing_samples == 12
    assert "no valid drive" in s.transitions[1].reason
    # drive_missing(k) is the same as step(k, None)
    s2 = sup()
    seq(s2, [(300.0, None)] * 10)
    assert [s2.drive_missing(k) for k in range(10, 22)] == out


def test_watchdog_short_gap_and_nan_do_not_retract():
    s = sup()
    out, _ = seq(s, [(300.0, None)] * 3 + [(None, None), (float("nan"), None)]
                 + [(310.0, None)] * 12)
    assert out[3:5] == [300.0, 300.0]
    assert out[5] == 310.0
    assert to_states(s) == [(3, "degraded"), (14, "ok")]  # 10 quiet samples: 5 .. 14
    assert s.drive_missing_samples == 2 and s.retract_sample is None


# ------------------------------------------------------------------------------ gap guard
def test_guard_is_not_armed_before_the_slider_flies():
    s = sup()
    seq(s, [(0.0, 0.0)] * 20 + [(0.0, 150.0)] * 20)  # resting, then low: never armed
    assert s.armed_sample is None and s.transitions == []


def test_guard_retracts_after_debounce_before_touch_down():
    s = sup()
    arm(s)
    gaps = [230.0 - 10.0 * i for i in range(12)]  # 230, 220, ... ; falls 10 nm per sample
    out, states = seq(s, [(0.0, h) for h in gaps], k0=10)
    # below the guard (200 nm) from 190 (sample 14); the third such sample (16, 170 nm) retracts
    assert to_states(s)[:2] == [(14, "degraded"), (16, "retracting")]
    assert s.retract_sample == 16 and gaps[16 - 10] == 170.0 > 100.0
    assert "below the guard" in s.transitions[1].reason
    assert out[6] == 200.0  # first ramp step from 0 towards park


def test_guard_at_the_floor_retracts_at_once():
    s = sup()
    arm(s)
    seq(s, [(0.0, 800.0), (0.0, 95.0)], k0=10)
    assert to_states(s) == [(11, "retracting")]
    assert "minimum flying height" in s.transitions[0].reason


def test_repeated_dips_retract():
    s = sup(recover_s=0.01)
    arm(s)
    one_dip = [(0.0, 190.0)] + [(0.0, 600.0)] * 5
    seq(s, one_dip * 3, k0=10)
    assert to_states(s)[:2] == [(10, "degraded"), (22, "retracting")]
    assert s.guard_dips == 3 and "dips" in s.transitions[1].reason


def test_fast_fall_retracts_on_time_to_contact():
    s = sup()
    arm(s, h=3000.0)
    gaps = [3000.0 - 200.0 * i for i in range(1, 14)]  # 2800 ... 400, 200 nm per sample
    seq(s, [(0.0, h) for h in gaps], k0=10)
    # gap / fall < 10 samples from 1800 nm (sample 15): third such sample (17, 1400 nm)
    assert to_states(s)[0] == (17, "retracting")
    assert "time to contact" in s.transitions[0].reason


def test_contact_while_armed_is_latched_and_the_ramp_goes_on():
    s = sup()
    arm(s)
    out = [s.step(10, 0.0, 600.0, contact=True), s.step(11, 0.0, 700.0), s.step(12, 0.0, 900.0)]
    assert to_states(s) == [(10, "retracting"), (10, "contact")]
    assert out == [200.0, 400.0, 600.0]
    seq(s, [(0.0, 2000.0)] * 5, k0=13)
    assert s.state == "contact" and s.safe_sample == 14
    assert s.contact_samples_armed == 1


def test_state_codes_and_determinism():
    assert STATE_CODES == {"ok": 0.0, "degraded": 1.0, "retracting": 2.0, "parked": 3.0,
                           "contact": 4.0, "reloading": 5.0}
    # the states where the supervisor, not the drive input, sets the drive
    over = {k for k, v in STATE_CODES.items() if v >= T.SUPERVISOR_DRIVE_OVERRIDDEN_CODE}
    assert over == {"retracting", "parked", "contact", "reloading"}
    assert {STATE_NAMES[int(v)] for v in STATE_CODES.values()} == set(STATE_CODES)
    rng = np.random.default_rng(5)
    items = [(float(u), float(h)) for u, h in zip(rng.normal(0, 600, 400),
                                                  1000 + 900 * np.sin(np.arange(400) / 9))]
    a, b = sup(), sup()
    assert seq(a, items) == seq(b, items)
    assert a.transitions == b.transitions and a.stats() == b.stats()


# ------------------------------------------------------------------------------ reload
def _near_contact(s, k0=10):
    """Arm, then three samples inside the guard band: a near-contact retract at k0 + 2."""
    arm(s)
    seq(s, [(0.0, 190.0)] * 3, k0=k0)
    assert s.retract_sample == k0 + 2


def test_near_contact_retract_reloads_on_a_cross_fade_after_the_hold():
    # park 900 nm at 200 nm/sample; hold 1 ms = 10 samples; reload over 0.5 ms = 5 samples
    s = sup(reload_hold_s=0.001, reload_s=0.0005, max_reloads=2, recover_s=0.001)
    _near_contact(s)
    out, _ = seq(s, [(100.0, 5000.0)] * 30, k0=13)
    # retract 12 (ramp 200, 400 ...), parked at 16 (900), reload starts 10 samples later
    assert to_states(s) == [(10, "degraded"), (12, "retracting"), (16, "parked"),
                            (26, "reloading"), (30, "degraded"), (40, "ok")]
    # u = park + j / n (drive - park), j = 1 .. 5: 740, 580, 420, 260, then the drive itself
    assert out[26 - 13:31 - 13] == pytest.approx([740.0, 580.0, 420.0, 260.0, 100.0])
    assert out[-1] == 100.0 and s.reloads == 1
    rs = [t.reason for t in s.transitions]
    assert "reload 1 of 2 after 10 parked samples" in rs[1]
    assert "reload 1 of 2 over 5 samples" in rs[3] and "complete" in rs[4]
    assert s.stats()["reloads"] == 1 and s.retract_sample == 12


def test_reloads_are_limited_then_the_retract_is_latched():
    s = sup(reload_hold_s=0.001, reload_s=0.0005, max_reloads=1, recover_s=0.001)
    _near_contact(s)
    seq(s, [(0.0, 5000.0)] * 20, k0=13)
    assert s.state == "degraded" and s.reloads == 1
    seq(s, [(0.0, 190.0)] * 3, k0=33)  # a second near-contact: no reload left
    seq(s, [(0.0, 5000.0)] * 100, k0=36)
    assert s.state == "parked" and s.reloads == 1
    assert "latched: 1 of 1 reloads used" in s.transitions[-2].reason
    assert [t.to_state for t in s.transitions].count("reloading") == 1


def test_a_near_contact_during_the_reload_retracts_again():
    s = sup(reload_hold_s=0.001, reload_s=0.002, max_reloads=3)
    _near_contact(s)
    seq(s, [(0.0, 5000.0)] * 14, k0=13)  # parked at 16, reloading from 26
    assert s.state == "reloading"
    seq(s, [(0.0, 190.0)] * 3, k0=27)
    assert [t.to_state for t in s.transitions][-3:] == ["reloading", "retracting", "parked"]
    assert s.transitions[-2].sample == 29 and s.retract_sample == 12  # the first retract's
    assert "reload 2 of 3" in s.transitions[-2].reason and s.reloads == 1


@pytest.mark.parametrize("fault", ["drive", "limit", "touch"])
def test_fault_retracts_never_reload(fault):
    s = sup(reload_hold_s=0.001, reload_s=0.0005, max_reloads=3)
    arm(s)
    if fault == "drive":
        seq(s, [(None, 1500.0)] * 10, k0=10)
    elif fault == "limit":
        seq(s, [(5000.0, 1500.0)] * 10, k0=10)
    else:
        s.step(10, 0.0, 600.0, contact=True)
    seq(s, [(0.0, 5000.0)] * 200, k0=20)
    assert s.reloads == 0 and "reloading" not in [t.to_state for t in s.transitions]
    assert s.state in ("parked", "contact")
    assert s.applied_nm == 900.0


def test_no_reload_with_max_reloads_0():
    s = sup(reload_hold_s=0.001, max_reloads=0)
    _near_contact(s)
    seq(s, [(0.0, 5000.0)] * 200, k0=13)
    assert s.state == "parked" and s.reloads == 0


def test_disabled_supervisor_passes_everything():
    s = Supervisor(SupervisorConfig(supervisor_enabled=False), TS)
    out, states = seq(s, [(1e5, 10.0), (-1e5, -5.0), (None, -5.0), (3.0, 0.0)])
    assert out == [1e5, -1e5, -1e5, 3.0] and set(states) == {"ok"}


def test_config_is_validated_and_declared_as_plant_parameters():
    with pytest.raises(ConfigError):
        SupervisorConfig(drive_range_nm=1000.0, park_drive_nm=2000.0)
    with pytest.raises(ConfigError):
        plant_config_from_mapping({"guard_debounce_samples": 0})
    for name in ("supervisor_enabled", "drive_range_nm", "drive_slew_limit_nm_per_s",
                 "min_flying_height_nm", "park_drive_nm", "fault_drive_loss_at_s"):
        assert name in FIELD_SECTION
    assert plant_config_from_mapping({"fault_drive_loss_at_s": 0.25}).faults.drive_loss_sample() \
        == 2500
    assert FaultConfig().drive_loss_sample() is None


# ------------------------------------------------------------------------------ in the plant
def _ramp_down(enabled, rate_nm_per_sample, n0=3000, n=4000):
    """Full speed, free flight, then the drive runs down to -30 um (a run-away loop)."""
    sim = PlantSim(plant_config_from_mapping({"spinup_profile": "none",
                                              "supervisor_enabled": enabled}), seed=0)
    drive = np.concatenate([np.zeros(n0), -rate_nm_per_sample * np.arange(1, n + 1)])
    r = sim.run(np.maximum(drive, -30000.0))
    return sim, r


@pytest.mark.parametrize("rate", [20.0, 500.0, 30000.0])
def test_plant_supervisor_keeps_a_falling_head_off_the_disk(rate):
    bare, _ = _ramp_down(False, rate)
    assert bare.stats()["contact_samples_after_takeoff"] > 100  # the fault is real
    sim, r = _ramp_down(True, rate)
    assert sim.takeoff_time_s is not None
    k0 = int(round(sim.takeoff_time_s / TS))
    assert sim.stats()["contact_samples_after_takeoff"] == 0
    assert np.all(r["flying_height_nm"][k0:] > 0.0) and not r["contact"][k0:].any()
    assert sim.supervisor.state == "parked"
    assert [t.to_state for t in sim.supervisor.transitions][-2:] == ["retracting", "parked"]
    # the per-sample code is the state after each sample
    codes = r["supervisor_state"]
    assert codes[-1] == STATE_CODES["parked"]
    assert codes[sim.supervisor.retract_sample] == STATE_CODES["retracting"]
    assert not codes[:3000].any()


def test_plant_drive_loss_fault_retracts():
    cfg = plant_config_from_mapping({"spinup_profile": "none", "fault_drive_loss_at_s": 0.2})
    sim = PlantSim(cfg, seed=0)
    r = sim.run(np.full(3000, -500.0))
    sv = sim.supervisor
    assert [(t.sample, t.to_state) for t in sv.transitions] == [
        (2000, "degraded"), (2020, "retracting"), (2022, "parked")]  # hold 2 ms; 5000 nm/sample
    assert sim.stats()["contact_samples_after_takeoff"] == 0
    assert r["supervisor_state"][2019] == 1.0 and r["supervisor_state"][2999] == 3.0
    assert sv.drive_missing_samples == 1000

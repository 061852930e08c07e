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

"""nfodd_plant_sim.plant: take-off, flight, contact, the step contract and the config."""

import numpy as np
import pytest

from nfodd_common.constants import SAMPLES_PER_REV
from nfodd_common.params import ConfigError
from nfodd_plant_sim.plant import (PlantSample, PlantSim, plant_config_from_mapping,
                                   plant_config_to_mapping)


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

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

"""nfodd_aic.guard: the divergence guard's thresholds, trips, recovery and parameters."""

from pathlib import Path

import pytest

from nfodd_aic import guard as G
from nfodd_aic.controller import ControllerConfig
from nfodd_aic.modeler import ModelerConfig
from nfodd_common.params import describe

TS = 1e-4
CONFIG = Path(__file__).resolve().parents[1] / "src" / "nfodd_bringup" / "config"
CONTROL_K = 25000  # control at 2.5 s
RAMP = ControllerConfig().guard_ramp_nm_per_sample  # 50 nm per sample


def guard(**kw):
    base = dict(settle_samples=10, baseline_samples=100, fast_samples=5, weight_ratio=4.0,
                weight_floor=1.0, error_ratio=9.0, error_floor=0.1, saturation_samples=3,
                recover_samples=50, snapshot_samples=10)
    base.update(kw)
    return G.DivergenceGuard(**base)


def test_guard_trips_on_weight_norm_then_recovers_or_disables():
    g = guard()
    for k in range(200):
        assert g.step(k, 0.5, 0.2, False, lambda k=k: k) is None
    ev = g.step(200, 2.5, 0.2, False)  # 2.5 > max(4 x 0.5, 1.0)
    assert ev.action == G.FREEZE and "weight norm" in ev.reason and g.code == 1.0
    assert g.last_good() == 180  # the older of the two snapshots (180, 190)
    assert not g.adapting_allowed
    for k in range(201, 250):
        assert g.step(k, 0.5, 0.2, False) is None
    ev = g.step(250, 0.5, 0.2, False)
    assert ev.action == G.RECOVERED and g.state == G.FROZEN
    # a second guard whose error does not come back is switched off after recover_samples
    g = guard()
    for k in range(200):
        g.step(k, 0.5, 0.2, False)
    assert g.step(200, 0.5, 5.0, False).action == G.FREEZE  # energy 25/... >> 9 x 0.04
    acts = [g.step(k, 0.5, 5.0, False) for k in range(201, 251)]
    assert [a.action for a in acts if a] == [G.DISABLE] and g.code == 2.0
    assert "no recovery within 50 samples" in g.events[-1].reason
    assert g.step(300, 100.0, 100.0, True) is None  # off is final


@pytest.mark.parametrize("norm,threshold", [
    # the ratio dominates: baseline 0.5 (1 - 0.99^200) (slow average over 100 samples, from 0)
    (0.5, 4.0 * 0.5 * (1.0 - 0.99 ** 200)),
    # the floor dominates: 4 x 0.1 (1 - 0.99^200) = 0.35 < 1.0
    (0.1, 1.0),
])
def test_guard_weight_norm_threshold_by_hand(norm, threshold):
    # The weight-norm trip at its threshold max(weight_ratio x baseline, weight_floor), the
    # baseline an exponential average (weight 1/baseline_samples) of the healthy norms from 0:
    # computed here in closed form, a norm 1e-9 below it does not trip, 1e-9 above it does.
    def primed():
        g = guard()
        for k in range(200):
            assert g.step(k, norm, 0.2, False, lambda k=k: k) is None
        return g

    g = primed()
    assert g.step(200, threshold * (1.0 - 1e-9), 0.2, False) is None and g.events == []
    g = primed()
    ev = g.step(200, threshold * (1.0 + 1e-9), 0.2, False)
    assert ev is not None and ev.action == G.FREEZE and "weight norm" in ev.reason
    assert f"> {threshold:.4g}" in ev.reason, ev.reason


def test_guard_weight_norm_while_settling_is_the_floor_alone():
    g = guard(settle_samples=10, weight_floor=1.0, weight_ratio=4.0)
    for k in range(9):  # a baseline of 0: 4 x 0 would trip anything; the floor holds
        assert g.step(k, 1.0, 0.2, False) is None
    ev = g.step(9, 1.0 + 1e-9, 0.2, False)
    assert ev.action == G.FREEZE and "while settling" in ev.reason


def test_guard_saturation_acts_at_once_and_again_while_frozen():
    g = guard()
    assert g.step(0, 0.0, 0.0, True) is None and g.step(1, 0.0, 0.0, True) is None
    ev = g.step(2, 0.0, 0.0, True)
    assert ev.action == G.FREEZE and "saturated for 3" in ev.reason
    assert "no good weights yet" in ev.reason and g.last_good() is None
    for k in range(3, 5):
        assert g.step(k, 0.0, 0.0, True) is None
    assert g.step(5, 0.0, 0.0, True).action == G.DISABLE
    assert [e.action for e in g.events] == [G.FREEZE, G.DISABLE]


def test_guard_settling_uses_the_floor_and_nan_trips():
    g = guard()
    assert g.step(0, 0.9, 100.0, False) is None  # not armed: a large error does not trip
    assert g.step(1, 1.1, 0.0, False).action == G.FREEZE  # above the floor while settling
    g = guard()
    assert g.step(0, float("nan"), 0.0, False).action == G.FREEZE
    g = guard(enabled=False)
    assert g.step(0, 1e9, 1e9, True) is None and g.events == []


def test_guard_parameters_are_declared_with_ranges():
    for cfg in (ControllerConfig, ModelerConfig):
        d = {p["name"]: p for p in describe(cfg)}
        for name in ("guard_enabled", "guard_weight_ratio", "guard_error_ratio",
                     "guard_recover_samples"):
            assert name in d and d[name]["description"]
        assert d["guard_weight_ratio"]["lo"] > 1.0

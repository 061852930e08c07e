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

"""nfodd_plant_sim.hysteresis: the calibrated Prandtl-Ishlinskii operator and its inverse."""

import math

import numpy as np
import pytest

from nfodd_plant_sim.head import head_dc_gain_um_per_v
from nfodd_plant_sim.hysteresis import (HysteresisConfig, PrandtlIshlinskii,
                                        amplitude_for_output_pp, loop_width_pct)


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

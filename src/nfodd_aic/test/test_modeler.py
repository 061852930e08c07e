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

"""nfodd_aic.modeler: the adaptive modeler identifies an FIR plant and takes its snapshots."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from nfodd_aic.modeler import AdaptiveModeler, ModelerConfig
from nfodd_common import constants as C

TS = C.SAMPLE_PERIOD_S
L = C.DRIVE_LATENCY_SAMPLES
M_DELAY = C.REFERENCE_DELAY_SAMPLES

# Plant A: 2-sample delay, a zero and a pole (b0 = 0: u(k) does not show in y(k), as PlantSim).
PLANT_A = (np.array([0.0, 0.0, 0.5, 0.3]), np.array([1.0, -0.6]))


H_FIR = np.array([0.0, 0.5, 0.3, -0.2, 0.1, 0.05])  # a short FIR plant (one-sample delay)


def _white_training(n, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n) * 1000.0  # 1 um rms in nm
    d = signal.lfilter(H_FIR, [1.0], u)
    return u, d


def test_modeler_identifies_fir_plant():
    # With white input and X^T X >> gamma every NLMS weight-error mode decays as (1 - alpha/N)^k:
    # the default alpha = 0.004 at N = 100 needs ~25 000 samples per time constant, so use
    # alpha = 0.1 (time constant 1000 samples) to identify exactly in 20 000 samples.
    # A constant 1.6 um offset on d (the slider flying above the disk) must not bias the model:
    # the modeler's DC blocker filters u and d alike.
    n = 20000
    u, d = _white_training(n)
    m = AdaptiveModeler(ModelerConfig(model_alpha=0.1))
    e = np.array([m.step(u[k], d[k] + 1600.0) for k in range(n)])
    true_w = np.concatenate([H_FIR, np.zeros(C.MODEL_TAPS - H_FIR.size)])
    assert np.abs(m.weights - true_w).max() < 1e-4
    rms = [np.sqrt(np.mean(e[i:i + 1000] ** 2)) for i in range(0, n, 1000)]
    assert rms[-1] < 1e-3 * rms[0]
    assert all(r1 < r0 for r0, r1 in zip(rms[:10], rms[1:11]))  # decreasing while converging


def test_modeler_default_alpha_time_constant():
    """Default alpha: the weight error after k samples is ~exp(-k alpha / N) of the initial one."""
    n = 25000
    u, d = _white_training(n, seed=1)
    m = AdaptiveModeler()
    for k in range(n):
        m.step(u[k], d[k])
    true_w = np.concatenate([H_FIR, np.zeros(C.MODEL_TAPS - H_FIR.size)])
    ratio = np.linalg.norm(m.weights - true_w) / np.linalg.norm(true_w)
    expected = math.exp(-n * C.NLMS_ALPHA / C.MODEL_TAPS)  # e^-1
    assert 0.7 * expected < ratio < 1.3 * expected, (ratio, expected)


@pytest.mark.parametrize("period", [C.MODEL_COPY_PERIOD_SAMPLES, 37])
def test_modeler_snapshots(period):
    n = 1000
    u, d = _white_training(n, seed=2)
    m = AdaptiveModeler(ModelerConfig(copy_period_samples=period))
    snaps = []
    for k in range(n):
        m.step(u[k], d[k])
        s = m.pop_snapshot()
        if s is not None:
            assert s[0] == k
            np.testing.assert_array_equal(s[1], m.weights)
            assert not np.shares_memory(s[1], m.weights)  # a copy, not a view
            snaps.append(s)
        assert m.pop_snapshot() is None  # popped once
    assert [s[0] for s in snaps] == [k for k in range(n) if (k + 1) % period == 0]
    # snapshots are frozen: the model kept adapting after each of them
    assert not np.array_equal(snaps[0][1], snaps[-1][1])

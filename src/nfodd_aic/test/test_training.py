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

"""nfodd_aic.training: the training signals (band-limited noise, PRBS), per sample too."""


import numpy as np
import pytest
from scipy import signal

from nfodd_common.constants import SAMPLE_RATE_HZ
from nfodd_aic.nlms import NlmsFilter, autocorrelation_matrix
from nfodd_aic.training import TrainingConfig, TrainingSignal, band_limited_noise, prbs


@pytest.mark.parametrize("kind", ["noise", "prbs"])
def test_training_signal_step_equals_generate_and_is_seeded(kind):
    cfg = TrainingConfig(kind=kind)
    a = TrainingSignal(cfg, seed=3)
    stepped = np.array([a.step() for _ in range(5000)])
    b = TrainingSignal(cfg, seed=3)
    blocks = np.concatenate([b.generate(1), b.generate(2222),
                             np.array([b.step() for _ in range(777)]),
                             b.generate(2000)])
    np.testing.assert_array_equal(stepped, blocks)
    assert not np.array_equal(TrainingSignal(cfg, seed=4).generate(5000), stepped)
    b.reset()
    np.testing.assert_array_equal(b.generate(5000), stepped)
    assert a.n_samples == 20000  # 0-2 s at 10 kHz


def test_band_limited_noise_rms_and_band():
    x = band_limited_noise(100000, rms_nm=500.0, band_hz=(0.0, 3000.0), seed=1)
    assert abs(np.std(x) / 500.0 - 1.0) < 0.02
    assert abs(x[:2000].std() / 500.0 - 1.0) < 0.1  # stationary from the first sample
    f, p = signal.welch(x, fs=SAMPLE_RATE_HZ, nperseg=1024)
    in_band = p[(f > 50) & (f < 2500)]
    out_band = p[f > 4200]
    assert in_band.min() > 0.3 * in_band.max()  # flat-ish over the plant band
    assert out_band.max() < 1e-2 * in_band.min()
    # persistently exciting over the band: R of a 100-tap line is positive definite
    lam = np.linalg.eigvalsh(autocorrelation_matrix(x, 100))
    assert lam[0] > 0.0


def test_prbs_is_a_maximum_length_sequence():
    bits = 7
    period = 2 ** bits - 1
    x = prbs(3 * period, rms_nm=500.0, bits=bits, seed=2)
    assert set(np.unique(x)) == {-500.0, 500.0}
    np.testing.assert_array_equal(x[:period], x[period:2 * period])
    # two-valued periodic autocorrelation: a^2 at lag 0, -a^2/L elsewhere
    one = x[:period]
    r = np.array([np.dot(one, np.roll(one, m)) / period for m in range(period)])
    assert r[0] == pytest.approx(500.0 ** 2)
    np.testing.assert_allclose(r[1:], -500.0 ** 2 / period, rtol=1e-12)
    # clock divider holds each bit
    held = prbs(40, bits=bits, clock_divider=4, seed=2)
    np.testing.assert_array_equal(held[0::4], held[1::4])
    np.testing.assert_array_equal(held[0::4], x[:10])


def test_nlms_identifies_a_plant_from_the_training_signal():
    # The identification phase in miniature: drive a lightly damped 2nd-order plant with the
    # default band-limited training noise (in um, as inside the AIC), NLMS models it.
    b, a = signal.butter(2, 800.0, fs=SAMPLE_RATE_HZ)
    h_true = signal.lfilter(b, a, np.r_[1.0, np.zeros(39)])
    u_um = TrainingSignal(TrainingConfig(), seed=0).generate(20000) / 1000.0
    d = signal.lfilter(b, a, u_um)
    f = NlmsFilter(n_taps=40, alpha=0.2)
    _, e, _ = f.run(d, u_um, keep_history=False)
    assert np.sqrt(np.mean(e[-2000:] ** 2)) < 1e-3 * np.std(d)
    np.testing.assert_allclose(f.w, h_true, atol=2e-3)

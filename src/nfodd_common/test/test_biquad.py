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

"""nfodd_common.biquad: the per-sample SOS stepper is sosfilt, sample by sample, to the bit."""

import numpy as np
import pytest
from scipy import signal

from nfodd_common.biquad import SosFilter

DESIGNS = {
    "butter2 low": signal.butter(2, 1000.0, fs=10000.0, output="sos"),
    "butter4 band": signal.butter(4, [150.0, 1500.0], btype="bandpass", fs=10000.0,
                                  output="sos"),
    "cheby1 high": signal.cheby1(5, 1.0, 300.0, btype="highpass", fs=10000.0, output="sos"),
}


@pytest.mark.parametrize("name", sorted(DESIGNS))
def test_step_is_sosfilt_bit_for_bit(name):
    sos = DESIGNS[name]
    x = np.random.default_rng(1).standard_normal(5000) * 100.0
    f = SosFilter(sos)
    stepped = np.array([f.step(v) for v in x.tolist()])
    ref, zf = signal.sosfilt(sos, x, zi=np.zeros((sos.shape[0], 2)))
    np.testing.assert_array_equal(stepped, ref)
    np.testing.assert_array_equal(f.zi, zf)


def test_state_passes_between_sosfilt_and_step():
    sos = DESIGNS["butter4 band"]
    x = np.random.default_rng(2).standard_normal(3000)
    ref = signal.sosfilt(sos, x)
    head, zf = signal.sosfilt(sos, x[:1000], zi=np.zeros((sos.shape[0], 2)))
    f = SosFilter(sos, zi=zf)
    mid = np.array([f.step(v) for v in x[1000:2000].tolist()])
    tail, _ = signal.sosfilt(sos, x[2000:], zi=f.zi)
    np.testing.assert_array_equal(np.concatenate((head, mid, tail)), ref)


def test_reset_and_validation():
    sos = DESIGNS["butter2 low"]
    f = SosFilter(sos)
    first = [f.step(1.0) for _ in range(10)]
    f.reset()
    assert [f.step(1.0) for _ in range(10)] == first
    assert first[-1] != first[0]
    bad = sos.copy()
    bad[0, 3] = 2.0
    with pytest.raises(ValueError):
        SosFilter(bad)
    with pytest.raises(ValueError):
        SosFilter(np.ones((1, 5)))
    with pytest.raises(ValueError):
        f.zi = np.zeros((2, 2))

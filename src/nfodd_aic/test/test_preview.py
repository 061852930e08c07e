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

"""nfodd_aic.preview: the revolution preview's period, angle and per-angle average."""

from __future__ import annotations

import math

import numpy as np

from nfodd_aic.controller import RevolutionPreview
from nfodd_common import constants as C

TS = C.SAMPLE_PERIOD_S
L = C.DRIVE_LATENCY_SAMPLES
M_DELAY = C.REFERENCE_DELAY_SAMPLES

# Plant A: 2-sample delay, a zero and a pole (b0 = 0: u(k) does not show in y(k), as PlantSim).
PLANT_A = (np.array([0.0, 0.0, 0.5, 0.3]), np.array([1.0, -0.6]))


def test_revolution_preview_non_integer_period():
    p_true = 111.111
    lead = 20
    pulses = {int(round(n * p_true)) for n in range(40)}
    rp = RevolutionPreview(lead, average_revs=16)
    worst_late = 0.0
    worst = 0.0
    for k in range(3000):
        rp.push(k, math.sin(2 * math.pi * k / p_true), k in pulses)
        if k >= 3 * 112:  # two marks and one full revolution of history
            assert rp.ready
            err = abs(rp.ahead(k) - math.sin(2 * math.pi * (k + lead) / p_true))
            worst = max(worst, err)
            if k >= 18 * 112:  # the period estimate averages 16 revolutions
                worst_late = max(worst_late, err)
    assert worst < 1e-2
    assert worst_late < 5e-3
    assert abs(rp.period_samples - p_true) < 0.07


def test_revolution_preview_harmonic_signal():
    """Several harmonics of the spindle: linear interpolation still well below 1 %."""
    p_true = 111.111

    def sig(k):
        return (math.sin(2 * math.pi * k / p_true)
                + 0.3 * math.cos(6 * math.pi * k / p_true + 0.5))
    pulses = {int(round(n * p_true)) for n in range(40)}
    rp = RevolutionPreview(20)
    errs = []
    for k in range(2500):
        rp.push(k, sig(k), k in pulses)
        if k >= 18 * 112:
            errs.append(rp.ahead(k) - sig(k + 20))
    assert np.max(np.abs(errs)) < 1e-2


def test_spindle_angle_from_fitted_revolution_start():
    # Index marks fall on the first sample at or after each true crossing (up to a sample late, in
    # a 9-revolution pattern for 111.11 samples); the angle the spindle-locked channels use must
    # not inherit that jitter: apart from a constant offset it follows the true angle to within
    # half a sample peak-to-peak (the latest mark alone: a whole sample).
    p_true = 1.0e4 / 90.0
    marks = set(int(math.ceil(m * p_true)) for m in range(50))
    rp = RevolutionPreview(20)
    errs, errs_last = [], []

    def wrap(x):
        return (x + math.pi) % (2 * math.pi) - math.pi

    for k in range(40 * 112):
        rp.push(k, 0.0, k in marks)
        if k > 20 * 112:
            true_angle = 2 * math.pi * k / p_true
            errs.append(wrap(rp.angle(k) - true_angle))
            from_last = 2 * math.pi * (k - rp.last_mark) / rp.period_samples
            errs_last.append(wrap(from_last - true_angle))
    to_samples = p_true / (2 * math.pi)
    assert np.ptp(errs) * to_samples < 0.5, np.ptp(errs) * to_samples
    assert np.ptp(errs_last) * to_samples > 0.8  # what the fit is for


def test_revolution_preview_average_rejects_non_repeatable_part():
    # A repeatable runout plus white non-repeatable noise: read one revolution back, the noise is
    # all prediction error (its full variance); averaged over s revolutions per angle the error
    # variance drops to ~1/(2s - 1) of it, while the repeatable part still comes through.
    p_true = 1.0e4 / 90.0
    rng = np.random.default_rng(3)
    n = 400 * 112
    k = np.arange(n + 40)
    rep = 1000.0 * np.sin(2 * np.pi * k / p_true) + 300.0 * np.cos(4 * np.pi * k / p_true + 0.4)
    sigma = 10.0
    noisy = rep + sigma * rng.standard_normal(k.size)
    marks = set(int(math.ceil(m * p_true)) for m in range(n // 100))
    res = {}
    for s in (1.0, 4.0):
        rp = RevolutionPreview(20, smoothing_revs=s)
        err = []
        for i in range(n):
            rp.push(i, float(noisy[i]), i in marks)
            if i > 100 * 112:
                err.append(rp.ahead(i) - rep[i + 20])
        res[s] = np.std(err)
    assert 0.85 * sigma < res[1.0] < 1.2 * sigma
    assert res[4.0] < sigma / math.sqrt(7.0) * 1.25, res

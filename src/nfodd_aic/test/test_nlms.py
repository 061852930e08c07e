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

"""nfodd_aic.nlms: the adaptive FIR core (tap-delay line, LMS / NLMS, the compiled sums)."""

from fractions import Fraction

import numpy as np
import pytest
from scipy import signal

from nfodd_common.constants import MODEL_TAPS, NLMS_ALPHA, NLMS_GAMMA
from nfodd_aic.nlms import (FirFilter, LmsFilter, NlmsConfig, NlmsFilter, TapDelayLine,
                            autocorrelation_matrix, lms_mean_stability_bound, regressor_matrix)


from nfodd_aic.modeler import AdaptiveModeler, ModelerConfig


def fir_plant(n_taps=20, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal(n_taps) * np.exp(-np.arange(n_taps) / 6.0)


def filtered(h, x):
    return signal.lfilter(h, [1.0], x)


def weight_error_curve(flt, h, x, d):
    """||W(k) - h|| along a run (from run()'s weight history)."""
    _, _, hist = flt.run(d, x)
    return np.linalg.norm(hist - h, axis=1)


def test_tap_delay_line_regressor_and_energy():
    n_taps = 7
    x = np.random.default_rng(1).standard_normal(500) * 3.0
    tdl = TapDelayLine(n_taps)
    for k in range(x.size):
        X = tdl.push(x[k])
        explicit = np.array([x[k - m] if k - m >= 0 else 0.0 for m in range(n_taps)])
        np.testing.assert_array_equal(X, explicit)
        np.testing.assert_array_equal(tdl.regressor, explicit)
        assert tdl.energy == pytest.approx(np.sum(explicit ** 2), rel=1e-12, abs=1e-12)
        assert X.flags.c_contiguous and X.size == n_taps
    # the regressor is a view into the buffer, not a copy
    assert np.shares_memory(tdl.push(1.0), tdl.regressor)


def test_tap_delay_line_energy_recompute_removes_rounding():
    n_taps = 5
    tdl = TapDelayLine(n_taps, recompute_every=64)
    for v in [1e8] * 10 + [1e-3] * 100:  # huge samples leave rounding residue in the running sum
        tdl.push(v)
    exact = float(np.dot(tdl.regressor, tdl.regressor))
    # 110 pushes: the last exact recompute was at push 64 (while huge values were long gone)
    assert tdl.count == 110
    assert tdl.energy == pytest.approx(exact, rel=1e-9)
    # deterministic schedule: recomputed exactly at multiples of recompute_every
    tdl2 = TapDelayLine(n_taps, recompute_every=7)
    for i in range(70):
        tdl2.push(np.sin(i) * 1e6 if i < 20 else np.cos(i))
        if tdl2.count % 7 == 0:
            assert tdl2.energy == float(np.dot(tdl2.regressor, tdl2.regressor))
    assert TapDelayLine(100)._recompute_every == 6400


def test_regressor_matrix_matches_tap_delay_line():
    x = np.random.default_rng(2).standard_normal(50)
    m = regressor_matrix(x, 9)
    tdl = TapDelayLine(9)
    for k in range(x.size):
        np.testing.assert_array_equal(m[k], tdl.push(x[k]))


def test_defaults_come_from_constants():
    f = NlmsFilter()
    assert (f.n_taps, f.alpha, f.gamma) == (MODEL_TAPS, NLMS_ALPHA, NLMS_GAMMA) \
        == (100, 0.004, 1.0)
    cfg = NlmsConfig()
    assert (cfg.n_taps, cfg.alpha, cfg.gamma) == (100, 0.004, 1.0)
    # eq. 41 exactly
    assert f.step_size(99.0) == 0.004 / (1.0 + 99.0)


def test_nlms_identifies_known_fir_noise_free():
    h = fir_plant(20)
    x = np.random.default_rng(3).standard_normal(3000)
    d = filtered(h, x)
    f = NlmsFilter(n_taps=20, alpha=0.5, gamma=1.0)
    _, e, _ = f.run(d, x)
    np.testing.assert_allclose(f.w, h, atol=1e-8)
    assert np.max(np.abs(e[-200:])) < 1e-7


def test_nlms_paper_step_converges_at_predicted_rate():
    # alpha = 0.004: with white unit input and X^T X = N >> gamma each weight-error mode
    # decays by (1 - alpha / (gamma + N)) per sample.
    n_taps, n = 20, 20000
    h = fir_plant(n_taps, seed=4)
    x = np.random.default_rng(4).standard_normal(n)
    d = filtered(h, x)
    f = NlmsFilter(n_taps=n_taps)  # paper alpha = 0.004, gamma = 1
    err = weight_error_curve(f, h, x, d)
    predicted = np.exp(-n * NLMS_ALPHA / (NLMS_GAMMA + n_taps))  # ~ 0.022
    ratio = err[-1] / err[0]
    assert 0.6 * predicted < ratio < 1.6 * predicted


def test_nlms_with_measurement_noise_stays_within_misadjustment_bound():
    n_taps, n, alpha, sigma_n = 20, 20000, 0.1, 0.05
    h = fir_plant(n_taps, seed=5)
    rng = np.random.default_rng(5)
    x = rng.standard_normal(n)
    d = filtered(h, x) + sigma_n * rng.standard_normal(n)
    f = NlmsFilter(n_taps=n_taps, alpha=alpha, gamma=1.0)
    err = weight_error_curve(f, h, x, d)
    # steady state: E||W - W0||^2 ~ alpha sigma_n^2 / ((2 - alpha) sigma_x^2)
    predicted_rms = np.sqrt(alpha * sigma_n ** 2 / (2 - alpha))
    steady = np.sqrt(np.mean(err[5000:] ** 2))
    assert 0.5 * predicted_rms < steady < 2.0 * predicted_rms
    assert np.linalg.norm(f.w - h) < 3.0 * predicted_rms


def test_normalisation_makes_convergence_independent_of_input_scale():
    n_taps, n = 20, 6000
    h = fir_plant(n_taps, seed=6)
    x = 10.0 * np.random.default_rng(6).standard_normal(n)  # X^T X ~ 2000 >> gamma = 1
    curves = []
    for scale in (1.0, 10.0):
        f = NlmsFilter(n_taps=n_taps, alpha=0.05, gamma=1.0)
        _, e, _ = f.run(filtered(h, scale * x), scale * x)
        curves.append(e / scale)
    # learning curves (error normalised by the scale) are the same within the gamma effect:
    # the rate alpha E / (gamma + E) differs by gamma / E = 0.05 %, i.e. a log-MSE difference of
    # ~ 2 k (alpha / N) gamma / E = 0.01 after k = 4000 samples
    smooth = [np.convolve(c ** 2, np.ones(200) / 200, mode="valid") for c in curves]
    assert smooth[0][4000] < 1e-3 * smooth[0][0]  # it did converge a lot over the window
    log_ratio = np.log(smooth[1] / smooth[0])
    assert np.max(np.abs(log_ratio[: 4000])) < 0.03
    # ... whereas a constant-mu LMS tuned for x behaves completely differently at 10 x
    lms_curves = []
    for scale in (1.0, 10.0):
        f = LmsFilter(n_taps=n_taps, mu=0.05 / (n_taps * 100.0))  # = NLMS's mu at scale 1
        with np.errstate(all="ignore"):
            _, e, _ = f.run(filtered(h, scale * x), scale * x)
        lms_curves.append(np.abs(e / scale))
    assert not np.all(np.isfinite(lms_curves[1])) or \
        np.mean(lms_curves[1][1000:2000]) < 0.1 * np.mean(lms_curves[0][1000:2000])


def test_lms_and_nlms_share_predict():
    assert NlmsFilter.predict is FirFilter.predict is LmsFilter.predict
    w = np.random.default_rng(7).standard_normal(12)
    X = np.random.default_rng(8).standard_normal(12)
    a, b = NlmsFilter(12, w=w), LmsFilter(12, mu=0.01, w=w)
    assert a.predict(X) == b.predict(X) == pytest.approx(float(X @ w), rel=1e-14)
    # they differ only in the step: one update each from the same state
    d = 1.5
    e = d - float(X @ w)
    a.adapt(d, X)
    b.adapt(d, X)
    np.testing.assert_allclose(a.w, w + NLMS_ALPHA / (NLMS_GAMMA + X @ X) * e * X, rtol=1e-13)
    np.testing.assert_allclose(b.w, w + 0.01 * e * X, rtol=1e-13)


@pytest.mark.parametrize("make", [lambda: NlmsFilter(16, alpha=0.2),
                                  lambda: LmsFilter(16, mu=0.01)])
def test_run_equals_loop_of_predict_adapt(make):
    h = fir_plant(16, seed=9)
    rng = np.random.default_rng(9)
    x = rng.standard_normal(1500)
    d = filtered(h, x) + 0.01 * rng.standard_normal(x.size)
    y_run, e_run, hist = make().run(d, x)
    f = make()
    tdl = TapDelayLine(16)
    ys, es, ws = [], [], []
    for k in range(x.size):
        X = tdl.push(x[k])
        ws.append(f.w.copy())
        ys.append(f.predict(X))
        es.append(f.adapt(d[k], X, tdl.energy))
    np.testing.assert_array_equal(y_run, ys)
    np.testing.assert_array_equal(e_run, es)
    np.testing.assert_array_equal(hist, ws)
    # padasip style: a regressor matrix instead of the signal (energy computed per row)
    f2, f3 = make(), make()
    X_all = regressor_matrix(x, 16)
    y2, e2, _ = f2.run(d, X_all, keep_history=False)
    for k in range(x.size):
        assert f3.predict(X_all[k]) == y2[k]
        assert f3.adapt(d[k], X_all[k]) == e2[k]
    np.testing.assert_array_equal(f2.w, f3.w)
    np.testing.assert_allclose(y2, y_run, rtol=1e-9, atol=1e-12)


def test_weights_are_updated_in_place():
    f = NlmsFilter(4, alpha=0.5)
    w_view = f.w
    f.w = [1.0, 2.0, 3.0, 4.0]
    assert f.w is w_view
    f.adapt(0.0, np.ones(4))
    assert w_view[0] != 1.0
    with pytest.raises(ValueError):
        f.set_weights(np.zeros(3))


def test_constant_mu_lms_beyond_stability_bound_diverges():
    # Coloured input (AR(1), rho = 0.9) so lambda_max >> tr(R)/N and the bound is visible.
    n_taps, n = 4, 4000
    rng = np.random.default_rng(10)
    x = signal.lfilter([1.0], [1.0, -0.9], rng.standard_normal(n)) * np.sqrt(1 - 0.81)
    h = fir_plant(n_taps, seed=10)
    d = filtered(h, x)
    lam_max = float(np.linalg.eigvalsh(autocorrelation_matrix(x, n_taps))[-1])
    bound = lms_mean_stability_bound(x, n_taps)
    assert bound == pytest.approx(2.0 / lam_max)
    # eq. 36 as printed (mu < 1/lambda_max, for eq. 25's factor-2 convention) - well inside:
    # converges
    stable = LmsFilter(n_taps, mu=0.1 / lam_max)
    stable.run(d, x, keep_history=False)
    assert np.linalg.norm(stable.w - h) < 1e-3
    # beyond the bound for eq. 40's update (mu > 2/lambda_max): the weights blow up
    unstable = LmsFilter(n_taps, mu=1.5 * bound)
    with np.errstate(all="ignore"):
        _, e, _ = unstable.run(d, x, keep_history=False)
    assert not np.all(np.isfinite(unstable.w)) or np.linalg.norm(unstable.w) > 1e6
    # NLMS with the paper's step is stable on the same data regardless
    nl = NlmsFilter(n_taps, alpha=0.5)
    nl.run(d, x, keep_history=False)
    assert np.linalg.norm(nl.w - h) < 1e-3


def test_kernels_sum_in_blas_order():
    # The compiled dot is BLAS ddot of this process bit for bit; the compiled axpy is daxpy within
    # one rounding per element.
    #
    # ``dot`` calls the same BLAS as ``np.dot`` outside a kernel, so the two agree exactly on any
    # CPU. ``axpy`` rounds once per element (a fused multiply-add); OpenBLAS's daxpy does so on
    # kernels with FMA and rounds twice on others (e.g. OPENBLAS_CORETYPE=Haswell), so against
    # another library the bound is one rounding of each term.
    from scipy.linalg import blas
    from nfodd_common.kernels import axpy, dot
    rng = np.random.default_rng(7)
    eps = np.finfo(float).eps
    for n in list(range(1, 40)) + [64, 99, 100, 101, 128, 255, 399]:
        x, y, a = rng.standard_normal(n), rng.standard_normal(n), float(rng.standard_normal())
        assert dot(x, y) == float(np.dot(x, y)), n
        y1, y2 = y.copy(), y.copy()
        blas.daxpy(x, y1, a=a)
        axpy(a, x, y2)
        # a * x + y rounded once, from exact rationals: the compiled axpy is that, exactly
        once = np.array([float(Fraction(a) * Fraction(xi) + Fraction(yi)) for xi, yi in zip(x, y)])
        np.testing.assert_array_equal(y2, once)
        assert np.all(np.abs(y2 - y1) <= eps * (np.abs(a * x) + np.abs(y))), n


def test_nlms_gamma_zero_does_not_divide_by_zero():
    f = NlmsFilter(n_taps=4, alpha=0.5, gamma=0.0)
    X = np.zeros(4)
    assert f.adapt(1.0, X, 0.0) == 1.0  # X = 0: e = d, no update, no ZeroDivisionError
    assert f.step_size(0.0) == 0.5 / 1e-6
    assert np.all(f.w == 0.0)
    X = np.array([2.0, 0.0, 0.0, 0.0])
    f.adapt(1.0, X)  # W += 0.5 / 4 x 1 x X
    assert f.w.tolist() == [0.25, 0.0, 0.0, 0.0]
    m = AdaptiveModeler(ModelerConfig(model_gamma=0.0))
    assert m.step(0.0, 0.0) == 0.0  # sample 0: X = 0 (it raised ZeroDivisionError)
    with pytest.raises(ValueError):
        NlmsFilter(4, min_denominator=0.0)

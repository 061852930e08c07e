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

"""
Tapped-delay-line FIR filters adapted by LMS and normalised LMS (paper section 3.1, eq. 10-41).

Notation of the paper:

* regressor (eq. 13)    X(k) = [x(k), x(k-1), ..., x(k-N+1)]^T
* weights   (eq. 14)    W    = [w_0, w_1, ..., w_{N-1}]^T
* output    (eq. 12)    y(k) = X(k)^T W
* error     (eq. 10)    e(k) = d(k) - y(k)
* update    (eq. 40)    W(k+1) = W(k) + mu(k) e(k) X(k)
* NLMS step (eq. 41)    mu(k) = alpha / (gamma + X(k)^T X(k)),  alpha = 0.004, gamma = 1

:class:`LmsFilter` is eq. 40 with a constant mu; :class:`NlmsFilter` uses eq. 41. Both share
:meth:`FirFilter.predict` and differ only in the step size.

Stability (eq. 32-36). The paper derives eq. 36, 0 < mu < 1/lambda_max, for the gradient
step of eq. 25 with the gradient 2RV of eq. 26, i.e. for the update W += 2 mu e X. Eq. 40
has no factor 2, so for the update *as implemented here* the mean-weight condition
|1 - mu lambda_i| < 1 gives 0 < mu < 2/lambda_max (:func:`lms_mean_stability_bound`);
mean-square stability is stricter, roughly mu < 2/tr(R) = 2/(N sigma_x^2) for white input.
NLMS removes the dependence on the input power: it is stable for 0 < alpha < 2 whatever
the input scale, as long as X^T X >> gamma.

Convergence speed of NLMS. For white input with X^T X >> gamma every weight-error mode
decays by about (1 - alpha/N) per sample, i.e. with time constant N/alpha samples:
100 taps and alpha = 0.004 give 25 000 samples = 2.5 s at 10 kHz. gamma only matters when
X^T X is not >> gamma, which is why the filters work in micrometres
(``nfodd_common.constants.AIC_UNIT_NM``).

Padasip-style API: ``predict(X)``, ``adapt(d, X)``, ``run(d, x)``. Per-sample methods work
in place on preallocated arrays (no allocation per sample). ``run`` processes a whole
record with exactly the same arithmetic as a loop of ``predict``/``adapt``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from nfodd_common.constants import MODEL_TAPS, NLMS_ALPHA, NLMS_GAMMA
from nfodd_common.kernels import axpy, dot, njit
from nfodd_common.params import param
from nfodd_common.state import StateLayout, as_record


@dataclass
class NlmsConfig:
    """Normalised LMS FIR filter (eq. 40-41)."""

    n_taps: int = param(MODEL_TAPS, "number of FIR weights N (eq. 12-14)", 1, 10000)
    alpha: float = param(
        NLMS_ALPHA, "NLMS step numerator alpha (eq. 41), stable for 0 < alpha < 2", 0.0, 2.0)
    gamma: float = param(
        NLMS_GAMMA, "NLMS regulariser gamma (eq. 41), in (filter signal unit)^2", 0.0, 1.0e12)


@dataclass
class LmsConfig:
    """Constant-step LMS FIR filter (eq. 40 with fixed mu)."""

    n_taps: int = param(MODEL_TAPS, "number of FIR weights N (eq. 12-14)", 1, 10000)
    mu: float = param(
        1.0e-3, "constant step size mu (eq. 40); stable in the mean for mu < 2/lambda_max",
        0.0, 1.0e12)


#: A tap-delay line's state ``st`` (:func:`tdl_push`).
TDL_STATE = StateLayout("tap-delay line", {
    "pos": "write position p: the regressor is buf[p:p + N]",
    "energy": "X^T X, maintained incrementally", "count": "pushes since the last reset",
    "every": "pushes between two exact recomputations of the energy"})
_TDL = TDL_STATE.dtype


@njit
def tdl_push(buf, st, x):
    """
    Shift x(k) into the doubled circular buffer ``buf`` (2N); returns the write position p.

    ``st`` (:data:`TDL_STATE`) is updated in place; the regressor X(k) is ``buf[p:p + N]``.
    See :class:`TapDelayLine`.
    """
    t = as_record(st, _TDL)
    n = buf.size // 2
    p = int(t.pos) - 1
    if p < 0:
        p = n - 1
    dropped = buf[p]  # x(k-N) lives where x(k) goes
    buf[p] = x
    buf[p + n] = x
    t.pos = p
    count = t.count + 1.0
    t.count = count
    if count % t.every == 0.0:
        view = buf[p:p + n]
        t.energy = dot(view, view)
    else:
        e = t.energy + (x * x - dropped * dropped)
        t.energy = e if e > 0.0 else 0.0
    return p


@njit
def tdl_pos(st):
    """Return the write position p of a tap-delay line (its regressor is buf[p:p + N])."""
    return int(as_record(st, _TDL).pos)


@njit
def tdl_energy(st):
    """Return the regressor's energy X^T X of a tap-delay line."""
    return as_record(st, _TDL).energy


class TapDelayLine:
    """
    Regressor X(k) = [x(k), ..., x(k-N+1)] (eq. 13) with O(1) push and running energy X^T X.

    A doubled circular buffer: sample k is written at positions p and p + N of a 2N array,
    with p moving backwards, so ``buf[p:p+N]`` is always the newest-first regressor as a
    contiguous view - no copy, no shift. The energy is maintained incrementally (add the new
    sample's square, subtract the dropped one's) and recomputed exactly every
    ``recompute_every`` pushes (default 64 N) so rounding errors cannot accumulate; the
    schedule depends only on the push count, so results are deterministic. Kernel
    :func:`tdl_push`; ``buf`` and ``st`` are the packed state a compiled caller steps itself.
    """

    __slots__ = ("n_taps", "buf", "st", "_views")

    def __init__(self, n_taps: int, recompute_every: Optional[int] = None):
        if n_taps < 1:
            raise ValueError("n_taps must be >= 1")
        self.n_taps = int(n_taps)
        self.buf = np.zeros(2 * self.n_taps)
        self.st = TDL_STATE.zeros()
        TDL_STATE.record(self.st)["every"] = (int(recompute_every) if recompute_every
                                              else 64 * self.n_taps)
        # Precomputed views (one per write position) so regressor access allocates nothing.
        self._views = [self.buf[p:p + self.n_taps] for p in range(self.n_taps)]
        self.reset()

    def rebind(self, buf: np.ndarray, st: np.ndarray) -> None:
        """Use ``buf`` and ``st`` (copies of the state, e.g. views of a packed buffer)."""
        self.buf, self.st = buf, st
        self._views = [buf[p:p + self.n_taps] for p in range(self.n_taps)]

    def reset(self) -> None:
        """All past samples zero (the filter's initial state, x(k<0) = 0)."""
        self.buf[:] = 0.0
        t = TDL_STATE.record(self.st)
        t["pos"] = t["energy"] = t["count"] = 0.0

    def push(self, x: float) -> np.ndarray:
        """Shift in x(k); returns the regressor X(k) (a view, valid until the next push)."""
        return self._views[tdl_push(self.buf, self.st, float(x))]

    @property
    def regressor(self) -> np.ndarray:
        """X(k), newest sample first (a view into the buffer; copy it to keep it)."""
        return self._views[tdl_pos(self.st)]

    @property
    def energy(self) -> float:
        """X(k)^T X(k), maintained incrementally."""
        return float(TDL_STATE.record(self.st)["energy"])

    @property
    def count(self) -> int:
        """Return the number of samples pushed since the last reset."""
        return int(TDL_STATE.record(self.st)["count"])

    @property
    def _recompute_every(self) -> int:
        return int(TDL_STATE.record(self.st)["every"])


def regressor_matrix(x, n_taps: int) -> np.ndarray:
    """Rows X(k)^T = [x(k), ..., x(k-N+1)] for every k of a record, zeros before its start."""
    x = np.asarray(x, dtype=float).ravel()
    padded = np.concatenate((np.zeros(n_taps - 1), x))
    win = np.lib.stride_tricks.sliding_window_view(padded, n_taps)
    return np.ascontiguousarray(win[:, ::-1])


class FirFilter:
    """
    FIR filter with N weights W; subclasses define the step size of the update (eq. 40).

    ``predict(X)`` is eq. 12, ``adapt(d, X)`` one update (eq. 10 and 40), ``update(d, X)``
    both with one inner product, ``run(d, x)`` a whole record.
    """

    def __init__(self, n_taps: int, w: Optional[np.ndarray] = None):
        if n_taps < 1:
            raise ValueError("n_taps must be >= 1")
        self.n_taps = int(n_taps)
        self._w = np.zeros(self.n_taps)
        if w is not None:
            self.set_weights(w)
        # BLAS-order kernels (nfodd_common.kernels): ddot's summation, daxpy's fused updates
        self._dot = dot

    # ---------------------------------------------------------------- weights
    @property
    def w(self) -> np.ndarray:
        """Return the weight vector W (eq. 14); assigning copies into it (updated in place)."""
        return self._w

    @w.setter
    def w(self, value) -> None:
        self.set_weights(value)

    def set_weights(self, w) -> None:
        w = np.asarray(w, dtype=float).ravel()
        if w.size != self.n_taps:
            raise ValueError(f"expected {self.n_taps} weights, got {w.size}")
        self._w[:] = w  # in place: views held by others stay valid, BLAS keeps updating it

    def reset(self) -> None:
        self._w[:] = 0.0

    def rebind(self, w: np.ndarray) -> None:
        """Use ``w`` (n_taps float64 values, e.g. a view of an owner's packed buffer) as W."""
        if w.size != self.n_taps:
            raise ValueError(f"expected {self.n_taps} weights, got {w.size}")
        self._w = w

    # ---------------------------------------------------------------- step size
    def step_size(self, energy: float) -> float:  # pragma: no cover - abstract
        """mu(k) given X(k)^T X(k)."""
        raise NotImplementedError

    # ---------------------------------------------------------------- per sample
    def predict(self, X: np.ndarray) -> float:
        """y(k) = X(k)^T W (eq. 12)."""
        return self._dot(X, self._w)

    def adapt(self, d: float, X: np.ndarray, energy: Optional[float] = None) -> float:
        """
        One update W += mu e X (eq. 40) with e = d - X^T W (eq. 10); returns e.

        ``energy`` = X^T X if already known (e.g. :attr:`TapDelayLine.energy`), else computed.
        """
        e = d - self._dot(X, self._w)
        self.apply_error(e, X, energy)
        return e

    def update(self, d: float, X: np.ndarray,
               energy: Optional[float] = None) -> tuple[float, float]:
        """Predict and adapt with one inner product: (y, e), e computed before the update."""
        y = self._dot(X, self._w)
        e = d - y
        self.apply_error(e, X, energy)
        return y, e

    def apply_error(self, e: float, X: np.ndarray, energy: Optional[float] = None) -> None:
        """Update the weights with an error ``e`` computed elsewhere (filtered-x LMS, eq. 40)."""
        if energy is None:
            energy = self._dot(X, X)
        # W += (mu e) X in place (eq. 40).
        axpy(self.step_size(energy) * e, X, self._w)

    # ---------------------------------------------------------------- whole record
    def run(self, d, x, keep_history: bool = True):
        """
        Filter and adapt over a record; returns (y, e, W_history).

        ``x`` is either the input signal (1-D, same length as ``d``; regressors are built with
        a :class:`TapDelayLine` starting from zeros, and its running energy is used) or a
        regressor matrix (n x N, row k = X(k), padasip style; energy = X^T X per row).
        ``W_history[k]`` is the weight vector used for y[k], i.e. before the update at k
        (``None`` if ``keep_history`` is False). Same arithmetic as a loop of
        ``TapDelayLine.push`` + ``update`` (resp. ``update`` on the rows).
        """
        d = np.asarray(d, dtype=float).ravel()
        x = np.asarray(x, dtype=float)
        n = d.size
        y = np.empty(n)
        e = np.empty(n)
        hist = np.empty((n, self.n_taps)) if keep_history else None
        if x.ndim == 1:
            if x.size != n:
                raise ValueError("x and d must have the same length")
            tdl = TapDelayLine(self.n_taps)
            for k, (dk, xk) in enumerate(zip(d.tolist(), x.tolist())):
                X = tdl.push(xk)
                if hist is not None:
                    hist[k] = self.w
                y[k], e[k] = self.update(dk, X, tdl.energy)
        elif x.ndim == 2:
            if x.shape != (n, self.n_taps):
                raise ValueError(f"regressor matrix must be ({n}, {self.n_taps}), got {x.shape}")
            for k in range(n):
                if hist is not None:
                    hist[k] = self.w
                y[k], e[k] = self.update(float(d[k]), x[k])
        else:
            raise ValueError("x must be a 1-D signal or a 2-D regressor matrix")
        return y, e, hist


#: Floor of the NLMS denominator gamma + X^T X (in the filter's signal unit squared). With the
#: paper's gamma = 1 it never acts; with gamma = 0 it keeps the first samples (X = 0, where the
#: update is 0 / 0) from dividing by zero: the step stays finite and the update is 0 there.
#: For the AIC filters (um) 1e-6 um^2 is 1 nm^2, far below the LDV noise over 100 taps.
MIN_DENOMINATOR = 1.0e-6


@njit
def nlms_apply(w, X, e, energy, alpha, gamma, min_den):
    """
    NLMS update W += alpha / max(gamma + X^T X, min_den) e X in place (eq. 40-41).

    ``energy`` = X^T X if known (e.g. the tap-delay line's), or negative to compute it.
    """
    if energy < 0.0:
        energy = dot(X, X)
    den = gamma + energy
    if den < min_den:  # gamma = 0 and X = 0 (a filter's first samples)
        den = min_den
    axpy(alpha / den * e, X, w)


class NlmsFilter(FirFilter):
    """
    Normalised LMS (eq. 40-41): mu(k) = alpha / (gamma + X^T X).

    The denominator is floored at ``min_denominator`` (:data:`MIN_DENOMINATOR`), so gamma = 0
    is safe at X = 0.
    """

    def __init__(self, n_taps: int = MODEL_TAPS, alpha: float = NLMS_ALPHA,
                 gamma: float = NLMS_GAMMA, w: Optional[np.ndarray] = None,
                 min_denominator: float = MIN_DENOMINATOR):
        super().__init__(n_taps, w)
        if not (alpha >= 0.0 and gamma >= 0.0):
            raise ValueError("alpha and gamma must be >= 0")
        self.alpha = float(alpha)
        self.gamma = float(gamma)
        if not min_denominator > 0.0:
            raise ValueError("min_denominator must be > 0")
        self.min_denominator = float(min_denominator)

    @classmethod
    def from_config(cls, cfg: NlmsConfig, w: Optional[np.ndarray] = None) -> "NlmsFilter":
        return cls(cfg.n_taps, cfg.alpha, cfg.gamma, w)

    def step_size(self, energy: float) -> float:
        """Return mu(k) = alpha / max(gamma + X^T X, min_denominator) (eq. 41)."""
        den = self.gamma + energy
        return self.alpha / (den if den > self.min_denominator else self.min_denominator)

    def apply_error(self, e: float, X: np.ndarray, energy: Optional[float] = None) -> None:
        """Update the weights with an error ``e`` computed elsewhere (filtered-x LMS, eq. 40)."""
        nlms_apply(self._w, X, float(e), -1.0 if energy is None else float(energy),
                   self.alpha, self.gamma, self.min_denominator)


class LmsFilter(FirFilter):
    """Plain LMS (eq. 40 with constant mu); the paper's AIC uses LMS to save computation."""

    def __init__(self, n_taps: int = MODEL_TAPS, mu: float = 1.0e-3,
                 w: Optional[np.ndarray] = None):
        super().__init__(n_taps, w)
        self.mu = float(mu)

    @classmethod
    def from_config(cls, cfg: LmsConfig, w: Optional[np.ndarray] = None) -> "LmsFilter":
        return cls(cfg.n_taps, cfg.mu, w)

    def step_size(self, energy: float) -> float:
        return self.mu

    def apply_error(self, e: float, X: np.ndarray, energy: Optional[float] = None) -> None:
        """Update the weights with an error ``e`` computed elsewhere (filtered-x LMS, eq. 40)."""
        # Constant mu: no need for X^T X.
        axpy(self.mu * e, X, self._w)


def autocorrelation_matrix(x, n_taps: int) -> np.ndarray:
    """Sample estimate of R = E{X X^T} (eq. 17), Toeplitz from the biased autocorrelation."""
    x = np.asarray(x, dtype=float).ravel()
    n = x.size
    r = np.array([np.dot(x[: n - m], x[m:]) / n for m in range(n_taps)])
    i = np.arange(n_taps)
    return r[np.abs(i[:, None] - i[None, :])]


def lms_mean_stability_bound(x, n_taps: int) -> float:
    """
    Largest constant mu for which eq. 40 converges in the mean: 2 / lambda_max(R).

    (Eq. 36's 1/lambda_max is the same condition written for eq. 25's convention W += 2 mu e X.)
    """
    lam_max = float(np.linalg.eigvalsh(autocorrelation_matrix(x, n_taps))[-1])
    return 2.0 / lam_max

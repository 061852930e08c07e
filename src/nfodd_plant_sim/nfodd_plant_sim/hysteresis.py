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
PZT bender hysteresis: rate-independent Prandtl-Ishlinskii (PI) operator.

    H[v](k) = w0 * v(k) + sum_i w_i * P_{r_i}[v](k)

with play operators P_r[v](k) = min(v + r, max(v - r, P_r[v](k-1))), thresholds r_i and
weights w_i > 0, w0 > 0. PI is chosen over Bouc-Wen because it is rate independent by
construction (the paper's loops are quasi-static) and has an exact PI inverse
(:meth:`PrandtlIshlinskii.inverse`), which the analysis uses to check that AIC can in
principle undo it.

Calibration (closed form, see docs/plant.md): for a symmetric periodic input of amplitude A
the loop's widest point is at the centre, where each play operator with r < A contributes
2 min(r, A - r). With thresholds r_i = A_ref f_i (f_i geometric between threshold_min_frac
and threshold_max_frac) and weights w_i = c f_i^weight_exponent, c is solved so that the
loop of amplitude A_ref has ``imprecision_pct`` width and w0 so that its secant gain (output
p-p / input p-p) is exactly 1 -- G_p's DC gain 4.453 um/V then holds for the reference loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from nfodd_common.kernels import njit
from nfodd_common.params import ConfigError, param


def loop_width_pct(inp: Sequence[float], out: Sequence[float], n_grid: int = 401,
                   central: float = 0.98) -> float:
    """
    Hysteresis imprecision in percent: max vertical loop width / output peak-to-peak.

    The input is cut into monotone runs; every ascending run and every descending run is
    interpolated onto a common grid of input levels (the inner 98 % of the input range, so
    the turning points, where both branches meet, do not need to be resolved), the ascending
    and descending runs are each averaged, and the width is the largest |descending -
    ascending| over the grid (``central``: the fraction of the input range the grid spans).
    Pass whole periods in steady state (e.g. drop the first cycle); a phase lag of a dynamic
    system shows up as width too, so use a quasi-static input.
    """
    x = np.asarray(inp, dtype=float)
    y = np.asarray(out, dtype=float)
    if x.shape != y.shape or x.size < 4:
        raise ValueError("input and output must be equal-length arrays of at least 4 samples")
    dx = np.diff(x)
    sign = np.sign(dx)
    # carry the last non-zero direction over flat samples (repeated input values)
    for i in range(1, sign.size):
        if sign[i] == 0:
            sign[i] = sign[i - 1]
    lo, hi = float(x.min()), float(x.max())
    span = hi - lo
    if span <= 0:
        raise ValueError("input does not move")
    margin = (1.0 - central) / 2.0 * span
    grid = np.linspace(lo + margin, hi - margin, n_grid)
    acc = {1.0: [np.zeros(n_grid), np.zeros(n_grid)], -1.0: [np.zeros(n_grid), np.zeros(n_grid)]}
    start = 0
    for i in range(1, sign.size + 1):
        if i == sign.size or sign[i] != sign[start]:
            d = sign[start]
            if d != 0:
                seg_x, seg_y = x[start:i + 1], y[start:i + 1]
                if d < 0:
                    seg_x, seg_y = seg_x[::-1], seg_y[::-1]
                inside = (grid >= seg_x[0]) & (grid <= seg_x[-1])
                acc[d][0][inside] += np.interp(grid[inside], seg_x, seg_y)
                acc[d][1][inside] += 1.0
            start = i
    n_up, n_dn = acc[1.0][1], acc[-1.0][1]
    both = (n_up > 0) & (n_dn > 0)
    if not np.any(both):
        raise ValueError("need both an ascending and a descending branch")
    up = acc[1.0][0][both] / n_up[both]
    dn = acc[-1.0][0][both] / n_dn[both]
    return float(100.0 * np.max(np.abs(dn - up)) / (y.max() - y.min()))


@dataclass
class HysteresisConfig:
    hysteresis_enabled: bool = param(True, "PZT bender hysteresis on (false: H(v) = v)")
    imprecision_pct: float = param(
        15.0, "loop width of the reference loop, % of its output p-p (paper 4.1: 15 %)", 0.0, 60.0)
    reference_pp_um: float = param(
        50.0, "bender displacement p-p (um) of the quasi-static calibration loop (paper fig. 7: "
        "50 um)", 0.1, 200.0)
    hysteresis_operators: int = param(8, "number of play operators", 1, 32)
    threshold_min_frac: float = param(
        0.01, "smallest play threshold as a fraction of the reference input amplitude (makes "
        "small loops hysteretic)", 1e-4, 1.0)
    threshold_max_frac: float = param(
        0.9, "largest play threshold as a fraction of the reference input amplitude", 1e-3, 1.0)
    weight_exponent: float = param(
        0.5, "play weights w_i ~ (r_i / A_ref)^exponent; 0 gives the same relative width at every "
        "amplitude, larger values make small loops relatively thinner", -1.0, 3.0)

    def __post_init__(self):
        if self.threshold_min_frac > self.threshold_max_frac:
            raise ConfigError("threshold_min_frac must not exceed threshold_max_frac")


@njit
def pi_step(w0, r, w, z, v):
    """H[v](k) of the PI operator; the play states ``z`` are updated in place."""
    acc = w0 * v
    for i in range(r.size):
        zi = z[i]
        if zi < v - r[i]:
            zi = v - r[i]
        elif zi > v + r[i]:
            zi = v + r[i]
        z[i] = zi
        acc += w[i] * zi
    return acc


class PrandtlIshlinskii:
    """
    Per-sample PI operator. ``step(v)`` returns H[v](k) (kernel :func:`pi_step`).

    ``rw`` packs the thresholds and weights as float64 arrays (rows r, w) and ``z`` the play
    states, so a compiled caller can step the operator itself.
    """

    __slots__ = ("w0", "r", "w", "rw", "z")

    def __init__(self, w0: float, thresholds: Sequence[float], weights: Sequence[float],
                 state: Optional[Sequence[float]] = None):
        if len(thresholds) != len(weights):
            raise ValueError("one weight per threshold")
        order = np.argsort(thresholds)
        self.w0 = float(w0)
        self.r = [float(thresholds[i]) for i in order]
        self.w = [float(weights[i]) for i in order]
        self.rw = np.array([self.r, self.w], dtype=float).reshape(2, len(self.r))
        self.z = np.zeros(len(self.r)) if state is None else np.array(state, dtype=float)

    @classmethod
    def calibrated(cls, config: HysteresisConfig, ref_amplitude_v: float) -> "PrandtlIshlinskii":
        """Calibrate so that the loop of input amplitude ``ref_amplitude_v`` has the width."""
        a = float(ref_amplitude_v)
        if not config.hysteresis_enabled or config.imprecision_pct == 0.0:
            return cls(1.0, [], [])
        if config.hysteresis_operators > 1:
            f = np.geomspace(config.threshold_min_frac, config.threshold_max_frac,
                             config.hysteresis_operators)
        else:
            f = np.array([config.threshold_min_frac])
        r = a * f
        q = f ** config.weight_exponent
        # centre width per unit weight and p-p per unit weight of the reference loop
        engaged = r < a
        width_q = float(np.sum(q[engaged] * 2.0 * np.minimum(r, a - r)[engaged]))
        pp_q = float(np.sum(q[engaged] * 2.0 * (a - r)[engaged]))
        if width_q <= 0.0:
            raise ConfigError("no play threshold below the reference amplitude")
        # width / pp = W with pp = 2a (secant gain 1):  c * width_q = W * 2a
        c = config.imprecision_pct / 100.0 * 2.0 * a / width_q
        w0 = (2.0 * a - c * pp_q) / (2.0 * a)
        if w0 <= 0.0:
            raise ConfigError(
                f"imprecision_pct={config.imprecision_pct} needs a negative linear weight with "
                "these thresholds (not invertible); lower it or widen the thresholds")
        return cls(w0, r, c * q)

    def step(self, v: float) -> float:
        return pi_step(self.w0, self.rw[0], self.rw[1], self.z, float(v))

    def run(self, v: Sequence[float]) -> np.ndarray:
        return np.array([self.step(float(x)) for x in v])

    def reset(self) -> None:
        self.z[:] = 0.0

    @property
    def max_slope(self) -> float:
        """Incremental gain on the virgin/outer curve once every operator is engaged."""
        return self.w0 + sum(self.w)

    def inverse(self) -> "PrandtlIshlinskii":
        """
        Return the exact PI inverse, for the virgin initial state.

        It is the same operator class, with thresholds and weights in closed form.
        """
        r, w = self.r, self.w
        w0i = 1.0 / self.w0
        ri, wi = [], []
        cum = self.w0
        for j in range(len(r)):
            prev = cum
            cum += w[j]
            ri.append(self.w0 * r[j] + sum(w[i] * (r[j] - r[i]) for i in range(j)))
            wi.append(-w[j] / (cum * prev))
        return PrandtlIshlinskii(w0i, ri, wi)


def analytic_width_pct(h: PrandtlIshlinskii, amplitude: float) -> float:
    """Width of the symmetric loop of the given input amplitude, in % (closed form)."""
    a = float(amplitude)
    width = sum(w * 2.0 * min(r, a - r) for r, w in zip(h.r, h.w) if r < a)
    pp = output_pp(h, a)
    return 100.0 * width / pp if pp > 0 else 0.0


def output_pp(h: PrandtlIshlinskii, amplitude: float) -> float:
    """Output peak-to-peak of the symmetric steady loop of the given input amplitude."""
    a = float(amplitude)
    return 2.0 * h.w0 * a + sum(w * 2.0 * (a - r) for r, w in zip(h.r, h.w) if r < a)


def amplitude_for_output_pp(h: PrandtlIshlinskii, pp: float) -> float:
    """
    Return the input amplitude whose steady symmetric loop has output p-p ``pp``.

    output_pp is increasing in the amplitude, so bisection is safe.
    """
    lo, hi = 0.0, max(pp, 1e-12)
    while output_pp(h, hi) < pp:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if output_pp(h, mid) < pp:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)

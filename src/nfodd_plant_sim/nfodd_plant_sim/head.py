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
Pickup head G_p (paper eq. 1/2), compensator C_p (eq. 3) and the compensated head loop.

Units of the head loop (a modelling decision, see docs/plant.md): G_p maps PZT volts to
bender-tip displacement in micrometres, so its DC gain 4.453 is um/V. The loop error is in
micrometres and C_p maps um of error to volts. drive_nm enters the loop as the commanded
bender displacement r = drive_nm / 1000 um.

Loop (unity feedback on the bender displacement):
    r(k) -> e = r - y(k) -> C_p -> v(k) [V] -> H(v) hysteresis [V] -> G_p -> y(k+1) [um]

The offline analysis of the loop (margins, bandwidth, the check against eq. 2) is
:mod:`nfodd_plant_sim.head_analysis`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import signal

from nfodd_common.biquad import SosFilter, sos_step
from nfodd_common.constants import SAMPLE_PERIOD_S
from nfodd_common.kernels import njit
from nfodd_common.params import ConfigError, param

from .hysteresis import PrandtlIshlinskii, pi_step

# --- eq. 1: identified continuous-time head model (swept sine), V -> um -------------------
GP_NUM_S = (1.779e8, 2.055e10, 1.886e15)
GP_DEN_S = (1.0, 1203.0, 1.047e8, 2.657e10, 4.235e14)

# --- eq. 2: the paper's printed ZOH discretisation at Ts = 1e-4 s (z^3..z^0 / z^4..z^0) -----
GP_NUM_Z_PAPER = (0.7935, -0.7306, -0.656, 0.7557)
GP_DEN_Z_PAPER = (1.0, -2.965, 3.877, -2.762, 0.8867)

#: Resonances the compensator is meant to notch (paper section 2), rad/s.
HEAD_RESONANCES_RAD_S = (2000.0, 10000.0)


def head_dc_gain_um_per_v() -> float:
    return GP_NUM_S[-1] / GP_DEN_S[-1]


def head_discrete(ts: float = SAMPLE_PERIOD_S) -> tuple[np.ndarray, np.ndarray]:
    """
    ZOH discretisation of eq. 1 as (b, a) in powers of z^-1, len(b) == len(a), b[0] == 0.

    This is what the simulation uses; the paper's rounded eq. 2 is only the check.
    """
    b, a, _ = signal.cont2discrete((GP_NUM_S, GP_DEN_S), ts, method="zoh")
    b = np.atleast_1d(np.squeeze(b)) / a[0]
    a = np.asarray(a, dtype=float) / a[0]
    b = np.concatenate([np.zeros(len(a) - len(b)), b])
    # ZOH of a strictly proper plant has no feed-through; make it exact so the
    # per-sample loop has no algebraic loop (y(k) depends on v up to k-1 only).
    b[0] = 0.0
    return b, a


# --- eq. 3: compensator -----------------------------------------------------------------
@dataclass(frozen=True)
class Compensator:
    """
    C(z) = gain * prod(zero factors) / prod(pole factors).

    The factors are monic polynomials in z (highest power first), each of degree 1 or 2.
    Kept factored so the per-sample cascade realises the poles exactly as printed (an
    integrator stays exactly at z = 1).
    """

    name: str
    gain: float
    zero_factors: tuple
    pole_factors: tuple
    note: str = ""

    def tf(self) -> tuple[np.ndarray, np.ndarray]:
        """(b, a) in powers of z (== powers of z^-1 since the degrees are equal)."""
        b = np.array([self.gain])
        for f in self.zero_factors:
            b = np.polymul(b, f)
        a = np.array([1.0])
        for f in self.pole_factors:
            a = np.polymul(a, f)
        return b, a

    def sos(self) -> np.ndarray:
        """Second-order sections pairing zero and pole factors in order (gain in section 0)."""
        zs = sorted(self.zero_factors, key=len, reverse=True)
        ps = sorted(self.pole_factors, key=len, reverse=True)
        if len(zs) != len(ps):
            raise ValueError("pair zero and pole factors one to one")
        rows = []
        for i, (zf, pf) in enumerate(zip(zs, ps)):
            bz = list(zf) + [0.0] * (3 - len(zf))
            az = list(pf) + [0.0] * (3 - len(pf))
            if len(zf) != len(pf):
                raise ValueError("paired factors must have equal degree")
            g = self.gain if i == 0 else 1.0
            rows.append([g * c for c in bz] + az)
        return np.array(rows, dtype=float)

    @property
    def has_integrator(self) -> bool:
        """Whether a pole factor vanishes at z = 1 exactly (a (z - 1) factor)."""
        # polyval of the expanded denominator at 1 would only give rounding noise there
        return any(abs(np.polyval(f, 1.0)) == 0.0 for f in self.pole_factors)


_ZEROS_EQ3 = ((1.0, -1.027, 0.9057), (1.0, -1.938, 0.9794), (1.0, -0.9233))

#: Eq. 3 exactly as printed.
COMPENSATOR_PAPER = Compensator(
    name="paper",
    gain=0.05,
    zero_factors=_ZEROS_EQ3,
    pole_factors=((1.0, -1.883, 0.9878), (1.0, -1.97, 0.9702), (1.0, -0.9)),
    note="eq. 3 as printed; z^2-1.97z+0.9702 = (z-0.99)(z-0.98): no integrator",
)

#: Minimal correction of eq. 3 (docs/plant.md): the lag pair z^2-1.97z+0.9702 =
#: (z-0.99)(z-0.98) becomes (z-1)(z-0.97) = z^2-1.97z+0.97 -- a true integrator, as "PI"
#: says, and the same printed z^1 coefficient -- and the gain drops 0.05 -> 0.002 because
#: the printed loop has only 3.6 deg phase margin / 4 dB gain margin (24 dB closed-loop
#: peak at 443 Hz, i.e. on the 5th spindle harmonic). Zeros and the other poles unchanged.
COMPENSATOR_CORRECTED = Compensator(
    name="corrected",
    gain=0.002,
    zero_factors=_ZEROS_EQ3,
    pole_factors=((1.0, -1.883, 0.9878), (1.0, -1.97, 0.97), (1.0, -0.9)),
    note="eq. 3 with (z-1)(z-0.97) for (z-0.99)(z-0.98) and gain 0.002",
)

COMPENSATORS = {c.name: c for c in (COMPENSATOR_PAPER, COMPENSATOR_CORRECTED)}


# --- per-sample G_p and head loop: compiled kernels on packed float64 arrays ------------------
@njit
def df_step(ba, s, x):
    """
    One sample of the transposed direct form II filter; ``ba`` rows b, a; state ``s`` in place.

    Valid for ``output() = s[0]`` before x is known only when b[0] == 0 (strictly proper).
    """
    n = s.size
    y = ba[0, 0] * x + s[0]
    for i in range(n - 1):
        s[i] = s[i + 1] + ba[0, i + 1] * x - ba[1, i + 1] * y
    s[n - 1] = ba[0, n] * x - ba[1, n] * y
    return y


class DirectFormFilter:
    """
    Transposed direct form II, b and a in powers of z^-1 with a[0] == 1 (kernel :func:`df_step`).

    ``output()`` is y(k) before x(k) is known, valid only when b[0] == 0 (strictly proper),
    which lets the head loop read y(k) before it computes v(k).
    """

    __slots__ = ("ba", "s")

    def __init__(self, b: Sequence[float], a: Sequence[float]):
        if abs(a[0] - 1.0) > 1e-15:
            raise ValueError("a[0] must be 1")
        if len(b) != len(a) or len(a) < 2:
            raise ValueError("b and a must have the same length >= 2")
        self.ba = np.array([b, a], dtype=float)
        self.s = np.zeros(len(a) - 1)

    def output(self) -> float:
        return float(self.s[0])

    def step(self, x: float) -> float:
        return df_step(self.ba, self.s, float(x))

    def reset(self) -> None:
        self.s[:] = 0.0


@njit
def head_step(closed, olg, csec, gba, gs, hw0, hrw, hz, r_um):
    """
    One sample of the head loop (:class:`HeadLoop`): returns v(k); y(k+1) is then ``gs[0]``.

    ``closed``: v = C_p(r - y) (``csec``: packed compensator sections), else v = olg r;
    the PI hysteresis (``hw0``, ``hrw``, ``hz``; no operators = identity) sits before G_p.
    """
    if closed:
        v = sos_step(csec, r_um - gs[0])
    else:
        v = olg * r_um
    vh = pi_step(hw0, hrw[0], hrw[1], hz, v)
    df_step(gba, gs, vh)
    return v


# --- head loop ---------------------------------------------------------------------------
@dataclass
class HeadConfig:
    compensator: str = param(
        "corrected", "compensator C_p: 'paper' (eq. 3 as printed: stable but 3.6 deg phase "
        "margin, no integrator) or 'corrected' (true integrator, gain 0.002; docs/plant.md)")
    head_loop: str = param(
        "closed", "'closed': drive is the commanded bender displacement of the unity-feedback "
        "loop C_p G_p; 'open': drive goes straight to the PZT (v = drive x open_loop_gain), so "
        "the bender hysteresis is not suppressed by feedback (use for the hysteresis experiment)")
    open_loop_gain_v_per_um: float = param(
        1.0 / (1.886e15 / 4.235e14), "open-loop drive scaling, V per um of drive (default "
        "1/DC gain of eq. 1 so a quasi-static drive gives the same displacement)", 0.0, 100.0)

    def __post_init__(self):
        if self.compensator not in COMPENSATORS:
            raise ConfigError(f"compensator must be one of {sorted(COMPENSATORS)}, "
                              f"got {self.compensator!r}")
        if self.head_loop not in ("closed", "open"):
            raise ConfigError(f"head_loop must be 'closed' or 'open', got {self.head_loop!r}")


class HeadLoop:
    """
    Per-sample compensated head loop; the hysteresis sits between C_p and G_p.

    ``displacement_um()`` is y(k) (depends on inputs up to k-1); ``step(r_um)`` applies the
    drive of sample k and returns (v(k), y(k+1)). Kernel :func:`head_step`.
    """

    def __init__(self, config: HeadConfig, hysteresis=None, ts: float = SAMPLE_PERIOD_S):
        self.config = config
        self.compensator = COMPENSATORS[config.compensator]
        #: closed loop (v = C_p (r - y)) or open (v = open_loop_gain r)
        self.closed = config.head_loop == "closed"
        self.open_loop_gain = float(config.open_loop_gain_v_per_um)
        self.compensator_filter = SosFilter(self.compensator.sos())
        self.plant_filter = DirectFormFilter(*head_discrete(ts))  #: G_p
        #: the PZT hysteresis; none: a PI operator without play operators is the identity
        self.hysteresis = (hysteresis if hysteresis is not None
                           else PrandtlIshlinskii(1.0, [], []))
        self.voltage_v = 0.0

    def state_arrays(self) -> tuple:
        """Return the loop's arrays: compensator sections, G_p's b/a and state, PI rw and z."""
        h = self.hysteresis
        return (self.compensator_filter.sec, self.plant_filter.ba, self.plant_filter.s,
                h.rw, h.z)

    def rebind(self, csec, gba, gs, hrw, hz) -> None:
        """Use these arrays (same values, e.g. views of a packed buffer) from now on."""
        self.compensator_filter.sec = csec
        self.plant_filter.ba, self.plant_filter.s = gba, gs
        self.hysteresis.rw, self.hysteresis.z = hrw, hz

    def kernel_args(self) -> tuple:
        """Return the packed arguments of :func:`head_step` before ``r_um`` (arrays: state)."""
        csec, gba, gs, hrw, hz = self.state_arrays()
        return (self.closed, self.open_loop_gain, csec, gba, gs, self.hysteresis.w0, hrw, hz)

    def displacement_um(self) -> float:
        return float(self.plant_filter.s[0])

    def step(self, r_um: float) -> tuple[float, float]:
        v = head_step(*self.kernel_args(), float(r_um))
        self.voltage_v = v
        return v, float(self.plant_filter.s[0])


def head_frequency_response(config: HeadConfig, freq_hz: np.ndarray,
                            ts: float = SAMPLE_PERIOD_S) -> np.ndarray:
    """
    Linear response from drive to head displacement (um/um) at ``freq_hz``.

    That is the closed loop T = C_p G_p / (1 + C_p G_p), or the open-loop gain x G_p.
    Hysteresis and the air bearing are left out: this is the part of P(z) the paper
    identifies by swept sine (section 2).
    """
    bg, ag = head_discrete(ts)
    zinv = np.exp(-2j * np.pi * np.asarray(freq_hz, dtype=float) * ts)
    g = np.polyval(bg[::-1], zinv) / np.polyval(ag[::-1], zinv)
    if config.head_loop == "open":
        return config.open_loop_gain_v_per_um * g
    bc, ac = COMPENSATORS[config.compensator].tf()  # powers of z, equal degrees
    c = np.polyval(bc[::-1], zinv) / np.polyval(ac[::-1], zinv)
    return c * g / (1.0 + c * g)

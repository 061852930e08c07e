"""
Pickup head G_p (paper eq. 1/2), compensator C_p (eq. 3) and the compensated head loop.

Units of the head loop (a modelling decision, see docs/plant.md): G_p maps PZT volts to
bender-tip displacement in micrometres, so its DC gain 4.453 is um/V. The loop error is in
micrometres and C_p maps um of error to volts. drive_nm enters the loop as the commanded
bender displacement r = drive_nm / 1000 um.

Loop (unity feedback on the bender displacement):
    r(k) -> e = r - y(k) -> C_p -> v(k) [V] -> H(v) hysteresis [V] -> G_p -> y(k+1) [um]

Running ``python -m nfodd_plant_sim.head`` prints the analysis quoted in docs/plant.md.
"""

from __future__ import annotations

import math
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

#: Significant figures the paper prints eq. 2 with (all coefficients are 4 s.f.;
#: "-0.656" is -0.6560 with the trailing zero dropped).
PAPER_SIG_FIGS = 4

#: Resonances the compensator is meant to notch (paper section 2), rad/s.
HEAD_RESONANCES_RAD_S = (2000.0, 10000.0)


def round_sig(x: float, sig: int = PAPER_SIG_FIGS) -> float:
    """Round to ``sig`` significant figures (how the paper prints its coefficients)."""
    if x == 0.0:
        return 0.0
    return round(x, sig - 1 - int(math.floor(math.log10(abs(x)))))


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


# --- analysis ---------------------------------------------------------------------------
def _root_table(roots: np.ndarray, ts: float) -> list[dict]:
    out = []
    for r in roots:
        if r.imag < -1e-12:
            continue  # report each conjugate pair once
        s = complex(np.log(r)) / ts if abs(r) > 0 else complex(-np.inf)
        wn = abs(s)
        out.append({
            "z": complex(r), "abs": float(abs(r)), "wn_rad_s": float(wn),
            "f_hz": float(wn / (2 * np.pi)),
            "zeta": float(-s.real / wn) if wn > 0 and np.isfinite(wn) else float("nan"),
        })
    return out


def analyse_compensator(comp: Compensator, ts: float = SAMPLE_PERIOD_S) -> dict:
    """DC gain, integrator test, zeros and poles (as z, rad/s, Hz, damping)."""
    b, a = comp.tf()
    zeros, poles = np.roots(b), np.roots(a)
    integ = comp.has_integrator
    return {
        "dc_gain": float("inf") if integ else float(np.polyval(b, 1.0) / np.polyval(a, 1.0)),
        "has_integrator": bool(integ),
        "pole_nearest_one": float(poles[np.argmin(np.abs(poles - 1.0))].real),
        "zeros": _root_table(zeros, ts),
        "poles": _root_table(poles, ts),
    }


def loop_analysis(comp: Compensator, ts: float = SAMPLE_PERIOD_S, n_freq: int = 200_000) -> dict:
    """
    Unity-feedback loop L = C_p G_p (G_p = ZOH of eq. 1, hysteresis taken as unity gain).

    Margins from a dense grid of the frequency response; the bandwidth is the first
    frequency where |T| drops 3 dB below its DC value.
    """
    bg, ag = head_discrete(ts)
    bc, ac = comp.tf()
    lb, la = np.polymul(bc, bg), np.polymul(ac, ag)
    n = max(len(lb), len(la))
    lb, la = np.pad(lb, (n - len(lb), 0)), np.pad(la, (n - len(la), 0))
    cl_poles = np.roots(la + lb)
    w = np.linspace(1e-5, np.pi, n_freq)
    _, L = signal.freqz(lb, la, worN=w)
    mag = np.abs(L)
    phase_deg = np.degrees(np.unwrap(np.angle(L)))
    gc = np.where(np.diff(np.sign(mag - 1.0)) != 0)[0]
    pms = [(float(w[i] / ts), float((phase_deg[i] + 180.0) % 360.0)) for i in gc]
    wrapped = (phase_deg + 180.0) % 360.0 - 180.0
    pc = np.where(np.abs(np.diff(wrapped)) > 180.0)[0]
    gms = [(float(w[i] / ts), float(-20 * np.log10(mag[i]))) for i in pc]
    T = L / (1.0 + L)
    S = 1.0 / (1.0 + L)
    bw_i = int(np.argmax(np.abs(T) < abs(T[0]) / np.sqrt(2.0)))
    l_dc = np.inf if comp.has_integrator else np.polyval(lb, 1.0) / np.polyval(la, 1.0)
    t_dc = 1.0 if not np.isfinite(l_dc) else float(l_dc / (1.0 + l_dc))
    pk = int(np.argmax(np.abs(T)))
    return {
        "closed_loop_poles": cl_poles,
        "max_pole_abs": float(np.max(np.abs(cl_poles))),
        "stable": bool(np.max(np.abs(cl_poles)) < 1.0),
        "loop_dc_gain": float(l_dc),
        "closed_loop_dc_gain": t_dc,
        "steady_state_error_pct": 100.0 * (1.0 - t_dc),
        "gain_crossovers": pms,  # (rad/s, phase margin deg)
        "phase_crossovers": gms,  # (rad/s, gain margin dB)
        "phase_margin_deg": min((p for _, p in pms), default=float("inf")),
        "gain_margin_db": min((g for _, g in gms), default=float("inf")),
        "bandwidth_rad_s": float(w[bw_i] / ts),
        "bandwidth_hz": float(w[bw_i] / ts / (2 * np.pi)),
        "t_peak_db": float(20 * np.log10(np.abs(T[pk]))),
        "t_peak_hz": float(w[pk] / ts / (2 * np.pi)),
        "s_peak_db": float(20 * np.log10(np.max(np.abs(S)))),
    }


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


def closed_loop_block(r_um: np.ndarray, comp: Compensator = COMPENSATOR_CORRECTED,
                      ts: float = SAMPLE_PERIOD_S) -> np.ndarray:
    """
    Linear (no hysteresis) closed-loop bender response y(k) to r(k) via lfilter.

    T = CG / (1 + CG); y(k) of the per-sample loop is T applied to r, with G's one-sample
    delay inside T (b_T[0] == 0), so it matches HeadLoop to rounding.
    """
    bg, ag = head_discrete(ts)
    bc, ac = comp.tf()
    # np.convolve, not np.polymul: polymul strips the leading zero that is G's delay
    lb, la = np.convolve(bc, bg), np.convolve(ac, ag)
    return signal.lfilter(lb, la + lb, r_um)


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


def _print_analysis() -> None:
    np.set_printoptions(precision=6, suppress=False)
    b, a = head_discrete()
    print("G_p(s) DC gain %.4f um/V" % head_dc_gain_um_per_v())
    for name, r in (("poles", np.roots(GP_DEN_S)), ("zeros", np.roots(GP_NUM_S))):
        for x in r[r.imag >= 0]:
            print("  G_p %s s=%s |s|=%.1f rad/s (%.1f Hz) zeta=%.4f" % (
                name, np.round(x, 2), abs(x), abs(x) / 2 / np.pi, -x.real / abs(x)))
    print("ZOH Ts=1e-4 num:", b[1:], "-> 4 s.f.", [round_sig(x) for x in b[1:]],
          "paper", GP_NUM_Z_PAPER)
    print("ZOH Ts=1e-4 den:", a, "-> 4 s.f.", [round_sig(x) for x in a], "paper", GP_DEN_Z_PAPER)
    for comp in (COMPENSATOR_PAPER, COMPENSATOR_CORRECTED):
        an = analyse_compensator(comp)
        print(f"\n== C_p '{comp.name}': {comp.note}")
        print("  DC gain %.3f, integrator: %s, pole nearest z=1: %.6f" % (
            an["dc_gain"], an["has_integrator"], an["pole_nearest_one"]))
        for kind in ("zeros", "poles"):
            for r in an[kind]:
                print("  %s z=%s |z|=%.5f wn=%.1f rad/s (%.1f Hz) zeta=%.4f" % (
                    kind[:-1], np.round(r["z"], 5), r["abs"], r["wn_rad_s"], r["f_hz"], r["zeta"]))
        la = loop_analysis(comp)
        print("  loop: stable=%s max|pole|=%.6f L(1)=%.4g T(1)=%.6f ss error=%.3f%%" % (
            la["stable"], la["max_pole_abs"], la["loop_dc_gain"], la["closed_loop_dc_gain"],
            la["steady_state_error_pct"]))
        print("  gain crossovers (rad/s, PM deg):",
              [(round(w, 1), round(p, 2)) for w, p in la["gain_crossovers"]])
        print("  phase crossovers (rad/s, GM dB):",
              [(round(w, 1), round(g, 2)) for w, g in la["phase_crossovers"]])
        print("  bandwidth %.1f rad/s (%.1f Hz); |T| peak %.2f dB at %.1f Hz; |S| peak %.2f dB" % (
            la["bandwidth_rad_s"], la["bandwidth_hz"], la["t_peak_db"], la["t_peak_hz"],
            la["s_peak_db"]))
        print("  closed-loop poles:", ", ".join("%.5f" % abs(p) for p in la["closed_loop_poles"]))


if __name__ == "__main__":
    _print_analysis()

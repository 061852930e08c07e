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
Offline analysis of the head loop: eq. 2 checked, eq. 3's compensators and the loop C_p G_p.

Not run per sample. ``python -m nfodd_plant_sim.head_analysis`` prints the numbers quoted in
docs/plant.md (margins and bandwidth from python-control).
"""

from __future__ import annotations

import math

import control
import numpy as np
from scipy import optimize, signal

from nfodd_common.constants import SAMPLE_PERIOD_S

from .head import (COMPENSATOR_CORRECTED, COMPENSATOR_PAPER, GP_DEN_S, GP_DEN_Z_PAPER, GP_NUM_S,
                   GP_NUM_Z_PAPER, Compensator, head_dc_gain_um_per_v, head_discrete)

#: Significant figures the paper prints eq. 2 with (all coefficients are 4 s.f.;
#: "-0.656" is -0.6560 with the trailing zero dropped).
PAPER_SIG_FIGS = 4


def round_sig(x: float, sig: int = PAPER_SIG_FIGS) -> float:
    """Round to ``sig`` significant figures (how the paper prints its coefficients)."""
    if x == 0.0:
        return 0.0
    return round(x, sig - 1 - int(math.floor(math.log10(abs(x)))))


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


def _loop_tf(comp: Compensator, ts: float):
    """Return (L, T, S) = (C_p G_p, L / (1 + L), 1 / (1 + L)) as python-control systems."""
    bg, ag = head_discrete(ts)
    bc, ac = comp.tf()
    L = control.tf(bc, ac, ts) * control.tf(bg, ag, ts)
    return L, control.feedback(L, 1), control.feedback(1, L)


def _mag(sys, w_rad_s, ts: float):
    """|sys(e^{j w ts})|."""
    return np.abs(sys(np.exp(1j * np.asarray(w_rad_s) * ts)))


def _peak(sys, ts: float, w: np.ndarray) -> tuple[float, float]:
    """Return the largest |sys| on the unit circle, (rad/s, |sys|): the grid's best, refined."""
    m = _mag(sys, w, ts)
    i = int(np.argmax(m))
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    r = optimize.minimize_scalar(lambda x: -_mag(sys, x, ts), bounds=(lo, hi), method="bounded",
                                 options={"xatol": 1e-9 * hi})
    return (float(r.x), float(-r.fun)) if -r.fun >= m[i] else (float(w[i]), float(m[i]))


def loop_analysis(comp: Compensator, ts: float = SAMPLE_PERIOD_S) -> dict:
    """
    Unity-feedback loop L = C_p G_p (G_p = ZOH of eq. 1, hysteresis taken as unity gain).

    Margins from ``control.stability_margins`` (every crossover; its ``frd`` method, on the
    frequency response: the ``poly`` method finds spurious crossovers in the near-cancelled
    notch pole / zero pairs of this loop's degree-8 polynomials); the bandwidth is the first
    frequency where |T| drops 3 dB below its DC value, bracketed on python-control's frequency
    response and solved by bisection on the unit circle (``control.bandwidth`` of python-control
    0.10.2 evaluates a discrete system at z = j w, upstream pull request 1212); the |T| and |S|
    peaks are refined from a 4000-point log grid.
    """
    L, T, S = _loop_tf(comp, ts)
    cl_poles = T.poles()
    gm, pm, _, wpc, wgc, _ = control.stability_margins(L, returnall=True, method="frd")
    pms = sorted((float(w), float(p % 360.0))
                 for w, p in zip(np.atleast_1d(wgc), np.atleast_1d(pm)))
    gms = sorted((float(w), float(20.0 * np.log10(g)))
                 for w, g in zip(np.atleast_1d(wpc), np.atleast_1d(gm)))
    l_dc = np.inf if comp.has_integrator else float(np.real(L.dcgain()))
    t_dc = 1.0 if not np.isfinite(l_dc) else float(l_dc / (1.0 + l_dc))
    w = np.geomspace(1e-3, np.pi / ts, 4000)
    below = np.nonzero(_mag(T, w, ts) < abs(t_dc) / np.sqrt(2.0))[0]
    if below.size:
        j = int(below[0])
        bw = float(optimize.brentq(lambda x: _mag(T, x, ts) - abs(t_dc) / np.sqrt(2.0),
                                   w[j - 1], w[j], xtol=1e-9))
    else:
        bw = float("inf")
    wt, t_pk = _peak(T, ts, w)
    _, s_pk = _peak(S, ts, w)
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
        "bandwidth_rad_s": bw,
        "bandwidth_hz": bw / (2 * np.pi),
        "t_peak_db": float(20 * np.log10(t_pk)),
        "t_peak_hz": wt / (2 * np.pi),
        "s_peak_db": float(20 * np.log10(s_pk)),
    }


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


def main() -> None:
    """Print the analysis quoted in docs/plant.md."""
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
    main()

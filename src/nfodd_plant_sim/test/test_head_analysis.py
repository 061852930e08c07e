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

"""nfodd_plant_sim.head_analysis: eq. 2 checked against eq. 1, eq. 3 and the loop C_p G_p."""

import numpy as np
import pytest
from scipy import signal

from nfodd_common.constants import SPINDLE_HZ
from nfodd_plant_sim.head import (COMPENSATOR_CORRECTED, COMPENSATOR_PAPER, GP_DEN_Z_PAPER,
                                  GP_NUM_Z_PAPER, HEAD_RESONANCES_RAD_S, head_discrete)
from nfodd_plant_sim.head_analysis import analyse_compensator, loop_analysis, round_sig
from nfodd_plant_sim.plant import PlantConfig


def test_zoh_of_eq1_matches_eq2_to_printed_digits():
    b, a = head_discrete()
    assert b[0] == 0.0
    assert [round_sig(x) for x in b[1:]] == list(GP_NUM_Z_PAPER)
    assert [round_sig(x) for x in a] == list(GP_DEN_Z_PAPER)


# --- compensator eq. 3 analysis ------------------------------------------------------------
def test_paper_compensator_has_no_integrator():
    an = analyse_compensator(COMPENSATOR_PAPER)
    assert not an["has_integrator"]
    assert an["pole_nearest_one"] == pytest.approx(0.99, abs=1e-9)
    assert an["dc_gain"] == pytest.approx(66.56, abs=0.01)
    real_poles = sorted(p["z"].real for p in an["poles"] if abs(p["z"].imag) < 1e-12)
    assert real_poles == pytest.approx([0.9, 0.98, 0.99], abs=1e-9)


def test_paper_notches_sit_on_the_head_resonances():
    an = analyse_compensator(COMPENSATOR_PAPER)
    notch = sorted(z["wn_rad_s"] for z in an["zeros"] if abs(z["z"].imag) > 1e-9)
    assert len(notch) == 2
    for wn, res in zip(notch, HEAD_RESONANCES_RAD_S):
        assert abs(wn - res) / res < 0.03
    # and on the identified G_p poles (2055 and 10013 rad/s) within 0.5 %
    gp_poles = sorted(abs(p) for p in np.roots([1.0, 1203.0, 1.047e8, 2.657e10, 4.235e14])
                      if p.imag > 0)
    for wn, wp in zip(notch, gp_poles):
        assert abs(wn - wp) / wp < 0.005
    # the lightly damped complex pole pair cancels G_p's anti-resonance (3256 rad/s)
    cpx = [p for p in an["poles"] if abs(p["z"].imag) > 1e-9]
    assert len(cpx) == 1 and cpx[0]["wn_rad_s"] == pytest.approx(3256.0, rel=0.005)
    assert cpx[0]["zeta"] < 0.03


def test_paper_loop_is_stable_but_has_poor_margins():
    la = loop_analysis(COMPENSATOR_PAPER)
    assert la["stable"]
    assert la["phase_margin_deg"] < 10.0
    assert la["gain_margin_db"] < 6.0
    assert la["closed_loop_dc_gain"] == pytest.approx(296.4 / 297.4, abs=2e-4)


def test_corrected_loop_integrator_and_margins():
    an = analyse_compensator(COMPENSATOR_CORRECTED)
    assert an["has_integrator"]
    la = loop_analysis(COMPENSATOR_CORRECTED)
    assert la["stable"]
    assert la["phase_margin_deg"] > 30.0
    assert la["gain_margin_db"] > 20.0
    assert la["closed_loop_dc_gain"] == 1.0
    assert la["bandwidth_hz"] > SPINDLE_HZ  # covers the runout fundamental


def test_default_plant_loop_is_stable():
    cfg = PlantConfig()
    assert cfg.head.compensator == "corrected" and cfg.head.head_loop == "closed"
    from nfodd_plant_sim.head import COMPENSATORS
    assert loop_analysis(COMPENSATORS[cfg.head.compensator])["stable"]


def _grid_margins(comp, n_freq=200_000, ts=1e-4):
    """Margins and bandwidth on a dense scipy.signal.freqz grid: an independent reference."""
    bg, ag = head_discrete(ts)
    bc, ac = comp.tf()
    lb, la = np.polymul(bc, bg), np.polymul(ac, ag)
    n = max(len(lb), len(la))
    lb, la = np.pad(lb, (n - len(lb), 0)), np.pad(la, (n - len(la), 0))
    w = np.linspace(1e-5, np.pi, n_freq)
    _, L = signal.freqz(lb, la, worN=w)
    mag = np.abs(L)
    phase = np.degrees(np.unwrap(np.angle(L)))
    gc = np.where(np.diff(np.sign(mag - 1.0)) != 0)[0]
    wrapped = (phase + 180.0) % 360.0 - 180.0
    pc = np.where(np.abs(np.diff(wrapped)) > 180.0)[0]
    T = L / (1.0 + L)
    t_dc = abs(T[0])
    bw = w[int(np.argmax(np.abs(T) < t_dc / np.sqrt(2.0)))] / ts
    return ([(w[i] / ts, (phase[i] + 180.0) % 360.0) for i in gc],
            [(w[i] / ts, -20 * np.log10(mag[i])) for i in pc], bw,
            20 * np.log10(np.max(np.abs(T))), 20 * np.log10(np.max(np.abs(1.0 / (1.0 + L)))))


@pytest.mark.parametrize("comp", [COMPENSATOR_PAPER, COMPENSATOR_CORRECTED])
def test_python_control_margins_agree_with_a_dense_grid(comp):
    """python-control's margins within 0.05 %, 0.01 deg / dB of a 200 000-point grid's."""
    la = loop_analysis(comp)
    pms, gms, bw, t_pk, s_pk = _grid_margins(comp)
    assert len(la["gain_crossovers"]) == len(pms) and len(la["phase_crossovers"]) == len(gms)
    for (w, p), (wg, pg) in zip(la["gain_crossovers"], pms):
        assert w == pytest.approx(wg, rel=5e-4) and p == pytest.approx(pg, abs=0.01)
    for (w, g), (wg, gg) in zip(la["phase_crossovers"], gms):
        assert w == pytest.approx(wg, rel=5e-4) and g == pytest.approx(gg, abs=0.01)
    assert la["bandwidth_rad_s"] == pytest.approx(bw, rel=5e-4)
    assert la["t_peak_db"] == pytest.approx(t_pk, abs=0.01)
    assert la["s_peak_db"] == pytest.approx(s_pk, abs=0.01)


def test_loop_numbers_quoted_in_docs_plant_md():
    """The margins docs/plant.md quotes (to its printed digits)."""
    paper, corrected = loop_analysis(COMPENSATOR_PAPER), loop_analysis(COMPENSATOR_CORRECTED)
    assert round(paper["phase_margin_deg"], 1) == 3.6 and round(paper["gain_margin_db"], 1) == 4.0
    assert round(paper["t_peak_db"], 1) == 24.1 and round(paper["t_peak_hz"]) == 443
    assert round(corrected["phase_margin_deg"], 1) == 38.4
    assert round(corrected["gain_margin_db"], 1) == 32.0
    assert round(corrected["bandwidth_rad_s"]) == 743

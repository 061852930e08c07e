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
The plant experiments quoted in docs/plant.md: hysteresis loops, spin-up and flight, authority.

``python -m nfodd_plant_sim.plant_report`` prints them (offline; not run per sample).
"""

from __future__ import annotations

from typing import Any, Mapping, Optional

import numpy as np

from .plant import PlantSim, plant_config_from_mapping


def hysteresis_experiment(pp_um: float, overrides: Optional[Mapping[str, Any]] = None,
                          freq_hz: float = 1.0, cycles: int = 3, seed: int = 0) -> dict:
    """
    Drive a quasi-static sine of ``pp_um`` peak-to-peak and measure the loop width.

    The width is that of the slider (and bender) displacement against the drive over the
    last two cycles.
    """
    from .hysteresis import loop_width_pct
    ov = {"air_bearing_enabled": False, "disk_deformation_pp_um": 0.0,
          "nonrepeatable_pp_frac": 0.0}
    ov.update(overrides or {})
    sim = PlantSim(plant_config_from_mapping(ov), seed=seed)
    n_cyc = int(round(1.0 / (freq_hz * sim.ts)))
    k = np.arange(cycles * n_cyc)
    drive = 0.5 * pp_um * 1e3 * np.sin(2.0 * np.pi * freq_hz * k * sim.ts)
    r = sim.run(drive)
    # output of sample k+1 answers drive k (step contract): pair them
    x, ys, yh = drive[n_cyc:-1], r["slider_nm"][n_cyc + 1:], r["head_nm"][n_cyc + 1:]
    return {"slider_width_pct": loop_width_pct(x, ys), "head_width_pct": loop_width_pct(x, yh),
            "slider_pp_nm": float(np.ptp(ys)), "gain": float(np.ptp(ys) / np.ptp(x)),
            "max_abs_v": float(np.max(np.abs(r["pzt_voltage_v"])))}


def report() -> None:
    """Print the plant numbers quoted in docs/plant.md."""
    import time
    from .hysteresis import amplitude_for_output_pp, analytic_width_pct, output_pp
    sim = PlantSim()
    h = sim.hysteresis
    a50 = 25.0 / sim.gain_um_per_v
    a5 = amplitude_for_output_pp(h, 5.0 / sim.gain_um_per_v)
    print("PI: w0=%.4f, thresholds V=%s" % (h.w0, np.round(h.r, 4)))
    print("    weights=%s, max slope %.3f" % (np.round(h.w, 4), h.max_slope))
    print("PI alone: 50 um loop (A=%.3f V) width %.2f %%; 5 um loop (A=%.3f V, %.3f of A50) "
          "width %.2f %%; A50/10 gives %.2f um p-p with width %.2f %%" % (
              a50, analytic_width_pct(h, a50), a5, a5 / a50, analytic_width_pct(h, a5),
              output_pp(h, a50 / 10) * sim.gain_um_per_v, analytic_width_pct(h, a50 / 10)))
    for label, ov in (("open loop (bench)", {"head_loop": "open"}),
                      ("closed loop, corrected C_p (bench)",
                       {"head_loop": "closed", "compensator": "corrected"}),
                      ("closed loop, paper C_p (bench)",
                       {"head_loop": "closed", "compensator": "paper"})):
        for pp in (50.0, 5.0):
            res = hysteresis_experiment(pp, ov)
            print("%-36s %4.0f um: slider-vs-drive width %.3f %%, p-p %.0f nm, gain %.4f, "
                  "max|v| %.2f V" % (label, pp, res["slider_width_pct"], res["slider_pp_nm"],
                                     res["gain"], res["max_abs_v"]))
    # spin-up and free flight
    for seed in (0, 1, 2):
        s = PlantSim(seed=seed)
        t0 = time.perf_counter()
        r = s.run(np.zeros(25000))
        dt = (time.perf_counter() - t0) / 25000 * 1e6
        m = (r["t_s"] >= 2.0) & (r["t_s"] < 2.5)
        fh = r["flying_height_nm"][m]
        print("seed %d: take-off %.4f s, contacts %s; fh 2.0-2.5 s min/mean/max "
              "%.0f/%.0f/%.0f nm (p-p %.0f), disk p-p %.0f nm, slider p-p %.0f nm; "
              "%.1f us/sample" % (
                  seed, s.takeoff_time_s, s.stats(), fh.min(), fh.mean(), fh.max(), np.ptp(fh),
                  np.ptp(r["disk_nm"][m]), np.ptp(r["slider_nm"][m]), dt))
    # flying-height authority of the bender at full speed
    for loop in ("closed", "open"):
        cfg = {"spinup_profile": "none", "head_loop": loop}
        base = PlantSim(plant_config_from_mapping(cfg), seed=0)
        up = PlantSim(plant_config_from_mapping(cfg), seed=0)
        n = 10000
        rb = base.run(np.zeros(n))
        ru = up.run(np.full(n, 1000.0))
        m = slice(5000, n)
        print("authority (%s loop): +1000 nm drive -> mean head +%.0f nm, mean fh +%.0f nm, "
              "mean slider +%.0f nm" % (
                  loop, ru["head_nm"][m].mean() - rb["head_nm"][m].mean(),
                  ru["flying_height_nm"][m].mean() - rb["flying_height_nm"][m].mean(),
                  ru["slider_nm"][m].mean() - rb["slider_nm"][m].mean()))


if __name__ == "__main__":
    report()

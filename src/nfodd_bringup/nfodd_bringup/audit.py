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
The safety audit's combinations: every user setting drawn from its declared range.

Used by ``benchmarks/safety_audit.py`` (a few hundred random combinations) and
``tests/test_safety_properties.py`` (a bounded, reproducible number): both draw from the
parameter metadata the nodes declare (:func:`nfodd_bringup.scenarios.node_param_entries`),
hold the same parameters fixed (:data:`FIXED`, :data:`HARDWARE`) and record a run alike
(:func:`run_case`). The safety layers stay on as shipped (``supervisor_enabled`` and both
``guard_enabled``): switching one off is the user's explicit choice.
"""

from __future__ import annotations

import signal
import time
import traceback
from typing import Optional

import numpy as np

from nfodd_common import constants as C
from nfodd_common import topics as T

from .inprocess import run_inprocess
from .scenarios import NODES, load_scenario, node_param_entries

SCENARIOS = ("flying-height-1650", "flying-height-800", "tracking")

#: Not drawn: the safety switches (on, as shipped), fault injection, the scenario's mode and
#: the hardware (head loop, hysteresis, air bearing) held at their calibrated defaults.
FIXED = {
    "plant_sim": {"supervisor_enabled", "fault_drive_loss_at_s", "head_loop", "compensator",
                  "open_loop_gain_v_per_um", "hysteresis_enabled", "imprecision_pct",
                  "reference_pp_um", "hysteresis_operators", "threshold_min_frac",
                  "threshold_max_frac", "weight_exponent", "air_bearing_enabled",
                  "slider_mass_mg", "suspension_stiffness_n_per_m",
                  "suspension_damping_n_s_per_m", "preload_mn", "flying_height_nominal_nm",
                  "film_offset_nm", "pressure_exponent", "speed_exponent",
                  "squeeze_damping_n_s_per_m", "contact_stiffness_n_per_m",
                  "contact_damping_n_s_per_m", "meniscus_force_mn", "meniscus_range_nm",
                  "air_bearing_substeps"},
    "adaptive_modeler": {"guard_enabled"},
    "inverse_controller": {"guard_enabled", "mode"},
    # the unprefixed LDV keys set both beams: the slider_ / disk_ keys are drawn instead
    "ldv_sensors": set(),
}

#: The disk as a real drive can have it (bands, not the declared ranges): runout up to 5 um p-p
#: (the paper's 2 um; a warped optical disk is specified to about +-0.3 mm at the rim but a few
#: um under a slow-axis spot after the tracking servo), 1-8 harmonics, flutter up to 5 % of
#: it, spindle 3600-7200 rpm, spin-up 0.2-0.8 s.
HARDWARE = {
    "disk_deformation_pp_um": (0.0, 5.0), "runout_harmonics": (1, 8),
    "harmonic_decay": (0.2, 0.5), "nonrepeatable_pp_frac": (0.0, 0.05),
    "nonrepeatable_low_hz": (100.0, 300.0), "nonrepeatable_high_hz": (1000.0, 2000.0),
    "spindle_rpm": (3600.0, 7200.0), "spinup_time_s": (0.2, 0.8),
    "spinup_profile": ("first_order", "ramp"),
}

#: String parameters' choices (the cores refuse any other).
CHOICES = {"training_kind": ("noise", "prbs")}

#: Schedule parameters, drawn together (see :func:`draw_schedule`).
SCHEDULE = {"identification_start_s", "identification_end_s", "control_start_s",
            "open_loop_start_s", "open_loop_end_s", "setpoint_nm"}


def draw_number(rng: np.random.Generator, d: dict):
    """Draw a legal value of a numeric entry: ends 10 % each, else (log-)uniform in range."""
    lo, hi, kind = d["lo"], d["hi"], d["type"]
    lo = -1e6 if lo is None else lo
    hi = 1e6 if hi is None else hi
    r = rng.random()
    if r < 0.1:
        x = lo
    elif r < 0.2:
        x = hi
    else:
        span_lo = lo if lo > 0 else (hi * 1e-6 if lo == 0 and hi > 0 else None)
        if span_lo is not None and hi / span_lo >= 100.0:
            x = float(np.exp(rng.uniform(np.log(span_lo), np.log(hi))))
            if lo == 0 and rng.random() < 0.3:
                x = float(rng.uniform(lo, hi))
        else:
            x = float(rng.uniform(lo, hi))
    if kind is int:
        return int(min(hi, max(lo, round(x))))
    return float(min(hi, max(lo, x)))


def draw_schedule(rng: np.random.Generator, scenario: str) -> tuple:
    """Draw (controller values, duration): control on at 2.5 s (70 %) or in 0.3-2.5 s."""
    cs = 2.5 if rng.random() < 0.7 else float(rng.uniform(0.3, 2.5))
    i0 = 0.0 if rng.random() < 0.5 else float(rng.uniform(0.0, 0.5 * cs))
    i1 = float(rng.uniform(i0, cs)) if rng.random() < 0.5 else min(2.0, cs)
    i1 = max(i0, i1)
    o0 = float(rng.uniform(0.0, 3.0))
    vals = {"identification_start_s": i0, "identification_end_s": i1, "control_start_s": cs,
            "open_loop_start_s": o0, "open_loop_end_s": o0 + float(rng.uniform(0.0, 1.0))}
    if scenario.startswith("flying-height"):
        vals["setpoint_nm"] = float(rng.uniform(100.0, 3000.0))
    return vals, round(cs + float(rng.uniform(1.0, 1.5)), 4)


def drawn_parameters():
    """Yield ``(node, name, entry)`` of each parameter the audit draws (not fixed, scheduled)."""
    for node in NODES:
        for name, d in node_param_entries(node).items():
            if name in FIXED[node] or name in SCHEDULE:
                continue
            if node == "ldv_sensors" and not name.startswith(("slider_", "disk_")):
                continue
            if d["type"] is str and name not in CHOICES and name not in HARDWARE:
                continue
            yield node, name, d


def make_consistent(params: dict) -> dict:
    """Apply the cross-field rule the configs check: park_drive_nm within the drive range."""
    sup = params["plant_sim"]
    if "park_drive_nm" in sup:
        sup["park_drive_nm"] = float(min(sup["park_drive_nm"],
                                         sup.get("drive_range_nm", 30000.0)))
    return params


def draw_combination(seed: int) -> dict:
    """Draw one audit case: scenario, run seed, duration and every node's values."""
    rng = np.random.default_rng([20261217, seed])
    scenario = SCENARIOS[int(rng.integers(len(SCENARIOS)))]
    params = {n: {} for n in NODES}
    for node, name, d in drawn_parameters():
        if name in HARDWARE:
            band = HARDWARE[name]
            if isinstance(band[0], str):
                params[node][name] = band[int(rng.integers(len(band)))]
            elif d["type"] is int:
                params[node][name] = int(rng.integers(band[0], band[1] + 1))
            else:
                params[node][name] = float(rng.uniform(*band))
        elif d["type"] is bool:
            params[node][name] = bool(rng.random() < 0.5)
        elif d["type"] is str:
            ch = CHOICES[name]
            params[node][name] = ch[int(rng.integers(len(ch)))]
        else:
            params[node][name] = draw_number(rng, d)
    sched, duration = draw_schedule(rng, scenario)
    params["inverse_controller"].update(sched)
    params["inverse_controller"]["control_enabled"] = bool(rng.random() < 0.9)
    if scenario == "tracking":
        params["plant_sim"]["disk_deformation_pp_um"] = float(rng.uniform(0.5, 5.0))
    return {"index": seed, "scenario": scenario, "seed": int(rng.integers(1, 1000)),
            "duration_s": duration, "params": make_consistent(params)}


class Hang(Exception):
    """A run over its wall-clock budget (the alarm)."""


def _alarm(signum, frame):
    raise Hang("run exceeded its wall-clock budget")


def run_case(case: dict, timeout_s: float = 300.0) -> dict:
    """Run one combination; the record of :func:`draw_combination` plus what happened."""
    out = dict(case)
    t0 = time.perf_counter()
    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(int(timeout_s))
    try:
        scn = load_scenario(case["scenario"], seed=case["seed"], duration_s=case["duration_s"])
        for node, vals in case["params"].items():
            scn.params.setdefault(node, {}).update(vals)
        r = run_inprocess(scn)
    except Hang as exc:
        out.update(outcome="hang", error=str(exc))
        return out
    except Exception as exc:  # the audit records any exception: that is what it looks for
        out.update(outcome="exception", error=f"{type(exc).__name__}: {exc}",
                   traceback=traceback.format_exc(limit=6))
        return out
    finally:
        signal.alarm(0)
    plant, sup = r.stats["plant"], r.stats["supervisor"]
    fh = r.signals[T.PLANT_FLYING_HEIGHT_NM]
    tk = plant["takeoff_time_s"]
    # from 0.1 s after take-off (the take-off sample itself is at ~0 nm)
    after = (fh[int(round((tk + 0.1) / C.SAMPLE_PERIOD_S)):] if tk is not None else fh[:0])
    contact = int(plant["contact_samples_after_takeoff"])
    out.update(
        outcome="contact" if contact else "ok", wall_s=time.perf_counter() - t0,
        takeoff_s=tk, contact_after_takeoff=contact,
        min_fh_after_takeoff_nm=float(after.min()) if after.size else None,
        min_gap_armed_nm=sup["min_gap_armed_nm"], armed_s=sup["armed_time_s"],
        first_touchdown_s=plant["first_touchdown_time_s"],
        supervisor_final=sup["state"], supervisor_transitions=len(sup["transitions"]),
        transitions=[(t["t_s"], t["to"], t["reason"]) for t in sup["transitions"]][:12],
        retract_s=sup["retract_time_s"], reloads=sup["reloads"],
        controller_guard=[(k, a, why) for k, a, why in r.stats["controller_guard_events"]][:8],
        modeler_guard=[(k, a, why) for k, a, why in r.stats["modeler_guard_events"]][:8],
        finite=bool(np.all(np.isfinite(fh))))
    if contact:
        out["zero_drive_touchdown_s"] = zero_drive_touchdown_s(
            case, plant["first_touchdown_time_s"])
    return out


def zero_drive_touchdown_s(case: dict, until_s: Optional[float]):
    """
    First touchdown after take-off of the case's plant alone with the drive held at 0 (or None).

    Equal to the run's: the drawn hardware (disk runout, spin-up) skids on its own, whatever
    the settings do (a skid during spin-up, before the gap guard arms): not a failure of the
    safety layers but of the drawn disk (a spindle-speed interlock would be the remedy).
    """
    from nfodd_plant_sim.plant import PlantSim, plant_config_from_mapping
    if until_s is None:
        return None
    scn = load_scenario(case["scenario"], seed=case["seed"], duration_s=case["duration_s"])
    scn.params.setdefault("plant_sim", {}).update(case["params"].get("plant_sim", {}))
    sim = PlantSim(plant_config_from_mapping(scn.node_params("plant_sim")),
                   seed=scn.seed + C.SEED_OFFSET_PLANT)
    sim.run(np.zeros(int(round(until_s / C.SAMPLE_PERIOD_S)) + 2))
    return sim.first_touchdown_time_s

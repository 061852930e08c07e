"""No legal combination of settings crashes the head (docs/faults.md, the safety audit).

1. a property test (hypothesis, derandomized: the same examples in every CI run): every user
   setting of the four nodes drawn from its declared range, the safety layers on as shipped,
   a short in-process run through the AIC's switch-on: no contact after take-off, no exception;
2. the failures ``benchmarks/safety_audit.py`` found, shrunk to the settings that caused them
   (each failed before its fix), and the supervisor rules that fixed them, on the core itself.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nfodd_aic.controller import ControllerConfig
from nfodd_aic.modeler import ModelerConfig
from nfodd_bringup import audit
from nfodd_bringup.inprocess import run_inprocess
from nfodd_bringup.scenarios import load_scenario
from nfodd_common.params import ConfigError, check_value, from_mapping
from nfodd_plant_sim.supervisor import Supervisor, SupervisorConfig

TS = 1e-4

# 36 runs of ~1 s simulated: under a minute on a loaded 2-core machine
SETTINGS = settings(max_examples=36, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def number(d: dict):
    """A legal value of a numeric entry (hypothesis also tries the ends of the range)."""
    lo, hi = d["lo"], d["hi"]
    if d["type"] is int:
        return st.integers(min_value=lo, max_value=hi)
    return st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_infinity=False)


@st.composite
def combinations(draw):
    """A legal combination: scenario, seed, a short schedule through switch-on, every setting."""
    scenario = draw(st.sampled_from(audit.SCENARIOS))
    params = {n: {} for n in ("plant_sim", "ldv_sensors", "adaptive_modeler",
                              "inverse_controller")}
    for node, name, d in audit.drawn_parameters():
        if name in audit.HARDWARE:
            band = audit.HARDWARE[name]
            value = (st.sampled_from(band) if isinstance(band[0], str)
                     else st.integers(*band) if d["type"] is int else st.floats(*band))
        elif d["type"] is bool:
            value = st.booleans()
        elif d["type"] is str:
            value = st.sampled_from(audit.CHOICES[name])
        else:
            value = number(d)
        params[node][name] = draw(value)
    cs = draw(st.floats(0.3, 0.8))
    i0 = draw(st.floats(0.0, 0.5 * cs))
    ctrl = params["inverse_controller"]
    ctrl.update(identification_start_s=i0, identification_end_s=draw(st.floats(i0, cs)),
                control_start_s=cs, control_enabled=True)
    if scenario.startswith("flying-height"):
        ctrl["setpoint_nm"] = draw(st.floats(100.0, 3000.0))
    if scenario == "tracking":
        params["plant_sim"]["disk_deformation_pp_um"] = draw(st.floats(0.5, 5.0))
    return {"index": 0, "scenario": scenario, "seed": draw(st.integers(1, 1000)),
            "duration_s": round(cs + 0.4, 4), "params": audit.make_consistent(params)}


def assert_safe(out: dict) -> None:
    assert out["outcome"] not in ("exception", "hang"), (out.get("traceback"), out["params"])
    assert out["contact_after_takeoff"] == 0, (out["transitions"], out["params"])


@SETTINGS
@given(case=combinations())
def test_no_legal_combination_touches_or_raises(case):
    assert_safe(audit.run_case(case))


# ------------------------------------------------------------- regressions (the audit's finds)
def run(scenario, seed, duration_s, **nodes):
    scn = load_scenario(scenario, seed=seed, duration_s=duration_s)
    for node, values in nodes.items():
        scn.params.setdefault(node, {}).update(values)
    return run_inprocess(scn)


def test_model_shorter_than_the_controller_copy_runs():
    # audit #0-#5: ValueError (a 9-tap model copied into the controller's 100-tap copy)
    r = run("tracking", 477, 0.05, adaptive_modeler={"model_taps": 9})
    assert r.n_samples == 500


def test_model_longer_than_the_controller_copy_is_refused():
    with pytest.raises(ConfigError, match="outside its range"):
        from_mapping(ModelerConfig, {"model_taps": 101})


@pytest.mark.parametrize("name", ["slider_decoder_bandwidth_hz", "disk_antialias_cutoff_hz"])
def test_a_vanishing_filter_corner_runs(name):
    # the property test's find: 5e-324 Hz (inside [0, ...]) raised ValueError in scipy's design
    r = run("flying-height-1650", 1, 0.05, ldv_sensors={name: 5e-324})
    assert r.n_samples == 500


@pytest.mark.parametrize("config, name, value", [
    # the audit's touch-downs whose cause was a physically meaningless setting (the range is
    # now narrowed, with the reason in the parameter's description)
    (SupervisorConfig, "park_drive_nm", -109794.0),        # retract into the disk
    (SupervisorConfig, "park_drive_nm", 2.33),             # a retract that lifts nothing
    (SupervisorConfig, "min_flying_height_nm", 0.10),      # the floor at the disk
    (SupervisorConfig, "min_flying_height_nm", 10000.0),   # the floor above the flight
    (SupervisorConfig, "guard_margin_nm", 6430.6),         # a band above the flight: no arming
    (SupervisorConfig, "guard_debounce_samples", 220),     # the band unguarded for 22 ms
    (SupervisorConfig, "limit_retract_samples", 90492),    # no run-away retract
    (SupervisorConfig, "arm_s", 3.88),                     # the guard off for 3.9 s
    (SupervisorConfig, "retract_rate_nm_per_s", 1.0e6),    # a retract slower than a fall
    (SupervisorConfig, "drive_slew_limit_nm_per_s", 1.0e6),  # ... capped by a slow slew
    (ControllerConfig, "training_rms_nm", 20000.0),        # training noise of 13 flying heights
])
def test_settings_that_touched_down_are_refused(config, name, value):
    with pytest.raises(ConfigError, match="outside its range"):
        check_value(config, name, value)


@pytest.mark.parametrize("scenario, seed, nodes", [
    # audit #16 shrunk: 3.4 um rms training, tracking (140 contact samples before the fix)
    ("tracking", 265, {"inverse_controller": {"training_rms_nm": 3372.2865514933433}}),
    # the same at 5 um rms, flying height (1 224)
    ("flying-height-1650", 265, {"inverse_controller": {"training_rms_nm": 5000.0}}),
    # 2.5 um rms below 100 Hz (451)
    ("tracking", 3, {"inverse_controller": {"training_rms_nm": 2500.0,
                                            "training_band_hz": 100.0}}),
    # audit #263 shrunk (the rms at its new limit): a short time-to-contact guard (915)
    ("flying-height-1650", 472, {"plant_sim": {"guard_time_to_contact_s": 3.589e-4},
                                 "inverse_controller": {"training_rms_nm": 5000.0}}),
])
def test_training_drive_at_take_off_does_not_touch(scenario, seed, nodes):
    # the drive lifted the slider off a slow disk and dropped it before the gap guard armed;
    # now limited (takeoff_drive_limit_nm) and a hop back to the floor retracts
    r = run(scenario, seed, 0.8, **nodes)
    assert r.stats["plant"]["contact_samples_after_takeoff"] == 0
    assert r.stats["supervisor"]["takeoff_limited_samples"] > 0


# ------------------------------------------------------------- the supervisor rules themselves
def sup(**kw):
    base = dict(min_flying_height_nm=100.0, guard_margin_nm=100.0, arm_s=0.001,
                takeoff_drive_limit_nm=2000.0, park_drive_nm=900.0, drive_range_nm=30000.0)
    base.update(kw)
    return Supervisor(from_mapping(SupervisorConfig, base), TS)


def test_drive_before_arming_is_limited_and_passes_once_armed():
    s = sup()
    assert s.step(0, 5000.0, 50.0) == 2000.0 and s.step(1, -5000.0, 50.0) == -2000.0
    assert s.takeoff_limited_samples == 2 and s.state == "ok"  # a limit, not a run-away
    for k in range(2, 12):
        s.step(k, 0.0, 1500.0)
    assert s.armed_sample is not None
    assert s.step(12, 5000.0, 1500.0) == 5000.0


def test_drive_on_the_bench_is_not_limited():
    s = sup()  # no gap signal (the air bearing off): nothing to arm, no take-off limit
    assert s.step(0, 5000.0, None) == 5000.0


def test_floor_before_arming_after_a_flight_above_the_band_retracts():
    s = sup(arm_s=0.01)
    s.step(0, 0.0, 50.0)     # below the band: the take-off, no retract
    s.step(1, 0.0, 300.0)    # above the band once (not armed: arm_s is 100 samples)
    s.step(2, 0.0, 150.0)
    assert s.state == "ok"
    s.step(3, 0.0, 90.0)     # back down to the floor before arming: a hop
    assert s.state in ("retracting", "parked") and s.armed_sample is None
    assert "before the guard armed" in s.transitions[0].reason


def test_a_parked_head_does_not_arm_the_guard():
    s = sup(arm_s=0.001, reload_hold_s=1.0)
    s.step(0, 0.0, 300.0)
    s.step(1, 0.0, 90.0)     # hop: retract, parked
    for k in range(2, 40):
        s.step(k, 0.0, 5000.0)  # held up by the park drive, far above the band
    assert s.state == "parked" and s.armed_sample is None


#: the disk of the merged main's audit draw #2048 (tracking, seed 439): the disk alone
SKIDDING_DISK = {"disk_deformation_pp_um": 0.7877240558088192, "runout_harmonics": 5,
                 "harmonic_decay": 0.2067249503255399,
                 "nonrepeatable_pp_frac": 0.045322291081658556,
                 "nonrepeatable_low_hz": 183.3841443797665,
                 "nonrepeatable_high_hz": 1085.0318054266131,
                 "spindle_rpm": 4615.395072519363, "spinup_profile": "first_order",
                 "spinup_time_s": 0.29869300701200413}


def test_the_audit_tells_a_disk_that_skids_on_its_own():
    """
    ``zero_drive_touchdown_s``: the plant alone, drive 0. A shipped disk never touches down
    after take-off; the drawn one does, which the plant's own contact count confirms.
    """
    from nfodd_common import constants as C
    from nfodd_plant_sim.plant import PlantSim, plant_config_from_mapping
    shipped = {"scenario": "tracking", "seed": 1, "duration_s": 1.0, "params": {}}
    assert audit.zero_drive_touchdown_s(shipped, 0.6) is None
    case = {"scenario": "tracking", "seed": 439, "duration_s": 1.0,
            "params": {"plant_sim": SKIDDING_DISK}}
    t = audit.zero_drive_touchdown_s(case, 0.6)
    assert t is not None and 0.0 < t < 0.6
    scn = load_scenario("tracking", seed=439, duration_s=1.0)
    scn.params["plant_sim"].update(SKIDDING_DISK)
    sim = PlantSim(plant_config_from_mapping(scn.node_params("plant_sim")),
                   seed=439 + C.SEED_OFFSET_PLANT)
    sim.run([0.0] * 6000)
    assert sim.contact_samples_after_takeoff > 0 and sim.first_touchdown_time_s == t
    assert audit.zero_drive_touchdown_s(case, None) is None  # the run never touched down

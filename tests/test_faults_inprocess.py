"""The fault scenarios (config/faults/) in-process: no contact after take-off, the supervisor's
state sequence, determinism; the AIC cores and the recorded validity around the plant's and the
sensors' faults.
"""

from pathlib import Path

import numpy as np
import pytest

from nfodd_common import topics as T
from nfodd_plant_sim.supervisor import STATE_CODES

FAULTS = Path(__file__).resolve().parents[1] / "src" / "nfodd_bringup" / "config" / "faults"
TS = 1e-4


def _run(name, duration_s=3.0, **plant):
    from nfodd_bringup.inprocess import run_inprocess
    from nfodd_bringup.scenarios import load_scenario
    scn = load_scenario(str(FAULTS / f"{name}.yaml"), duration_s=duration_s)
    scn.params.setdefault("plant_sim", {}).update(plant)
    # the supervisor alone, as the last line of defence (the AIC's own guard would act first)
    scn.params.setdefault("inverse_controller", {}).setdefault("guard_enabled", False)
    return run_inprocess(scn)


def _check_safe(res, reason_word, retract_after_s):
    plant, sv = res.stats["plant"], res.stats["supervisor"]
    assert plant["takeoff_time_s"] is not None
    k0 = int(round(plant["takeoff_time_s"] / TS))
    assert plant["contact_samples_after_takeoff"] == 0
    assert np.all(res.signals[T.PLANT_FLYING_HEIGHT_NM][k0:] > 0.0)
    assert sv["contact_samples_armed"] == 0
    assert [t["to"] for t in sv["transitions"]] == ["degraded", "retracting", "parked"]
    assert reason_word in sv["transitions"][1]["reason"]
    assert sv["retract_time_s"] >= retract_after_s
    codes = res.signals[T.PLANT_SUPERVISOR_STATE]
    ks = [t["sample"] for t in sv["transitions"]]
    assert not codes[:ks[0]].any()
    assert np.all(codes[ks[0]:ks[1]] == 1.0) and np.all(codes[ks[1]:ks[2]] == 2.0)
    assert np.all(codes[ks[2]:] == 3.0)


def _check_repeat(a, b):
    for t in a.signals:
        assert np.array_equal(a.signals[t], b.signals[t]), t
    assert a.stats == b.stats


def test_fault_alpha_2_is_a_real_fault_without_the_supervisor():
    res = _run("fault-alpha-2", duration_s=2.6, supervisor_enabled=False)
    assert res.stats["plant"]["contact_samples_after_takeoff"] > 100
    assert not res.signals[T.PLANT_SUPERVISOR_STATE].any()


@pytest.mark.parametrize("name,word,after_s", [
    ("fault-alpha-2", "limited", 2.5),
    ("fault-drive-loss", "no valid drive", 2.8),
])
def test_fault_scenario_keeps_the_head_off_the_disk(name, word, after_s):
    a = _run(name)
    _check_safe(a, word, after_s)
    _check_repeat(a, _run(name))


def test_ldv_saturation_is_caught_by_the_sensor_validity_not_the_supervisor():
    """The slider beam clips at 1000 nm: the LDV flags the clipped samples, the AIC does not
    adapt on them and, past its dropout limit, switches itself off; the head flies on the
    compensator loop (no retract needed, no contact)."""
    res = _run("fault-ldv-saturation")
    assert np.count_nonzero(res.signals[T.LDV_VALIDITY].astype(int) & T.LDV_SLIDER_CLIPPED) > 1000
    assert res.stats["supervisor"]["transitions"] == []
    assert res.stats["plant"]["contact_samples_after_takeoff"] == 0
    k0 = int(round(res.stats["plant"]["takeoff_time_s"] / TS))
    assert res.signals[T.PLANT_FLYING_HEIGHT_NM][k0 + 200:].min() > 200.0


def test_supervisor_changes_nothing_when_nothing_goes_wrong():
    """The fault-free flying-height run: supervisor on and off give the same samples."""
    on = _run("fault-drive-loss", duration_s=2.8, fault_drive_loss_at_s=-1.0)
    off = _run("fault-drive-loss", duration_s=2.8, fault_drive_loss_at_s=-1.0,
               supervisor_enabled=False)
    assert on.stats["supervisor"]["transitions"] == []
    for t in on.signals:
        if t != T.PLANT_SUPERVISOR_STATE:
            assert np.array_equal(on.signals[t], off.signals[t]), t


def test_a_near_contact_in_identification_reloads_and_the_run_converges():
    """flying-height-1650, seed 42: 23 ms after take-off the slider dips to 188 nm under the
    training signal; the supervisor retracts, parks for 0.1 s, reloads, and the AIC (which did
    not learn from the parked samples) identifies and controls as in any other run."""
    from nfodd_bringup.inprocess import run_inprocess
    from nfodd_bringup.metrics import supervisor_fault, supervisor_metrics
    from nfodd_bringup.scenarios import load_scenario
    res = run_inprocess(load_scenario("flying-height-1650", seed=42, duration_s=0.6))
    sv = res.stats["supervisor"]
    assert [t["to"] for t in sv["transitions"]] == [
        "degraded", "retracting", "parked", "reloading", "degraded", "ok"]
    assert "below the guard" in sv["transitions"][1]["reason"] and sv["reloads"] == 1
    assert res.stats["plant"]["contact_samples_after_takeoff"] == 0
    codes = res.signals[T.PLANT_SUPERVISOR_STATE]
    k_re, k_done = sv["transitions"][3]["sample"], sv["transitions"][4]["sample"]
    assert np.all(codes[k_re:k_done] == STATE_CODES["reloading"])
    m = supervisor_metrics(codes, res.signals[T.PLANT_FLYING_HEIGHT_NM], sv["transitions"])
    assert m["supervisor_reloads"] == 1.0 and m["supervisor_final_state"] == "ok"
    assert supervisor_fault(m) is None
    # the modeling error is 0 (bridged) on the held samples, not the parked head's offset
    e = res.signals[T.AIC_MODEL_ERROR_NM]
    assert not e[sv["transitions"][1]["sample"]:k_done + 100].any()


def test_state_column_gives_the_supervisor_record():
    """The metrics read the transitions from the recorded codes alone (as from a bag): the same
    samples and states as the supervisor's own record, whose reasons they attach."""
    from nfodd_bringup.metrics import supervisor_metrics
    res = _run("fault-drive-loss")
    sv = res.stats["supervisor"]
    codes = res.signals[T.PLANT_SUPERVISOR_STATE]
    m = supervisor_metrics(codes, res.signals[T.PLANT_FLYING_HEIGHT_NM])
    assert [(round(t["t_s"] / TS), t["state"]) for t in m["supervisor_transitions"]] == \
        [(t["sample"], t["to"]) for t in sv["transitions"]]
    assert m["supervisor_final_state"] == sv["state"] == "parked"
    assert m["contact_samples_after_takeoff"] == 0.0
    ks = [t["sample"] for t in sv["transitions"]]
    assert m["time_to_safe_state_s"] == pytest.approx((ks[2] - ks[0]) * TS, abs=1e-12)
    with_reasons = supervisor_metrics(codes, None, sv["transitions"])
    assert [t["reason"] for t in with_reasons["supervisor_transitions"]] == \
        [t["reason"] for t in sv["transitions"]]


def test_aic_cores_do_not_learn_from_overridden_drives():
    """
    Overridden drives train nothing.

    A drive the supervisor overrode (and the model's memory after it) trains nothing; the
    controller does not count the held samples as an LDV dropout.
    """
    from nfodd_aic.controller import ControllerConfig, InverseController
    from nfodd_aic.modeler import AdaptiveModeler
    rng = np.random.default_rng(3)
    u, y = rng.normal(0, 500, 600), rng.normal(0, 500, 600)
    a, b = AdaptiveModeler(), AdaptiveModeler()
    for k in range(600):
        over = 200 <= k < 250
        a.step(u[k], y[k], True, over)
        b.step(u[k], y[k], True)
        if k == 199:
            w = a.weights.copy()
        if k == 249 + 100:  # 100 taps after the override ended: still frozen
            assert np.array_equal(a.weights, w)
    assert a.held_samples == 50 + 100 and not np.array_equal(a.weights, w)
    assert not np.array_equal(a.weights, b.weights)
    c = InverseController(ControllerConfig(control_start_s=0.0, identification_end_s=0.0))
    for k in range(400):
        c.step(k, 0.0, 1000.0, 0.0, T.LDV_SLIDER_CLIPPED if k >= 100 else 0, k >= 100)
    assert c.guard_events == [] and c.held_samples == 300
    c.step(400, 0.0, 1000.0, 0.0, T.LDV_SLIDER_CLIPPED, False)
    assert c.guard_events == []  # 101 tail samples still held


def test_inprocess_records_the_validity_of_each_sample():
    # the runner's column is the mask of the sample in its row (no shift), for the case
    from nfodd_bringup.inprocess import build_stages, run_inprocess
    from nfodd_bringup.scenarios import Scenario, load_scenario

    base = load_scenario("flying-height-1650", seed=4, duration_s=0.3)
    params = {k: dict(v) for k, v in base.params.items()}
    params.setdefault("ldv_sensors", {}).update(dropout_probability=0.01,
                                                dropout_max_samples=100,
                                                slider_displacement_range_nm=1000.0)
    scn = Scenario(name=base.name, seed=base.seed, duration_s=base.duration_s, params=params)
    res = run_inprocess(scn)
    mask = res.signals[T.LDV_VALIDITY]
    # replay the plant's true displacements through a fresh, identically seeded DualLdv
    ldv = build_stages(scn)[1]
    want = []
    for d, z in zip(res.signals[T.PLANT_DISK_NM].tolist(), res.signals[T.PLANT_SLIDER_NM].tolist()):
        ldv.step(d, z)
        want.append(ldv.last_validity)
    want = np.array(want)
    np.testing.assert_array_equal(mask, want)
    for bit in (T.LDV_DISK_DROPOUT, T.LDV_SLIDER_DROPOUT, T.LDV_SLIDER_CLIPPED):
        assert np.any(want & bit), bit
    # held slider samples of the run are flagged (the reading repeats)
    sl = res.signals[T.LDV_SLIDER_NM]
    flagged = (want & T.LDV_SLIDER_DROPOUT) != 0
    assert np.all(sl[1:][flagged[1:]] == sl[:-1][flagged[1:]])

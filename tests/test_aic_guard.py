"""
The adaptive loop guards itself (the AIC side).

Divergence guard (nfodd_aic.guard) in the modeler and the controller, NLMS with gamma = 0,
reset services that do not drop the head, and the LDV validity argument of the per-sample calls.
Every fault is reproduced with the guard off, then shown fixed with it on; the in-process runs
are short (flying-height-1650 with control at 2.5 s) and every fact asserted is stated here.
"""

from collections import deque
from pathlib import Path

import numpy as np
import pytest

from nfodd_aic import guard as G
from nfodd_aic.controller import ControllerConfig, InverseController
from nfodd_aic.modeler import AdaptiveModeler, ModelerConfig
from nfodd_aic.nlms import NlmsFilter
from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.params import describe

TS = 1e-4
CONFIG = Path(__file__).resolve().parents[1] / "src" / "nfodd_bringup" / "config"
CONTROL_K = 25000  # control at 2.5 s
RAMP = ControllerConfig().guard_ramp_nm_per_sample  # 50 nm per sample



def run(duration_s, events=None, validity=None, ctrl=None, model=None, plant=None):
    """
    Play flying-height-1650 with control at 2.5 s in-process, as the runner wires the cores.

    ``events``: {sample: f(modeler, controller)} called before the sample (a service call);
    ``validity``: f(k) -> LDV mask passed to the cores' new arguments (not wired in the runner).
    """
    from nfodd_bringup.inprocess import build_stages
    from nfodd_bringup.scenarios import load_scenario
    scn = load_scenario(str(CONFIG / "flying-height-1650.yaml"), duration_s=duration_s)
    scn.params["inverse_controller"].update(control_start_s=2.5, **(ctrl or {}))
    scn.params.setdefault("adaptive_modeler", {}).update(model or {})
    scn.params.setdefault("plant_sim", {}).update(plant or {})
    plant_, ldv, modeler, c = build_stages(scn)
    n = int(round(duration_s / TS))
    fh = np.empty(n)
    drive = np.empty(n)
    sup = np.empty(n)
    drives = deque(c.initial_drives())
    for k in range(n):
        if events and k in events:
            events[k](modeler, c)
        u = drives.popleft()
        s = plant_.step(u)
        dm, sm, _ = ldv.step(s.disk_nm, s.slider_nm)
        mask = validity(k) if validity else 0
        modeler.step(u, sm, valid=not (mask & (T.LDV_SLIDER_DROPOUT | T.LDV_SLIDER_CLIPPED)))
        snap = modeler.pop_snapshot()
        if snap is not None:
            c.queue_model_weights(*snap)
        d, _, _, _ = c.step(k, dm, sm, s.spindle_index, validity=mask)
        drives.append(d)
        fh[k], drive[k], sup[k] = s.flying_height_nm, u, s.supervisor_state
    return dict(plant=plant_.stats(), sup=plant_.supervisor.stats(), fh=fh, drive=drive,
                sup_codes=sup, modeler=modeler, ctrl=c)


def assert_flying(r, floor_nm=800.0):
    """
    Check: no contact after take-off, the supervisor never acted, the gap above a floor.

    The floor applies from control on (identification dips to ~500 nm); the fault-free run
    with control at 2.5 s undershoots to ~930 nm on its way from ~1870 to 1650 nm.
    """
    assert r["plant"]["contact_samples_after_takeoff"] == 0
    assert r["sup"]["transitions"] == []
    assert not r["sup_codes"].any()
    assert r["fh"][CONTROL_K:].min() > floor_nm


# ------------------------------------------------------------------------------ the guard core
def guard(**kw):
    base = dict(settle_samples=10, baseline_samples=100, fast_samples=5, weight_ratio=4.0,
                weight_floor=1.0, error_ratio=9.0, error_floor=0.1, saturation_samples=3,
                recover_samples=50, snapshot_samples=10)
    base.update(kw)
    return G.DivergenceGuard(**base)


def test_guard_trips_on_weight_norm_then_recovers_or_disables():
    g = guard()
    for k in range(200):
        assert g.step(k, 0.5, 0.2, False, lambda k=k: k) is None
    ev = g.step(200, 2.5, 0.2, False)  # 2.5 > max(4 x 0.5, 1.0)
    assert ev.action == G.FREEZE and "weight norm" in ev.reason and g.code == 1.0
    assert g.last_good() == 180  # the older of the two snapshots (180, 190)
    assert not g.adapting_allowed
    for k in range(201, 250):
        assert g.step(k, 0.5, 0.2, False) is None
    ev = g.step(250, 0.5, 0.2, False)
    assert ev.action == G.RECOVERED and g.state == G.FROZEN
    # a second guard whose error does not come back is switched off after recover_samples
    g = guard()
    for k in range(200):
        g.step(k, 0.5, 0.2, False)
    assert g.step(200, 0.5, 5.0, False).action == G.FREEZE  # energy 25/... >> 9 x 0.04
    acts = [g.step(k, 0.5, 5.0, False) for k in range(201, 251)]
    assert [a.action for a in acts if a] == [G.DISABLE] and g.code == 2.0
    assert "no recovery within 50 samples" in g.events[-1].reason
    assert g.step(300, 100.0, 100.0, True) is None  # off is final


@pytest.mark.parametrize("norm,threshold", [
    # the ratio dominates: baseline 0.5 (1 - 0.99^200) (slow average over 100 samples, from 0)
    (0.5, 4.0 * 0.5 * (1.0 - 0.99 ** 200)),
    # the floor dominates: 4 x 0.1 (1 - 0.99^200) = 0.35 < 1.0
    (0.1, 1.0),
])
def test_guard_weight_norm_threshold_by_hand(norm, threshold):
    """The weight-norm trip at its threshold max(weight_ratio x baseline, weight_floor), the
    baseline an exponential average (weight 1/baseline_samples) of the healthy norms from 0:
    computed here in closed form, a norm 1e-9 below it does not trip, 1e-9 above it does."""
    def primed():
        g = guard()
        for k in range(200):
            assert g.step(k, norm, 0.2, False, lambda k=k: k) is None
        return g

    g = primed()
    assert g.step(200, threshold * (1.0 - 1e-9), 0.2, False) is None and g.events == []
    g = primed()
    ev = g.step(200, threshold * (1.0 + 1e-9), 0.2, False)
    assert ev is not None and ev.action == G.FREEZE and "weight norm" in ev.reason
    assert f"> {threshold:.4g}" in ev.reason, ev.reason


def test_guard_weight_norm_while_settling_is_the_floor_alone():
    g = guard(settle_samples=10, weight_floor=1.0, weight_ratio=4.0)
    for k in range(9):  # a baseline of 0: 4 x 0 would trip anything; the floor holds
        assert g.step(k, 1.0, 0.2, False) is None
    ev = g.step(9, 1.0 + 1e-9, 0.2, False)
    assert ev.action == G.FREEZE and "while settling" in ev.reason


def test_guard_saturation_acts_at_once_and_again_while_frozen():
    g = guard()
    assert g.step(0, 0.0, 0.0, True) is None and g.step(1, 0.0, 0.0, True) is None
    ev = g.step(2, 0.0, 0.0, True)
    assert ev.action == G.FREEZE and "saturated for 3" in ev.reason
    assert "no good weights yet" in ev.reason and g.last_good() is None
    for k in range(3, 5):
        assert g.step(k, 0.0, 0.0, True) is None
    assert g.step(5, 0.0, 0.0, True).action == G.DISABLE
    assert [e.action for e in g.events] == [G.FREEZE, G.DISABLE]


def test_guard_settling_uses_the_floor_and_nan_trips():
    g = guard()
    assert g.step(0, 0.9, 100.0, False) is None  # not armed: a large error does not trip
    assert g.step(1, 1.1, 0.0, False).action == G.FREEZE  # above the floor while settling
    g = guard()
    assert g.step(0, float("nan"), 0.0, False).action == G.FREEZE
    g = guard(enabled=False)
    assert g.step(0, 1e9, 1e9, True) is None and g.events == []


def test_guard_parameters_are_declared_with_ranges():
    for cfg in (ControllerConfig, ModelerConfig):
        d = {p["name"]: p for p in describe(cfg)}
        for name in ("guard_enabled", "guard_weight_ratio", "guard_error_ratio",
                     "guard_recover_samples"):
            assert name in d and d[name]["description"]
        assert d["guard_weight_ratio"]["lo"] > 1.0


# ------------------------------------------------------------------------------ gamma = 0
def test_nlms_gamma_zero_does_not_divide_by_zero():
    f = NlmsFilter(n_taps=4, alpha=0.5, gamma=0.0)
    X = np.zeros(4)
    assert f.adapt(1.0, X, 0.0) == 1.0  # X = 0: e = d, no update, no ZeroDivisionError
    assert f.step_size(0.0) == 0.5 / 1e-6
    assert np.all(f.w == 0.0)
    X = np.array([2.0, 0.0, 0.0, 0.0])
    f.adapt(1.0, X)  # W += 0.5 / 4 x 1 x X
    assert f.w.tolist() == [0.25, 0.0, 0.0, 0.0]
    m = AdaptiveModeler(ModelerConfig(model_gamma=0.0))
    assert m.step(0.0, 0.0) == 0.0  # sample 0: X = 0 (it raised ZeroDivisionError)
    with pytest.raises(ValueError):
        NlmsFilter(4, min_denominator=0.0)


def test_model_and_controller_gamma_zero_fly():
    r = run(3.5, model={"model_gamma": 0.0}, ctrl={"controller_gamma": 0.0})
    assert_flying(r)
    assert r["ctrl"].guard_events == [] and r["modeler"].guard_events == []


# ------------------------------------------------------------------------------ alpha = 2
@pytest.fixture(scope="module")
def alpha2():
    return run(3.0, ctrl={"controller_alpha": 2.0})


def test_alpha_2_reproduced_without_the_guard():
    r = run(2.53, ctrl={"controller_alpha": 2.0, "guard_enabled": False},
            plant={"supervisor_enabled": False})
    assert r["ctrl"].guard_events == []
    assert np.abs(r["drive"][CONTROL_K:]).max() > 25000.0  # runs towards the range end


def test_alpha_2_is_caught_by_the_guard_before_the_supervisor(alpha2):
    r = alpha2
    assert_flying(r, floor_nm=800.0)
    ev = r["ctrl"].guard_events
    assert [e.action for e in ev] == [G.FREEZE, G.RECOVERED]
    assert "weight norm" in ev[0].reason and "while settling" in ev[0].reason
    assert CONTROL_K - 20 <= ev[0].sample < CONTROL_K + 20  # within 2 ms of control on
    assert r["ctrl"].guard_state == 1.0
    assert np.abs(r["drive"][CONTROL_K:]).max() < 5000.0
    k = ev[0].sample + C.DRIVE_LATENCY_SAMPLES  # the first drive computed after the trip
    assert np.abs(np.diff(r["drive"][k:k + 20])).max() <= RAMP + 1e-9  # a ramp, no step
    assert np.abs(np.diff(r["drive"][k:])).max() < 1000.0  # never near the slew limit
    assert r["modeler"].guard_events == []


# ------------------------------------------------------------------------------ resets
def _reset_model(m, c):
    k = m.k
    m.reset()
    m.k = k  # as the node does: the snapshot schedule follows the sample index


def _copy_norm_after_reset(guard_enabled):
    norms = {}
    def before(m, c):
        norms["before"] = float(np.linalg.norm(c.model_copy))
        _reset_model(m, c)
    def after(m, c):
        norms["after"] = float(np.linalg.norm(c.model_copy))
    run(3.05, events={30000: before, 30300: after}, ctrl={"guard_enabled": guard_enabled},
        plant={"supervisor_enabled": False})
    return norms


def test_reset_model_during_control_reproduced_without_the_guard():
    """Unguarded, the controller takes the reset model's near-zero copy as its plant model."""
    n = _copy_norm_after_reset(False)
    assert n["after"] < 0.5 * n["before"]
    n = _copy_norm_after_reset(True)
    assert n["after"] > 0.9 * n["before"]  # (a snapshot from before the reset still arrives)


def test_reset_model_during_control_freezes_the_controller():
    r = run(4.0, events={30000: _reset_model})
    assert_flying(r, floor_nm=700.0)  # (measured: ~790 nm, frozen 0.5 s into control)
    ev = r["ctrl"].guard_events
    assert ev[0].action == G.FREEZE and "model copy norm fell" in ev[0].reason
    assert 30000 <= ev[0].sample <= 30000 + 200


# the runner's reset_model command (the adaptive_modeler's service, between two samples)
def _first_copy_due(k: int) -> int:
    """The sample at which the controller takes the first model snapshot made from k on."""
    P = C.MODEL_COPY_PERIOD_SAMPLES
    s = k + (-(k + 1)) % P  # the first snapshot sample s >= k: (s + 1) % P == 0
    return s + C.MODEL_COPY_LATENCY_SAMPLES


def _supervisor_guard_nm() -> float:
    """The flying height below which the plant's supervisor retracts (its guard)."""
    from nfodd_plant_sim.plant import plant_config_from_mapping
    sup = plant_config_from_mapping({}).supervisor
    return sup.min_flying_height_nm + sup.guard_margin_nm


def _reset_model_run(seed, reset_k, duration_s=4.5, ctrl=None, plant=None):
    from nfodd_bringup.inprocess import run_inprocess
    from nfodd_bringup.scenarios import load_scenario
    scn = load_scenario("flying-height-1650", seed=seed, duration_s=duration_s)
    scn.params["inverse_controller"].update(control_start_s=2.5, **(ctrl or {}))
    scn.params.setdefault("plant_sim", {}).update(plant or {})
    cmds = [] if reset_k is None else [(reset_k, "reset_model", None)]
    return run_inprocess(scn, commands=cmds)


def test_reset_model_command_during_control_dives_without_the_guard():
    """The issue's row reproduced: unguarded, seed 2 reset 0.1 s into control dives (230 nm)."""
    r = _reset_model_run(2, 26000, ctrl={"guard_enabled": False},
                         plant={"supervisor_enabled": False})
    assert r.signals[T.PLANT_FLYING_HEIGHT_NM][26000:].min() < 500.0  # (measured: 230 nm)
    assert r.events[T.AIC_CONTROLLER_GUARD][1:] == []


@pytest.mark.parametrize("seed,reset_k", [(2, 26000), (3, 35000)])
def test_reset_model_command_during_control_freezes_first_and_the_head_flies(seed, reset_k):
    """
    The reset freezes the controller at the sample it would take the reset model, no dive.

    Before the freeze stopped ramping the drive (a 50 nm/sample ramp against a drive that
    follows the runout at several hundred nm/sample) seed 3 dived from 1611 to 777 nm here.
    """
    r = _reset_model_run(seed, reset_k)
    ref = _reset_model_run(seed, None)
    fh = r.signals[T.PLANT_FLYING_HEIGHT_NM]
    fh_ref = ref.signals[T.PLANT_FLYING_HEIGHT_NM]
    assert fh[C.samples(0.3):].min() > _supervisor_guard_nm()  # never near the guard
    assert not r.signals[T.PLANT_SUPERVISOR_STATE].any()  # the supervisor never had to act
    # no dive: from the reset on as high as the run without it, within 100 nm
    assert fh[reset_k:].min() > fh_ref[reset_k:].min() - 100.0
    ev = r.events[T.AIC_CONTROLLER_GUARD]
    due = _first_copy_due(reset_k)
    assert ev[0][1] == G.INITIAL and ev[1][:3] == (due, G.FREEZE, G.FROZEN)
    assert "model copy norm fell" in ev[1][3] and "old copy kept" in ev[1][3]
    # the modeler did reset: its snapshot that the controller refused had collapsed
    idx, w = r.weights[T.MODEL_WEIGHTS]
    i = int(np.flatnonzero(idx == due - C.MODEL_COPY_LATENCY_SAMPLES)[0])
    assert np.linalg.norm(w[i]) < 0.5 * np.linalg.norm(w[i - 1])
    assert r.events[T.AIC_MODEL_GUARD][1:] == []


def test_reset_controller_after_a_freeze_is_recorded_and_the_guard_starts_over():
    """
    A frozen controller reset by its service: a ``reset`` record (state ok), so the recorded
    final state is the loop's (before, the topic still said ``frozen`` after the reset).
    """
    from nfodd_bringup.analyse import add_guard_metrics, guard_messages
    from nfodd_bringup.inprocess import run_inprocess
    from nfodd_bringup.scenarios import load_scenario
    scn = load_scenario("flying-height-1650", seed=2, duration_s=3.5)
    scn.params["inverse_controller"].update(control_start_s=2.5)
    r = run_inprocess(scn, commands=[(26000, "reset_model", None),
                                     (31000, "reset_controller", None)])
    ev = r.events[T.AIC_CONTROLLER_GUARD]
    assert [(e[1], e[2]) for e in ev] == [(G.INITIAL, G.OK), (G.FREEZE, G.FROZEN),
                                          (G.RECOVERED, G.FROZEN), (G.RESET, G.OK)]
    assert ev[3][0] == 31000 and "reset while the guard was frozen" in ev[3][3]
    m = {}
    add_guard_metrics(m, {t: guard_messages(r.events[t])
                          for t in (T.AIC_CONTROLLER_GUARD, T.AIC_MODEL_GUARD)})
    assert m["aic_final_state"] == G.OK
    assert r.stats["plant"]["contact_samples_after_takeoff"] == 0
    # a reset while the guard is ok records nothing (test_reset_controller_during_control...)


def test_reset_model_after_a_freeze_is_recorded():
    m = AdaptiveModeler(ModelerConfig())
    for k in range(50):
        m.step(100.0 * np.sin(k), 10.0 * np.sin(k - 3))
    m.guard.force(m.k, G.FREEZE, "test")
    m.reset_model()
    assert [e.action for e in m.guard_events] == [G.FREEZE, G.RESET]
    assert m.guard_events[1].sample == 50 and m.guard.state == G.OK
    assert G.action_record(m.guard_events[1])[2] == G.OK
    m.reset_model()  # ok now: nothing more recorded
    assert len(m.guard_events) == 2


def test_reset_controller_during_control_ramps_the_drive():
    r = run(3.5, events={30000: lambda m, c: c.reset_controller()})
    assert_flying(r, floor_nm=700.0)  # (measured: ~790 nm while it re-converges)
    d = r["drive"][30000 + C.DRIVE_LATENCY_SAMPLES:]  # the first drive after the reset on
    assert abs(d[0]) > 1000.0  # the drive had somewhere to ramp from
    assert np.abs(np.diff(d[:30])).max() <= RAMP + 1e-9  # a ramp towards 0, no step
    assert abs(d[30] - d[0]) > RAMP * 29 - 1e-6 or abs(d[:30]).min() < RAMP
    assert r["ctrl"].guard_events == []


# ------------------------------------------------------------------------------ validity
def _ctrl(**kw):
    base = dict(identification_end_s=0.0, control_start_s=0.0, harmonic_orders=2,
                guard_enabled=True)
    base.update(kw)
    c = InverseController(ControllerConfig(**base))
    c.queue_model_weights(-100, np.r_[np.zeros(10), 0.5, np.zeros(89)])
    return c


def _disk(k):
    return 300.0 * np.sin(2 * np.pi * k / 111.11)


def _index(k):
    return 1.0 if int(k / 111.11) != int((k - 1) / 111.11) else 0.0


def test_validity_zero_is_todays_behaviour_bit_for_bit():
    a, b = _ctrl(), _ctrl()
    ma, mb = AdaptiveModeler(), AdaptiveModeler()
    for k in range(3000):
        s = 1600.0 + 0.3 * _disk(k)
        assert a.step(k, _disk(k), s, _index(k)) == b.step(k, _disk(k), s, _index(k), 0)
        assert ma.step(10.0 * np.sin(k), s) == mb.step(10.0 * np.sin(k), s, valid=True)
    assert np.array_equal(a.weights, b.weights) and np.array_equal(ma.weights, mb.weights)


def test_invalid_samples_do_not_adapt_and_short_dropouts_are_bridged():
    c = _ctrl()
    for k in range(2000):
        c.step(k, _disk(k), 1600.0 + 0.3 * _disk(k), _index(k))
    w, dc = c.weights.copy(), c.dc_weight
    harm = [list(h) for h in c.harmonic_weights]
    ref = _ctrl()
    for k in range(2000):
        ref.step(k, _disk(k), 1600.0 + 0.3 * _disk(k), _index(k))
    for k in range(2000, 2030):  # a 30-sample dropout of both beams (held garbage values)
        out = c.step(k, -5e4, 9e4, _index(k), validity=T.LDV_DISK_DROPOUT
                     | T.LDV_SLIDER_DROPOUT)
        assert np.isfinite(out[0])
    assert np.array_equal(c.weights, w) and c.dc_weight == dc
    assert [list(h) for h in c.harmonic_weights] == harm
    assert c.invalid_samples == 30 and c.guard_events == []
    # the bridged disk is the revolution preview's prediction: the command stays near the
    # one computed from the true disk
    cmd_bridged = c.step(2030, _disk(2030), 1600.0, _index(2030))[1]
    for k in range(2000, 2031):
        cmd_true = ref.step(k, _disk(k), 1600.0 + 0.3 * _disk(k), _index(k))[1]
    assert abs(cmd_bridged - cmd_true) < 30.0
    m = AdaptiveModeler()
    for k in range(500):
        m.step(100.0 * np.sin(0.3 * k), 50.0 * np.sin(0.3 * (k - 3)))
    w = m.weights.copy()
    assert m.step(100.0, 1e6, valid=False) == 0.0  # bridged by y_hat: no error, no update
    assert np.array_equal(m.weights, w) and m.invalid_samples == 1


def test_long_dropout_is_a_fault_aic_off_drive_ramps_to_zero():
    c = _ctrl(dropout_limit_samples=20, guard_ramp_nm_per_sample=50.0)
    for k in range(2000):
        d = c.step(k, _disk(k), 1600.0 + 0.3 * _disk(k), _index(k))[0]
    assert abs(d) > 100.0  # the bias drive, for the ramp to have something to do
    drives = [c.step(k, 0.0, 0.0, _index(k), validity=T.LDV_SLIDER_CLIPPED)[0]
              for k in range(2000, 2000 + 200)]
    assert [e.action for e in c.guard_events] == [G.DISABLE]
    assert c.guard_events[0].sample == 2020 and "LDV invalid for 21" in c.guard_events[0].reason
    assert np.abs(np.diff(drives[20:])).max() <= 50.0 + 1e-9  # from the fault on: a ramp
    # valid data again: AIC stays off, the drive reaches 0 and stays there
    for k in range(2200, 2400):
        d = c.step(k, _disk(k), 1600.0 + 0.3 * _disk(k), _index(k))[0]
    assert d == 0.0 and c.guard_state == 2.0


def test_validity_masks_in_a_run_keep_the_head_flying():
    """Short slider and disk dropouts (5 samples every 50 ms) after control on."""
    def mask(k):
        if k >= CONTROL_K and k % 500 < 5:
            return T.LDV_SLIDER_DROPOUT if (k // 500) % 2 else T.LDV_DISK_CLIPPED
        return 0
    r = run(3.0, validity=mask)
    assert_flying(r, floor_nm=800.0)
    assert r["ctrl"].invalid_samples == 50 and r["ctrl"].guard_events == []

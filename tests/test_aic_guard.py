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
The adaptive loop guards itself (the AIC side).

The divergence guard (nfodd_aic.guard) of the modeler and the controller in the full loop: NLMS
with gamma = 0, reset services that do not drop the head, LDV dropouts in a run (the guard's and
the controller's unit tests are in src/nfodd_aic/test).
Every fault is reproduced with the guard off, then shown fixed with it on; the in-process runs
are short (flying-height-1650 with control at 2.5 s) and every fact asserted is stated here.
"""

from collections import deque
from pathlib import Path

import numpy as np
import pytest

from nfodd_aic import guard as G
from nfodd_aic.controller import ControllerConfig
from nfodd_aic.modeler import AdaptiveModeler, ModelerConfig
from nfodd_common import constants as C
from nfodd_common import topics as T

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


def test_model_and_controller_gamma_zero_fly():
    r = run(3.5, model={"model_gamma": 0.0}, ctrl={"controller_gamma": 0.0})
    assert_flying(r)
    assert r["ctrl"].guard_events == [] and r["modeler"].guard_events == []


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


def test_validity_masks_in_a_run_keep_the_head_flying():
    """Short slider and disk dropouts (5 samples every 50 ms) after control on."""
    def mask(k):
        if k >= CONTROL_K and k % 500 < 5:
            return T.LDV_SLIDER_DROPOUT if (k // 500) % 2 else T.LDV_DISK_CLIPPED
        return 0
    r = run(3.0, validity=mask)
    assert_flying(r, floor_nm=800.0)
    assert r["ctrl"].invalid_samples == 50 and r["ctrl"].guard_events == []

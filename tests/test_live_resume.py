"""A live session's resume, on the cores (tests/live_resume.py; the graph: test_live_session.py).

A node of the loop lost at 1.0 s or 3.0 s (0.7 s or 2.7 s after control began), the head parked
and held, the node restarted as a fresh core and the head reloaded: the flying height is back at
the setpoint (every one-revolution mean of the LDV's flying height within 5 % of it over the
last 0.5 s of the 2 s after the resume) with the AIC on and adapting (its guard ok, no guard
action after the resume), and the supervisor's only transitions after the resume are the
reload's. Without what a restarted node does (the LDV zeroed on the session's zero, the modeler
started from the controller's copy), or without the modeler's signal history started over, the
same resume fails: the tests can fail.
"""

import numpy as np
import pytest

from nfodd_aic import guard as G
from nfodd_common import constants as C
from live_resume import replay, revolution_means  # noqa: E402  tests/live_resume.py

SETPOINT_NM = 1650.0
AFTER = 20000  # samples replayed after the resume (2 s)
TAIL = 5000    # the last 0.5 s of them: at the setpoint


def _after_resume(r):
    """(revolution means of the tail, guard events after the resume, supervisor path)."""
    end = r.resume_k + AFTER
    means = revolution_means(r.measured_fh_nm, end - TAIL, end)
    events = [ev for ev in r.ctrl.guard_events if ev.sample >= r.resume_k]
    path = [(t.from_state, t.to_state) for t in r.supervisor.transitions
            if t.sample >= r.resume_k]
    return means, events, path


@pytest.mark.parametrize("seed", [1, 1007])
@pytest.mark.parametrize("loss_k", [10027, 30000])
@pytest.mark.parametrize("victim", ["ldv_sensors", "adaptive_modeler", "inverse_controller"])
def test_the_flying_height_returns_to_the_setpoint_after_a_restart(victim, loss_k, seed):
    r = replay(victim, seed=seed, loss_k=loss_k, after=AFTER)
    assert r.guard_before == G.OK and abs(r.mean_before_nm - SETPOINT_NM) < 0.05 * SETPOINT_NM
    means, events, path = _after_resume(r)
    worst = float(np.max(np.abs(means - SETPOINT_NM)))
    assert worst <= 0.05 * SETPOINT_NM, (victim, seed, worst, events, path)
    assert events == [], events
    assert r.ctrl.guard.state == G.OK and r.ctrl.control_enabled
    assert r.modeler.guard.state == G.OK
    assert path == [("parked", "reloading"), ("reloading", "degraded"), ("degraded", "ok")], path
    # the true flying height: the LDV measures it as at the start (its zero is the contact's)
    end = r.resume_k + AFTER
    true_means = revolution_means(r.true_fh_nm, end - TAIL, end)
    assert float(np.max(np.abs(true_means - SETPOINT_NM))) <= 0.05 * SETPOINT_NM


def test_a_restarted_ldv_zeroed_on_the_parked_head_misreads_the_flying_height():
    r = replay("ldv_sensors", after=AFTER, restart_as_nodes=False)
    end = r.resume_k + AFTER
    means, events, _ = _after_resume(r)
    true_means = revolution_means(r.true_fh_nm, end - TAIL, end)
    # zeroed on the parked head, its slider beam reads ~ the park displacement low
    assert float(np.min(np.abs(means - SETPOINT_NM))) > 1000.0 or events, (means, events)
    assert r.ctrl.guard.state != G.OK or float(
        np.max(np.abs(true_means - SETPOINT_NM))) > 0.05 * SETPOINT_NM


def test_a_restarted_modeler_from_zero_freezes_the_controller():
    r = replay("adaptive_modeler", after=AFTER, restart_as_nodes=False)
    _, events, _ = _after_resume(r)
    assert events and events[0].action == G.FREEZE, events
    assert "model copy norm fell" in events[0].reason
    assert r.ctrl.guard.state != G.OK


def test_a_modeler_that_goes_on_with_its_signal_history_fits_the_gap():
    # the sensors restarted 0.7 s into control (tests/test_live_session.py's kill): the DC
    # blockers' memory of the samples before the loss steps when the head flies again
    r = replay("ldv_sensors", loss_k=10027, after=AFTER, modeler_resume=False)
    _, events, _ = _after_resume(r)
    assert events and events[0].action == G.FREEZE, events
    assert "model copy norm fell" in events[0].reason


def test_the_resume_is_at_a_copy_period_multiple_after_the_park():
    r = replay("inverse_controller", after=C.MODEL_COPY_PERIOD_SAMPLES)
    assert r.resume_k % C.MODEL_COPY_PERIOD_SAMPLES == 0
    parked = [t.sample for t in r.supervisor.transitions if t.to_state == "parked"]
    assert parked and parked[-1] < r.resume_k


@pytest.mark.parametrize("seed", [1, 7])
def test_a_restart_with_the_paper_phases(seed):
    # the flying-height defaults (control from 6 s), the sensors lost 1 s into control: seed 1
    # needs the controller's guard to watch again from the resume, seed 7 the modeler's hold
    r = replay("ldv_sensors", seed=seed, loss_k=70000, after=AFTER, params={})
    assert r.guard_before == G.OK
    means, events, path = _after_resume(r)
    assert float(np.max(np.abs(means - SETPOINT_NM))) <= 0.05 * SETPOINT_NM
    assert events == [] and r.ctrl.guard.state == G.OK, events


def test_a_guard_that_goes_on_with_its_baseline_takes_the_reload_for_divergence():
    r = replay("ldv_sensors", seed=1, loss_k=70000, after=AFTER, params={}, ctrl_resume=False)
    _, events, _ = _after_resume(r)
    assert events and events[0].action == G.FREEZE, events
    assert "error energy" in events[0].reason

"""The recorder's gap rule (nfodd_bringup.sample_gaps), on its own: counts and clocks given."""

from __future__ import annotations

from nfodd_bringup.sample_gaps import GapWatch

TOPICS = ["/plant", "/ldv"]


def _watch(**kw):
    base = dict(n_total=10000, timeout_s=1.0, lag_allowance=110, now=0.0)
    base.update(kw)
    return GapWatch(TOPICS, **base)


def test_a_topic_that_stops_while_another_goes_on_is_a_gap():
    w = _watch()
    assert w.check([100, 100], 0.0, lambda i: True) == []
    assert w.check([300, 200], 0.5, lambda i: True) == []  # both changed
    assert w.check([400, 200], 1.0, lambda i: True) == []  # still for 0.5 s only
    lines = w.check([450, 200], 1.6, lambda i: True)
    assert lines == ["sample gap: /ldv stopped at sample 200 for 1.1 s while /plant went on to "
                     "sample 450 (its publisher lost its liveliness or left)"]
    assert w.check([460, 200], 5.0, lambda i: True) == []  # reported once


def test_the_run_on_seen_in_the_same_look_as_the_last_sample_is_a_gap():
    """
    The plant's 500 parked samples all arrived before the look that saw the LDV's last one:
    nothing moved after that look, but the indices say the run went on without the LDV.
    """
    w = _watch()
    assert w.check([4567, 4066], 0.1, lambda i: True) == []
    assert w.check([4567, 4066], 0.5, lambda i: True) == []
    assert len(w.check([4567, 4066], 1.2, lambda i: True)) == 1


def test_a_graph_stopped_as_a_whole_is_no_gap():
    """All publishers gone, the topics within the allowance (drive latency + credit)."""
    w = _watch()
    assert w.check([5010, 5000], 0.1, lambda i: True) == []
    assert w.check([5010, 5000], 30.0, lambda i: True) == []


def test_a_slow_publisher_or_a_finished_topic_is_no_gap():
    w = _watch()
    w.check([4000, 1000], 0.1, lambda i: True)
    assert w.check([4500, 1000], 9.0, lambda i: False) == []  # alive: only slow
    w = _watch(n_total=1000)
    w.check([1000, 1000], 0.1, lambda i: True)
    assert w.check([1000, 1000], 9.0, lambda i: True) == []  # every sample is there

"""The compiled block loop of the in-process runner gives the samples of the per-sample path.

``run_inprocess`` runs blocks of samples compiled (``run_block``: each core's compiled common
sample) and finishes in Python, with the cores' ``step`` methods, every sample a core declines
or leaves to Python; ``per_sample=True`` runs every sample through ``step``, as the nodes do.
Both must give the same rows, weight snapshots, events and statistics, byte for byte, also on
the rare samples: commands, LDV dropouts, a guard trip, a supervisor retract, a reset.
"""

from __future__ import annotations

import numpy as np
import pytest

from nfodd_bringup.inprocess import run_inprocess
from nfodd_bringup.scenarios import load_scenario
from nfodd_common import topics as T

COMMANDS = [(4000, "setpoint_nm", 1200.0), (4500, "setpoint_nm", 99999.0),
            (5000, "control_enabled", False), (5500, "control_enabled", True),
            (7000, "reset_model", None), (7500, "reset_controller", None)]


def _scenario(guard: bool):
    scn = load_scenario("flying-height-1650", duration_s=0.9)
    scn.params.setdefault("inverse_controller", {}).update(
        identification_end_s=0.2, control_start_s=0.3, controller_alpha=2.0,
        guard_enabled=guard)
    scn.params.setdefault("ldv_sensors", {}).update(dropout_probability=1.0e-3,
                                                    dropout_max_samples=3)
    return scn


def _same(a, b):
    assert set(a.signals) == set(b.signals)
    for topic, x in a.signals.items():
        assert x.tobytes() == b.signals[topic].tobytes(), topic
    assert set(a.weights) == set(b.weights)
    for topic, (ka, wa) in a.weights.items():
        kb, wb = b.weights[topic]
        assert ka.tobytes() == kb.tobytes() and wa.tobytes() == wb.tobytes(), topic
    assert repr(a.events) == repr(b.events)
    assert repr(a.stats) == repr(b.stats)


@pytest.mark.parametrize("guard", [True, False])
def test_block_loop_equals_per_sample_path(guard):
    scn = _scenario(guard)
    block = run_inprocess(scn, commands=COMMANDS)
    slow = run_inprocess(scn, commands=COMMANDS, per_sample=True)
    _same(block, slow)
    # the run went through what it is meant to cover
    assert np.count_nonzero(block.signals[T.LDV_VALIDITY]) > 0  # LDV dropouts
    # alpha 2 runs away: with the guard on it froze the AIC before 4000, so that setpoint is
    # refused (the guard's reason); with it off the ripple at 4000 is still above the floor, so
    # it is accepted (the accepted path); 99999 (out of range) is refused either way
    refused = block.stats["refused_setpoints"]
    if guard:
        assert [e[0] for e in block.events[T.ACCEPTED_SETPOINT]] == [0]
        assert [(k, v) for k, v, _ in refused] == [(4000, 1200.0), (4500, 99999.0)]
        assert "divergence guard" in refused[0][2], refused[0][2]
    else:
        assert [e[0] for e in block.events[T.ACCEPTED_SETPOINT]] == [0, 4000]
        assert [(k, v) for k, v, _ in refused] == [(4500, 99999.0)]
    assert [e[0] for e in block.events[T.CONTROL_ENABLED]] == [0, 5000, 5500]
    assert len(block.weights[T.MODEL_WEIGHTS][0]) == 90  # every 100 samples
    if guard:
        assert any(ev[1] == "freeze" for ev in block.stats["controller_guard_events"])
    else:
        assert block.stats["supervisor"]["transitions"]  # the run-away drive: a retract


def test_progress_marks_and_interrupt_keep_the_completed_samples():
    scn = _scenario(True)
    marks = []

    def progress(k, n):
        marks.append(k)
        if k == 4500:
            raise KeyboardInterrupt

    part = run_inprocess(scn, progress=progress, commands=COMMANDS, keep_on_interrupt=True)
    assert marks == list(range(0, 4501, 90))  # every 1 % of the 9000 samples
    assert part.interrupted is not None and part.n_samples == 4501
    full = run_inprocess(scn, commands=COMMANDS, per_sample=True)
    for topic, x in part.signals.items():
        assert x.tobytes() == full.signals[topic][:4501].tobytes(), topic


@pytest.mark.parametrize("model_taps,copy_period", [(100, 1), (7, 3)])
def test_a_model_copy_every_sample_and_a_short_model(model_taps, copy_period):
    """
    A snapshot every sample queues MODEL_COPY_LATENCY_SAMPLES copies at once (the controller's
    ring held 16: 'more than 16 model copies queued', found by the safety property test); a
    shorter model is padded with zero taps, in both paths alike.
    """
    scn = load_scenario("flying-height-1650", duration_s=0.5)
    scn.params.setdefault("inverse_controller", {}).update(
        identification_end_s=0.2, control_start_s=0.3)
    scn.params.setdefault("adaptive_modeler", {}).update(model_taps=model_taps,
                                                         copy_period_samples=copy_period)
    block = run_inprocess(scn)
    _same(block, run_inprocess(scn, per_sample=True))
    assert len(block.weights[T.MODEL_WEIGHTS][0]) == 5000 // copy_period


def test_streamed_rows_are_the_kept_rows(tmp_path):
    """A run with a sink holds a bounded window and hands over every row once, in order."""
    import nfodd_bringup.inprocess as ip
    from nfodd_bringup.bag import read_bag
    from nfodd_bringup.recording import StreamedBag
    scn = _scenario(guard=True)
    kept = run_inprocess(scn, commands=COMMANDS)
    got, starts, snaps = [], [], []
    old = ip.ROW_WINDOW
    ip.ROW_WINDOW = 777  # many windows, edges at no special sample
    try:
        streamed = run_inprocess(scn, commands=COMMANDS,
                                 sink=lambda k0, r: (starts.append(k0), got.append(r.copy())),
                                 weights_sink=lambda k, mw, cw: snaps.append(
                                     (k.copy(), mw.copy(), cw.copy())))
        with StreamedBag(scn, tmp_path / "bag", ip.COLUMNS) as bag:
            bag.finish(run_inprocess(scn, commands=COMMANDS, sink=bag.rows,
                                     weights_sink=bag.weights))
    finally:
        ip.ROW_WINDOW = old
    assert streamed.signals == {} and streamed.weights == {}
    assert streamed.n_samples == kept.n_samples
    # the snapshots streamed with the windows (a window's worth at a time) are the kept ones
    assert max(len(k) for k, _, _ in snaps) <= 777 // 100 + 1
    for i, topic in enumerate((T.MODEL_WEIGHTS, T.CONTROLLER_WEIGHTS)):
        k, w = kept.weights[topic]
        assert np.array_equal(np.concatenate([s[0] for s in snaps]), k), topic
        assert np.concatenate([s[1 + i] for s in snaps]).tobytes() == w.tobytes(), topic
    assert max(len(r) for r in got) <= 777
    assert starts == list(np.cumsum([0] + [len(r) for r in got[:-1]]))
    rows = np.concatenate(got)
    for i, topic in enumerate(ip.COLUMNS):
        assert rows[:, i].tobytes() == kept.signals[topic].tobytes(), topic
    data = read_bag(tmp_path / "bag")
    for topic in ip.COLUMNS:
        assert data.float64[topic].tobytes() == kept.signals[topic].tobytes(), topic
        assert np.array_equal(data.log_time_ns[topic], np.arange(kept.n_samples) * 100_000)
    for topic, (k, w) in kept.weights.items():
        assert np.array_equal(data.weights[topic][0], k) and np.array_equal(
            data.weights[topic][1], w), topic


@pytest.mark.parametrize("copy_period", [1, 3])
def test_streamed_snapshots_every_few_samples(copy_period):
    """A snapshot every sample or every 3: a window's snapshots fit, none lost or repeated."""
    import nfodd_bringup.inprocess as ip
    scn = _scenario(guard=False)
    scn.params.setdefault("adaptive_modeler", {}).update(copy_period_samples=copy_period)
    kept = run_inprocess(scn)
    snaps = []
    old = ip.ROW_WINDOW
    ip.ROW_WINDOW = 500
    try:
        run_inprocess(scn, sink=lambda k0, r: None,
                      weights_sink=lambda k, mw, cw: snaps.append((k.copy(), mw.copy())))
    finally:
        ip.ROW_WINDOW = old
    k, w = kept.weights[T.MODEL_WEIGHTS]
    assert np.array_equal(np.concatenate([s[0] for s in snaps]), k)
    assert np.concatenate([s[1] for s in snaps]).tobytes() == w.tobytes()


def test_load_kernels_loads_the_run_s_own_signature():
    """load_kernels (before the timed loop) calls run_block with the argument types a run
    passes: a run after it adds no signature (none compiled or loaded inside the loop)."""
    import nfodd_bringup.inprocess as ip
    scn = load_scenario("flying-height-1650", duration_s=0.05)
    ip._kernels_loaded = False
    ip.load_kernels(scn)
    loaded = list(ip.run_block.signatures)
    assert loaded
    run_inprocess(scn)
    assert list(ip.run_block.signatures) == loaded

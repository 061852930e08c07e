"""nfodd_plant_sim.plant_report: the hysteresis experiment of docs/plant.md."""

import pytest

from nfodd_plant_sim.plant_report import hysteresis_experiment


def test_open_loop_plant_shows_15pct_and_closed_loop_removes_it():
    opened = hysteresis_experiment(50.0, {"head_loop": "open"}, cycles=2)
    closed = hysteresis_experiment(50.0, {"head_loop": "closed"}, cycles=2)
    assert opened["slider_width_pct"] == pytest.approx(15.0, abs=1.5)
    assert closed["slider_width_pct"] < 2.0

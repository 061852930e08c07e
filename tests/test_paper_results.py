"""The paper's results as acceptance bars, on the shipped scenarios (in-process, their seeds).

Each experiment runs end to end (identification, control) in a few seconds; the assertions are
the paper's numbers (section 4), not values produced by this code.
"""

import numpy as np
import pytest

from nfodd_bringup.inprocess import run_inprocess
from nfodd_bringup.metrics import compute_metrics
from nfodd_bringup.scenarios import load_scenario
from nfodd_common import topics as T


def _run(name):
    scn = load_scenario(name)
    r = run_inprocess(scn)
    return r, compute_metrics(scn.analysis_spec(), r.signals)


@pytest.mark.parametrize("name,paper_reduction_pct", [("flying-height-1650", 67.0), ("flying-height-800", 65.0)])
def test_flying_height_variation_reduced_at_least_as_paper(name, paper_reduction_pct):
    r, m = _run(name)
    assert m["fh_variation_reduction_pct"] >= paper_reduction_pct
    assert abs(m["fh_mean_after_nm"] - m["setpoint_nm"]) < 50.0
    assert m["convergence_time_s"] <= 3.0  # paper fig. 14: on at 6 s, converged by 9 s (NaN fails)
    # after take-off the slider never touches the disk, also not when AIC switches on
    true_fh = r.signals[T.PLANT_FLYING_HEIGHT_NM]
    assert np.all(true_fh[int(0.5 / 1e-4):] > 0.0)


def test_hysteresis_reduced_at_least_90_percent():
    _, m = _run("hysteresis-50um")
    assert m["hysteresis_width_open_pct"] == pytest.approx(15.0, abs=2.0)  # the paper's 15 % imprecision
    assert m["hysteresis_reduction_pct"] >= 90.0


def test_tracking_error_within_paper_band():
    _, m = _run("tracking")
    assert m["disk_deformation_pp_nm"] == pytest.approx(2000.0, rel=0.1)
    assert m["tracking_error_peak_nm"] <= 50.0  # paper fig. 10: within +-50 nm


@pytest.mark.parametrize("seed", [11, 12, 13, 14, 15])
def test_flying_height_800_reaches_setpoint_on_other_seeds(seed):
    """Not only the shipped seed: the flying height settles at the setpoint (within
    20 nm) within 1.5 s of switch-on, without contact. Seed 13 stalled at ~1420 nm when the DC
    channel's regressor was the command's mean, which depends on where the LDV's zero puts the
    disk."""
    scn = load_scenario("flying-height-800", seed=seed, duration_s=7.5)
    r = run_inprocess(scn)
    fh = r.signals[T.LDV_FLYING_HEIGHT_NM]
    assert abs(fh[int(7.0 / 1e-4):].mean() - 800.0) <= 20.0
    assert np.all(r.signals[T.PLANT_FLYING_HEIGHT_NM][int(0.5 / 1e-4):] > 0.0)

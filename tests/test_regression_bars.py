"""Regression bars: the README's headline numbers on fixed seeds, within tight tolerances.

The pinned values and their tolerances live in tests/data/regression_bars.yaml (re-measured on
purpose with ``python scripts/pin_regression_bars.py``); the metric list and seeds in
tests/regression_bars.py. The paper's bars (tests/test_paper_results.py) are far below what the
project reaches, so a change that loses part of it (e.g. the filtered-x regressor fed the raw
command: flying-height-1650 p-p after 43 -> 48 nm) passes them and fails these.
"""

import pytest

import regression_bars as rb

BARS = rb.load()


def test_every_shipped_scenario_and_seed_is_pinned():
    from nfodd_bringup.scenarios import config_dir
    shipped = sorted(p.stem for p in config_dir().glob("*.yaml"))
    assert sorted(BARS["bars"]) == shipped == sorted(rb.SEEDS)
    for scn, seeds in rb.SEEDS.items():
        assert sorted(BARS["bars"][scn]) == sorted(seeds), scn
    for scn, seed, pinned in rb.cases(BARS):
        kind = next(k for k, keys in rb.METRICS.items() if set(keys) == set(pinned))
        assert set(pinned) == set(rb.METRICS[kind]) and set(pinned) <= set(BARS["tolerances"])
    # the tolerances are those of the issue that asked for the bars, or tighter
    tol = BARS["tolerances"]
    assert tol["fh_pp_after_nm"] <= 0.5 and tol["fh_variation_reduction_pct"] <= 0.3
    assert tol["tracking_error_peak_nm"] <= 2.0


def test_compare_flags_a_move_beyond_the_tolerance_and_only_that():
    tol = {"a": 0.5, "b": 0.3}
    assert rb.compare({"a": 43.0, "b": 96.2}, {"a": 43.5, "b": 95.9}, tol) == []
    bad = rb.compare({"a": 43.0, "b": 96.2}, {"a": 43.6, "b": 96.2}, tol)
    assert len(bad) == 1 and bad[0].startswith("a:")
    assert rb.compare({"a": None}, {"a": 0.1}, tol) and rb.compare({"a": 0.1}, {"a": None}, tol)
    assert rb.compare({"a": 1.0}, {"a": float("nan")}, tol)  # NaN never within a tolerance


@pytest.mark.parametrize("scenario,seed,pinned", rb.cases(BARS),
                         ids=[f"{s}-seed{k}" for s, k, _ in rb.cases(BARS)])
def test_readme_numbers_hold(scenario, seed, pinned):
    got = rb.measure(scenario, seed)
    bad = rb.compare(pinned, got, BARS["tolerances"])
    assert not bad, (f"{scenario} seed {seed} moved: " + "; ".join(bad) +
                     " (a change meant to move them: python scripts/pin_regression_bars.py, "
                     "and say why in the commit)")

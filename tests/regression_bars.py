"""The regression bars: the README's headline numbers of every shipped scenario, re-measured.

:data:`BARS_FILE` (``tests/data/regression_bars.yaml``) holds, for each shipped scenario
(``src/nfodd_bringup/config/*.yaml``, not the fault scenarios) and a few fixed seeds, the metrics
the README quotes as one in-process run measured them, and the tolerance of each metric (both
reviewed data: the file is changed on purpose, with the reason in the commit).
``tests/test_regression_bars.py`` re-runs each (scenario, seed) and fails when a metric moved by
more than its tolerance; ``scripts/pin_regression_bars.py`` re-measures and rewrites the file on
purpose. The paper's bars stay in ``tests/test_paper_results.py`` as acceptance bars.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List, Mapping, Optional

import yaml

BARS_FILE = Path(__file__).resolve().parent / "data" / "regression_bars.yaml"

#: the metrics the README quotes, per run kind
METRICS: Dict[str, List[str]] = {
    "flying_height": ["fh_pp_before_nm", "fh_pp_after_nm", "fh_variation_reduction_pct",
                      "fh_mean_error_after_nm", "convergence_time_s"],
    "tracking": ["tracking_error_peak_nm", "tracking_error_rms_nm",
                 "tracking_error_vs_disk_peak_nm", "disk_deformation_pp_nm"],
    "hysteresis": ["hysteresis_width_open_pct", "hysteresis_width_aic_pct",
                   "hysteresis_reduction_pct"],
}

#: how far each metric may move before a bar fails, for a file that has none yet (the file's
#: ``tolerances`` are the ones tests use; scripts/pin_regression_bars.py keeps them)
DEFAULT_TOLERANCES: Dict[str, float] = {
    "fh_pp_before_nm": 0.5,            # the free flight: the plant, disk and LDV alone
    "fh_pp_after_nm": 0.5,
    "fh_variation_reduction_pct": 0.3,
    "fh_mean_error_after_nm": 0.1,
    "convergence_time_s": 0.025,       # about two one-revolution windows (1/90 s each)
    "tracking_error_peak_nm": 2.0,
    "tracking_error_rms_nm": 0.3,
    "tracking_error_vs_disk_peak_nm": 2.0,
    "disk_deformation_pp_nm": 1.0,
    "hysteresis_width_open_pct": 0.05,
    "hysteresis_width_aic_pct": 0.05,
    "hysteresis_reduction_pct": 0.3,
}

#: the seeds pinned per scenario (hysteresis: its bench test has no disk, spindle or LDV
#: randomness, seeds differ only in noise)
SEEDS: Dict[str, List[int]] = {
    "flying-height-1650": [1, 2, 1001],
    "flying-height-800": [1, 2, 1001],
    "tracking": [1, 2, 1001],
    "hysteresis-50um": [1, 1001],
    "hysteresis-5um": [1, 1001],
}


def measure(scenario: str, seed: int) -> Dict[str, Optional[float]]:
    """One in-process run of a shipped scenario: its README metrics (None: NaN, not converged)."""
    from nfodd_bringup.inprocess import run_inprocess
    from nfodd_bringup.metrics import compute_metrics
    from nfodd_bringup.scenarios import load_scenario

    scn = load_scenario(scenario, seed=seed)
    spec = scn.metrics_spec()
    m = compute_metrics(spec, run_inprocess(scn).signals)
    out: Dict[str, Optional[float]] = {}
    for key in METRICS[m_kind(spec)]:
        v = float(m[key])
        out[key] = None if math.isnan(v) else v
    return out


def m_kind(spec) -> str:
    """The run kind of a metrics spec (an AnalysisSpec or its dict form)."""
    return spec["kind"] if isinstance(spec, Mapping) else spec.kind


def load(path: Path = BARS_FILE) -> dict:
    return yaml.safe_load(path.read_text())


def cases(bars: Mapping) -> List[tuple]:
    """(scenario, seed, pinned metrics) of every bar in the file."""
    return [(scn, int(seed), dict(vals)) for scn, by_seed in bars["bars"].items()
            for seed, vals in by_seed.items()]


def compare(pinned: Mapping, got: Mapping, tolerances: Mapping) -> List[str]:
    """One line per metric outside its tolerance (an empty list: every bar holds)."""
    bad = []
    for key, want in pinned.items():
        have = got.get(key)
        tol = float(tolerances[key])
        if want is None or have is None:
            if want is not have:
                bad.append(f"{key}: pinned {want}, measured {have}")
            continue
        if not abs(have - want) <= tol:
            bad.append(f"{key}: pinned {want:.4f} +- {tol:g}, measured {have:.4f} "
                       f"({have - want:+.4f})")
    return bad

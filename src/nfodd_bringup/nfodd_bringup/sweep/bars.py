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
The paper's acceptance bars for sweeps, and the direction in which each metric gets worse.

One place: ``tests/test_paper_results.py`` and the README's results table quote the same
numbers. The bars are keyed by the paper experiment a scenario's parameters reproduce
(``AnalysisSpec.paper_experiment``), not by the scenario's name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Dict, Optional, Tuple


@dataclass(frozen=True)
class Bar:
    """An acceptance bar: ``lo <= metric <= hi`` (either side may be open)."""

    metric: str
    lo: Optional[float]
    hi: Optional[float]
    paper: str

    def met(self, value: Any) -> bool:
        try:
            v = float(value)
        except (TypeError, ValueError):
            return False
        if not math.isfinite(v):
            return False
        return (self.lo is None or v >= self.lo) and (self.hi is None or v <= self.hi)

    def text(self) -> str:
        if self.lo is not None and self.hi is not None:
            return f"{self.lo:g} <= {self.metric} <= {self.hi:g}"
        if self.lo is not None:
            return f"{self.metric} >= {self.lo:g}"
        return f"{self.metric} <= {self.hi:g}"


_NO_CONTACT = Bar("contact_samples_after_takeoff", None, 0.0,
                  "the slider never touches the disk after take-off")

_NO_RELOAD = Bar("supervisor_reloads", None, 0.0,
                 "beyond the paper: no near-contact retract and reload (the share that has "
                 "none)")

#: paper experiment (``AnalysisSpec.paper_experiment``, derived from the parameters) -> its
#: bars (paper section 4; tests/test_paper_results.py).
PAPER_BARS: Dict[str, Tuple[Bar, ...]] = {
    "tracking": (
        Bar("disk_deformation_pp_nm", 1800.0, 2200.0, "a 2 um deformation (+-10 %)"),
        Bar("tracking_error_peak_nm", None, 50.0, "tracking error within +-50 nm (fig. 10)"),
        Bar("tracking_repeatable_peak_nm", None, 5.0,
            "beyond the paper: the repeatable part of the error within 5 nm"),
        Bar("tracking_peak_over_floor", None, 1.2,
            "beyond the paper: the peak within 1.2 x the seed's flutter-only floor"),
        _NO_RELOAD,
    ),
    "hysteresis-50um": (
        Bar("hysteresis_width_open_pct", 13.0, 17.0, "15 % open-loop imprecision (+-2)"),
        Bar("hysteresis_reduction_pct", 90.0, None, "hysteresis reduced 90 % (fig. 7)"),
    ),
    "hysteresis-5um": (),  # the paper: "a straight line", no number
    "flying-height-1650": (
        Bar("fh_variation_reduction_pct", 67.0, None, "flying-height variation -67 % (fig. 14)"),
        Bar("fh_mean_error_after_nm", -50.0, 50.0, "mean flying height at the setpoint (+-50 nm)"),
        _NO_CONTACT,
        _NO_RELOAD,
    ),
    "flying-height-800": (
        Bar("fh_variation_reduction_pct", 65.0, None, "flying-height variation -65 % (fig. 15)"),
        Bar("fh_mean_error_after_nm", -50.0, 50.0, "mean flying height at the setpoint (+-50 nm)"),
        _NO_CONTACT,
        _NO_RELOAD,
    ),
}

#: metric -> "high" (worse when larger), "low" (worse when smaller), "abs" (worse away from 0).
WORSE_WHEN: Dict[str, str] = {
    "tracking_error_peak_nm": "high", "tracking_error_rms_nm": "high",
    "tracking_error_vs_disk_peak_nm": "high",
    "tracking_repeatable_peak_nm": "high", "tracking_floor_peak_nm": "low",
    "tracking_peak_over_floor": "high", "supervisor_reloads": "high", "tracking_error_pct": "high",
    "hysteresis_width_open_pct": "high", "hysteresis_width_aic_pct": "high",
    "hysteresis_reduction_pct": "low",
    "fh_pp_after_nm": "high", "fh_variation_reduction_pct": "low",
    "fh_mean_error_after_nm": "abs", "convergence_time_s": "high",
    "landed_samples_before_takeoff": "high", "contact_samples_after_takeoff": "high",
    "model_error_db": "high", "model_error_db_end": "high",
}


def bars_for(paper_experiment: Optional[str]) -> Tuple[Bar, ...]:
    """Return the bars of a paper experiment (``AnalysisSpec.paper_experiment``); none if None."""
    return PAPER_BARS.get(paper_experiment, ()) if paper_experiment else ()

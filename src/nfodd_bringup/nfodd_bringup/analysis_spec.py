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
What the analysis of a run needs to know about its scenario, derived from its parameters.

:func:`analysis_spec` reads a :class:`~nfodd_bringup.scenarios.Scenario`'s node parameters
(never its name): the kind is the controller's ``mode`` (``tracking``, ``hysteresis``,
``flying_height``); the phase times are the controller's ``identification_end_s`` and
``control_start_s``; the setpoint, the hysteresis sine and its open-loop phase, and the disk
deformation come from the controller and plant parameters. Every analysis window follows from
these (the paper's windows for the paper's timing), unless it is overridden:

| window | default | paper |
|---|---|---|
| tracking window | control_start_s + [0.45, 0.5] s | fig. 10: 2.45-2.5 s |
| flying height "before" | control_start_s + [-1.0, -0.9] s | fig. 14b/15b: 5.0-5.1 s |
| flying height "after" | control_start_s + [3.0, 3.1] s | fig. 14c/15c: 9.0-9.1 s |
| hysteresis open loop | [open_loop_start_s + one sine period, open_loop_end_s] | fig. 7/8 |
| hysteresis AIC | :func:`default_aic_window` | fig. 7/8 |
| take-off zoom | [0.25, 0.35] s | fig. 13a |
| free-flight zoom | identification_end_s + [0, 0.1] s | fig. 13b: 2.0-2.1 s |

The open-loop window skips the sine's first cycle (it starts on the virgin curve), unless the
phase is shorter than two periods, then it is the whole phase.

Metrics, figures, the report and both CLIs take an :class:`AnalysisSpec`; a bag carries one as
JSON (``AnalysisSpec.to_dict``) and the whole scenario beside it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Dict, Mapping, Optional, Tuple

if TYPE_CHECKING:  # pragma: no cover
    from .scenarios import Scenario

Window = Tuple[float, float]

#: The analysis kinds: the inverse controller's modes.
KINDS = ("tracking", "hysteresis", "flying_height")

TRACKING_WINDOW_FROM_CONTROL_S = (0.45, 0.5)
BEFORE_WINDOW_FROM_CONTROL_S = (-1.0, -0.9)
AFTER_WINDOW_FROM_CONTROL_S = (3.0, 3.1)
TAKEOFF_ZOOM_S = (0.25, 0.35)
FREE_ZOOM_FROM_IDENTIFICATION_END_S = (0.0, 0.1)
AIC_SETTLE_S = 0.5
AIC_WINDOW_SPAN_S = 1.0

#: The paper's experiments (section 4) and the parameter that tells them apart.
PAPER_SETPOINTS_NM = {1650.0: "flying-height-1650", 800.0: "flying-height-800"}
PAPER_STROKES_UM = {50.0: "hysteresis-50um", 5.0: "hysteresis-5um"}
PAPER_DISK_DEFORMATION_PP_UM = 2.0

_WINDOWS = ("tracking_window_s", "window_before_s", "window_after_s", "hysteresis_window_open_s",
            "hysteresis_window_aic_s", "takeoff_zoom_s", "free_zoom_s", "tracking_zoom_s")


class MetricsError(ValueError):
    """A scenario that cannot be analysed (unknown kind, bad window)."""


def _pair(v, what: str) -> Window:
    try:
        a, b = (float(x) for x in v)
    except Exception:
        raise MetricsError(f"{what} must be [a, b] in seconds, got {v!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)) or b <= a:
        raise MetricsError(f"{what} must have a < b, got [{a:g}, {b:g}]")
    return a, b


def _shift(t0: float, rel: Window) -> Window:
    return (t0 + rel[0], t0 + rel[1])


def default_aic_window(control_start_s: float, t_end: float,
                       open_window: Optional[Window]) -> Optional[Window]:
    """
    Return the last 1 s of [control_start_s + 0.5 s, t_end] outside the open-loop window.

    If the open-loop window lies inside that span, the longer part before or after it; None if
    nothing is left.
    """
    a, b = control_start_s + AIC_SETTLE_S, t_end
    if b <= a:
        return None
    if open_window is not None:
        oa, ob = open_window
        if oa < b and ob > a:  # overlap
            before = (a, min(b, oa))
            after = (max(a, ob), b)
            la, lb = before[1] - before[0], after[1] - after[0]
            if max(la, lb) <= 0:
                return None
            a, b = after if lb >= la else before
    return (max(a, b - AIC_WINDOW_SPAN_S), b)


@dataclass(frozen=True)
class AnalysisSpec:
    """One run's analysis: kind, phase times, setpoint or sine, and window overrides (s)."""

    name: str
    kind: str
    identification_end_s: float = 2.0
    control_start_s: float = 2.0
    duration_s: Optional[float] = None
    setpoint_nm: Optional[float] = None            # flying_height
    open_loop_start_s: Optional[float] = None      # hysteresis: open-loop sine phase
    open_loop_end_s: Optional[float] = None
    hysteresis_frequency_hz: Optional[float] = None
    hysteresis_stroke_um: Optional[float] = None   # peak-to-peak of the sine
    head_loop: Optional[str] = None                # hysteresis: the plant's head loop
    disk_deformation_pp_um: Optional[float] = None  # tracking
    tracking_window_s: Optional[Window] = None
    window_before_s: Optional[Window] = None
    window_after_s: Optional[Window] = None
    hysteresis_window_open_s: Optional[Window] = None
    hysteresis_window_aic_s: Optional[Window] = None
    takeoff_zoom_s: Optional[Window] = None
    free_zoom_s: Optional[Window] = None
    tracking_zoom_s: Optional[Window] = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise MetricsError(f"unknown scenario kind '{self.kind}' for '{self.name}' "
                               f"(the controller's mode: {', '.join(KINDS)})")
        for key in ("identification_end_s", "control_start_s"):
            v = float(getattr(self, key))
            if not math.isfinite(v):
                raise MetricsError(f"{key} must be finite, got {v}")
            object.__setattr__(self, key, v)
        if self.kind == "flying_height" and self.setpoint_nm is None:
            raise MetricsError(f"flying-height scenario '{self.name}' has no setpoint_nm")
        for key in _WINDOWS:
            v = getattr(self, key)
            if v is not None:
                object.__setattr__(self, key, _pair(v, key))

    # ----------------------------------------------------------------------- windows
    def tracking_window(self) -> Window:
        return self.tracking_window_s or _shift(self.control_start_s,
                                                TRACKING_WINDOW_FROM_CONTROL_S)

    def before_window(self) -> Window:
        return self.window_before_s or _shift(self.control_start_s, BEFORE_WINDOW_FROM_CONTROL_S)

    def after_window(self) -> Window:
        return self.window_after_s or _shift(self.control_start_s, AFTER_WINDOW_FROM_CONTROL_S)

    def open_window(self) -> Optional[Window]:
        """Return the open-loop hysteresis window; None if the scenario has no open-loop phase."""
        if self.hysteresis_window_open_s is not None:
            return self.hysteresis_window_open_s
        a, b = self.open_loop_start_s, self.open_loop_end_s
        if a is None or b is None or b <= a:
            return None
        if self.hysteresis_frequency_hz:
            period = 1.0 / self.hysteresis_frequency_hz
            if b - (a + period) >= period:  # skip the first cycle (virgin curve)
                return (a + period, b)
        return (a, b)

    def aic_window(self, t_end_s: float) -> Optional[Window]:
        """Return the hysteresis AIC window of a run recorded until t_end_s."""
        if self.hysteresis_window_aic_s is not None:
            return self.hysteresis_window_aic_s
        return default_aic_window(self.control_start_s, t_end_s, self.open_window())

    def takeoff_zoom(self) -> Window:
        return self.takeoff_zoom_s or TAKEOFF_ZOOM_S

    def free_zoom(self) -> Window:
        return self.free_zoom_s or _shift(self.identification_end_s,
                                          FREE_ZOOM_FROM_IDENTIFICATION_END_S)

    def tracking_zoom(self) -> Window:
        return self.tracking_zoom_s or self.tracking_window()

    # ----------------------------------------------------------------------- paper
    @property
    def paper_experiment(self) -> Optional[str]:
        """Return the paper experiment these parameters reproduce (report.PAPER key), or None."""
        def match(value, table):
            if value is None:
                return None
            return next((k for v, k in table.items() if math.isclose(value, v, rel_tol=1e-9)),
                        None)
        if self.kind == "flying_height":
            return match(self.setpoint_nm, PAPER_SETPOINTS_NM)
        if self.kind == "hysteresis":
            return match(self.hysteresis_stroke_um, PAPER_STROKES_UM) \
                if self.head_loop in (None, "open") else None
        if self.disk_deformation_pp_um is None or math.isclose(
                self.disk_deformation_pp_um, PAPER_DISK_DEFORMATION_PP_UM, rel_tol=1e-9):
            return "tracking"
        return None

    # ----------------------------------------------------------------------- (de)serialise
    def replace(self, **changes) -> "AnalysisSpec":
        """Return a copy with the given fields changed (None values are ignored)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def to_dict(self) -> Dict[str, object]:
        """Return the set fields (windows as [a, b]); :meth:`from_dict` reads it back."""
        out: Dict[str, object] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is not None:
                out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def resolved_windows(self, t_end_s: Optional[float] = None) -> Dict[str, object]:
        """Return the windows this run is analysed over (for the report)."""
        t_end = self.duration_s if t_end_s is None else t_end_s
        w: Dict[str, object] = {}
        if self.kind == "tracking":
            w["tracking_window_s"] = self.tracking_window()
        elif self.kind == "hysteresis":
            w["hysteresis_window_open_s"] = self.open_window()
            if t_end is not None:
                w["hysteresis_window_aic_s"] = self.aic_window(t_end)
        else:
            w["window_before_s"] = self.before_window()
            w["window_after_s"] = self.after_window()
        return {k: (list(v) if v else None) for k, v in w.items()}

    @classmethod
    def from_dict(cls, d: Mapping) -> "AnalysisSpec":
        """Build an AnalysisSpec from :meth:`to_dict`'s output; unknown keys are ignored."""
        if not isinstance(d, Mapping):
            raise MetricsError(f"scenario spec must be a mapping, got {type(d).__name__}")
        if "kind" not in d:
            raise MetricsError(f"scenario '{d.get('name', '?')}' does not say its kind "
                               f"({', '.join(KINDS)})")
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {k: v for k, v in d.items() if k in names and v is not None}
        kw.setdefault("name", str(d.get("kind")))
        return cls(**kw)


def analysis_spec(scenario: "Scenario") -> AnalysisSpec:
    """
    Derive the analysis of a scenario from its controller and plant parameters.

    Raises ConfigError for parameters the cores reject and MetricsError for an unknown mode.
    """
    from nfodd_aic.controller import ControllerConfig
    from nfodd_common.params import from_mapping
    from nfodd_plant_sim.plant import plant_config_from_mapping

    c = from_mapping(ControllerConfig, scenario.controller)
    kw: Dict[str, object] = {
        "name": scenario.name, "kind": c.mode, "duration_s": float(scenario.duration_s),
        "identification_end_s": c.identification_end_s, "control_start_s": c.control_start_s}
    if c.mode == "flying_height":
        kw["setpoint_nm"] = c.setpoint_nm
    elif c.mode == "hysteresis":
        plant = plant_config_from_mapping(scenario.node_params("plant_sim"))
        kw.update(open_loop_start_s=c.open_loop_start_s, open_loop_end_s=c.open_loop_end_s,
                  hysteresis_frequency_hz=c.hysteresis_frequency_hz,
                  hysteresis_stroke_um=2.0 * c.hysteresis_amplitude_nm / 1000.0,
                  head_loop=plant.head.head_loop)
    elif c.mode == "tracking":
        plant = plant_config_from_mapping(scenario.node_params("plant_sim"))
        kw["disk_deformation_pp_um"] = plant.disk.disk_deformation_pp_um
    return AnalysisSpec(**kw)

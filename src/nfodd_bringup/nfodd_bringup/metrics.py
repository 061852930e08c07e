"""The paper's figures of merit, computed from per-sample signals (one implementation, shared by
the in-process runner and ``nfodd analyse``).

``compute_metrics(scenario, signals)``: ``signals`` maps the topic names of
``nfodd_common.topics`` to per-sample arrays (element k is sample k, t = k x 100 us);
``scenario`` is a dict with ``name`` and the timing/window keys below. A window [a, b] s means
the samples k with a <= k x 1e-4 < b. Metrics whose topics are absent (or whose window lies
outside the run) are left out and named, with the reason, in the returned ``"_missing"`` list.
All values are floats (nm, %, dB or s; NaN where undefined).

Scenario keys: ``name`` (tracking, hysteresis-50um, hysteresis-5um, flying-height-1650,
flying-height-800), ``identification_end_s`` (2.0), ``control_start_s`` (2.0; 6.0 for
flying-height), ``open_loop_start_s``/``open_loop_end_s`` (hysteresis open-loop sine phase),
``setpoint_nm`` (flying height; default from the name), and the optional window overrides
``window_before_s``, ``window_after_s``, ``tracking_window_s``, ``hysteresis_window_open_s``,
``hysteresis_window_aic_s`` (each ``[a, b]`` in s).

Topics: system error = ``/nfodd/aic/system_error_nm`` (M x - d), LDV slider/disk/flying height =
``/nfodd/ldv/*``, PZT drive = ``/nfodd/pzt/drive``, command x = ``/nfodd/aic/command_nm``, model
error = ``/nfodd/aic/model_error_nm``, true flying height = ``/nfodd/plant/flying_height_nm``.

| key | scenarios | definition |
|---|---|---|
| ``tracking_error_peak_nm`` | tracking | max abs(system error) over the tracking window (default [2.45, 2.5] s, fig. 10) |
| ``tracking_error_rms_nm`` | tracking | rms of the system error over [control_start_s + 0.5 s, end of run] ("after convergence") |
| ``tracking_error_vs_disk_peak_nm`` | tracking | max abs(e - mean(e)) over the tracking window, e = LDV slider - LDV disk (the head against the disk, constant gap removed) |
| ``disk_deformation_pp_nm`` | tracking | max - min of the LDV disk displacement over the tracking window, extended to at least one revolution (1/90 s) from its start |
| ``tracking_error_pct`` | tracking | 100 x tracking_error_peak_nm / disk_deformation_pp_nm |
| ``hysteresis_width_open_pct`` | hysteresis-* | loop width (below) of LDV slider (output) vs PZT drive (input) over the open-loop window (default [open_loop_start_s, open_loop_end_s]) |
| ``hysteresis_width_aic_pct`` | hysteresis-* | loop width of LDV slider vs M x = command delayed by 20 samples (the reference model output) over the AIC window (default: the last 1 s of [control_start_s + 0.5 s, end] that does not overlap the open-loop window; if the open-loop window lies inside, the longer part before/after it) |
| ``hysteresis_reduction_pct`` | hysteresis-* | 100 x (1 - width_aic / width_open) |
| ``setpoint_nm`` | flying-height-* | the scenario's flying-height setpoint |
| ``fh_mean_before_nm``, ``fh_pp_before_nm`` | flying-height-* | mean and max - min of the LDV flying height over the before window (default [5.0, 5.1] s, fig. 14b/15b) |
| ``fh_midrange_before_nm`` | flying-height-* | (max + min) / 2 over the before window (the paper's "average" is this) |
| ``fh_mean_after_nm``, ``fh_pp_after_nm``, ``fh_midrange_after_nm`` | flying-height-* | the same over the after window (default [9.0, 9.1] s, fig. 14c/15c) |
| ``fh_variation_reduction_pct`` | flying-height-* | 100 x (1 - fh_pp_after_nm / fh_pp_before_nm) |
| ``fh_mean_error_after_nm`` | flying-height-* | fh_mean_after_nm - setpoint_nm |
| ``convergence_time_s`` | flying-height-* | t_c - control_start_s, t_c the start of the first one-revolution window (contiguous windows of 1/90 s from control_start_s) from which every later full window has rms(fh - setpoint) below the band: the larger of 1.5 x rms(fh - setpoint) over the last 0.5 s of the run and 0.1 x rms(fh - setpoint) over the 0.5 s before control; NaN if none |
| ``contact_samples`` | flying-height-* | number of samples with true flying height <= 0 (plant topic; count as a float) |
| ``model_error_db`` | all | 10 log10(mean(model_error^2) / mean(s^2)) over [identification_end_s - 0.2, identification_end_s], s = LDV slider minus its mean over that window |
| ``model_error_db_end`` | all | the same over the last 0.5 s of the run |

Loop width (:func:`loop_width_pct`): the input's samples are split into monotonic runs (rising:
input increasing, falling: decreasing); on a grid of 201 input levels spanning the central 90 %
of the input range, each run that covers a level gives the output there by linear
interpolation; the rising (falling) branch at a level is the mean over the rising (falling)
runs. The width is the maximum over levels of abs(rising - falling), divided by the output's
peak-to-peak (max - min) over the window, times 100.
"""

from __future__ import annotations

import math
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_plant_sim.hysteresis import loop_width_pct as plant_loop_width_pct

TS = C.SAMPLE_PERIOD_S
REV_S = 1.0 / C.SPINDLE_HZ

SCENARIOS = ("tracking", "hysteresis-50um", "hysteresis-5um", "flying-height-1650",
             "flying-height-800")

DEFAULT_TRACKING_WINDOW_S = (2.45, 2.5)
DEFAULT_BEFORE_WINDOW_S = (5.0, 5.1)
DEFAULT_AFTER_WINDOW_S = (9.0, 9.1)
TRACKING_SETTLE_S = 0.5
CONVERGENCE_FACTOR = 1.5
CONVERGENCE_BEFORE_FRACTION = 0.1
CONVERGENCE_REFERENCE_S = 0.5
MODEL_ERROR_IDENT_SPAN_S = 0.2
MODEL_ERROR_END_SPAN_S = 0.5
AIC_WINDOW_SPAN_S = 1.0
LOOP_GRID_POINTS = 201


class MetricsError(ValueError):
    """The scenario given to compute_metrics is unusable (unknown name, bad window)."""


def scenario_kind(name: str) -> str:
    """'tracking', 'hysteresis' or 'flying-height' for a scenario name."""
    if name == "tracking" or name.startswith("tracking"):
        return "tracking"
    if name.startswith("hysteresis"):
        return "hysteresis"
    if name.startswith("flying-height"):
        return "flying-height"
    raise MetricsError(f"unknown scenario '{name}' (known: {', '.join(SCENARIOS)})")


def default_scenario(name: str) -> dict:
    """The paper's timing for a scenario name (used when a bag carries no parameters)."""
    kind = scenario_kind(name)
    sc = {"name": name, "identification_end_s": 2.0,
          "control_start_s": 6.0 if kind == "flying-height" else 2.0}
    if kind == "flying-height":
        try:
            sc["setpoint_nm"] = float(name.rsplit("-", 1)[1])
        except (IndexError, ValueError):
            pass
    return sc


# ---------------------------------------------------------------------------------------------
# helpers

def _idx(t: float) -> int:
    return int(round(t / TS))


def _window(sig: np.ndarray, a: float, b: float) -> np.ndarray:
    i0, i1 = max(0, _idx(a)), min(len(sig), _idx(b))
    return sig[i0:i1] if i1 > i0 else sig[0:0]


def _pair(v, what: str) -> Tuple[float, float]:
    try:
        a, b = (float(x) for x in v)
    except Exception:
        raise MetricsError(f"{what} must be [a, b] in seconds, got {v!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)) or b <= a:
        raise MetricsError(f"{what} must have a < b, got [{a}, {b}]")
    return a, b


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else float("nan")


def loop_width_pct(input_signal: Sequence[float], output_signal: Sequence[float],
                   grid_points: int = LOOP_GRID_POINTS, central: float = 0.9) -> float:
    """Hysteresis loop width in % of the output peak-to-peak (definition in the module doc).

    NaN if the loop has no rising or no falling run covering the grid, or a flat output.
    """
    x = np.asarray(input_signal, dtype=float).ravel()
    y = np.asarray(output_signal, dtype=float).ravel()
    n = min(x.size, y.size)
    x, y = x[:n], y[:n]
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 4:
        return float("nan")
    lo, hi = float(x.min()), float(x.max())
    ypp = float(y.max() - y.min())
    if hi <= lo or ypp <= 0:
        return float("nan")
    # One definition of the loop width: the plant's calibration uses the same function.
    try:
        return plant_loop_width_pct(x, y, n_grid=grid_points, central=central)
    except ValueError:  # no rising or no falling branch over the grid
        return float("nan")


# ---------------------------------------------------------------------------------------------

def compute_metrics(scenario: Mapping, signals: Mapping[str, np.ndarray]) -> Dict[str, object]:
    """The figures of merit of one run (see the module docstring for every key)."""
    if "name" not in scenario:
        raise MetricsError("scenario has no 'name'")
    name = str(scenario["name"])
    kind = scenario_kind(name)
    sc = dict(default_scenario(name))
    sc.update({k: v for k, v in scenario.items() if v is not None})
    sig = {k: np.asarray(v, dtype=float).ravel() for k, v in signals.items() if v is not None}
    out: Dict[str, object] = {}
    missing: List[str] = []

    def need(keys: Sequence[str], topics: Sequence[str]) -> bool:
        absent = [t for t in topics if t not in sig or len(sig[t]) == 0]
        if absent:
            missing.append(f"{', '.join(keys)}: missing topic(s) {', '.join(absent)}")
            return False
        return True

    def win_ok(keys: Sequence[str], w: Tuple[float, float], topics: Sequence[str], label: str) -> bool:
        n = min(len(sig[t]) for t in topics)
        if _idx(w[0]) < 0 or _idx(w[1]) > n:
            missing.append(f"{', '.join(keys)}: {label} [{w[0]:g}, {w[1]:g}] s is outside the "
                           f"recorded {n * TS:g} s")
            return False
        return True

    ctrl = float(sc.get("control_start_s", 2.0))
    ident_end = float(sc.get("identification_end_s", 2.0))

    # ---------------- tracking
    if kind == "tracking":
        tw = _pair(sc.get("tracking_window_s", DEFAULT_TRACKING_WINDOW_S), "tracking_window_s")
        se = T.AIC_SYSTEM_ERROR_NM
        keys = ["tracking_error_peak_nm", "tracking_error_rms_nm"]
        if need(keys, [se]):
            if win_ok(keys[:1], tw, [se], "tracking window"):
                out["tracking_error_peak_nm"] = float(np.max(np.abs(_window(sig[se], *tw))))
            rms_w = _window(sig[se], ctrl + TRACKING_SETTLE_S, len(sig[se]) * TS)
            if rms_w.size:
                out["tracking_error_rms_nm"] = _rms(rms_w)
            else:
                missing.append(f"tracking_error_rms_nm: run ends before control_start_s + "
                               f"{TRACKING_SETTLE_S:g} s")
        keys = ["tracking_error_vs_disk_peak_nm"]
        if need(keys, [T.LDV_SLIDER_NM, T.LDV_DISK_NM]) and \
                win_ok(keys, tw, [T.LDV_SLIDER_NM, T.LDV_DISK_NM], "tracking window"):
            e = _window(sig[T.LDV_SLIDER_NM], *tw)
            dsk = _window(sig[T.LDV_DISK_NM], *tw)
            m = min(e.size, dsk.size)
            e = e[:m] - dsk[:m]
            out["tracking_error_vs_disk_peak_nm"] = float(np.max(np.abs(e - e.mean())))
        keys = ["disk_deformation_pp_nm", "tracking_error_pct"]
        if need(keys, [T.LDV_DISK_NM]):
            dw = (tw[0], max(tw[1], tw[0] + REV_S))
            if win_ok(keys, dw, [T.LDV_DISK_NM], "disk window"):
                x = _window(sig[T.LDV_DISK_NM], *dw)
                pp = float(np.max(x) - np.min(x))
                out["disk_deformation_pp_nm"] = pp
                if "tracking_error_peak_nm" in out:
                    out["tracking_error_pct"] = (out["tracking_error_peak_nm"] / pp * 100.0
                                                 if pp > 0 else float("nan"))
                else:
                    missing.append("tracking_error_pct: needs tracking_error_peak_nm")

    # ---------------- hysteresis
    if kind == "hysteresis":
        ow = sc.get("hysteresis_window_open_s")
        if ow is None and sc.get("open_loop_start_s") is not None \
                and sc.get("open_loop_end_s") is not None:
            ow = (sc["open_loop_start_s"], sc["open_loop_end_s"])
        ow = _pair(ow, "hysteresis_window_open_s") if ow is not None else None
        keys = ["hysteresis_width_open_pct"]
        if ow is None:
            missing.append("hysteresis_width_open_pct: scenario has no open_loop_start_s/"
                           "open_loop_end_s (or hysteresis_window_open_s)")
        elif need(keys, [T.LDV_SLIDER_NM, T.PZT_DRIVE]) and \
                win_ok(keys, ow, [T.LDV_SLIDER_NM, T.PZT_DRIVE], "open-loop window"):
            out["hysteresis_width_open_pct"] = loop_width_pct(_window(sig[T.PZT_DRIVE], *ow),
                                                              _window(sig[T.LDV_SLIDER_NM], *ow))
        keys = ["hysteresis_width_aic_pct"]
        if need(keys, [T.LDV_SLIDER_NM, T.AIC_COMMAND_NM]):
            n = min(len(sig[T.LDV_SLIDER_NM]), len(sig[T.AIC_COMMAND_NM]))
            aw = sc.get("hysteresis_window_aic_s")
            if aw is not None:
                aw = _pair(aw, "hysteresis_window_aic_s")
            else:
                aw = default_aic_window(ctrl, n * TS, ow)
            if aw is None:
                missing.append("hysteresis_width_aic_pct: no AIC window (run too short after "
                               "control start)")
            elif win_ok(keys, aw, [T.LDV_SLIDER_NM, T.AIC_COMMAND_NM], "AIC window"):
                d = C.REFERENCE_DELAY_SAMPLES
                mx = np.full(n, np.nan)
                mx[d:] = sig[T.AIC_COMMAND_NM][:n - d]
                out["hysteresis_width_aic_pct"] = loop_width_pct(
                    _window(mx, *aw), _window(sig[T.LDV_SLIDER_NM][:n], *aw))
        if "hysteresis_width_open_pct" in out and "hysteresis_width_aic_pct" in out:
            wo = out["hysteresis_width_open_pct"]
            out["hysteresis_reduction_pct"] = (100.0 * (1.0 - out["hysteresis_width_aic_pct"] / wo)
                                               if wo and math.isfinite(wo) else float("nan"))
        else:
            missing.append("hysteresis_reduction_pct: needs both loop widths")

    # ---------------- flying height
    if kind == "flying-height":
        sp = sc.get("setpoint_nm")
        sp = float(sp) if sp is not None else float("nan")
        out["setpoint_nm"] = sp
        fh = T.LDV_FLYING_HEIGHT_NM
        bw = _pair(sc.get("window_before_s", DEFAULT_BEFORE_WINDOW_S), "window_before_s")
        aw = _pair(sc.get("window_after_s", DEFAULT_AFTER_WINDOW_S), "window_after_s")
        for label, w, suffix in (("before window", bw, "before"), ("after window", aw, "after")):
            keys = [f"fh_mean_{suffix}_nm", f"fh_pp_{suffix}_nm", f"fh_midrange_{suffix}_nm"]
            if need(keys, [fh]) and win_ok(keys, w, [fh], label):
                x = _window(sig[fh], *w)
                out[f"fh_mean_{suffix}_nm"] = float(np.mean(x))
                out[f"fh_pp_{suffix}_nm"] = float(np.max(x) - np.min(x))
                out[f"fh_midrange_{suffix}_nm"] = float((np.max(x) + np.min(x)) / 2.0)
        if "fh_pp_before_nm" in out and "fh_pp_after_nm" in out:
            ppb = out["fh_pp_before_nm"]
            out["fh_variation_reduction_pct"] = (100.0 * (1.0 - out["fh_pp_after_nm"] / ppb)
                                                 if ppb > 0 else float("nan"))
        else:
            missing.append("fh_variation_reduction_pct: needs both windows")
        if "fh_mean_after_nm" in out:
            out["fh_mean_error_after_nm"] = out["fh_mean_after_nm"] - sp
        else:
            missing.append("fh_mean_error_after_nm: needs fh_mean_after_nm")
        if need(["convergence_time_s"], [fh]):
            if math.isnan(sp):
                missing.append("convergence_time_s: scenario has no setpoint_nm")
            else:
                out["convergence_time_s"] = convergence_time_s(sig[fh], sp, ctrl)
        if need(["contact_samples"], [T.PLANT_FLYING_HEIGHT_NM]):
            out["contact_samples"] = float(np.count_nonzero(sig[T.PLANT_FLYING_HEIGHT_NM] <= 0))

    # ---------------- all scenarios: modelling error
    keys = ["model_error_db", "model_error_db_end"]
    if need(keys, [T.AIC_MODEL_ERROR_NM, T.LDV_SLIDER_NM]):
        me, sl = sig[T.AIC_MODEL_ERROR_NM], sig[T.LDV_SLIDER_NM]
        n = min(len(me), len(sl))
        w = (ident_end - MODEL_ERROR_IDENT_SPAN_S, ident_end)
        if win_ok(keys[:1], w, [T.AIC_MODEL_ERROR_NM, T.LDV_SLIDER_NM], "identification window"):
            out["model_error_db"] = model_error_db(_window(me[:n], *w), _window(sl[:n], *w))
        w_end = (n * TS - MODEL_ERROR_END_SPAN_S, n * TS)
        if w_end[0] >= 0:
            out["model_error_db_end"] = model_error_db(_window(me[:n], *w_end),
                                                       _window(sl[:n], *w_end))
        else:
            missing.append("model_error_db_end: run shorter than 0.5 s")

    out["_missing"] = missing
    return out


def default_aic_window(control_start_s: float, t_end: float,
                       open_window: Optional[Tuple[float, float]]) -> Optional[Tuple[float, float]]:
    """Default AIC window of the hysteresis metric (see the module docstring)."""
    a, b = control_start_s + TRACKING_SETTLE_S, t_end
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
            if lb >= la:
                a, b = after
            else:
                a, b = before
    return (max(a, b - AIC_WINDOW_SPAN_S), b)


def model_error_db(model_error: np.ndarray, slider: np.ndarray) -> float:
    """10 log10(mean(e^2) / mean((s - mean s)^2)); NaN for empty or flat windows."""
    m = min(model_error.size, slider.size)
    if m == 0:
        return float("nan")
    e, s = model_error[:m], slider[:m]
    den = float(np.mean(np.square(s - s.mean())))
    num = float(np.mean(np.square(e)))
    if den <= 0 or num <= 0:
        return float("nan") if den <= 0 else float("-inf")
    return 10.0 * math.log10(num / den)


def convergence_time_s(fh: np.ndarray, setpoint_nm: float, control_start_s: float) -> float:
    """Convergence time of the flying height (definition in the module docstring)."""
    fh = np.asarray(fh, dtype=float)
    n = fh.size
    err = fh - setpoint_nm
    ref = _window(err, n * TS - CONVERGENCE_REFERENCE_S, n * TS)
    if ref.size == 0 or control_start_s >= n * TS:
        return float("nan")
    thr = CONVERGENCE_FACTOR * _rms(ref)
    # A run that keeps improving long after it settled would otherwise "converge" late: the band
    # is at least a tenth of the error before control (the variation AIC is there to remove).
    before = _window(err, control_start_s - CONVERGENCE_REFERENCE_S, control_start_s)
    if before.size:
        thr = max(thr, CONVERGENCE_BEFORE_FRACTION * _rms(before))
    per = REV_S / TS
    base = control_start_s / TS
    starts = []
    j = 0
    while True:
        s = int(round(base + j * per))
        e = int(round(base + (j + 1) * per))
        if e > n:
            break
        starts.append((s, e))
        j += 1
    if not starts:
        return float("nan")
    sq = np.concatenate([[0.0], np.cumsum(np.square(err))])
    rms = np.array([math.sqrt((sq[e] - sq[s]) / (e - s)) for s, e in starts])
    bad = np.flatnonzero(~(rms < thr))
    first = 0 if bad.size == 0 else int(bad[-1]) + 1
    if first >= len(starts):
        return float("nan")
    return starts[first][0] * TS - control_start_s

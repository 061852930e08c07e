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
The figures of ``nfodd analyse --report`` (matplotlib, Agg): one function per figure.

Each figure function takes the bag's data (``bag.read_bag``'s result), the run's
:class:`~nfodd_bringup.analysis_spec.AnalysisSpec` (windows and setpoint from there), the
metrics and the output directory, and returns a :class:`Drawn`: the file written and its
caption, or a note saying why it was not drawn. Figures are drawn only when their topics are
present; long signals are decimated to a min/max envelope per pixel column, so peaks survive.

Files, each with the paper's figure number and content:

``fig07_hysteresis_50um.png`` / ``fig08_hysteresis_5um.png`` (paper: 7 / 8)
    LDV slider vs PZT drive (open loop) and vs M x (AIC)
``fig09_tracking.png`` (paper: 9)
    head displacement, disk deformation, tracking (system) error over the run
``fig10_tracking_zoom.png`` (paper: 10)
    the same, zoomed on the tracking window
``fig12_free_flying_height.png`` (paper: 12)
    LDV flying height before control starts (free flying, take-off)
``fig13_free_flying_zoom.png`` (paper: 13)
    zooms of the take-off and of free flight
``fig14_flying_height_1650.png`` / ``fig15_flying_height_800.png`` (paper: 14 / 15)
    control history + zooms of the before/after windows
``fig_bode_model.png`` (cf. paper 2 / 3)
    identified model (last model weights as an FIR) vs the true plant (custom_data true_plant_frd)
``fig_model_error.png`` (not in the paper)
    modelling error over time and its level in dB
``fig_controller_weights.png`` (not in the paper)
    controller weights over time (heat map and a few taps)
``fig_supervisor.png`` (not in the paper)
    the plant-side safety supervisor's state over the run, with the true flying height
``fig_setpoint_steps.png`` (not in the paper)
    every accepted setpoint change: the LDV flying height, its one-revolution mean, the
    accepted setpoint and the settling band, one panel per step (the first six)

A recording that starts late is drawn at its samples' times (NaN, not drawn, before).

A hysteresis or flying-height run with other parameters than the paper's (stroke, setpoint)
gets an unnumbered file, e.g. ``fig_flying_height_1200.png``.

Size (over 500 lines, on purpose): one short function per figure of the report (about 25), with
the shared axes helpers; splitting them by kind would spread one report over several files.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, List, Optional, Tuple

import numpy as np

from nfodd_common import constants as C
from nfodd_common import topics as T

from .analysis_spec import AnalysisSpec, Window
from .metrics import reference_output
from .report import fmt
from .steps import SETTLING_BAND_FRACTION, format_step, revolution_mean

TS = C.SAMPLE_PERIOD_S

#: The paper's figure of each paper experiment (AnalysisSpec.paper_experiment).
PAPER_FIGURES = {"hysteresis-50um": 7, "hysteresis-5um": 8, "flying-height-1650": 14,
                 "flying-height-800": 15}
TRACKING_PAPER_BAND_NM = 50.0


@dataclass
class Drawn:
    """What a figure function did: the file and caption, or why there is no figure."""

    file: Optional[str] = None
    caption: str = ""
    note: Optional[str] = None


# ---------------------------------------------------------------------------------------------
# plotting helpers

def envelope(t: np.ndarray, y: np.ndarray, columns: int = 2000) -> Tuple[np.ndarray, np.ndarray]:
    """Decimate to a min/max envelope: two points (min, max) per column; peaks are kept."""
    t = np.asarray(t)
    y = np.asarray(y, dtype=float)
    n = min(t.size, y.size)
    t, y = t[:n], y[:n]
    if n <= 2 * columns:
        return t, y
    starts = np.unique(np.linspace(0, n, columns + 1).astype(np.int64))[:-1]
    lo = np.minimum.reduceat(y, starts)
    hi = np.maximum.reduceat(y, starts)
    tt = np.repeat(t[starts], 2)
    yy = np.empty(2 * lo.size)
    yy[0::2], yy[1::2] = lo, hi
    return tt, yy


def pyplot():
    """Matplotlib's pyplot on the non-interactive Agg backend."""
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    # tick labels say the value itself, never "+8e2" beside the axis
    plt.rcParams["axes.formatter.useoffset"] = False
    return plt


def _time(n: int) -> np.ndarray:
    return np.arange(n) * TS


def _zoom(y: np.ndarray, a: float, b: float) -> Tuple[np.ndarray, np.ndarray]:
    i0, i1 = max(0, int(round(a / TS))), min(len(y), int(round(b / TS)))
    return _time(len(y))[i0:i1], y[i0:i1]


def _plot_series(ax, y, label=None, window=None, unit_scale=1.0, **kw):
    if window is None:
        t, v = envelope(_time(len(y)), y * unit_scale)
    else:
        t, v = _zoom(y * unit_scale, *window)
        t, v = envelope(t, v)
    ax.plot(t, v, lw=0.7, label=label, **kw)


def _has(data, *topics) -> bool:
    return all(t in data.float64 and len(data.float64[t]) > 0 for t in topics)


def _runs(mask: np.ndarray) -> List[Tuple[int, int]]:
    """[start, end) index pairs of the True runs of a boolean array."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[0::2].tolist(), d[1::2].tolist()))


#: The LDV validity mask's bits (topics.LDV_VALIDITY), as the caption names them.
_VALIDITY_BITS = ((1, "disk dropout"), (2, "disk clipped"), (4, "slider dropout"),
                  (8, "slider clipped"))


def _validity_text(mask: float) -> str:
    m = int(mask)
    return "+".join(name for bit, name in _VALIDITY_BITS if m & bit) or f"mask {m}"


def mark_events(ax, data, metrics, window: Optional[Window] = None) -> List[str]:
    """
    Mark on ``ax`` (time axis in s) the events a reader sees in a signal and would ask about.

    LDV samples flagged invalid (dropout or clipped: the AIC adapts nothing on them, the preview
    bridges them) as grey bands, each AIC divergence-guard action as a purple line, each safety
    supervisor retract or reload as a red line. Each kind enters the legend once. Returns the
    kinds marked, for the caption.
    """
    a, b = window if window is not None else (-math.inf, math.inf)
    kinds: List[str] = []
    if _has(data, T.LDV_VALIDITY):
        mask = np.nan_to_num(data.float64[T.LDV_VALIDITY], nan=0.0)
        runs = [(i, j) for i, j in _runs(mask != 0) if a <= i * TS <= b or a <= j * TS <= b]
        lo, hi = ax.get_xlim()
        for n, (i, j) in enumerate(runs[:200]):
            label = "LDV sample invalid (dropout/clipped)" if n == 0 else None
            if (j - i) * TS < 0.003 * (hi - lo):
                # narrower than a pixel column at this scale: a line, so it stays visible
                ax.axvline(i * TS, color="0.4", lw=1.2, alpha=0.7, label=label)
            else:
                ax.axvspan(i * TS, j * TS, color="0.45", alpha=0.35, lw=0, label=label)
        if runs:
            kinds.append("grey: LDV samples flagged invalid ("
                         + ", ".join(f"{i * TS:.4f} s {_validity_text(mask[i])}"
                                     for i, _ in runs[:6])
                         + (" ..." if len(runs) > 6 else "")
                         + "; the AIC adapts nothing on them)")
    acts = [x for x in (metrics.get("aic_guard_actions") or [])
            if isinstance(x, dict) and x.get("action") != "initial" and a <= x["t_s"] <= b]
    for n, x in enumerate(acts):
        ax.axvline(x["t_s"], color="tab:purple", lw=0.9, ls="-.",
                   label="AIC guard action" if n == 0 else None)
    if acts:
        kinds.append("purple: AIC divergence-guard actions ("
                     + "; ".join(f"{x['t_s']:.3f} s {x['loop']} {x['action']}" for x in acts[:4])
                     + (" ..." if len(acts) > 4 else "") + ")")
    sup = [x for x in (metrics.get("supervisor_transitions") or [])
           if isinstance(x, dict) and x.get("state") in ("retracting", "reloading")
           and a <= x["t_s"] <= b]
    for n, x in enumerate(sup):
        ax.axvline(x["t_s"], color="tab:red", lw=0.9, ls="-",
                   label="supervisor retract / reload" if n == 0 else None)
    if sup:
        kinds.append("red: safety supervisor "
                     + "; ".join(f"{x['state']} at {x['t_s']:.4f} s" for x in sup[:4]))
    return kinds


def _with_events(caption: str, kinds: List[str]) -> str:
    return caption + (" Marked: " + "; ".join(kinds) + "." if kinds else "")


def _save(fig, out_dir: Path, fname: str, caption: str, note: Optional[str] = None) -> Drawn:
    plt = pyplot()
    fig.savefig(Path(out_dir) / fname, dpi=110)
    plt.close(fig)
    return Drawn(fname, caption, note)


def _fir_response(w: np.ndarray, f_hz: np.ndarray) -> np.ndarray:
    n = np.arange(w.size)
    z = np.exp(-2j * np.pi * np.outer(f_hz * TS, n))
    return z @ w


def _parse_frd(text: str):
    d = json.loads(text)
    f = np.asarray(d["freq_hz"], dtype=float)
    if "mag_db" in d:
        mag = 10 ** (np.asarray(d["mag_db"], dtype=float) / 20)
    else:
        mag = np.asarray(d["mag"], dtype=float)
    ph = d.get("phase_deg", d.get("phase"))
    ph = np.asarray(ph, dtype=float) if ph is not None else None
    if ph is not None and "phase_rad" in d:
        ph = np.degrees(np.asarray(d["phase_rad"], dtype=float))
    return f, mag, ph


def _paper_suffix(spec: AnalysisSpec) -> str:
    no = PAPER_FIGURES.get(spec.paper_experiment or "")
    return f" - paper fig. {no}" if no else ""


def hysteresis_file(spec: AnalysisSpec) -> str:
    """fig07_hysteresis_50um.png for the paper's 50 um stroke; fig_hysteresis_<stroke>um.png."""
    no = PAPER_FIGURES.get(spec.paper_experiment or "")
    stroke = f"_{spec.hysteresis_stroke_um:g}um" if spec.hysteresis_stroke_um else ""
    return f"fig{no:02d}_hysteresis{stroke}.png" if no else f"fig_hysteresis{stroke}.png"


def flying_height_file(spec: AnalysisSpec) -> str:
    """fig14_flying_height_1650.png for the paper's setpoints; fig_flying_height_<nm>.png."""
    no = PAPER_FIGURES.get(spec.paper_experiment or "")
    return (f"fig{no}_flying_height_{int(spec.setpoint_nm)}.png" if no
            else f"fig_flying_height_{spec.setpoint_nm:g}.png")


# ---------------------------------------------------------------------------------------------
# figures

def hysteresis_loops(data, spec: AnalysisSpec, metrics, out_dir: Path) -> Drawn:
    """Fig. 7/8: slider against the drive (open loop) and against M x (with AIC)."""
    sig = data.float64
    panels = []
    ow = spec.open_window()
    if ow is not None and _has(data, T.PZT_DRIVE, T.LDV_SLIDER_NM):
        _, x = _zoom(sig[T.PZT_DRIVE], *ow)
        _, y = _zoom(sig[T.LDV_SLIDER_NM], *ow)
        panels.append(("without compensation (open loop)", "PZT drive (um)", x, y,
                       metrics.get("hysteresis_width_open_pct")))
    if _has(data, T.AIC_COMMAND_NM, T.LDV_SLIDER_NM):
        n = min(len(sig[T.AIC_COMMAND_NM]), len(sig[T.LDV_SLIDER_NM]))
        aw = spec.aic_window(n * TS)
        if aw is not None:
            _, x = _zoom(reference_output(sig[T.AIC_COMMAND_NM][:n]), *aw)
            _, y = _zoom(sig[T.LDV_SLIDER_NM][:n], *aw)
            panels.append(("with AIC", "M x = command delayed 20 samples (um)", x, y,
                           metrics.get("hysteresis_width_aic_pct")))
    if not panels:
        return Drawn(note="hysteresis loops: needs PZT drive/command and LDV slider topics")
    plt = pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.6), squeeze=False)
    for ax, (title, xlabel, x, y, wpct) in zip(axes[0], panels):
        ax.plot(x / 1000, y / 1000, lw=0.6)
        ax.set_title(f"{title}: width {fmt(wpct)} %")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("LDV slider displacement (um)")
        ax.grid(alpha=0.3)
    fig.suptitle(f"Hysteresis loops ({spec.name}){_paper_suffix(spec)}")
    fig.tight_layout()
    return _save(fig, out_dir, hysteresis_file(spec), "Hysteresis loops: slider displacement "
                 "against the input without compensation and with AIC.")


def _tracking_panels(data, spec: AnalysisSpec, metrics, window: Optional[Window], fname: str,
                     caption: str, title: str, out_dir: Path) -> Drawn:
    panels = [(T.LDV_SLIDER_NM, "(a) pickup head displacement (um)", 1e-3),
              (T.LDV_DISK_NM, "(b) disk deformation (um)", 1e-3),
              (T.AIC_SYSTEM_ERROR_NM, "(c) tracking error (nm)", 1.0)]
    panels = [p for p in panels if _has(data, p[0])]
    if not panels:
        return Drawn(note=f"{fname}: needs the LDV and system-error topics")
    kinds: List[str] = []
    plt = pyplot()
    fig, axes = plt.subplots(len(panels), 1, figsize=(9, 2.4 * len(panels) + 0.6), sharex=True,
                             squeeze=False)
    for ax, (topic, ylabel, scale) in zip(axes[:, 0], panels):
        _plot_series(ax, data.float64[topic], window=window, unit_scale=scale)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.grid(alpha=0.3)
        if topic == T.AIC_SYSTEM_ERROR_NM:
            for lvl in (-TRACKING_PAPER_BAND_NM, TRACKING_PAPER_BAND_NM):
                ax.axhline(lvl, color="r", lw=0.6, ls="--")
        if window is None:
            ax.axvline(spec.control_start_s, color="k", lw=0.6, ls=":")
        kinds = mark_events(ax, data, metrics, window)
    if kinds:
        axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, out_dir, fname, _with_events(caption, kinds))


def tracking_run(data, spec: AnalysisSpec, metrics, out_dir: Path) -> Drawn:
    """Fig. 9: head, disk and tracking error over the whole run."""
    return _tracking_panels(data, spec, metrics, None, "fig09_tracking.png",
                            "Tracking the disk deformation over the run (dotted: control on; "
                            "dashed: the paper's ±50 nm).",
                            "Pickup head tracks disk deformation - paper fig. 9", out_dir)


def tracking_zoom(data, spec: AnalysisSpec, metrics, out_dir: Path) -> Drawn:
    """Fig. 10: the same over the tracking zoom (default: the tracking window)."""
    a, b = spec.tracking_zoom()
    return _tracking_panels(data, spec, metrics, (a, b), "fig10_tracking_zoom.png",
                            f"Zoom {a:g}-{b:g} s.",
                            f"Enlarged view {a:g}-{b:g} s - paper fig. 10", out_dir)


def free_flight(data, spec: AnalysisSpec, metrics, out_dir: Path) -> Drawn:
    """Fig. 12: the LDV flying height from start-up to control start."""
    if not _has(data, T.LDV_FLYING_HEIGHT_NM):
        return Drawn(note="free flying height: needs the LDV flying-height topic")
    y = data.float64[T.LDV_FLYING_HEIGHT_NM]
    ctrl = spec.control_start_s
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 3.6))
    _plot_series(ax, y, window=(0.0, min(ctrl, len(y) * TS)))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("flying height (nm)")
    ax.set_title("Free-flying height without AIC control - paper fig. 12")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, out_dir, "fig12_free_flying_height.png",
                 f"LDV flying height from start-up to control start ({ctrl:g} s): take-off and "
                 f"free flight.")


def free_flight_zoom(data, spec: AnalysisSpec, metrics, out_dir: Path) -> Drawn:
    """Fig. 13: zooms of the take-off and of free flight."""
    if not _has(data, T.LDV_FLYING_HEIGHT_NM):
        return Drawn(note="free flying zoom: needs the LDV flying-height topic")
    y = data.float64[T.LDV_FLYING_HEIGHT_NM]
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, (a, b), lab in zip(axes, (spec.takeoff_zoom(), spec.free_zoom()), ("(a)", "(b)")):
        _plot_series(ax, y, window=(a, b))
        ax.set_title(f"{lab} {a:g}-{b:g} s")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("flying height (nm)")
        ax.grid(alpha=0.3)
    fig.suptitle("Enlarged views of the free flying height - paper fig. 13")
    fig.tight_layout()
    return _save(fig, out_dir, "fig13_free_flying_zoom.png",
                 "Zooms of the take-off and of free flight.")


def flying_height_control(data, spec: AnalysisSpec, metrics, out_dir: Path) -> Drawn:
    """Fig. 14/15: control history, with the before/after windows enlarged."""
    if not _has(data, T.LDV_FLYING_HEIGHT_NM):
        return Drawn(note="flying-height control: needs the LDV flying-height topic")
    y = data.float64[T.LDV_FLYING_HEIGHT_NM]
    sp, ctrl = float(spec.setpoint_nm), spec.control_start_s
    bw, aw = spec.before_window(), spec.after_window()
    plt = pyplot()
    fig = plt.figure(figsize=(10, 6.5))
    gs = fig.add_gridspec(2, 2)
    ax = fig.add_subplot(gs[0, :])
    _plot_series(ax, y)
    ax.axhline(sp, color="r", lw=0.8, ls="--", label=f"setpoint {sp:g} nm")
    ax.axvline(ctrl, color="k", lw=0.8, ls=":", label=f"AIC on at {ctrl:g} s")
    ct = metrics.get("convergence_time_s")
    if ct is not None and math.isfinite(ct):
        ax.axvline(ctrl + ct, color="g", lw=0.8, ls=":", label=f"converged {ctrl + ct:.2f} s")
    elif "convergence_time_s" in metrics:
        ax.plot([], [], " ", label="not converged")
    ax.set_xlim(0.0, len(y) * TS)
    ax.axvspan(*bw, color="orange", alpha=0.35, label=f"'before' window {bw[0]:g}-{bw[1]:g} s")
    ax.axvspan(*aw, color="tab:cyan", alpha=0.35, label=f"'after' window {aw[0]:g}-{aw[1]:g} s")
    kinds = mark_events(ax, data, metrics)
    # below the axes: inside, the legend covered the 'after' window
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=4, frameon=False)
    ax.set_title(f"(a) control history, setpoint {sp:g} nm")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("flying height (nm)")
    ax.grid(alpha=0.3)
    for col, (w, lab, suf) in enumerate(((bw, "(b)", "before"), (aw, "(c)", "after"))):
        a2 = fig.add_subplot(gs[1, col])
        _plot_series(a2, y, window=w)
        a2.axhline(sp, color="r", lw=0.8, ls="--")
        a2.set_title(f"{lab} {w[0]:g}-{w[1]:g} s: mean {fmt(metrics.get(f'fh_mean_{suf}_nm'))}"
                     f", pp {fmt(metrics.get(f'fh_pp_{suf}_nm'))} nm", fontsize=9)
        a2.set_xlabel("time (s)")
        a2.set_ylabel("flying height (nm)")
        a2.grid(alpha=0.3)
    fig.suptitle(f"Flying-height control{_paper_suffix(spec)}")
    fig.tight_layout()
    return _save(fig, out_dir, flying_height_file(spec), _with_events(
        "Flying-height control history (LDV flying height) with the before/after windows "
        "enlarged below.", kinds))


def bode_model(data, spec: AnalysisSpec, metrics, out_dir: Path) -> Drawn:
    """Plot the last identified model (FIR) against the true plant's response, if recorded."""
    if T.MODEL_WEIGHTS not in data.weights or data.weights[T.MODEL_WEIGHTS][1].size == 0:
        return Drawn(note="Bode plot: no /nfodd/aic/model_weights messages in the bag")
    k, W = data.weights[T.MODEL_WEIGHTS]
    w = np.nan_to_num(W[-1])
    f = np.logspace(0, math.log10(0.5 / TS), 400)
    h = _fir_response(w, f)
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    a1.semilogx(f, 20 * np.log10(np.maximum(np.abs(h), 1e-12)),
                label=f"identified model (FIR, {w.size} taps, sample {int(k[-1])})")
    a2.semilogx(f, np.degrees(np.unwrap(np.angle(h))))
    note = None
    frd = data.custom_data.get("true_plant_frd")
    if frd:
        try:
            ff, mag, ph = _parse_frd(frd)
            a1.semilogx(ff, 20 * np.log10(np.maximum(mag, 1e-12)), "--", label="true plant")
            if ph is not None:
                a2.semilogx(ff, ph, "--")
        except Exception as e:  # noqa: BLE001
            note = f"Bode plot: custom_data true_plant_frd unreadable ({type(e).__name__})"
    else:
        note = "Bode plot: true plant response not in the bag (custom_data true_plant_frd)"
    a1.set_ylabel("magnitude (dB re 1 um/um)")
    a2.set_ylabel("phase (deg)")
    a2.set_xlabel("frequency (Hz)")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3, which="both")
    a2.grid(alpha=0.3, which="both")
    a1.set_title(r"Identified model $\hat{P}$ vs true plant $P$ (PZT drive to LDV slider)")
    fig.tight_layout()
    return _save(fig, out_dir, "fig_bode_model.png", "Frequency response of the last identified "
                 "model" + (" against the true plant." if frd and note is None else "."), note)


def model_error(data, spec: AnalysisSpec, metrics, out_dir: Path) -> Drawn:
    """Plot the modelling error over time, and its power against the slider's (50 ms blocks)."""
    if not _has(data, T.AIC_MODEL_ERROR_NM):
        return Drawn(note="modelling error: no /nfodd/aic/model_error_nm topic")
    me = data.float64[T.AIC_MODEL_ERROR_NM]
    two = _has(data, T.LDV_SLIDER_NM)
    plt = pyplot()
    fig, axes = plt.subplots(2 if two else 1, 1, figsize=(9, 5.5 if two else 3.2), sharex=True,
                             squeeze=False)
    _plot_series(axes[0, 0], me)
    axes[0, 0].set_ylabel("model error e(k) (nm)")
    axes[0, 0].grid(alpha=0.3)
    axes[0, 0].set_title(r"Modelling error $e = d - \hat{y}$")
    kinds = []
    for ax in axes[:, 0]:
        kinds = mark_events(ax, data, metrics)
    if kinds:
        axes[0, 0].legend(fontsize=7, loc="upper right")
    if two:
        sl = data.float64[T.LDV_SLIDER_NM]
        n = min(me.size, sl.size)
        blk = 500  # 50 ms blocks
        m = n // blk
        if m:
            e2 = np.mean(np.square(me[:m * blk].reshape(m, blk)), axis=1)
            s2 = np.var(sl[:m * blk].reshape(m, blk), axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                db = 10 * np.log10(e2 / s2)
            axes[1, 0].plot((np.arange(m) + 0.5) * blk * TS, db, lw=0.8)
        axes[1, 0].set_ylabel("model error / slider variation (dB)", fontsize=8)
        axes[1, 0].grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    return _save(fig, out_dir, "fig_model_error.png", _with_events(
        "Modelling error over time (and its power relative to the slider's variation in 50 ms "
        "blocks).", kinds))


def controller_weights(data, spec: AnalysisSpec, metrics, out_dir: Path) -> Drawn:
    """Plot the controller's weights over time: heat map, and the five largest final taps."""
    if T.CONTROLLER_WEIGHTS not in data.weights or \
            data.weights[T.CONTROLLER_WEIGHTS][1].size == 0:
        return Drawn(note="controller weights: no /nfodd/aic/controller_weights messages")
    k, W = data.weights[T.CONTROLLER_WEIGHTS]
    tk = k * TS
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    lim = float(np.nanmax(np.abs(W))) or 1.0
    step = max(1, W.shape[0] // 2000)
    im = a1.imshow(W[::step].T, aspect="auto", origin="lower", cmap="RdBu_r", vmin=-lim,
                   vmax=lim, extent=(tk[0], tk[-1] if tk.size > 1 else tk[0] + TS, -0.5,
                                     W.shape[1] - 0.5), interpolation="nearest")
    fig.colorbar(im, ax=[a1, a2], label="weight (um/um)", fraction=0.04, pad=0.02)
    a1.set_ylabel("tap (delay, samples of 100 us)")
    a1.set_title("Controller weights over time")
    final = np.nan_to_num(W[-1])
    for i in sorted(np.argsort(-np.abs(final))[:5]):
        a2.plot(tk, W[:, i], lw=0.8, label=f"tap {i}")
    a2.legend(fontsize=8, ncol=5)
    a2.set_xlabel("time (s)")
    a2.set_ylabel("weight (um/um)")
    a2.grid(alpha=0.3)
    return _save(fig, out_dir, "fig_controller_weights.png", "Controller weights (heat map; the "
                 "five largest final taps below).")


def supervisor(data, spec: AnalysisSpec, metrics, out_dir: Path) -> Drawn:
    """Plot the supervisor state code over time above the true flying height."""
    if not _has(data, T.PLANT_SUPERVISOR_STATE):
        return Drawn(note="supervisor: no /nfodd/plant/supervisor_state topic")
    from nfodd_plant_sim.supervisor import STATE_CODES
    st = data.float64[T.PLANT_SUPERVISOR_STATE]
    two = _has(data, T.PLANT_FLYING_HEIGHT_NM)
    plt = pyplot()
    fig, axes = plt.subplots(2 if two else 1, 1, figsize=(9, 5.0 if two else 2.6), sharex=True,
                             squeeze=False)
    a1 = axes[0, 0]
    a1.step(*envelope(_time(len(st)), st), where="post", lw=0.9)
    a1.set_yticks(sorted(STATE_CODES.values()))
    a1.set_yticklabels(sorted(STATE_CODES, key=STATE_CODES.get), fontsize=8)
    a1.set_ylim(-0.3, max(STATE_CODES.values()) + 0.3)
    a1.grid(alpha=0.3)
    a1.set_title("Safety supervisor: " + str(metrics.get("supervisor_final_state", "?"))
                 + " at the end")
    if two:
        _plot_series(axes[1, 0], data.float64[T.PLANT_FLYING_HEIGHT_NM], unit_scale=1e-3)
        axes[1, 0].axhline(0.0, color="k", lw=0.6)
        axes[1, 0].set_ylabel("true flying height (um)")
        axes[1, 0].grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    trs = metrics.get("supervisor_transitions") or []
    told = "; ".join(f"{t['t_s']:.4f} s {t['state']}" for t in trs) or "no transition"
    return _save(fig, out_dir, "fig_supervisor.png", f"Safety supervisor state ({told}) and "
                 "the true flying height.")


def setpoint_steps(data, spec: AnalysisSpec, metrics, out_dir: Path) -> Drawn:
    """One panel per accepted setpoint step: fh, its revolution mean, setpoint, band."""
    steps = metrics.get("setpoint_steps")
    if steps is None:
        return Drawn(note="setpoint steps: no accepted setpoints in the bag")
    if not steps:
        return Drawn(note="setpoint steps: the setpoint did not change during the recording")
    topic = T.LDV_FLYING_HEIGHT_NM
    if not _has(data, topic):
        return Drawn(note=f"setpoint steps: no {topic} topic")
    fh = data.float64[topic]
    mean = revolution_mean(fh)
    shown = steps[:6]
    plt = pyplot()
    fig, axes = plt.subplots(len(shown), 1, figsize=(9, 2.6 * len(shown)), squeeze=False)
    ends = [s["t_s"] for s in steps[1:]] + [len(fh) * TS]
    for ax, st, t_next in zip(axes[:, 0], shown, ends):
        settle = st.get("settling_time_s")
        settled = isinstance(settle, float) and math.isfinite(settle)
        a = max(0.0, st["t_s"] - 0.05)
        b = min(t_next, st["t_s"] + max(0.1, 2.0 * settle)) if settled else t_next
        t, y = _zoom(fh, a, b)
        ax.plot(t, y, lw=0.5, color="0.6", label="LDV flying height")
        t, m = _zoom(mean, a, b)
        ax.plot(t, m, lw=1.2, label="one-revolution mean")
        ax.step([a, st["t_s"], b], [st["from_nm"], st["to_nm"], st["to_nm"]], where="post",
                color="k", lw=0.9, label="accepted setpoint")
        band = SETTLING_BAND_FRACTION * abs(st["step_nm"])
        ax.axhspan(st["to_nm"] - band, st["to_nm"] + band, color="g", alpha=0.12,
                   label=f"+-{100 * SETTLING_BAND_FRACTION:g} % of the step")
        if settled:
            ax.axvline(st["t_s"] + settle, color="g", lw=0.8, ls="--")
        ax.set_title(format_step(st), fontsize=9)
        ax.set_ylabel("nm")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=2)
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    more = f" (the first {len(shown)} of {len(steps)})" if len(steps) > len(shown) else ""
    return _save(fig, out_dir, "fig_setpoint_steps.png",
                 f"Accepted setpoint steps{more}: LDV flying height, its one-revolution mean, "
                 f"the setpoint and the settling band; dashed: settled.")


FigureFn = Callable[..., Drawn]

_BY_KIND = {
    "hysteresis": [("hysteresis loops", hysteresis_loops)],
    "tracking": [("tracking", tracking_run), ("tracking zoom", tracking_zoom)],
    "flying_height": [("free flying height", free_flight), ("free flying zoom", free_flight_zoom),
                      ("flying-height control", flying_height_control),
                      ("setpoint steps", setpoint_steps)],
}
_ALWAYS = [("Bode plot", bode_model), ("modelling error", model_error),
           ("controller weights", controller_weights), ("supervisor", supervisor)]


def figures_for(spec: AnalysisSpec) -> List[Tuple[str, FigureFn]]:
    """Return the (label, function) of every figure of a run of this kind, in report order."""
    return _BY_KIND[spec.kind] + _ALWAYS


def make_figures(data, spec: AnalysisSpec, metrics, out_dir: Path,
                 progress: Optional[Callable[[int, int, str], None]] = None,
                 signals=None, first_samples=None) -> Tuple[List[Tuple[str, str]], List[str]]:
    """
    Write the PNGs of a run into out_dir; returns ([(file, caption)], [notes]).

    ``signals`` / ``first_samples``: the per-sample topics placed at their samples
    (``analyse.place_samples``); a topic that starts late is drawn from its first sample.
    """
    if signals is not None:
        placed = {}
        for t, v in signals.items():
            k0 = int((first_samples or {}).get(t, 0))
            placed[t] = np.concatenate([np.full(k0, np.nan), v]) if k0 > 0 else v
        data = dataclasses.replace(data, float64=dict(data.float64, **placed))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = figures_for(spec)
    figs: List[Tuple[str, str]] = []
    notes: List[str] = []
    for i, (label, job) in enumerate(jobs):
        if progress is not None:
            progress(i, len(jobs), label)
        drawn = job(data, spec, metrics, out_dir)
        if drawn.file:
            figs.append((drawn.file, drawn.caption))
        if drawn.note:
            notes.append(drawn.note)
    if progress is not None:
        progress(len(jobs), len(jobs), "done")
    return figs, notes

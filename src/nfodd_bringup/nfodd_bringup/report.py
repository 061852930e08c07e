"""Paper reference values, the paper-vs-run table, the figures (matplotlib, Agg) and the
self-contained HTML report of ``nfodd analyse``.

Figures are produced only when their topics are present; long signals are decimated to a
min/max envelope per pixel column, so peaks survive. Figure files:

| file | paper | content |
|---|---|---|
| fig07_hysteresis_50um.png / fig08_hysteresis_5um.png | 7 / 8 | LDV slider vs PZT drive (open loop) and vs M x (AIC) |
| fig09_tracking.png | 9 | head displacement, disk deformation, tracking (system) error over the run |
| fig10_tracking_zoom.png | 10 | the same, zoomed (default 2.45-2.5 s) |
| fig12_free_flying_height.png | 12 | LDV flying height before control starts (free flying, take-off) |
| fig13_free_flying_zoom.png | 13 | zooms 0.25-0.35 s and 2-2.1 s |
| fig14_flying_height_1650.png / fig15_flying_height_800.png | 14 / 15 | control history + zooms of the before/after windows (5-5.1, 9-9.1 s) |
| fig_bode_model.png | (2/3) | identified model (last model weights as an FIR) vs the true plant (custom_data true_plant_frd) |
| fig_model_error.png | - | modelling error over time and its level in dB |
| fig_controller_weights.png | - | controller weights over time (heat map and a few taps) |
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from pathlib import Path
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from nfodd_common import constants as C
from nfodd_common import topics as T

from .metrics import scenario_kind

TS = C.SAMPLE_PERIOD_S

# ---------------------------------------------------------------------------------------------
# paper values (section 4): key -> (value or None, text)

PAPER: Dict[str, Dict[str, Tuple[Optional[float], str]]] = {
    "tracking": {
        "tracking_error_peak_nm": (50.0, "±50 nm"),
        "disk_deformation_pp_nm": (2000.0, "2 um"),
        "tracking_error_pct": (5.0, "5 % of 2 um"),
    },
    "hysteresis-50um": {
        "hysteresis_width_open_pct": (15.0, "15 % (50 um loop, open)"),
        "hysteresis_reduction_pct": (90.0, "90 %"),
    },
    "hysteresis-5um": {
        "hysteresis_reduction_pct": (None, "loop shrinks to a straight line"),
    },
    "flying-height-1650": {
        "setpoint_nm": (1650.0, "1650"),
        "fh_mean_before_nm": (2250.0, "2250 ((3000+1500)/2)"),
        "fh_midrange_before_nm": (2250.0, "2250"),
        "fh_pp_before_nm": (1500.0, "1500 (3000..1500)"),
        "fh_mean_after_nm": (1650.0, "1650 ((1900+1400)/2)"),
        "fh_midrange_after_nm": (1650.0, "1650"),
        "fh_pp_after_nm": (500.0, "500 (1900..1400)"),
        "fh_variation_reduction_pct": (67.0, "67 %"),
        "fh_mean_error_after_nm": (0.0, "0"),
        "convergence_time_s": (3.0, "3 s (on at 6 s, converged by 9 s)"),
    },
    "flying-height-800": {
        "setpoint_nm": (800.0, "800"),
        "fh_mean_before_nm": (1950.0, "1950 ((2800+1100)/2)"),
        "fh_midrange_before_nm": (1950.0, "1950"),
        "fh_pp_before_nm": (1700.0, "1700 (2800..1100)"),
        "fh_mean_after_nm": (800.0, "800 ((1100+500)/2)"),
        "fh_midrange_after_nm": (800.0, "800"),
        "fh_pp_after_nm": (600.0, "600 (1100..500)"),
        "fh_variation_reduction_pct": (65.0, "65 %"),
        "fh_mean_error_after_nm": (0.0, "0"),
    },
}

LABELS = {
    "tracking_error_peak_nm": "tracking error peak (system error, nm)",
    "tracking_error_rms_nm": "tracking error rms after convergence (nm)",
    "tracking_error_vs_disk_peak_nm": "head-vs-disk error peak, gap removed (nm)",
    "disk_deformation_pp_nm": "disk deformation peak-to-peak (nm)",
    "tracking_error_pct": "tracking error / disk deformation (%)",
    "hysteresis_width_open_pct": "hysteresis loop width, open loop (%)",
    "hysteresis_width_aic_pct": "hysteresis loop width, with AIC (%)",
    "hysteresis_reduction_pct": "hysteresis reduction (%)",
    "setpoint_nm": "flying-height setpoint (nm)",
    "fh_mean_before_nm": "flying height mean, before (nm)",
    "fh_midrange_before_nm": "flying height (max+min)/2, before (nm)",
    "fh_pp_before_nm": "flying height peak-to-peak, before (nm)",
    "fh_mean_after_nm": "flying height mean, after (nm)",
    "fh_midrange_after_nm": "flying height (max+min)/2, after (nm)",
    "fh_pp_after_nm": "flying height peak-to-peak, after (nm)",
    "fh_variation_reduction_pct": "flying-height variation reduction (%)",
    "fh_mean_error_after_nm": "mean flying-height error after (nm)",
    "convergence_time_s": "convergence time after control start (s)",
    "contact_samples": "samples in contact (true flying height <= 0)",
    "model_error_db": "modelling error at end of identification (dB)",
    "model_error_db_end": "modelling error at end of run (dB)",
}


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if math.isnan(v):
            return "NaN"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if abs(v) >= 100:
            return f"{v:.0f}"
        if abs(v) >= 10:
            return f"{v:.1f}"
        return f"{v:.3g}" if abs(v) < 1e-2 and v != 0 else f"{v:.2f}"
    return str(v)


def metrics_rows(scenario_name: str, metrics: Mapping, extra: Optional[Mapping] = None
                 ) -> List[Tuple[str, str, str, str]]:
    """Rows (key, label, paper, this run): the paper's metrics first, then the rest."""
    paper = PAPER.get(scenario_name, {})
    rows = []
    keys = [k for k in paper] + [k for k in metrics if not k.startswith("_") and k not in paper]
    for k in keys:
        pv = paper.get(k)
        run = metrics.get(k)
        rows.append((k, LABELS.get(k, k), pv[1] if pv else "", _fmt(run) if k in metrics
                     else "not computed"))
    for k, (label, ptxt, run) in (extra or {}).items():
        rows.append((k, label, ptxt, run))
    return rows


def format_table(rows: Sequence[Tuple[str, str, str, str]]) -> str:
    """The rows as a plain-text table: metric | paper | this run."""
    head = ("metric", "paper", "this run")
    body = [(r[1], r[2] or "-", r[3]) for r in rows]
    w = [max(len(x[i]) for x in [head] + body) for i in range(3)]
    line = "-+-".join("-" * n for n in w)
    out = [" | ".join(h.ljust(n) for h, n in zip(head, w)), line]
    out += [" | ".join(c.ljust(n) for c, n in zip(r, w)) for r in body]
    return "\n".join(out)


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
    edges = np.linspace(0, n, columns + 1).astype(np.int64)
    edges = np.unique(edges)
    starts = edges[:-1]
    lo = np.minimum.reduceat(y, starts)
    hi = np.maximum.reduceat(y, starts)
    tc = t[starts]
    # order each pair so the line keeps going in the signal's direction
    tt = np.repeat(tc, 2)
    yy = np.empty(2 * lo.size)
    yy[0::2], yy[1::2] = lo, hi
    return tt, yy


def _plt():
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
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


# ---------------------------------------------------------------------------------------------
# figures

def make_figures(data, scenario: Mapping, metrics: Mapping, out_dir: Path,
                 zooms: Optional[Mapping[str, Tuple[float, float]]] = None,
                 progress: Optional[Callable[[int, int, str], None]] = None
                 ) -> Tuple[List[Tuple[str, str]], List[str]]:
    """Write the PNGs of a run into out_dir; returns ([(file, caption)], [notes])."""
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sig = data.float64
    name = str(scenario.get("name", ""))
    kind = scenario_kind(name)
    zooms = dict(zooms or {})
    ctrl = float(scenario.get("control_start_s", 2.0))
    figs: List[Tuple[str, str]] = []
    notes: List[str] = []
    jobs: List[Tuple[str, Callable[[], Optional[str]]]] = []

    def has(*topics):
        return all(t in sig and len(sig[t]) > 0 for t in topics)

    def save(fig, fname, caption):
        fig.savefig(out_dir / fname, dpi=110)
        plt.close(fig)
        figs.append((fname, caption))

    # --- hysteresis loops (fig. 7/8)
    if kind == "hysteresis":
        def hyst():
            fname = "fig08_hysteresis_5um.png" if "5um" in name and "50um" not in name \
                else "fig07_hysteresis_50um.png"
            panels = []
            ow = scenario.get("hysteresis_window_open_s")
            if ow is None and scenario.get("open_loop_start_s") is not None:
                ow = (scenario["open_loop_start_s"], scenario["open_loop_end_s"])
            if ow is not None and has(T.PZT_DRIVE, T.LDV_SLIDER_NM):
                _, x = _zoom(sig[T.PZT_DRIVE], *ow)
                _, y = _zoom(sig[T.LDV_SLIDER_NM], *ow)
                panels.append(("without compensation (open loop)", "PZT drive (um)", x, y,
                               metrics.get("hysteresis_width_open_pct")))
            aw = scenario.get("hysteresis_window_aic_s")
            if aw is None:
                from .metrics import default_aic_window
                n = len(sig.get(T.LDV_SLIDER_NM, []))
                aw = default_aic_window(ctrl, n * TS, tuple(ow) if ow else None)
            if aw is not None and has(T.AIC_COMMAND_NM, T.LDV_SLIDER_NM):
                cmd = sig[T.AIC_COMMAND_NM]
                d = C.REFERENCE_DELAY_SAMPLES
                mx = np.full(cmd.size, np.nan)
                mx[d:] = cmd[:-d]
                _, x = _zoom(mx, *aw)
                _, y = _zoom(sig[T.LDV_SLIDER_NM][:cmd.size], *aw)
                panels.append(("with AIC", "M x = command delayed 20 samples (um)", x, y,
                               metrics.get("hysteresis_width_aic_pct")))
            if not panels:
                return "hysteresis loops: needs PZT drive/command and LDV slider topics"
            fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.6),
                                     squeeze=False)
            for ax, (title, xlabel, x, y, wpct) in zip(axes[0], panels):
                ax.plot(x / 1000, y / 1000, lw=0.6)
                ax.set_title(f"{title}: width {_fmt(wpct)} %")
                ax.set_xlabel(xlabel)
                ax.set_ylabel("LDV slider displacement (um)")
                ax.grid(alpha=0.3)
            fig.suptitle(f"Hysteresis loops ({name}) - paper fig. {8 if '08' in fname else 7}")
            fig.tight_layout()
            save(fig, fname, "Hysteresis loops: slider displacement against the input "
                             "without compensation and with AIC.")
        jobs.append(("hysteresis loops", hyst))

    # --- tracking (fig. 9/10)
    if kind == "tracking":
        def tracking(window, fname, caption, title):
            def job():
                panels = [(T.LDV_SLIDER_NM, "(a) pickup head displacement (um)", 1e-3),
                          (T.LDV_DISK_NM, "(b) disk deformation (um)", 1e-3),
                          (T.AIC_SYSTEM_ERROR_NM, "(c) tracking error (nm)", 1.0)]
                panels = [p for p in panels if has(p[0])]
                if not panels:
                    return f"{fname}: needs the LDV and system-error topics"
                fig, axes = plt.subplots(len(panels), 1, figsize=(9, 2.4 * len(panels) + 0.6),
                                         sharex=True, squeeze=False)
                for ax, (topic, ylabel, scale) in zip(axes[:, 0], panels):
                    _plot_series(ax, sig[topic], window=window, unit_scale=scale)
                    ax.set_ylabel(ylabel, fontsize=8)
                    ax.grid(alpha=0.3)
                    if topic == T.AIC_SYSTEM_ERROR_NM:
                        for lvl in (-50, 50):
                            ax.axhline(lvl, color="r", lw=0.6, ls="--")
                    if window is None:
                        ax.axvline(ctrl, color="k", lw=0.6, ls=":")
                axes[-1, 0].set_xlabel("time (s)")
                fig.suptitle(title)
                fig.tight_layout()
                save(fig, fname, caption)
            return job
        zw = zooms.get("tracking", (2.45, 2.5))
        jobs.append(("tracking", tracking(None, "fig09_tracking.png",
                                          "Tracking the disk deformation over the run (dotted: "
                                          "control on; dashed: the paper's ±50 nm).",
                                          "Pickup head tracks disk deformation - paper fig. 9")))
        jobs.append(("tracking zoom", tracking(zw, "fig10_tracking_zoom.png",
                                               f"Zoom {zw[0]:g}-{zw[1]:g} s.",
                                               f"Enlarged view {zw[0]:g}-{zw[1]:g} s - paper "
                                               f"fig. 10")))

    # --- flying height (fig. 12-15)
    if kind == "flying-height":
        fh = T.LDV_FLYING_HEIGHT_NM
        sp = scenario.get("setpoint_nm")

        def free():
            if not has(fh):
                return "free flying height: needs the LDV flying-height topic"
            y = sig[fh]
            fig, ax = plt.subplots(figsize=(9, 3.6))
            _plot_series(ax, y, window=(0.0, min(ctrl, len(y) * TS)))
            ax.set_xlabel("time (s)")
            ax.set_ylabel("flying height (nm)")
            ax.set_title("Free-flying height without AIC control - paper fig. 12")
            ax.grid(alpha=0.3)
            fig.tight_layout()
            save(fig, "fig12_free_flying_height.png",
                 f"LDV flying height from start-up to control start ({ctrl:g} s): take-off and "
                 f"free flight.")
            zs = [zooms.get("takeoff", (0.25, 0.35)), zooms.get("free", (2.0, 2.1))]
            fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
            for ax, (a, b), lab in zip(axes, zs, ("(a)", "(b)")):
                _plot_series(ax, y, window=(a, b))
                ax.set_title(f"{lab} {a:g}-{b:g} s")
                ax.set_xlabel("time (s)")
                ax.set_ylabel("flying height (nm)")
                ax.grid(alpha=0.3)
            fig.suptitle("Enlarged views of the free flying height - paper fig. 13")
            fig.tight_layout()
            save(fig, "fig13_free_flying_zoom.png", "Zooms of the take-off and of free flight.")
        jobs.append(("free flying height", free))

        def control():
            if not has(fh):
                return "flying-height control: needs the LDV flying-height topic"
            fig_no = 15 if "800" in name else 14
            y = sig[fh]
            bw = tuple(scenario.get("window_before_s") or (5.0, 5.1))
            aw = tuple(scenario.get("window_after_s") or (9.0, 9.1))
            fig = plt.figure(figsize=(10, 6.5))
            gs = fig.add_gridspec(2, 2)
            ax = fig.add_subplot(gs[0, :])
            _plot_series(ax, y)
            if sp is not None:
                ax.axhline(float(sp), color="r", lw=0.8, ls="--", label=f"setpoint {sp:g} nm")
            ax.axvline(ctrl, color="k", lw=0.8, ls=":", label=f"AIC on at {ctrl:g} s")
            ct = metrics.get("convergence_time_s")
            if ct is not None and math.isfinite(ct):
                ax.axvline(ctrl + ct, color="g", lw=0.8, ls=":",
                           label=f"converged {ctrl + ct:.2f} s")
            for (a, b) in (bw, aw):
                ax.axvspan(a, b, color="orange", alpha=0.25)
            ax.legend(fontsize=8, loc="upper right")
            ax.set_title(f"(a) control history, setpoint {sp} nm")
            ax.set_xlabel("time (s)")
            ax.set_ylabel("flying height (nm)")
            ax.grid(alpha=0.3)
            for col, (w, lab, suf) in enumerate(((bw, "(b)", "before"), (aw, "(c)", "after"))):
                a2 = fig.add_subplot(gs[1, col])
                _plot_series(a2, y, window=w)
                if sp is not None:
                    a2.axhline(float(sp), color="r", lw=0.8, ls="--")
                a2.set_title(f"{lab} {w[0]:g}-{w[1]:g} s: mean {_fmt(metrics.get(f'fh_mean_{suf}_nm'))}"
                             f", pp {_fmt(metrics.get(f'fh_pp_{suf}_nm'))} nm", fontsize=9)
                a2.set_xlabel("time (s)")
                a2.set_ylabel("flying height (nm)")
                a2.grid(alpha=0.3)
            fig.suptitle(f"Flying-height control - paper fig. {fig_no}")
            fig.tight_layout()
            save(fig, f"fig{fig_no}_flying_height_{int(float(sp)) if sp is not None else 'x'}.png",
                 "Flying-height control history with the before/after windows enlarged.")
        jobs.append(("flying-height control", control))

    # --- identified model vs true plant
    def bode():
        if T.MODEL_WEIGHTS not in data.weights or data.weights[T.MODEL_WEIGHTS][1].size == 0:
            return "Bode plot: no /nfodd/aic/model_weights messages in the bag"
        k, W = data.weights[T.MODEL_WEIGHTS]
        w = np.nan_to_num(W[-1])
        f = np.logspace(0, math.log10(0.5 / TS), 400)
        h = _fir_response(w, f)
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
        a1.set_ylabel("magnitude (dB)")
        a2.set_ylabel("phase (deg)")
        a2.set_xlabel("frequency (Hz)")
        a1.legend(fontsize=8)
        a1.grid(alpha=0.3, which="both")
        a2.grid(alpha=0.3, which="both")
        a1.set_title("Identified model P^ vs true plant")
        fig.tight_layout()
        save(fig, "fig_bode_model.png", "Frequency response of the last identified model"
             + (" against the true plant." if frd and note is None else "."))
        return note
    jobs.append(("Bode plot", bode))

    def model_error():
        if not has(T.AIC_MODEL_ERROR_NM):
            return "modelling error: no /nfodd/aic/model_error_nm topic"
        me = sig[T.AIC_MODEL_ERROR_NM]
        two = has(T.LDV_SLIDER_NM)
        fig, axes = plt.subplots(2 if two else 1, 1, figsize=(9, 5.5 if two else 3.2),
                                 sharex=True, squeeze=False)
        _plot_series(axes[0, 0], me)
        axes[0, 0].set_ylabel("model error e(k) (nm)")
        axes[0, 0].grid(alpha=0.3)
        axes[0, 0].set_title("Modelling error")
        if two:
            sl = sig[T.LDV_SLIDER_NM]
            n = min(me.size, sl.size)
            blk = 500  # 50 ms blocks
            m = n // blk
            if m:
                e2 = np.mean(np.square(me[:m * blk].reshape(m, blk)), axis=1)
                s = sl[:m * blk].reshape(m, blk)
                s2 = np.var(s, axis=1)
                with np.errstate(divide="ignore", invalid="ignore"):
                    db = 10 * np.log10(e2 / s2)
                axes[1, 0].plot((np.arange(m) + 0.5) * blk * TS, db, lw=0.8)
            axes[1, 0].set_ylabel("model error / slider variation (dB)", fontsize=8)
            axes[1, 0].grid(alpha=0.3)
        axes[-1, 0].set_xlabel("time (s)")
        fig.tight_layout()
        save(fig, "fig_model_error.png", "Modelling error over time (and its power relative to "
             "the slider's variation in 50 ms blocks).")
    jobs.append(("modelling error", model_error))

    def ctrl_weights():
        if T.CONTROLLER_WEIGHTS not in data.weights or \
                data.weights[T.CONTROLLER_WEIGHTS][1].size == 0:
            return "controller weights: no /nfodd/aic/controller_weights messages"
        k, W = data.weights[T.CONTROLLER_WEIGHTS]
        tk = k * TS
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
        lim = float(np.nanmax(np.abs(W))) or 1.0
        step = max(1, W.shape[0] // 2000)
        im = a1.imshow(W[::step].T, aspect="auto", origin="lower", cmap="RdBu_r", vmin=-lim,
                       vmax=lim, extent=(tk[0], tk[-1] if tk.size > 1 else tk[0] + TS, -0.5,
                                         W.shape[1] - 0.5), interpolation="nearest")
        fig.colorbar(im, ax=[a1, a2], label="weight (um/um)", fraction=0.04, pad=0.02)
        a1.set_ylabel("tap")
        a1.set_title("Controller weights over time")
        final = np.nan_to_num(W[-1])
        taps = sorted(np.argsort(-np.abs(final))[:5])
        for i in taps:
            a2.plot(tk, W[:, i], lw=0.8, label=f"tap {i}")
        a2.legend(fontsize=8, ncol=5)
        a2.set_xlabel("time (s)")
        a2.set_ylabel("weight")
        a2.grid(alpha=0.3)
        save(fig, "fig_controller_weights.png", "Controller weights (heat map; the five largest "
             "final taps below).")
    jobs.append(("controller weights", ctrl_weights))

    for i, (label, job) in enumerate(jobs):
        if progress is not None:
            progress(i, len(jobs), label)
        note = job()
        if note:
            notes.append(note)
    if progress is not None:
        progress(len(jobs), len(jobs), "done")
    return figs, notes


# ---------------------------------------------------------------------------------------------
# HTML

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em}h2{font-size:1.25em;border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:left;
font-size:.92em}th{background:#f3f3f3}td.num{text-align:right;font-variant-numeric:tabular-nums}
.warn{background:#fff4e5;border-left:4px solid #f0a020;padding:.4em .8em;margin:.3em 0}
figure{margin:1.2em 0}figure img{max-width:100%;border:1px solid #eee}figcaption{color:#555;font-size:.9em}
pre{background:#f7f7f7;padding:.6em;overflow-x:auto;font-size:.85em}
"""


def write_html(out_dir: Path, *, title: str, rows, figures: Sequence[Tuple[str, str]],
               scenario: Mapping, bag_info: Mapping, topics: Sequence[Tuple[str, str, int]],
               warnings: Sequence[str], notes: Sequence[str], custom_data: Mapping) -> Path:
    """One self-contained index.html (figures embedded as base64 PNG data URIs)."""
    out_dir = Path(out_dir)
    e = html.escape
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{e(title)}"
             f"</title><style>{_CSS}</style></head><body><h1>{e(title)}</h1>"]
    if warnings:
        parts.append("<h2>Warnings</h2>")
        parts += [f"<div class='warn'>{e(w)}</div>" for w in warnings]
    parts.append("<h2>Metrics: paper vs this run</h2><table><tr><th>metric</th><th>key</th>"
                 "<th>paper</th><th>this run</th></tr>")
    for key, label, paper, run in rows:
        parts.append(f"<tr><td>{e(label)}</td><td><code>{e(key)}</code></td><td>{e(paper or '-')}"
                     f"</td><td class='num'>{e(run)}</td></tr>")
    parts.append("</table>")
    if notes:
        parts.append("<h2>Not computed / not plotted</h2><ul>")
        parts += [f"<li>{e(n)}</li>" for n in notes]
        parts.append("</ul>")
    parts.append("<h2>Figures</h2>")
    for fname, caption in figures:
        b64 = base64.b64encode((out_dir / fname).read_bytes()).decode("ascii")
        parts.append(f"<figure><img alt='{e(fname)}' src='data:image/png;base64,{b64}'>"
                     f"<figcaption><b>{e(fname)}</b>: {e(caption)}</figcaption></figure>")
    parts.append("<h2>Scenario parameters</h2><pre>"
                 + e(json.dumps(dict(scenario), indent=2, sort_keys=True, default=str)) + "</pre>")
    if custom_data:
        parts.append("<h2>Run information (bag custom_data)</h2><table>")
        for k, v in sorted(custom_data.items()):
            v = str(v)
            if len(v) > 300:
                v = v[:300] + f"... ({len(v)} characters)"
            parts.append(f"<tr><td><code>{e(k)}</code></td><td>{e(v)}</td></tr>")
        parts.append("</table>")
    parts.append("<h2>Bag</h2><table>")
    for k, v in bag_info.items():
        parts.append(f"<tr><td>{e(str(k))}</td><td>{e(str(v))}</td></tr>")
    parts.append("</table><table><tr><th>topic</th><th>type</th><th>messages</th></tr>")
    for name, typ, cnt in topics:
        parts.append(f"<tr><td><code>{e(name)}</code></td><td>{e(typ)}</td>"
                     f"<td class='num'>{cnt}</td></tr>")
    parts.append("</table></body></html>")
    path = out_dir / "index.html"
    tmp = out_dir / "index.html.tmp"
    tmp.write_text("\n".join(parts), encoding="utf-8")
    os.replace(tmp, path)
    return path

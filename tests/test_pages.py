"""The run report and the sweep page read at a glance (figures and HTML, no run needed).

Each test builds the figure or page from small hand-made inputs and checks what a reader sees:
no histogram of a metric that is the same on every run (a line of text instead), axes fitted to
the data with the paper bar marked but not widening them, no offset tick labels, wide tables in
a scrolling box, seeds as ranges, long run information folded, events marked and named.
The screenshot test renders both pages in headless Chromium when it is installed.
"""

import math
import shutil
import subprocess
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from nfodd_bringup import figures as F
from nfodd_bringup import report as R
from nfodd_bringup.sweep import report as SR
from nfodd_bringup.sweep.bars import Bar

ROOT = Path(__file__).resolve().parent.parent


def test_seed_ranges():
    assert SR._ranges([1, 2, 3, 7, 9, 10]) == "1-3, 7, 9-10"
    assert SR._ranges(list(range(1, 51))) == "1-50"
    assert SR._ranges([5]) == "5"


def test_constant_metric_gets_no_histogram(tmp_path):
    rows = [{"seed": s, "supervisor_reloads": 0.0, "fh_pp_after_nm": 40.0 + s} for s in range(8)]
    plt = F.pyplot()
    assert SR._distribution(plt, tmp_path, rows, "supervisor_reloads", {}) is None
    assert not list(tmp_path.glob("dist_supervisor_reloads*"))
    assert SR._distribution(plt, tmp_path, rows, "fh_pp_after_nm", {}) is not None
    assert SR.constant_metrics(rows, ["supervisor_reloads", "fh_pp_after_nm"]) == {
        "supervisor_reloads": 0.0}


def test_paper_bar_does_not_widen_the_axis():
    plt = F.pyplot()
    fig, ax = plt.subplots()
    vals = [95.6, 96.5, 97.1]
    ax.hist(vals)
    ax.set_xlim(SR._fit_limits(vals))
    before = ax.get_xlim()
    note = SR._shade_bar(ax, Bar("fh_variation_reduction_pct", 67.0, None, "paper"), True)
    assert ax.get_xlim() == before  # fitted to 95-97, not stretched down to 67
    assert before[0] > 90
    assert note is not None and "inside the paper bar" in note
    # a bar wholly off the axis is named, with its side
    note = SR._shade_bar(ax, Bar("x", None, 50.0, "paper"), True)
    assert note is not None and "left" in note
    # a bar edge inside the axis: shaded, no note
    note = SR._shade_bar(ax, Bar("x", 96.0, None, "paper"), True)
    assert note is None
    plt.close(fig)


def test_no_offset_tick_labels():
    plt = F.pyplot()
    fig, ax = plt.subplots()
    ax.plot([1649.925, 1650.075], [1, 2])
    fig.canvas.draw()
    assert ax.xaxis.get_major_formatter().get_offset() == ""
    labels = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
    assert labels and all(lbl.replace("\u2212", "-").replace(".", "").lstrip("-").isdigit()
                          for lbl in labels), labels
    plt.close(fig)


def test_counts_print_as_integers():
    assert R.fmt_metric("ldv_invalid_samples", 7.0) == "7"
    assert R.fmt_metric("supervisor_reloads", 0.0) == "0"
    assert R.fmt_metric("contact_samples_after_takeoff", 0.0) == "0"
    assert R.fmt_metric("fh_pp_after_nm", 7.0) == "7.00"  # a measurement keeps its digits
    assert SR._f(1.0, integer=True) == "1" and SR._f(1) == "1"
    assert SR._is_count("seed", [1.0, 2.0]) and not SR._is_count("fh_pp_after_nm", [40.0])


def test_long_run_information_is_folded():
    frd = '{"freq_hz": [' + ", ".join(str(f) for f in range(400)) + '], "mag": [1.0]}'
    cell = R.value_html(frd)
    assert cell.startswith("<details>") and "freq_hz (400 values)" in cell
    assert f"{len(frd)} characters" in cell
    assert R.value_html("inprocess") == "inprocess"
    long_text = "x" * 500
    assert "500 characters" in R.value_html(long_text)


def _data(n, validity=None):
    f64 = {"/nfodd/ldv/flying_height_nm": np.full(n, 1650.0)}
    if validity is not None:
        f64["/nfodd/ldv/validity"] = validity
    return SimpleNamespace(float64=f64)


def test_events_are_marked_and_named():
    n = 100_000
    v = np.zeros(n)
    v[85848:85850] = 4.0  # a slider dropout of two samples at 8.5848 s
    metrics = {"aic_guard_actions": [{"t_s": 2.4993, "loop": "controller", "action": "freeze"}],
               "supervisor_transitions": [{"t_s": 0.303, "state": "retracting"},
                                          {"t_s": 0.4031, "state": "reloading"},
                                          {"t_s": 0.503, "state": "ok"}]}
    plt = F.pyplot()
    fig, ax = plt.subplots()
    ax.plot(np.arange(n) * 1e-4, np.zeros(n))
    kinds = F.mark_events(ax, _data(n, v), metrics)
    text = " ".join(kinds)
    assert "8.5848 s slider dropout" in text
    assert "controller freeze" in text and "2.499 s" in text
    assert "retracting at 0.3030 s" in text and "reloading at 0.4031 s" in text
    labels = ax.get_legend_handles_labels()[1]
    assert len(labels) == len(set(labels)) == 3  # each kind once in the legend
    plt.close(fig)
    # nothing happened: nothing marked
    fig, ax = plt.subplots()
    assert F.mark_events(ax, _data(n, np.zeros(n)), {}) == []
    plt.close(fig)


def test_shaded_windows_are_in_the_legend(tmp_path):
    from nfodd_bringup.analysis_spec import AnalysisSpec
    spec = AnalysisSpec(name="fh", kind="flying_height", setpoint_nm=1650.0,
                        control_start_s=6.0, identification_end_s=2.0, duration_s=10.0)
    n = 100_000
    y = 1650.0 + 100 * np.sin(np.arange(n) * 2 * math.pi / 111.11)
    data = SimpleNamespace(float64={"/nfodd/ldv/flying_height_nm": y})
    seen = {}
    plt = F.pyplot()
    real_savefig = plt.Figure.savefig

    def keep(fig, *a, **k):  # the legend of panel (a) as drawn
        seen["labels"] = fig.axes[0].get_legend_handles_labels()[1]
        return real_savefig(fig, *a, **k)
    plt.Figure.savefig = keep
    try:
        drawn = F.flying_height_control(data, spec, {"convergence_time_s": 0.2}, tmp_path)
    finally:
        plt.Figure.savefig = real_savefig
    assert drawn.file and (tmp_path / drawn.file).stat().st_size > 1000
    labels = " | ".join(seen["labels"])
    assert "'before' window 5-5.1 s" in labels and "'after' window 9-9.1 s" in labels, labels
    assert "setpoint 1650 nm" in labels and "AIC on at 6 s" in labels


@pytest.mark.skipif(shutil.which("chromium") is None and shutil.which("chromium-browser") is None,
                    reason="headless Chromium not installed (apt-get install chromium)")
def test_pages_render_in_chromium(tmp_path):
    # a hand-made sweep page rendered by a real browser: the PNG is the page, not an error page
    plan = SimpleNamespace(sets={"controller_alpha": [0.002, 0.004]}, swept=["controller_alpha"],
                           scenario="flying-height-1650", seeds=list(range(1, 7)),
                           combinations=2, duration_s=10.0, paper_experiment="flying-height-1650")
    rows = [{"run_id": f"r{i}", "seed": 1 + i % 6, "status": "ok", "controller_alpha":
             [0.002, 0.004][i // 6], "fh_variation_reduction_pct": 95.0 + 0.1 * i,
             "supervisor_reloads": 0.0, "wall_s": 1.0} for i in range(12)]
    from nfodd_bringup.sweep.summary import summarise
    summary = summarise(plan.scenario, rows, plan.swept, plan.paper_experiment)
    page = SR.write_sweep_report(tmp_path, plan, rows, summary)
    r = subprocess.run(["bash", str(ROOT / "scripts" / "screenshot_pages.sh"),
                        str(tmp_path / "shots"), str(page)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    shots = list((tmp_path / "shots").glob("*.png"))
    assert len(shots) == 1 and shots[0].stat().st_size > 20_000

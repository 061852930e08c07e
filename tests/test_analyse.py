"""nfodd analyse: metrics, JSON, figures and HTML from synthetic bags; clean errors for bad bags."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from nfodd_bringup import analyse
from nfodd_bringup.bag import BagWriter
from nfodd_bringup.metrics import compute_metrics, json_safe
from nfodd_bringup.scenarios import config_dir, load_scenario
from nfodd_common import topics as T

from waveforms import play, t_axis  # tests/waveforms.py


def _write_bag(path, cols, custom, weights=True):
    n = max(len(v) for v in cols.values())
    with BagWriter(path, custom_data=custom, chunk_size=256 * 1024) as w:
        w.write_float64_block(0, cols)
        if weights:
            for k in range(0, n, 100):
                taps = np.exp(-np.arange(100) / 10.0) * (1 - math.exp(-k / 20000))
                w.write_filter_weights(T.MODEL_WEIGHTS, k, taps)
                w.write_filter_weights(T.CONTROLLER_WEIGHTS, k, -0.5 * taps)


def _frd():
    f = np.logspace(0, 3.6, 50)
    return json.dumps({"freq_hz": f.tolist(), "mag": (1 / np.sqrt(1 + (f / 800) ** 2)).tolist(),
                       "phase_deg": (-np.degrees(np.arctan(f / 800))).tolist()})


def _flying_height_signals(seconds=10.0):
    t = t_axis(seconds)
    rng = np.random.default_rng(0)
    before = 2250 + 750 * np.sin(2 * np.pi * 90 * t)
    after = 1650 + 250 * np.sin(2 * np.pi * 90 * t)
    fh = np.where(t < 8.0, before, after) + rng.normal(0, 5, t.size)
    fh[:2620] = np.linspace(0, 1, 2620) * fh[:2620] * (np.arange(2620) > 2000)  # take-off
    disk = 20000 + 1000 * np.sin(2 * np.pi * 90 * t)
    slider = disk + fh
    return {
        T.LDV_FLYING_HEIGHT_NM: fh,
        T.PLANT_FLYING_HEIGHT_NM: fh - 1.0,
        T.LDV_DISK_NM: disk,
        T.LDV_SLIDER_NM: slider,
        T.AIC_MODEL_ERROR_NM: 0.02 * (slider - slider.mean()),
        T.PZT_DRIVE: np.sin(t),
    }


def _tracking_signals(seconds=3.0):
    t = t_axis(seconds)
    disk = 1000 * np.sin(2 * np.pi * 90 * t)
    err = np.where(t < 2.0, 400.0, 30.0) * np.sin(2 * np.pi * 700 * t)
    slider = 25000 + disk - err
    cmd = disk
    return {T.LDV_DISK_NM: disk, T.LDV_SLIDER_NM: slider, T.AIC_SYSTEM_ERROR_NM: err,
            T.AIC_COMMAND_NM: cmd, T.AIC_MODEL_ERROR_NM: 0.01 * disk, T.PZT_DRIVE: -err}


# What an older bag records: the scenario's name and its phase times (no kind, no full scenario).
FH_SCENARIO = {"name": "flying-height-1650", "identification_end_s": 2.0, "control_start_s": 6.0,
               "setpoint_nm": 1650.0}
FH_SPEC = dict(FH_SCENARIO, kind="flying_height")


@pytest.fixture(scope="module")
def fh_bag(tmp_path_factory):
    p = tmp_path_factory.mktemp("an") / "fh"
    cols = _flying_height_signals()
    _write_bag(p, cols, {"scenario": "flying-height-1650",
                         "scenario_params": json.dumps(FH_SCENARIO), "seed": "1",
                         "real_time_factor": "3.25", "true_plant_frd": _frd()})
    return p, cols


@pytest.fixture(scope="module")
def tracking_bag(tmp_path_factory):
    p = tmp_path_factory.mktemp("an") / "trk"
    cols = _tracking_signals()
    _write_bag(p, cols, {"scenario": "tracking"})
    return p, cols


def _expect(spec, cols):
    m = json_safe(compute_metrics(spec, cols))
    if spec.get("kind") == "flying_height":  # these bags have no accepted-setpoint topic
        m["_missing"].append(f"setpoint_steps, setpoint_changes: {T.ACCEPTED_SETPOINT} is not "
                             "in the bag (recorded before it existed, or not recorded)")
    # nor the guards' topics (nfodd_interfaces/GuardEvent)
    m["_missing"].append(f"aic_guard_actions, aic_final_state: {T.AIC_CONTROLLER_GUARD} is not "
                         "in the bag (recorded before it existed, or not recorded)")
    return m


def _doc(scenario, metrics):
    """The JSON nfodd analyse writes: metrics, each not-computed key with why, notes, and the
    verdict of a run that reached its setpoint (status ok, exit 0, no lines)."""
    from nfodd_bringup.report import not_computed
    return {"scenario": scenario, "metrics": metrics, "not_computed": not_computed(metrics),
            "notes": [], "verdict": {"exit_code": 0, "lines": [], "status": "ok"}}


def _pngs_ok(d: Path, names):
    for n in names:
        f = d / n
        assert f.exists() and f.stat().st_size > 2000, n
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    html = (d / "index.html").read_text()
    assert html.count("src='data:image/png;base64,") == len(list(d.glob("*.png")))
    return html


def test_flying_height_bag(fh_bag, tmp_path, capsys):
    p, cols = fh_bag
    jf, rd = tmp_path / "m.json", tmp_path / "rep"
    assert analyse.main([str(p), "--json", str(jf), "--report", str(rd)]) == 0
    out, err = capsys.readouterr()
    got = json.loads(jf.read_text())
    assert got["scenario"] == "flying-height-1650"
    assert got["metrics"] == _expect(FH_SPEC, cols)
    assert got["metrics"]["fh_pp_before_nm"] == pytest.approx(1500, abs=40)
    assert got["metrics"]["convergence_time_s"] == pytest.approx(2.0, abs=0.02)
    # independent of compute_metrics: the paper's windows (before 5.0-5.1 s, after 9.0-9.1 s
    # for control at 6 s) over the synthetic signal, by hand
    fh = cols[T.LDV_FLYING_HEIGHT_NM]
    before, after = fh[50000:51000], fh[90000:91000]
    g = got["metrics"]
    assert g["fh_pp_before_nm"] == pytest.approx(before.max() - before.min(), rel=1e-12)
    assert g["fh_pp_after_nm"] == pytest.approx(after.max() - after.min(), rel=1e-12)
    assert g["fh_pp_after_nm"] == pytest.approx(500, abs=40)  # 2 x 250 nm + the 5 nm noise
    assert g["fh_variation_reduction_pct"] == pytest.approx(
        100 * (1 - np.ptp(after) / np.ptp(before)), rel=1e-12)
    assert g["fh_variation_reduction_pct"] == pytest.approx(100 * (1 - 500 / 1500), abs=2.0)
    assert g["fh_mean_after_nm"] == pytest.approx(after.mean(), rel=1e-12)
    assert g["fh_mean_error_after_nm"] == pytest.approx(after.mean() - 1650.0, rel=1e-9)
    assert abs(g["fh_mean_error_after_nm"]) < 1.0  # whole periods of the sine: noise only
    assert g["fh_midrange_before_nm"] == pytest.approx((before.max() + before.min()) / 2)
    assert "2250" in out and "real-time factor" in out and "3.25" in out
    assert "Traceback" not in err
    html = _pngs_ok(rd, ["fig12_free_flying_height.png", "fig13_free_flying_zoom.png",
                         "fig14_flying_height_1650.png", "fig_bode_model.png",
                         "fig_model_error.png", "fig_controller_weights.png"])
    assert "paper vs this run" in html and "fh_variation_reduction_pct" in html
    assert "true plant response not in the bag" not in html


def test_tracking_bag_and_window_options(tracking_bag, tmp_path, capsys):
    p, cols = tracking_bag
    jf, rd = tmp_path / "t.json", tmp_path / "rep"
    assert analyse.main([str(p / "trk_0.mcap"), "--json", str(jf), "--report", str(rd)]) == 0
    got = json.loads(jf.read_text())
    sc = {"name": "tracking", "kind": "tracking", "identification_end_s": 2.0,
          "control_start_s": 2.0}
    assert got == _doc("tracking", _expect(sc, cols))
    assert got["metrics"]["tracking_error_peak_nm"] == pytest.approx(30, rel=1e-3)
    assert got["metrics"]["tracking_error_pct"] == pytest.approx(1.5, rel=1e-3)
    # known answers of the synthetic signal, not compute_metrics: 700 Hz at 10 kHz is 0.07
    # cycles per sample, so sample 25 + 100 n / 7 of the window (n = 5 mod 7) is a crest
    # (peak 30 exactly); 0.5 s after convergence is 350 whole periods (rms 30 / sqrt 2);
    # the 1 um 90 Hz disk sampled over one revolution comes within half a sample of its
    # crests: p-p in [2000 cos(pi 0.009), 2000] nm
    m = got["metrics"]
    assert m["tracking_error_peak_nm"] == pytest.approx(30.0, rel=1e-9)
    assert m["tracking_error_rms_nm"] == pytest.approx(30.0 / math.sqrt(2.0), rel=1e-9)
    pp = m["disk_deformation_pp_nm"]
    assert 2000.0 * math.cos(math.pi * 0.009) <= pp <= 2000.0
    assert m["tracking_error_pct"] == pytest.approx(100.0 * 30.0 / pp, rel=1e-9)
    assert m["tracking_error_vs_disk_peak_nm"] == pytest.approx(30.0, rel=1e-6)
    html = _pngs_ok(rd, ["fig09_tracking.png", "fig10_tracking_zoom.png", "fig_bode_model.png",
                         "fig_model_error.png", "fig_controller_weights.png"])
    assert "true plant response not in the bag" in html
    # a window override reaches the metrics
    assert analyse.main([str(p), "--json", str(jf), "--tracking-window", "1.0", "1.05",
                         "--quiet"]) == 0
    got = json.loads(jf.read_text())
    assert got["metrics"]["tracking_error_peak_nm"] == pytest.approx(400, rel=1e-3)
    capsys.readouterr()


def test_hysteresis_bag(tmp_path, capsys):
    t = t_axis(4.0)
    x = 25000 * np.sin(2 * np.pi * 5 * t)
    slider = play(x, 2000.0)
    mx = np.concatenate([np.zeros(20), x[:-20]])
    slider[20000:] = play(mx, 200.0)[20000:]
    cols = {T.PZT_DRIVE: x, T.LDV_SLIDER_NM: slider, T.AIC_COMMAND_NM: x,
            T.AIC_MODEL_ERROR_NM: np.zeros_like(x)}
    sc = {"name": "hysteresis-50um", "control_start_s": 2.0, "open_loop_start_s": 0.5,
          "open_loop_end_s": 1.5}
    p = tmp_path / "hyst"
    _write_bag(p, cols, {"scenario": "hysteresis-50um", "scenario_params": json.dumps(sc)},
               weights=False)
    jf, rd = tmp_path / "h.json", tmp_path / "rep"
    assert analyse.main([str(p), "--json", str(jf), "--report", str(rd)]) == 0
    got = json.loads(jf.read_text())["metrics"]
    assert got == _expect(dict(sc, kind="hysteresis", identification_end_s=2.0), cols)
    assert got["hysteresis_reduction_pct"] == pytest.approx(
        100 * (1 - (400 / 49600) / (4000 / 46000)), rel=1e-6)
    html = _pngs_ok(rd, ["fig07_hysteresis_50um.png"])
    assert "model_weights" in html  # noted as not plotted
    out, err = capsys.readouterr()
    assert "15 %" in out


def test_scenario_from_option_and_missing_name(tmp_path, capsys):
    p = tmp_path / "noname"
    _write_bag(p, _tracking_signals(2.6), {}, weights=False)
    assert analyse.main([str(p), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "--scenario" in err and len(err.strip().splitlines()) == 1
    assert analyse.main([str(p), "--scenario", "tracking", "--quiet"]) == 0
    assert analyse.main([str(p), "--scenario", "bogus", "--quiet"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


def _user_yaml(path: Path, name, ctrl, duration_s=10.0) -> Path:
    doc = {"/**": {"ros__parameters": {"scenario": name, "seed": 1, "duration_s": duration_s}},
           "/nfodd/inverse_controller": {"ros__parameters": ctrl}}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


FH_1200 = {"mode": "flying_height", "setpoint_nm": 1200.0, "identification_end_s": 2.0,
           "control_start_s": 6.0}


def test_user_scenario_in_the_bag_is_analysed_from_its_parameters(tmp_path, capsys):
    """A bag of a user-written scenario (not a shipped name): kind, setpoint, windows and figure
    come from the parameters the bag records (custom_data nfodd_scenario)."""
    scn = load_scenario(str(_user_yaml(tmp_path / "mine.yaml", "my-flight", FH_1200)))
    cols = _flying_height_signals()
    p = tmp_path / "user"
    _write_bag(p, cols, {"scenario": scn.name, "nfodd_scenario": scn.to_json()})
    jf, rd = tmp_path / "u.json", tmp_path / "rep"
    assert analyse.main([str(p), "--json", str(jf), "--report", str(rd)]) == 0
    out, err = capsys.readouterr()
    got = json.loads(jf.read_text())
    assert got["scenario"] == "my-flight"
    m = got["metrics"]
    assert m["setpoint_nm"] == 1200.0
    assert m["fh_pp_before_nm"] == pytest.approx(1500, abs=40)  # 5-5.1 s, from control at 6 s
    assert m["fh_mean_error_after_nm"] == pytest.approx(450, abs=5)  # flies at 1650
    assert m["convergence_time_s"] is None
    assert "not converged" in out and "Traceback" not in err
    assert "(3000+1500)/2" not in out  # not the paper's 1650 nm experiment: no paper column
    html = _pngs_ok(rd, ["fig12_free_flying_height.png", "fig13_free_flying_zoom.png",
                         "fig_flying_height_1200.png"])
    assert "not converged" in html
    assert not list(rd.glob("fig14*")) and not list(rd.glob("fig15*"))


def test_renamed_shipped_scenario_gives_the_same_analysis(fh_bag, tmp_path, capsys):
    p, cols = fh_bag
    ref = tmp_path / "ref.json"
    assert analyse.main([str(p), "--json", str(ref), "--quiet"]) == 0
    copy = tmp_path / "my-copy.yaml"
    doc = yaml.safe_load((config_dir() / "flying-height-1650.yaml").read_text())
    doc["/**"]["ros__parameters"]["scenario"] = "my-copy"
    copy.write_text(yaml.safe_dump(doc))
    scn = load_scenario(str(copy))
    q = tmp_path / "renamed"
    _write_bag(q, cols, {"scenario": scn.name, "nfodd_scenario": scn.to_json()}, weights=False)
    jf, rd = tmp_path / "c.json", tmp_path / "rep"
    assert analyse.main([str(q), "--json", str(jf), "--report", str(rd)]) == 0
    out = capsys.readouterr().out
    got = json.loads(jf.read_text())
    assert got["scenario"] == "my-copy"
    assert got["metrics"] == json.loads(ref.read_text())["metrics"]
    assert "2250 ((3000+1500)/2)" in out  # the paper's column: same parameters, same experiment
    assert (rd / "fig14_flying_height_1650.png").is_file()
    # the same bag analysed with the YAML given on the command line
    assert analyse.main([str(q), "--scenario", str(copy), "--json", str(jf), "--quiet"]) == 0
    assert json.loads(jf.read_text()) == got


def test_bag_with_unknown_name_and_no_parameters(tmp_path, capsys):
    p = tmp_path / "anon"
    cols = _tracking_signals(2.6)
    _write_bag(p, cols, {"scenario": "my-run"}, weights=False)
    rc = analyse.main([str(p), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "my-run" in err and "--scenario" in err and "Traceback" not in err
    # a spec with its kind (what this version records as scenario_params) is enough
    spec = {"name": "my-run", "kind": "tracking", "control_start_s": 2.0}
    q = tmp_path / "anon2"
    _write_bag(q, cols, {"scenario": "my-run", "scenario_params": json.dumps(spec)},
               weights=False)
    jf = tmp_path / "a.json"
    assert analyse.main([str(q), "--json", str(jf), "--quiet"]) == 0
    assert json.loads(jf.read_text()) == _doc("my-run", _expect(spec, cols))


def test_help(capsys):
    assert analyse.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "--before" in out and "--report" in out and "--scenario" in out


def _bad(args, capsys):
    rc = analyse.main(args)
    out, err = capsys.readouterr()
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) >= 1 and lines[-1].startswith("error: ")
    assert all(ln.startswith(("error: ", "warning: ")) for ln in lines)
    assert "Traceback" not in err
    return lines[-1]


def test_bad_bags_fail_cleanly(tmp_path, capsys, tracking_bag):
    assert "no such bag" in _bad([str(tmp_path / "missing")], capsys)
    (tmp_path / "empty").mkdir()
    assert "not a bag" in _bad([str(tmp_path / "empty")], capsys)
    f = tmp_path / "plain.txt"
    f.write_text("not a bag at all\n")
    assert "not an MCAP" in _bad([str(f), "--scenario", "tracking"], capsys)
    zero = tmp_path / "zero.mcap"
    zero.write_bytes(b"")
    assert "empty" in _bad([str(zero)], capsys)
    src = (tracking_bag[0] / "trk_0.mcap").read_bytes()
    bad = bytearray(src)
    bad[8:2048] = bytes(range(256)) * 8 * 0 + b"\x07" * 2040
    c = tmp_path / "corrupt.mcap"
    c.write_bytes(bytes(bad))
    assert "corrupt" in _bad([str(c)], capsys)
    other = tmp_path / "other"
    with BagWriter(other, custom_data={"scenario": "tracking"}) as w:
        for k in range(100):
            w.write_float64("/some/other/topic", k, 1.0)
    msg = _bad([str(other)], capsys)
    assert T.AIC_SYSTEM_ERROR_NM in msg
    never = tmp_path / "never"
    BagWriter(never, custom_data={"scenario": "flying-height-800"}).close()
    assert T.LDV_FLYING_HEIGHT_NM in _bad([str(never)], capsys)


def test_truncated_bag_is_analysed_with_a_warning(tracking_bag, tmp_path, capsys):
    src = (tracking_bag[0] / "trk_0.mcap").read_bytes()
    d = tmp_path / "cut"
    d.mkdir()
    (d / "cut_0.mcap").write_bytes(src[:int(len(src) * 0.9)])
    jf = tmp_path / "cut.json"
    assert analyse.main([str(d), "--scenario", "tracking", "--json", str(jf)]) == 0
    out, err = capsys.readouterr()
    assert "warning:" in err and "truncated" in err and "Traceback" not in err
    assert "TRUNCATED" in out
    assert json.loads(jf.read_text())["metrics"]["tracking_error_peak_nm"] > 0


@pytest.mark.parametrize("name,duration_s", [("flying-height-1650", 1.2), ("tracking", 3.0),
                                             ("hysteresis-5um", 1.2)])
def test_analysis_topics_give_the_metrics_of_every_topic(name, duration_s):
    """The per-sample topics an analysis reads give the metrics all of them give (long enough
    for the tracking window's metrics, the repeatable part's among them)."""
    from nfodd_bringup.inprocess import run_inprocess
    from nfodd_bringup.analysis_spec import analysis_spec
    scn = load_scenario(name, duration_s=duration_s)
    spec = analysis_spec(scn)
    r = run_inprocess(scn)
    sps = [(k, v) for k, v, _ in r.events[T.ACCEPTED_SETPOINT]]
    every = compute_metrics(spec, r.signals, setpoints=sps)
    used = compute_metrics(spec, {t: v for t, v in r.signals.items()
                                  if t not in analyse.topics_not_read(spec.kind)}, setpoints=sps)
    assert json.dumps(json_safe(used), sort_keys=True) == json.dumps(json_safe(every),
                                                                     sort_keys=True)
    assert analyse.topics_not_read(spec.kind)  # something is left out
    assert not [m for m in every["_missing"] if "missing topic" in m]

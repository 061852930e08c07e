"""In-process runner, its bag, the ``nfodd`` CLI and the shipped scenario files."""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from nfodd_bringup import cli
from nfodd_bringup.bag import read_bag
from nfodd_bringup.inprocess import COLUMNS, build_stages, run_inprocess
from nfodd_bringup.progress import Progress
from nfodd_bringup.recording import write_inprocess_bag
from nfodd_bringup.scenarios import NODES, SCENARIOS, config_dir, load_scenario
from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.params import ConfigError
from conditions import mount_tmpfs, short_scenario  # tests/conditions.py

TS = C.SAMPLE_PERIOD_S
IDENT_END_S, CTRL_START_S = 0.2, 0.3


def short_run(seed=None):
    """0.6 s of flying-height-1650, control from CTRL_START_S (``seed`` None: the file's)."""
    return short_scenario(0.6, seed=seed, identification_end_s=IDENT_END_S,
                          control_start_s=CTRL_START_S)


@pytest.fixture(scope="module")
def run_a():
    return run_inprocess(short_run())


# ------------------------------------------------------------------------------- runner
def test_run_inprocess_deterministic(run_a):
    b = run_inprocess(short_run())
    n = C.samples(0.6)
    assert set(run_a.signals) == set(COLUMNS) == set(b.signals)
    for t in COLUMNS:
        assert run_a.signals[t].shape == (n,)
        assert np.array_equal(run_a.signals[t], b.signals[t]), t
    for t in (T.MODEL_WEIGHTS, T.CONTROLLER_WEIGHTS):
        assert np.array_equal(run_a.weights[t][0], b.weights[t][0])
        assert np.array_equal(run_a.weights[t][1], b.weights[t][1])
    other = run_inprocess(short_run(seed=2))
    assert other.scenario.seed == 2 and run_a.scenario.seed == 1
    for t in (T.LDV_SLIDER_NM, T.PZT_DRIVE, T.AIC_MODEL_ERROR_NM):
        assert not np.array_equal(run_a.signals[t], other.signals[t]), t


def test_run_inprocess_phases_on_the_drive(run_a):
    """The applied drive follows the schedule: L pipeline zeros, training, free flight, AIC."""
    u = run_a.signals[T.PZT_DRIVE]
    L = C.DRIVE_LATENCY_SAMPLES
    i_end, c_start = C.samples(IDENT_END_S), C.samples(CTRL_START_S)
    assert not u[:L].any()
    assert np.all(u[L:i_end] != 0.0)
    assert 700.0 < np.sqrt(np.mean(u[L:i_end] ** 2)) < 1300.0  # training_rms_nm = 1000
    assert not u[i_end:c_start].any()
    assert np.sqrt(np.mean(u[c_start:] ** 2)) > 10.0
    # the LDV's flying height is beam 1 minus beam 2
    s = run_a.signals
    np.testing.assert_allclose(s[T.LDV_FLYING_HEIGHT_NM], s[T.LDV_SLIDER_NM] - s[T.LDV_DISK_NM],
                               atol=1e-6)
    # snapshots every copy period, tagged (k + 1) % period == 0
    idx = run_a.weights[T.MODEL_WEIGHTS][0]
    np.testing.assert_array_equal(idx, np.arange(C.MODEL_COPY_PERIOD_SAMPLES - 1, C.samples(0.6),
                                                 C.MODEL_COPY_PERIOD_SAMPLES))


# ------------------------------------------------------------------------------- bag
def test_inprocess_bag_roundtrip(run_a, tmp_path):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    bag_dir = write_inprocess_bag(run_a, tmp_path / "bag")
    n = run_a.n_samples
    ts = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag_dir) as r:
        conns = {c.topic: c for c in r.connections}
        for t in COLUMNS:
            assert conns[t].msgtype == T.FLOAT64_TYPE
            assert conns[t].msgcount == n
        for t in (T.MODEL_WEIGHTS, T.CONTROLLER_WEIGHTS):
            assert conns[t].msgtype == T.FILTER_WEIGHTS_TYPE
            assert conns[t].msgcount == run_a.weights[t][0].size
        assert r.duration == (n - 1) * C.SAMPLE_PERIOD_NS + 1
        got = {t: [] for t in (T.PZT_DRIVE, T.AIC_SYSTEM_ERROR_NM)}
        for con, stamp, raw in r.messages(connections=[conns[t] for t in got]):
            assert stamp == len(got[con.topic]) * C.SAMPLE_PERIOD_NS
            got[con.topic].append(ts.deserialize_cdr(raw, con.msgtype).data)
    for t, v in got.items():
        assert np.array_equal(np.array(v), run_a.signals[t]), t

    data = read_bag(bag_dir)
    assert not data.warnings and not data.truncated
    for t in COLUMNS:
        assert np.array_equal(data.float64[t], run_a.signals[t]), t
        np.testing.assert_array_equal(data.log_time_ns[t], np.arange(n) * C.SAMPLE_PERIOD_NS)
    for t in (T.MODEL_WEIGHTS, T.CONTROLLER_WEIGHTS):
        np.testing.assert_array_equal(data.weights[t][0], run_a.weights[t][0])
        np.testing.assert_array_equal(data.weights[t][1], run_a.weights[t][1])
    cd = data.custom_data
    assert cd["scenario"] == "flying-height-1650"
    assert cd["seed"] == "1"
    assert cd["backend"] == "inprocess"
    spec = json.loads(cd["scenario_params"])
    assert spec["identification_end_s"] == IDENT_END_S and spec["control_start_s"] == CTRL_START_S
    assert spec["setpoint_nm"] == 1650.0


# ------------------------------------------------------------------------------- CLI run
def _short_yaml(path: Path, duration_s=0.5, name="flying-height-1650", extra_ctrl=None, extra_nodes=None):
    ctrl = {"mode": "flying_height", "setpoint_nm": 1650.0, "identification_end_s": IDENT_END_S,
            "control_start_s": CTRL_START_S}
    ctrl.update(extra_ctrl or {})
    run = {"duration_s": duration_s, "seed": 1}
    if name is not None:
        run["scenario"] = name
    doc = {"/**": {"ros__parameters": run}, "/nfodd/inverse_controller": {"ros__parameters": ctrl}}
    for node, params in (extra_nodes or {}).items():
        doc[node] = {"ros__parameters": params}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def test_cli_run_json_matches_analyse(tmp_path, capsys):
    scn_file = _short_yaml(tmp_path / "short.yaml")
    out = tmp_path / "out"
    j1 = tmp_path / "run.json"
    rc = cli.main(["run", str(scn_file), "--duration", "0.5", "--out", str(out), "--json", str(j1),
                   "--no-report"])
    assert rc == 0
    doc = json.loads(j1.read_text())
    assert doc["scenario"] == "flying-height-1650"
    m = doc["metrics"]
    # 0.5 s: the paper's before/after windows (5-5.1 s, 9-9.1 s) lie outside the run
    for key in ("fh_mean_before_nm", "fh_pp_after_nm", "fh_variation_reduction_pct",
                "fh_mean_error_after_nm"):
        assert key not in m
        assert any(s.startswith(key.split("_nm")[0]) or key in s for s in m["_missing"]), key
    assert {"setpoint_nm", "convergence_time_s", "landed_samples_before_takeoff", "model_error_db",
            "model_error_db_end"} <= set(m)
    assert m["setpoint_nm"] == 1650.0

    bag = out / "bag"
    data = read_bag(bag)
    n = C.samples(0.5)
    assert data.float64[T.LDV_FLYING_HEIGHT_NM].size == n
    # independent recomputation of two metrics from the bag's signals
    fh_true = data.float64[T.PLANT_FLYING_HEIGHT_NM]
    flying = np.convolve(fh_true > 0, np.ones(C.samples(0.01)), "valid") == C.samples(0.01)
    k_takeoff = int(np.argmax(flying))  # the first sample of a 10 ms flight
    assert flying.any() and k_takeoff > 0
    assert m["landed_samples_before_takeoff"] == float(np.count_nonzero(fh_true[:k_takeoff] <= 0))
    me, sl = data.float64[T.AIC_MODEL_ERROR_NM], data.float64[T.LDV_SLIDER_NM]
    i0, i1 = C.samples(IDENT_END_S - 0.2), C.samples(IDENT_END_S)
    s = sl[i0:i1] - sl[i0:i1].mean()
    want = 10 * math.log10(np.mean(me[i0:i1] ** 2) / np.mean(s ** 2))
    assert m["model_error_db"] == pytest.approx(want, rel=1e-9)
    # the run ends 0.2 s after switch-on, the convergence metric's minimum hold: it converged
    # only if every revolution since switch-on is in its bands; the first one is not within
    # 5 % of the setpoint (the head took off at ~0.25 s), so the answer is "not converged"
    fh = data.float64[T.LDV_FLYING_HEIGHT_NM]
    first_rev = fh[C.samples(CTRL_START_S):C.samples(CTRL_START_S + 1.0 / 90.0)]
    assert abs(first_rev.mean() - 1650.0) > 0.05 * 1650.0
    assert m["convergence_time_s"] is None  # NaN in the JSON is null

    j2 = tmp_path / "analyse.json"
    capsys.readouterr()
    assert cli.main(["analyse", str(bag), "--json", str(j2), "--quiet"]) == 0
    doc2 = json.loads(j2.read_text())
    assert doc2 == doc


def test_cli_run_shipped_scenario_short(tmp_path):
    """A shipped scenario name with --duration: the phase times of the YAML (2 s, 6 s) are beyond
    0.3 s, so only the metrics that apply are reported, and the JSON says which were not."""
    out = tmp_path / "o"
    j = tmp_path / "m.json"
    rc = cli.main(["run", "flying-height-1650", "--duration", "0.3", "--out", str(out), "--json", str(j),
                   "--no-report"])
    assert rc == 0
    m = json.loads(j.read_text())["metrics"]
    assert m["setpoint_nm"] == 1650.0
    assert "model_error_db" not in m  # identification window 1.8-2.0 s is not in the run
    assert "convergence_time_s" not in m  # control starts at 6 s: cannot be evaluated
    assert any(s.startswith("convergence_time_s:") for s in m["_missing"])
    assert "model_error_db_end" not in m  # run shorter than 0.5 s
    assert (out / "bag" / "metadata.yaml").is_file()


# ------------------------------------------------------------------------------- CLI errors
def _assert_one_line_error(capsys, rc):
    cap = capsys.readouterr()
    assert rc != 0
    assert "Traceback" not in cap.err and "Traceback" not in cap.out
    errors = [ln for ln in cap.err.splitlines() if "error" in ln.lower()]
    assert len(errors) == 1, cap.err
    return errors[0]


def test_cli_unknown_scenario(tmp_path, capsys):
    line = _assert_one_line_error(capsys, cli.main(["run", "no-such-scenario", "--out", str(tmp_path / "o")]))
    assert "no-such-scenario" in line
    assert not (tmp_path / "o").exists()


def test_cli_unknown_node_section(tmp_path, capsys):
    f = _short_yaml(tmp_path / "bad.yaml", extra_nodes={"/nfodd/flux_capacitor": {"x": 1}})
    line = _assert_one_line_error(capsys, cli.main(["run", str(f), "--out", str(tmp_path / "o")]))
    assert "flux_capacitor" in line


def test_cli_negative_duration(tmp_path, capsys):
    line = _assert_one_line_error(capsys, cli.main(["run", "flying-height-1650", "--duration", "-1",
                                                    "--out", str(tmp_path / "o")]))
    assert "duration" in line


def test_cli_out_already_holds_bag(tmp_path, capsys, run_a):
    out = tmp_path / "o"
    write_inprocess_bag(run_a, out / "bag")
    before = sorted(p.name for p in (out / "bag").iterdir())
    line = _assert_one_line_error(capsys, cli.main(["run", "flying-height-1650", "--duration", "0.05",
                                                    "--out", str(out)]))
    assert "already holds a bag" in line
    assert sorted(p.name for p in (out / "bag").iterdir()) == before


def test_cli_analyse_missing_path(tmp_path, capsys):
    line = _assert_one_line_error(capsys, cli.main(["analyse", str(tmp_path / "nope")]))
    assert "nope" in line


@pytest.mark.parametrize("bad", [{"setpoint_nm": -5.0}, {"no_such_parameter": 1},
                                 {"mode": "levitate"}])
def test_cli_bad_parameter_value(tmp_path, capsys, bad):
    """An out-of-range or unknown node parameter in a scenario file is a user error too."""
    f = _short_yaml(tmp_path / "bad.yaml", duration_s=0.05, extra_ctrl=bad)
    line = _assert_one_line_error(capsys, cli.main(["run", str(f), "--out", str(tmp_path / "o"),
                                                    "--no-report"]))
    assert next(iter(bad)) in line


def test_cli_yaml_with_a_name_of_its_own(tmp_path, capsys):
    """A user-written scenario (no shipped name, none in the file): analysed from its parameters,
    as a flying-height run with its own setpoint."""
    f = _short_yaml(tmp_path / "myrun.yaml", duration_s=0.5, name=None,
                    extra_ctrl={"setpoint_nm": 1200.0})
    j = tmp_path / "m.json"
    rc = cli.main(["run", str(f), "--out", str(tmp_path / "o"), "--no-report", "--json", str(j)])
    cap = capsys.readouterr()
    # AIC switched on 50 ms after take-off may pull the head below the supervisor's guard (a
    # fault, exit 3, tested with the fault scenarios); either way the run is written and analysed
    assert rc in (0, cli.FAULT_EXIT_CODE), cap.err
    if rc:
        assert cap.err.strip().splitlines()[-1].startswith("nfodd: fault: ")
    assert "Traceback" not in cap.err
    doc = json.loads(j.read_text())
    assert doc["scenario"] == "myrun"
    assert doc["metrics"]["setpoint_nm"] == 1200.0
    assert {"landed_samples_before_takeoff", "model_error_db"} <= set(doc["metrics"])
    assert "flying-height setpoint (nm)" in cap.out and "1200" in cap.out


# ------------------------------------------------------------------------------- convergence
def _reachable(path: Path, **ctrl) -> Path:
    """flying-height-800 shortened: identification 0-0.5 s, AIC from 1 s, 2.5 s."""
    return _short_yaml(path, duration_s=2.5, name=path.stem,
                       extra_ctrl=dict({"setpoint_nm": 800.0, "identification_end_s": 0.5,
                                        "control_start_s": 1.0}, **ctrl))


def test_unreachable_setpoint_is_not_converged(tmp_path, capsys):
    """A 1 nm drive limit keeps the head where it flies freely (~1600 nm): never at 800 nm.
    (The former definition, banded on the run's own end, reported it converged at 0.0 s.)"""
    f = _reachable(tmp_path / "limited.yaml", drive_limit_nm=1.0)
    j = tmp_path / "m.json"
    assert cli.main(["run", str(f), "--out", str(tmp_path / "o"), "--no-report",
                     "--json", str(j)]) == cli.DEGRADED_EXIT_CODE
    m = json.loads(j.read_text())["metrics"]
    assert "convergence_time_s" in m and m["convergence_time_s"] is None
    cap = capsys.readouterr()
    out = cap.out
    last = cap.err.strip().splitlines()[-1]
    assert last.startswith("nfodd: degraded: ") and \
        "not at setpoint: the flying height ended at " in last, last
    assert "for a 800 nm setpoint" in last
    row = next(ln for ln in out.splitlines() if ln.startswith("convergence time"))
    assert row.split("|")[-1].strip() == "not converged"
    data = read_bag(tmp_path / "o" / "bag")
    fh = data.float64[T.LDV_FLYING_HEIGHT_NM]
    assert abs(np.mean(fh[-C.samples(0.5):]) - 800.0) > 500.0  # it really stayed away


def test_reachable_setpoint_converges(tmp_path, capsys):
    f = _reachable(tmp_path / "free.yaml")
    j = tmp_path / "m.json"
    assert cli.main(["run", str(f), "--out", str(tmp_path / "o"), "--no-report",
                     "--json", str(j)]) == 0
    conv = json.loads(j.read_text())["metrics"]["convergence_time_s"]
    assert conv is not None and 0.0 < conv < 1.5 - 0.2  # switch-on at 1 s, 0.2 s held
    fh = read_bag(tmp_path / "o" / "bag").float64[T.LDV_FLYING_HEIGHT_NM]
    settled = fh[C.samples(1.0 + conv):]
    assert abs(np.mean(settled) - 800.0) < 0.05 * 800.0  # independently: it is at 800 nm
    out = capsys.readouterr().out
    assert f"{conv:.2f}" in next(ln for ln in out.splitlines() if ln.startswith("convergence"))


# ------------------------------------------------------------------------------- scenario files
SHIPPED = sorted(config_dir().glob("*.yaml"))


def test_every_scenario_has_a_file():
    assert sorted(p.stem for p in SHIPPED) == sorted(SCENARIOS)


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_scenario_builds(path):
    by_name = load_scenario(path.stem)
    by_path = load_scenario(str(path))
    assert by_name.name == by_path.name == path.stem
    assert by_name.params == by_path.params
    assert set(by_name.params) <= set(NODES)
    assert by_name.duration_s > 0 and by_name.seed >= 0
    plant, ldv, modeler, ctrl = build_stages(by_name)  # every override accepted by the cores
    ctrl_params = by_name.controller
    for k, v in ctrl_params.items():
        # a list in the file (setpoint_schedule) is the config's tuple
        assert getattr(ctrl.config, k) == (tuple(v) if isinstance(v, list) else v), k
    spec = by_name.metrics_spec()
    assert spec["name"] == path.stem
    assert spec["kind"] == ctrl.config.mode


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_scenario_renamed_is_analysed_alike(path, tmp_path):
    """Copied under another file name and scenario name: the same analysis (kind, windows,
    paper experiment, figure), only the name differs."""
    doc = yaml.safe_load(path.read_text())
    doc["/**"]["ros__parameters"]["scenario"] = "renamed"
    copy = tmp_path / "copy-of-it.yaml"
    copy.write_text(yaml.safe_dump(doc))
    a, b = load_scenario(path.stem).analysis_spec(), load_scenario(str(copy)).analysis_spec()
    assert b.name == "renamed"
    assert b.replace(name=a.name) == a
    # each shipped paper file reproduces its paper experiment; setpoint-steps is a flying-height
    # run measured in the 1650 nm experiment's windows
    paper = {"setpoint-steps": "flying-height-1650"}.get(path.stem, path.stem)
    assert a.paper_experiment == paper


def test_shipped_scenario_copy_gives_the_same_metrics(tmp_path):
    """End to end: tracking and its copy under a new file name, without a scenario key."""
    doc = yaml.safe_load((config_dir() / "tracking.yaml").read_text())
    del doc["/**"]["ros__parameters"]["scenario"]
    copy = tmp_path / "my-tracking.yaml"
    copy.write_text(yaml.safe_dump(doc))
    got = {}
    for label, scenario in (("shipped", "tracking"), ("copy", str(copy))):
        j = tmp_path / f"{label}.json"
        assert cli.main(["run", scenario, "--out", str(tmp_path / label), "--no-report",
                         "--json", str(j)]) == 0
        got[label] = json.loads(j.read_text())
    assert got["copy"]["scenario"] == "my-tracking"
    assert got["copy"]["metrics"] == got["shipped"]["metrics"]
    assert got["shipped"]["metrics"]["tracking_error_peak_nm"] > 0


@pytest.mark.parametrize("name", SCENARIOS)
def test_scenario_params_yaml_roundtrip(name, tmp_path):
    scn = load_scenario(name)
    f = tmp_path / f"{name}.yaml"
    f.write_text(scn.to_params_yaml())
    back = load_scenario(str(f))
    assert (back.name, back.seed, back.duration_s) == (scn.name, scn.seed, scn.duration_s)
    assert {k: v for k, v in back.params.items() if v} == {k: v for k, v in scn.params.items() if v}


def test_build_stages_rejects_bad_overrides():
    """So that 'builds without error' above means the overrides were checked."""
    for node, params in (("plant_sim", {"no_such": 1}), ("ldv_sensors", {"no_such": 1}),
                         ("adaptive_modeler", {"model_alpha": 5.0}),
                         ("inverse_controller", {"mode": "flying_height", "setpoint_nm": 1e9})):
        scn = load_scenario("tracking")
        scn.params.setdefault(node, {}).update(params)
        with pytest.raises(ConfigError):
            build_stages(scn)


# ------------------------------------------------------------------------------- user errors
NFODD = Path(__file__).resolve().parent.parent / "install/nfodd_bringup/lib/nfodd_bringup/nfodd"


def _one_line(capsys, rc) -> str:
    """rc != 0 and stderr is exactly one line, ``nfodd: error: ...``; no traceback anywhere."""
    cap = capsys.readouterr()
    assert rc not in (0, None)
    assert "Traceback" not in cap.err + cap.out
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("nfodd: error: "), cap.err
    return lines[0]


@pytest.mark.parametrize("value,says", [("inf", "finite"), ("1e6", "600"), ("nan", "finite"),
                                        ("0", "range")])
def test_cli_duration_must_be_finite_and_in_range(tmp_path, capsys, value, says):
    line = _one_line(capsys, cli.main(["run", "flying-height-1650", "--duration", value,
                                       "--out", str(tmp_path / "o"), "--no-report"]))
    assert "duration" in line and says in line
    assert not (tmp_path / "o").exists()


def test_cli_out_on_a_file_or_below_one(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("keep me\n")
    for out in (f, f / "sub"):
        line = _one_line(capsys, cli.main(["run", "flying-height-1650", "--duration", "0.05",
                                           "--out", str(out), "--no-report"]))
        assert str(out) in line and "--out" in line
    assert f.read_text() == "keep me\n"


def test_cli_out_on_a_read_only_path(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        # root writes through file permissions: /proc refuses everyone
        out = (ro / "x") if not os.access(ro, os.W_OK) else Path("/proc/nfodd-test/x")
        line = _one_line(capsys, cli.main(["run", "flying-height-1650", "--duration", "0.05",
                                           "--out", str(out), "--no-report"]))
        assert str(out) in line and "cannot write" in line
    finally:
        ro.chmod(0o755)


@pytest.mark.parametrize("where", ["missing-dir", "a-directory"])
def test_cli_json_checked_before_the_run(tmp_path, capsys, where):
    j = tmp_path / "nonexistent" / "x.json" if where == "missing-dir" else tmp_path
    out = tmp_path / "o"
    line = _one_line(capsys, cli.main(["run", "flying-height-1650", "--duration", "0.05",
                                       "--out", str(out), "--json", str(j), "--no-report"]))
    assert "--json" in line and str(j) in line
    assert not (out / "bag").exists()  # refused before anything ran


@pytest.mark.parametrize("run,ctrl,says", [
    ({"seed": "one"}, {}, "seed"),
    ({"seed": 1.7}, {}, "seed"),            # an error, not silently 1
    ({"seed": True}, {}, "seed"),
    ({"duration_s": "long"}, {}, "duration_s"),
    ({}, {"mode": "banana"}, "banana"),
    ({}, {"controller_taps": 2.0}, "controller_taps"),
])
def test_cli_bad_yaml_values_are_one_line(tmp_path, capsys, run, ctrl, says):
    f = _short_yaml(tmp_path / "bad.yaml", duration_s=0.05, extra_ctrl=ctrl)
    doc = yaml.safe_load(f.read_text())
    doc["/**"]["ros__parameters"].update(run)
    f.write_text(yaml.safe_dump(doc))
    line = _one_line(capsys, cli.main(["run", str(f), "--out", str(tmp_path / "o"),
                                       "--no-report"]))
    assert says in line


def test_int_for_a_float_parameter_is_a_float_in_the_graphs_params_file(tmp_path):
    f = _short_yaml(tmp_path / "int.yaml", duration_s=0.05, extra_ctrl={"setpoint_nm": 1650})
    scn = load_scenario(str(f))
    assert type(scn.controller["setpoint_nm"]) is float
    doc = yaml.safe_load(scn.to_params_yaml())
    assert type(doc["/nfodd/inverse_controller"]["ros__parameters"]["setpoint_nm"]) is float
    scn.params["inverse_controller"]["drive_limit_nm"] = 20000  # set after load (a sweep)
    doc = yaml.safe_load(scn.to_params_yaml())
    assert type(doc["/nfodd/inverse_controller"]["ros__parameters"]["drive_limit_nm"]) is float


def test_cli_subprocess_one_line_no_traceback(tmp_path):
    """The installed entry point, as a user runs it."""
    import subprocess
    p = subprocess.run([str(NFODD), "run", "flying-height-1650", "--duration", "inf",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("nfodd: error: "), p.stderr
    assert "Traceback" not in p.stderr + p.stdout


def test_cli_refuses_a_run_whose_bag_cannot_fit(tmp_path, capsys):
    """A 2 MB disk for a 5 s run (about 17 MB of bag): one line before anything runs."""
    import subprocess
    disk = tmp_path / "disk"
    mount_tmpfs(disk, "2m")
    try:
        out = disk / "o"
        rc = cli.main(["run", "flying-height-1650", "--duration", "5", "--out", str(out),
                       "--no-report"])
        cap = capsys.readouterr()
        assert rc == 2
        assert "Traceback" not in cap.err + cap.out
        errors = [ln for ln in cap.err.splitlines() if "error" in ln.lower()]
        assert len(errors) == 1 and errors[0].startswith(f"nfodd: error: --out {out}: "), cap.err
        assert "MB free, a 5 s run's bag needs about 20." in errors[0], errors[0]
        assert not (out / "bag").exists()
        assert "in-process:" not in cap.err  # refused before the run
    finally:
        subprocess.run(["umount", str(disk)], check=False)


# ------------------------------------------------------------------------------- progress line
class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_line_on_a_terminal_and_in_a_log():
    """One Progress for both CLIs: a bar redrawn in place on a terminal, 25 % lines in a log,
    nothing in a log when plain=False (nfodd analyse)."""
    log = io.StringIO()
    p = Progress("in-process", log)
    for k in range(0, 1001, 10):
        p(k, 1000)
    p.close()
    assert [ln.split(" (")[0] for ln in log.getvalue().splitlines()] == [
        f"in-process: {pct}%" for pct in (0, 25, 50, 75, 100)]
    quiet = io.StringIO()
    q = Progress("figures", quiet, plain=False)
    q.step(1, 4, "tracking")
    q.close()
    assert quiet.getvalue() == ""
    tty = _Tty()
    b = Progress("figures", tty, keep=False)
    b.step(1, 4, "tracking")
    b.step(1, 4, "tracking")  # unchanged: not redrawn
    b.step(2, 4, "zoom")
    b.close()
    text = tty.getvalue()
    assert "\n" not in text and text.endswith("\r")  # one line redrawn in place, then erased
    assert text.count("1/4 tracking") == 1  # unchanged: not redrawn
    assert " 25%" in text and "1/4 tracking" in text and "2/4 zoom" in text

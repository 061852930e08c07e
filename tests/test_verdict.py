"""
The run verdict and the bad-input table (docs/faults.md), through the real `nfodd` process.

1. every exit status of `nfodd run` is driven by a run that earns it (0, 2, 3, 4, 130), and the
   exit-status table of docs/faults.md lists exactly these;
2. the verdict is true: a flying-height run that ends away from its setpoint, a head that never
   takes off, a frozen AIC are never exit 0 (unit cases on synthetic records, with the
   supervisor's and the guard's records as the runs write them);
3. scenario files and `--set` values read as ROS 2's own parameter parser reads them (the real
   rcl_yaml_param_parser, through rclpy, is the reference), run-level typos and empty files
   refused with one line, durations shorter than one sample refused up front;
4. `nfodd sweep --out <file>/x` is one line, exit 2.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nfodd_bringup import ros_yaml
from nfodd_bringup.scenarios import load_scenario
from nfodd_bringup.verdict import (EXIT_DEGRADED, EXIT_FAULT, RunRecord, judge)
from nfodd_common import constants as C
from nfodd_common import topics as T
from conditions import domain_env, ros_domain  # tests/conditions.py

ROOT = Path(__file__).resolve().parent.parent
NFODD = ROOT / "install" / "nfodd_bringup" / "lib" / "nfodd_bringup" / "nfodd"
DOCS = ROOT / "docs" / "faults.md"


def _nfodd(*args, timeout=900):
    return subprocess.run([sys.executable, str(NFODD), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def _one_error_line(p) -> str:
    """The one `nfodd: error:` line of a refused command (exit 2, no traceback)."""
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr + p.stdout
    errors = [ln for ln in p.stderr.splitlines() if "error" in ln.lower()]
    assert len(errors) == 1 and errors[0].startswith("nfodd: error: "), p.stderr
    return errors[0]


def _fh800(path: Path, duration_s: float, ctrl: str = "", plant: str = "",
           run: str = "") -> Path:
    """flying-height-800 shortened: identification 0-0.5 s, AIC from 1 s."""
    path.write_text(
        "/**:\n  ros__parameters:\n    scenario: fh800-short\n    seed: 1\n"
        f"    duration_s: {duration_s}\n{run}"
        f"/nfodd/plant_sim:\n  ros__parameters:\n    {plant or 'spinup_time_s: 0.3'}\n"
        "/nfodd/inverse_controller:\n  ros__parameters:\n    mode: flying_height\n"
        "    harmonic_orders: 6\n    harmonic_gain_estimate: data\n    setpoint_nm: 800.0\n"
        f"    identification_end_s: 0.5\n    control_start_s: 1.0\n{ctrl}")
    return path


# ------------------------------------------------------------------------------ exit codes
def _exit_ok(tmp_path):
    return ["run", _fh800(tmp_path / "ok.yaml", 2.5)], None


def _exit_error(tmp_path):
    return ["run", "flying-height-800", "--duration", "1e-6"], "nfodd: error: "


def _exit_fault(tmp_path):
    # a stuck slider: a meniscus force far above the film's lift keeps the head on the disk
    f = _fh800(tmp_path / "stuck.yaml", 1.5, plant="meniscus_force_mn: 1000.0")
    return ["run", f], "nfodd: fault: the head never took off"


def _exit_degraded(tmp_path):
    # a 1 nm drive limit: the head flies at its free-flight height, ~1590 nm for 800 nm
    f = _fh800(tmp_path / "limited.yaml", 2.5, ctrl="    drive_limit_nm: 1.0\n")
    return ["run", f], "nfodd: degraded: "


EXITS = {0: _exit_ok, 2: _exit_error, 3: _exit_fault, 4: _exit_degraded}


@pytest.mark.parametrize("code", sorted(EXITS))
def test_each_exit_status_is_earned(tmp_path, code):
    args, last_prefix = EXITS[code](tmp_path)
    js = tmp_path / "m.json"
    p = _nfodd(*args, "--out", tmp_path / "run", "--json", js, "--no-report")
    assert p.returncode == code, p.stderr
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    if last_prefix is None:
        assert not [ln for ln in lines if ln.startswith(("nfodd: fault", "nfodd: degraded"))]
    else:
        assert lines[-1].startswith(last_prefix), p.stderr
    if code in (0, 3, 4):
        doc = json.loads(js.read_text())
        assert doc["verdict"]["exit_code"] == code
        assert doc["verdict"]["status"] == {0: "ok", 3: "fault", 4: "degraded"}[code]
    if code == 4:
        assert "not at setpoint: the flying height ended at " in lines[-1]
        got = float(re.search(r"ended at (\d+) nm", lines[-1]).group(1))
        from nfodd_bringup.bag import read_bag
        data = read_bag(tmp_path / "run" / "bag")  # independently: the bag's last 0.5 s
        fh = data.float64[T.LDV_FLYING_HEIGHT_NM][-C.samples(0.5):]
        ok = data.float64[T.LDV_VALIDITY][-C.samples(0.5):] == 0
        assert abs(got - 800.0) > 0.5 * 800.0 and abs(got - np.mean(fh[ok])) < 1.0


def test_sigint_of_a_run_is_130_with_the_samples_and_the_bag(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, str(NFODD), "run", "flying-height-1650", "--out",
                          str(out), "--no-report"], stdin=subprocess.DEVNULL,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen = []
        for line in p.stderr:
            seen.append(line)
            if line.startswith("in-process: 25%"):
                break
        assert p.poll() is None, "".join(seen)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("nfodd: SIGINT: run stopped at sample ") and str(out / "bag") in last


def test_the_exit_status_table_lists_the_codes_driven_here():
    text = DOCS.read_text()
    table = text.split("## Exit status", 1)[1].split("\n## ", 1)[0]
    codes = re.findall(r"^\| `?(\d+(?: \+ N)?)`? \|", table, flags=re.M)
    assert codes == ["0", "2", "3", "4", "128 + N"], codes
    assert set(EXITS) | {130} == {0, 2, 3, 4, 128 + signal.SIGINT}


# ------------------------------------------------------------------------------ the verdict
SPEC = load_scenario("flying-height-800").analysis_spec()  # control from 6 s
N = C.samples(7.5)


def _record(fh_ldv: np.ndarray, fh_true=None, validity=None, guard=(), codes=None):
    t = np.arange(fh_ldv.size) * C.SAMPLE_PERIOD_S
    sig = {T.LDV_FLYING_HEIGHT_NM: fh_ldv,
           T.PLANT_FLYING_HEIGHT_NM: fh_ldv if fh_true is None else fh_true,
           T.PLANT_SUPERVISOR_STATE: np.zeros(fh_ldv.size) if codes is None else codes,
           T.LDV_SLIDER_NM: 100.0 * np.sin(2 * np.pi * 90 * t)}
    if validity is not None:
        sig[T.LDV_VALIDITY] = validity
    ctrl = [{"sample_index": 0, "action": "initial", "state": "ok", "reason": ""}, *guard]
    return RunRecord(signals=sig, setpoints=[{"sample_index": 0, "setpoint_nm": 800.0,
                                              "source": "initial"}],
                     guards={T.AIC_CONTROLLER_GUARD: ctrl, T.AIC_MODEL_GUARD: []})


def _flight(end_nm: float) -> np.ndarray:
    """Take-off at 0.2 s, free flight at 1600 nm, from 6 s at end_nm, with runout."""
    t = np.arange(N) * C.SAMPLE_PERIOD_S
    fh = np.where(t < 6.0, 1600.0, end_nm) + 50.0 * np.sin(2 * np.pi * 90 * t)
    fh[t < 0.2] = 0.0
    return fh


def test_verdict_ok_at_the_setpoint():
    out = judge(SPEC, _record(_flight(800.0)))
    assert (out.status, out.exit_code, out.lines) == ("ok", 0, [])


def test_verdict_frozen_at_free_flight_height_is_degraded_and_says_both():
    frz = {"sample_index": C.samples(6.2), "action": "freeze", "state": "frozen",
           "reason": "weights norm"}
    out = judge(SPEC, _record(_flight(1588.0), guard=[frz]))
    assert (out.status, out.exit_code) == ("degraded", EXIT_DEGRADED)
    ((kind, text),) = out.lines
    assert kind == "degraded" and text.startswith("the AIC froze at 6.2000 s")
    assert "the flying height ended at 1588 nm" in text and "800 nm setpoint" in text


def test_verdict_skips_the_ldv_invalid_samples_at_the_end():
    fh, v = _flight(800.0), np.zeros(N)
    fh[-C.samples(0.4):] = 5000.0  # a held, clipped reading
    v[-C.samples(0.4):] = T.LDV_SLIDER_CLIPPED
    assert judge(SPEC, _record(fh, validity=v)).status == "ok"
    assert judge(SPEC, _record(fh)).status == "degraded"  # the same samples, not flagged


def test_verdict_never_flown_is_a_fault():
    fh = np.zeros(C.samples(1.5))
    out = judge(SPEC, _record(fh))
    assert (out.status, out.exit_code) == ("fault", EXIT_FAULT)
    assert out.lines[-1][1].startswith("the head never took off")
    # a run too short to take off in is not judged on it
    assert judge(SPEC, _record(np.zeros(C.samples(0.5)))).status == "ok"


def test_a_run_that_ends_before_control_says_so():
    fh = _flight(800.0)[:C.samples(5.0)]  # the AIC switches on at 6 s
    out = judge(SPEC, _record(fh))
    ((kind, text),) = out.lines
    assert out.status == "ok" and kind == "note"
    assert text.startswith("the run ends at 5 s, before the AIC's control start at 6 s")
    assert judge(SPEC, _record(_flight(800.0))).lines == []  # 7.5 s: no such note


def test_verdict_parked_is_a_fault_and_not_also_judged_at_its_setpoint():
    codes = np.zeros(N)
    codes[C.samples(6.5):] = 3.0  # parked
    fh = _flight(800.0)
    fh[C.samples(6.6):] = -10.0
    out = judge(SPEC, _record(fh, codes=codes))
    assert out.status == "fault" and [k for k, _ in out.lines] == ["fault"]
    assert "head parked at 6.5000 s" in out.lines[0][1]


# ------------------------------------------------------------------------------ numbers
#: scalars in every form a YAML 1.1 / 1.2 or C reader might take them
SCALARS = ["4e-3", "4E-3", "1.0e9", "1e9", "1.0e+9", "+1e2", "-2.5e-1", ".5", "5.", "+.5",
           "0", "-0", "+5", "010", "08", "0x1F", "-0x10", "0o17", "0b101", "1_000", "1:30",
           "y", "Y", "yes", "no", "on", "Off", "true", "False", "null", "~", "Null",
           ".inf", "-.Inf", "+.INF", ".nan", "inf", "-infinity", "nan", "NaN",
           "1e999", "1e-400", "4e-320", "0x1p3", "0x1ep3", "99999999999999999999",
           "9223372036854775807", "9223372036854775808", "-9223372036854775809",
           "prbs", "'4e-3'", '"12"', "!!str 5", "!!float 1", "1.2.3", "1e", "e3", "0x"]


def test_scalars_read_as_ros2s_own_parameter_parser_reads_them(tmp_path):
    """The reference is rcl_yaml_param_parser itself: a node's --params-file of all of them."""
    rclpy = pytest.importorskip("rclpy")
    from rclpy.node import Node
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n"
                 + "".join(f"    p{i}: {v}\n" for i, v in enumerate(SCALARS)))
    with _domain():
        ctx = rclpy.Context()
        rclpy.init(args=["--ros-args", "--params-file", str(f)], context=ctx)
        try:
            node = Node("scalar_probe", context=ctx,
                        automatically_declare_parameters_from_overrides=True)
            ros = {v: node.get_parameter(f"p{i}").value for i, v in enumerate(SCALARS)}
            node.destroy_node()
        finally:
            rclpy.shutdown(context=ctx)
    ours = ros_yaml.load(f.read_text())["/**"]["ros__parameters"]
    for i, v in enumerate(SCALARS):
        a, b = ours[f"p{i}"], ros[v]
        same = (type(a) is type(b) and (a == b or (a != a and b != b)))
        assert same, f"{v!r}: nfodd reads {a!r}, rcl {b!r}"


class _domain:
    """This module's ROS domain for the probe node (tests/conditions.py's pool)."""

    def __enter__(self):
        self._gen = domain_env(ros_domain("test_verdict"))
        next(self._gen)

    def __exit__(self, *exc):
        next(self._gen, None)


def test_numbers_in_e_notation_in_a_scenario_file_and_in_set(tmp_path):
    from nfodd_bringup.sweep.plan import parse_set
    assert parse_set("controller_alpha=4e-3") == ("inverse_controller.controller_alpha",
                                                  [0.004])
    f = _fh800(tmp_path / "e.yaml", 0.2, ctrl="    controller_alpha: 4e-3\n")
    assert load_scenario(str(f)).controller["controller_alpha"] == 0.004
    p = _nfodd("run", f, "--out", tmp_path / "run", "--no-report")
    assert p.returncode == 0, p.stderr
    # a double out of the duration's range: named as that, not as "not a number"
    line = _one_error_line(_nfodd("run", _fh800(tmp_path / "long.yaml", "1.0e9"),
                                  "--out", tmp_path / "r2", "--no-report"))
    assert "'duration_s' = 1000000000.0 is outside its range [0, 600]" in line, line


def test_run_level_typo_names_the_key_and_the_nearest(tmp_path):
    f = _fh800(tmp_path / "typo.yaml", 3, run="    duraton_s: 3\n")
    line = _one_error_line(_nfodd("run", f, "--out", tmp_path / "run", "--no-report"))
    assert "unknown run-level parameter 'duraton_s' (did you mean 'duration_s'?)" in line, line


@pytest.mark.parametrize("text,says", [("", "is empty"), ("# only a comment\n", "is empty"),
                                       ("42\n", "is not a ROS 2 parameter file"),
                                       ("- a\n- b\n", "is not a ROS 2 parameter file")])
def test_empty_and_scalar_scenario_files_are_refused(tmp_path, text, says):
    f = tmp_path / "x.yaml"
    f.write_text(text)
    line = _one_error_line(_nfodd("run", f, "--out", tmp_path / "run", "--no-report"))
    assert says in line and str(f) in line, line


@pytest.mark.parametrize("d", ["1e-6", "5e-5"])
def test_a_duration_shorter_than_one_sample_is_refused_up_front(tmp_path, d):
    out = tmp_path / "run"
    line = _one_error_line(_nfodd("run", "flying-height-800", "--duration", d, "--out", out))
    assert f"--duration {float(d):g}" in line and "shorter than one sample" in line, line
    assert not (out / "bag").exists()


def test_sweep_out_below_a_regular_file_is_one_line(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    line = _one_error_line(_nfodd("sweep", "tracking", "--seeds", "1", "--duration", "0.01",
                                  "--out", f / "x", "--no-report", timeout=300))
    assert f"--out {f / 'x'}: cannot write there: Not a directory" in line, line


# ------------------------------------------------------------------------------ LDV dropouts
def _metrics(sig):
    from nfodd_bringup.metrics import compute_metrics
    return compute_metrics(SPEC30, sig)


SPEC30 = load_scenario("flying-height-800", duration_s=30.0).analysis_spec()


def test_a_dropout_after_convergence_does_not_restart_it():
    """At the setpoint from 6.25 s; a 4-sample LDV dropout at 20 s reads 0 nm (flagged)."""
    n = C.samples(30.0)
    t = np.arange(n) * C.SAMPLE_PERIOD_S
    fh = np.where(t < 6.25, 1600.0, 800.0) + np.where(t < 6.25, 400.0, 20.0) * np.sin(
        2 * np.pi * 90 * t)
    k = C.samples(20.0)
    fh[k:k + 4] = 0.0
    v = np.zeros(n)
    v[k:k + 4] = T.LDV_DISK_DROPOUT
    flagged = _metrics({T.LDV_FLYING_HEIGHT_NM: fh, T.LDV_VALIDITY: v})
    unflagged = _metrics({T.LDV_FLYING_HEIGHT_NM: fh})
    assert flagged["convergence_time_s"] == pytest.approx(0.25, abs=1.0 / 90)
    assert unflagged["convergence_time_s"] > 13.0  # the samples the metrics must skip
    assert flagged["ldv_invalid_samples"] == 4.0


def test_real_dropouts_do_not_restart_the_convergence():
    """flying-height-1650 seed 5, 30 s: at the setpoint 0.09 s after switch-on; counted with
    the LDV's invalid samples (held readings) its convergence restarted at 26.9 s."""
    from nfodd_bringup.inprocess import run_inprocess
    from nfodd_bringup.metrics import compute_metrics
    scn = load_scenario("flying-height-1650", seed=5, duration_s=30.0)
    r = run_inprocess(scn)
    spec = scn.analysis_spec()
    m = compute_metrics(spec, r.signals)
    blind = compute_metrics(spec, {k: v for k, v in r.signals.items() if k != T.LDV_VALIDITY})
    assert m["convergence_time_s"] < 0.2 and blind["convergence_time_s"] > 10.0
    assert m["ldv_invalid_samples"] > 0


def test_a_dropout_in_the_tracking_window_is_not_its_peak():
    spec = load_scenario("tracking", duration_s=3.0).analysis_spec()
    from nfodd_bringup.metrics import compute_metrics
    n = C.samples(3.0)
    t = np.arange(n) * C.SAMPLE_PERIOD_S
    e = 30.0 * np.sin(2 * np.pi * 90 * t)
    k = C.samples(2.47)
    e[k:k + 4] = 250.0
    v = np.zeros(n)
    v[k:k + 4] = T.LDV_SLIDER_DROPOUT
    flagged = compute_metrics(spec, {T.AIC_SYSTEM_ERROR_NM: e, T.LDV_VALIDITY: v})
    unflagged = compute_metrics(spec, {T.AIC_SYSTEM_ERROR_NM: e})
    assert flagged["tracking_error_peak_nm"] == pytest.approx(30.0, rel=1e-3)
    assert unflagged["tracking_error_peak_nm"] == 250.0


# ------------------------------------------------------------------------------ grammar
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

RUN_KEYS = ("scenario", "seed", "duration_s", "require_recorder", "run_id",
            "input_lost_grace_s", "use_sim_time")


def _float_forms(x: float):
    """Texts that ROS 2's parser reads as the double ``x`` (C strtod; a subnormal ``x`` is a
    string to it: ERANGE)."""
    r = repr(x)
    forms = [r, format(x, ".17e"), format(x, ".17E"), format(x, ".17g")]
    if not r.startswith("-"):
        forms.append("+" + r)
    if r.startswith("0."):
        forms.append(r[1:])  # .004
    return st.sampled_from(forms)


def _int_forms(n: int):
    """Texts that ROS 2's parser reads as the integer ``n`` (by C's strtoll, base 0)."""
    sign = "-" if n < 0 else ""
    m = abs(n)
    forms = [str(n), f"{sign}{m:#x}", f"{sign}{m:#X}".replace("0X", "0x")]
    if m:
        forms.append(f"{sign}0{m:o}")  # C octal
    if n >= 0:
        forms.append(f"+{n}")
    return st.sampled_from(forms)


def _typo(key: str):
    """A misspelling of ``key`` that is no valid key."""
    def mutate(i_c):
        i, c = i_c
        i %= len(key)
        return key[:i] + c + key[i + 1:], key[:i] + key[i + 1:], key[:i] + c + key[i:]
    return (st.tuples(st.integers(0, 30), st.sampled_from("aeiorstnx_"))
            .map(mutate).flatmap(st.sampled_from)
            .filter(lambda k: k not in RUN_KEYS and k))


# (key, section, valid?, value text, expected value, the words the error line must have)
def _alpha_cases():
    ok = st.floats(0.0, 2.0, allow_nan=False, allow_subnormal=False).flatmap(
        lambda x: _float_forms(x).map(lambda t: ("controller_alpha", "ctrl", True, t, x)))
    out_of_range = st.floats(2.0, 1e300, exclude_min=True, allow_subnormal=False).flatmap(
        lambda x: _float_forms(x).map(lambda t: ("controller_alpha", "ctrl", False, t, None)))
    wrong_type = st.sampled_from(["'0.004'", '"4e-3"', "true", "yes", "null", "~", "prbs",
                                  "[0.1, 0.2]", "{a: 1}", "1_000.0", "1e999", ".nan", "-.inf",
                                  "0b1", "1:30", "", "4e-320"]).map(
        lambda t: ("controller_alpha", "ctrl", False, t, None))
    return st.one_of(ok, out_of_range, wrong_type)


def _orders_cases():
    ok = st.integers(0, 40).flatmap(
        lambda n: _int_forms(n).map(lambda t: ("harmonic_orders", "ctrl", True, t, n)))
    bad = st.one_of(st.integers(41, 10 ** 6), st.integers(-10 ** 6, -1)).flatmap(
        lambda n: _int_forms(n).map(lambda t: ("harmonic_orders", "ctrl", False, t, None)))
    as_double = st.sampled_from(["6.0", "6e0", "0x6p0", "6.", "'6'", "true"]).map(
        lambda t: ("harmonic_orders", "ctrl", False, t, None))
    return st.one_of(ok, bad, as_double)


def _duration_cases():
    ok = st.floats(0.001, 600.0, allow_subnormal=False).flatmap(
        lambda x: _float_forms(x).map(lambda t: ("duration_s", "run", True, t, x)))
    bad = st.one_of(st.floats(600.0, 1e12, exclude_min=True), st.floats(-1e9, -1e-9),
                    st.floats(1e-12, 4e-5)).flatmap(
        lambda x: _float_forms(x).map(lambda t: ("duration_s", "run", False, t, None)))
    typo = _typo("duration_s").map(lambda k: (k, "run", False, "3", None))
    return st.one_of(ok, bad, typo)


CASES = st.one_of(_alpha_cases(), _orders_cases(), _duration_cases())


def _document(key, section, text):
    run = f"    {key}: {text}\n" if section == "run" else ""
    ctrl = f"    {key}: {text}\n" if section == "ctrl" else ""
    return ("/**:\n  ros__parameters:\n    scenario: grammar\n    seed: 1\n" + run
            + "/nfodd/inverse_controller:\n  ros__parameters:\n    mode: flying_height\n" + ctrl)


@settings(derandomize=True, database=None, max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=CASES)
def test_scenario_file_grammar_valid_loads_invalid_is_one_line(tmp_path, capsys, case):
    from nfodd_bringup import cli
    from nfodd_bringup.inprocess import build_stages
    key, section, valid, text, value = case
    f = tmp_path / "g.yaml"
    f.write_text(_document(key, section, text))
    if valid:
        scn = load_scenario(str(f))
        got = scn.duration_s if key == "duration_s" else scn.controller[key]
        assert got == value and type(got) is type(value), (text, got)
        build_stages(scn)  # every node accepts it
        return
    rc = cli.main(["run", str(f), "--out", str(tmp_path / "o"), "--no-report"])
    err = capsys.readouterr().err
    assert rc == 2, (text, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("nfodd: error: "), (text, err)
    assert f"'{key}'" in lines[0], (text, lines[0])


@settings(derandomize=True, database=None, max_examples=100, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=st.one_of(_alpha_cases(), _orders_cases()))
def test_set_grammar_valid_is_the_value_invalid_is_one_line(tmp_path, capsys, case):
    from nfodd_bringup import cli
    from nfodd_bringup.sweep.plan import SweepError, parse_set, plan_sweep
    key, _, valid, text, value = case
    arg = f"inverse_controller.{key}={text}"
    if valid and "," not in text:
        name, (got,) = parse_set(arg)
        assert got == value and type(got) is type(value), (text, got)
        plan_sweep("tracking", [1], [arg], duration_s=0.01)  # every node accepts it
        return
    if valid:
        return
    try:
        name, values = parse_set(arg)
    except SweepError:
        pass
    rc = cli.main(["sweep", "tracking", "--seeds", "1", "--duration", "0.01", "--set", arg,
                   "--out", str(tmp_path / "sw"), "--no-report"])
    err = capsys.readouterr().err
    assert rc == 2, (text, err)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("nfodd: error: "), (text, err)
    assert key in lines[0], (text, lines[0])


# ------------------------------------------------------------------------------ disk full
def _fill(disk: Path, leave_bytes: int) -> None:
    """Fill the file system of ``disk`` but ``leave_bytes`` (another program filling it)."""
    import os
    import shutil
    free = shutil.disk_usage(disk).free
    with open(disk / "filler", "wb") as f:
        f.write(b"\0" * max(0, free - leave_bytes))
        f.flush()
        os.fsync(f.fileno())


def _assert_complete_bag(bag_dir: Path, aligned: bool = True) -> dict:
    """Every reader opens the bag, and metadata.yaml counts what the file holds (``aligned``:
    every per-sample topic as long; a graph's recorder writes each as it comes)."""
    import yaml
    from rosbags.rosbag2 import Reader
    from nfodd_bringup.bag import read_bag
    assert sorted(x.name for x in bag_dir.iterdir()) == ["bag_0.mcap", "metadata.yaml"]
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    claimed = {t["topic_metadata"]["name"]: t["message_count"]
               for t in meta["topics_with_message_count"]}
    seen = dict.fromkeys(claimed, 0)
    with Reader(bag_dir) as r:  # rosbags: needs the summary and footer of a complete file
        for con, _, _ in r.messages():
            seen[con.topic] += 1
    assert seen == claimed and meta["message_count"] == sum(seen.values())
    data = read_bag(bag_dir)  # the project's reader: the same, no truncation
    assert not data.truncated
    assert not data.warnings if aligned else all(
        w.startswith("per-sample topics of different lengths") for w in data.warnings)
    assert {t: data.message_counts.get(t, 0) for t in claimed} == claimed
    return claimed


def test_disk_full_during_an_inprocess_run(tmp_path):
    """The disk fills while the run simulates (the process stopped meanwhile, so the filling
    happens before the bag is written): one line, exit 2, a complete bag of what fitted, the
    run's metrics in the JSON."""
    from conditions import mount_tmpfs
    disk = tmp_path / "disk"
    mount_tmpfs(disk, "30m")
    try:
        out, js = disk / "o", tmp_path / "m.json"
        p = subprocess.Popen([sys.executable, str(NFODD), "run", "flying-height-1650",
                              "--duration", "5", "--out", str(out), "--json", str(js),
                              "--no-report"], stdin=subprocess.DEVNULL,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            seen = []
            for line in p.stderr:
                seen.append(line)
                if line.startswith("in-process: 25%"):
                    break
            p.send_signal(signal.SIGSTOP)
            _fill(disk, 2 * 1024 * 1024)
            p.send_signal(signal.SIGCONT)
            _, err = p.communicate(timeout=600)
        finally:
            if p.poll() is None:
                p.kill()
        err = "".join(seen) + err
        assert p.returncode == 2, err
        assert "Traceback" not in err
        errors = [ln for ln in err.splitlines() if "error" in ln.lower()]
        assert len(errors) == 1, err
        mcap = out / "bag" / "bag_0.mcap"
        assert errors[0].startswith(f"nfodd: error: {mcap}: disk full after "), errors[0]
        assert "closed there, a complete MCAP file" in errors[0]
        assert f"the run's metrics are in {js}" in errors[0]
        counts = _assert_complete_bag(out / "bag")
        n = counts[T.PZT_DRIVE]
        assert 0 < n < C.samples(5.0)
        doc = json.loads(js.read_text())  # the whole run's metrics, from memory
        assert doc["verdict"]["status"] == "ok" and "supervisor_final_state" in doc["metrics"]
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_writer_on_a_fake_full_disk_closes_a_complete_file(tmp_path):
    """A file system that refuses writes past a budget, freed by the writer's reserve."""
    import errno
    from nfodd_bringup.bag import BagError, BagWriter
    from nfodd_bringup.bag import writer as W

    class FullDisk:
        def __init__(self, f, budget):
            self.f, self.budget = f, budget

        def write(self, b):
            reserve = (tmp_path / "bag" / W.RESERVE_NAME).exists()
            room = self.budget + (0 if reserve else W.RESERVE_BYTES) - self.f.tell()
            if room <= 0:
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.f.write(bytes(b[:room]))

        def __getattr__(self, name):
            return getattr(self.f, name)

    w = BagWriter(tmp_path / "bag", chunk_size=64 * 1024)
    w._f = FullDisk(w._f, 300_000)
    x = np.arange(C.samples(2.0), dtype=float)
    with pytest.raises(BagError) as e:
        for k in range(0, x.size, 1000):
            w.write_float64_block(k, {T.PZT_DRIVE: x[k:k + 1000], T.LDV_SLIDER_NM: -x[k:k + 1000]})
        w.close()
    assert "disk full after " in str(e.value) and "a complete MCAP file" in str(e.value)
    w.close()  # adds nothing
    counts = _assert_complete_bag(tmp_path / "bag")
    assert 0 < counts[T.PZT_DRIVE] == counts[T.LDV_SLIDER_NM] < x.size
    from nfodd_bringup.bag import read_bag
    got = read_bag(tmp_path / "bag").float64[T.PZT_DRIVE]
    np.testing.assert_array_equal(got, x[:got.size])


# ------------------------------------------------------------------------------ the CLI
def test_run_set_applies_a_node_parameter_and_refuses_a_bad_one(tmp_path):
    line = _one_error_line(_nfodd("run", "flying-height-800", "--duration", "0.2", "--set",
                                  "inverse_controller.controller_alpha=3", "--out",
                                  tmp_path / "r1", "--no-report"))
    assert "'controller_alpha' = 3.0 is outside its range" in line, line
    p = _nfodd("run", _fh800(tmp_path / "s.yaml", 1.5), "--set", "meniscus_force_mn=1000",
               "--out", tmp_path / "r2", "--no-report")
    assert p.returncode == EXIT_FAULT, p.stderr
    assert p.stderr.strip().splitlines()[-1].startswith("nfodd: fault: the head never took off")
    # a stopped disk is outside the spindle's declared range: refused up front
    line = _one_error_line(_nfodd("run", "flying-height-800", "--set", "spindle_rpm=0",
                                  "--out", tmp_path / "r3", "--no-report"))
    assert "'spindle_rpm' = 0.0 is outside its range" in line, line


def test_help_and_scenarios_list_everything():
    text = " ".join(_nfodd("--help", timeout=120).stdout.split())
    for word in ("run", "analyse", "sweep", "scenarios", "setup", "test", "shell"):
        assert word in text, word
    p = _nfodd("scenarios", timeout=120)
    assert p.returncode == 0, p.stderr
    names = [ln.split()[0] for ln in p.stdout.splitlines()]
    faults = sorted(x.stem for x in (ROOT / "src" / "nfodd_bringup" / "config" / "faults")
                    .glob("*.yaml"))
    assert names == ["tracking", "hysteresis-50um", "hysteresis-5um", "flying-height-1650",
                     "flying-height-800", "setpoint-steps", *faults]
    assert all(len(ln.split("  ")) > 2 for ln in p.stdout.splitlines())  # a description each

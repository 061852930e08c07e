"""``nfodd sweep``: Dask local cluster and external scheduler, resume after a kill, failing runs.

Runs are short (0.5-1 s simulated, identification until 0.2 s, control from 0.3 s) to keep the
CPU cost low; every wait is a condition with a generous deadline.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from nfodd_bringup import cli
from nfodd_bringup import sweep as S

ROOT = Path(__file__).resolve().parent.parent
CLI = ROOT / "install" / "nfodd_bringup" / "lib" / "nfodd_bringup" / "nfodd"
SHORT = ["flying-height-1650", "--duration", "0.5", "--set", "identification_end_s=0.2",
         "--set", "control_start_s=0.3"]
# model_gamma = 0 runs (the NLMS denominator is floored); the runs with it are made to raise by
# the sweep's injected-failure hook, set for the CLI and the external workers below
GRID = ["--seeds", "1-2", "--set", "adaptive_modeler.model_gamma=0,1"]
ENV = {**os.environ, S.INJECT_FAILURE_ENV: "adaptive_modeler.model_gamma=0"}
VOLATILE = ("wall_s", "worker", "finished_utc")


def _restore_sigint():
    # A background job of a non-interactive shell starts with SIGINT ignored; Ctrl-C is default.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _sweep(args, **kw):
    return subprocess.Popen([sys.executable, str(CLI), "sweep", *args], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=_restore_sigint,
                            env=kw.pop("env", ENV), **kw)


def _run_sweep(args, timeout=600):
    p = _sweep(args)
    try:
        out, err = p.communicate(timeout=timeout)
    finally:
        _kill_group(p)
    return p.returncode, out, err


def _kill_group(p):
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait(timeout=60)


def _wait_for(cond, timeout, what):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = cond()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _table_rows(out: Path) -> int:
    try:
        return len(pd.read_csv(out / S.TABLE_CSV))
    except (FileNotFoundError, pd.errors.EmptyDataError):
        return 0


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "local"
    rc, stdout, err = _run_sweep([*SHORT, *GRID, "--workers", "2", "--bags", "--out", str(out)])
    assert rc == 0, err
    return out, S.read_table(out), stdout, err


# ------------------------------------------------------------------------------- (a) local
def test_local_cluster_one_row_per_combination(local_sweep):
    out, df, stdout, err = local_sweep
    assert len(df) == 4 and df["run_id"].is_unique
    got = sorted(zip(df["seed"], df["adaptive_modeler.model_gamma"]))
    assert got == [(1, 0), (1, 1), (2, 0), (2, 1)]
    assert set(df["inverse_controller.control_start_s"]) == {0.3}
    assert set(df["duration_s"]) == {0.5}
    ok = df[df["adaptive_modeler.model_gamma"] == 1]
    # 0.5 s runs: the verdict calls a run whose AIC ended frozen or off its setpoint degraded
    assert set(ok["status"]) <= {"ok", "diverged", "degraded"}
    assert np.isfinite(ok["model_error_db_end"]).all() and (ok["wall_s"] > 0).all()
    # the controller guard's end state and action count (from the run's guard records)
    assert set(ok["aic_final_state"]) <= {"ok", "frozen", "off"}
    assert (ok["aic_guard_actions"] >= 0).all()
    assert (ok["aic_final_state"] == "ok").sum() == (ok["aic_guard_actions"] == 0).sum()
    # the two seeds are different runs
    assert ok["model_error_db_end"].iloc[0] != ok["model_error_db_end"].iloc[1]
    # the same rows in the CSV and the Parquet table
    csv = pd.read_csv(out / S.TABLE_CSV)
    assert list(csv["run_id"]) == list(df["run_id"])
    for c in ("model_error_db_end", "wall_s"):
        assert np.array_equal(csv[c].to_numpy(), df[c].to_numpy(), equal_nan=True), c
    # progress on stderr, summary on stdout and in files, the report
    assert "4/4 runs done" in err and "ETA" in err
    summary = json.loads((out / S.SUMMARY_JSON).read_text())
    assert summary["runs"] == 4 and summary["failed"] == 2
    vals = ok["model_error_db_end"].to_numpy()
    m = summary["metrics"]["model_error_db_end"]
    assert m["n"] == 2 and m["p50"] == pytest.approx(float(np.median(vals)))
    assert m["worst"] == pytest.approx(float(vals.max()))  # a larger model error is worse
    assert "model_error_db_end" in stdout and "paper bars" in stdout
    html = (out / "index.html").read_text()
    assert "nfodd sweep: flying-height-1650" in html and "injected failure" in html
    assert (out / "dist_model_error_db_end.png").stat().st_size > 1000
    assert (out / "vs_adaptive_modeler.model_gamma.png").stat().st_size > 1000


def test_bags_per_run(local_sweep):
    from nfodd_bringup.bag import read_bag
    from nfodd_common import topics as T
    out, df, _, _ = local_sweep
    for _, r in df.iterrows():
        bag = out / "bags" / r["run_id"]
        if r["status"] == "failed":
            assert not bag.exists()
        else:
            assert r["bag"] == str(bag.resolve())
            data = read_bag(bag)
            assert len(data.float64[T.PLANT_FLYING_HEIGHT_NM]) == 5000


# ------------------------------------------------------------------------------- (d) failures
def test_failing_run_is_a_row_and_the_sweep_completes(local_sweep):
    _, df, stdout, _ = local_sweep
    bad = df[df["adaptive_modeler.model_gamma"] == 0]
    assert len(bad) == 2 and set(bad["status"]) == {"failed"}
    for err in bad["error"]:
        assert err.startswith("RuntimeError: injected failure") and "\n" not in err
    assert bad["model_error_db_end"].isna().all()
    assert "2 failed" in stdout


# ------------------------------------------------------------------------------- (b) scheduler
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_external_dask_scheduler_gives_the_same_table(local_sweep, tmp_path):
    from distributed import Client
    dask = Path(sys.executable).parent / "dask"
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = []
    client = None
    try:
        procs.append(subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port",
                                       str(port), "--no-dashboard"], stdin=subprocess.DEVNULL,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                      start_new_session=True))
        for _ in range(2):
            procs.append(subprocess.Popen([str(dask), "worker", addr, "--nthreads", "1",
                                           "--nworkers", "1", "--no-dashboard", "--host",
                                           "127.0.0.1"], stdin=subprocess.DEVNULL, env=ENV,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                          start_new_session=True))
        client = Client(addr, timeout="120s")
        client.wait_for_workers(2, timeout=300)
        workers = set(client.scheduler_info()["workers"])
        out = tmp_path / "remote"
        rc, _, err = _run_sweep([*SHORT, *GRID, "--scheduler", addr, "--no-report",
                                 "--out", str(out)])
        assert rc == 0, err
        assert f"scheduler {addr}" in err
        remote = S.read_table(out)
        assert set(remote["worker"]) <= workers  # ran on the external workers
        local = local_sweep[1].drop(columns=["bag"])
        cols = [c for c in local.columns if c not in VOLATILE]
        a = local.sort_values("run_id").reset_index(drop=True)[cols]
        b = remote.sort_values("run_id").reset_index(drop=True)[cols]
        pd.testing.assert_frame_equal(a, b, check_exact=True)
    finally:
        if client is not None:
            client.close()
        for p in reversed(procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=60)


# ------------------------------------------------------------------------------- (c) resume
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_resume_after_a_kill_redoes_nothing_finished(tmp_path, sig):
    out = tmp_path / "resume"
    args = ["flying-height-1650", "--duration", "1", "--set", "identification_end_s=0.2",
            "--set", "control_start_s=0.3", "--seeds", "1-8", "--workers", "1", "--no-report",
            "--out", str(out)]
    p = _sweep(args)
    try:
        _wait_for(lambda: _table_rows(out) >= 1 or p.poll() is not None, 300,
                  "the first row of the table")
        assert p.poll() is None, p.communicate()[1]
        os.killpg(p.pid, sig)
        _, err = p.communicate(timeout=120)
    finally:
        _kill_group(p)
    if sig == signal.SIGINT:
        assert p.returncode == 130 and "Traceback" not in err, err
        assert "re-run the same command to resume" in err
    before = S.read_table(out) if sig == signal.SIGINT else \
        pd.read_csv(out / S.TABLE_CSV)
    assert 1 <= len(before) < 8  # interrupted in the middle
    rc, _, err2 = _run_sweep(args)
    assert rc == 0, err2
    done = int(err2.split(" already in ")[0].rsplit("; ", 1)[1])
    assert done >= len(before)
    after = S.read_table(out)
    assert len(after) == 8 and after["run_id"].is_unique
    assert sorted(after["seed"]) == list(range(1, 9))
    kept = after.set_index("run_id").loc[before["run_id"]]
    assert list(kept["finished_utc"]) == list(before["finished_utc"])
    assert np.array_equal(kept["wall_s"].to_numpy(), before["wall_s"].to_numpy())
    assert f"{8 - done} runs to do" in err2


# ------------------------------------------------------------------------------- CLI, units
@pytest.mark.parametrize("args,needle", [
    (["--set", "bogus_param=1"], "no node declares a parameter 'bogus_param'"),
    (["--set", "plant_sim.controller_alpha=1"], "node plant_sim has no parameter"),
    (["--set", "controller_alpha=0.1,5"], "outside its range"),
    (["--set", "controller_alpha=0.1,abc"], "must be a number"),
    (["--set", "controller_alpha"], "expected key=value"),
    (["--seeds", "5-1"], "--seeds"),
])
def test_user_errors_are_one_line_before_anything_starts(tmp_path, capsys, args, needle):
    out = tmp_path / "never"
    rc = cli.main(["sweep", "flying-height-1650", *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("nfodd: error:") and needle in err, err
    assert not out.exists()


def test_help_explains_the_options(capsys):
    with pytest.raises(SystemExit):
        cli.main(["sweep", "--help"])
    text = capsys.readouterr().out
    for word in ("--seeds", "--set", "--workers", "--scheduler", "--out", "--bags", "resume",
                 "dask worker", "PAPER_BARS"):
        assert word in text


def test_bare_parameter_names_resolve_to_the_unique_node():
    assert S.resolve_key("controller_alpha") == ("inverse_controller", "controller_alpha")
    assert S.resolve_key("model_gamma") == ("adaptive_modeler", "model_gamma")
    assert S.resolve_key("slider_adc_bits") == ("ldv_sensors", "slider_adc_bits")
    known = {"a": {"x"}, "b": {"x", "y"}}
    with pytest.raises(S.SweepError, match="declared by a, b"):
        S.resolve_key("x", known)
    assert S.resolve_key("y", known) == ("b", "y")
    assert S.parse_set("a.x=1,2.5,true,prbs", known) == ("a.x", [1, 2.5, True, "prbs"])
    assert S.parse_seeds("1-3,7,2") == [1, 2, 3, 7]


def test_worker_functions_pickle_by_reference_to_their_module():
    # what a `dask worker` process receives: a module path it imports, not the code itself
    cloudpickle = pytest.importorskip("cloudpickle")
    for fn in (S.run_one, S.check_worker, S.dask_setup):
        blob = cloudpickle.dumps(fn)
        assert fn.__module__.encode() in blob and len(blob) < 200, (fn.__name__, len(blob))
        assert cloudpickle.loads(blob) is fn
    assert S.run_one.__module__ == "nfodd_bringup.sweep.task"


def test_paper_bar_shares_count_failed_runs_as_not_met():
    rows = [{"run_id": "a", "status": "ok", "fh_variation_reduction_pct": 70.0,
             "fh_mean_error_after_nm": 10.0, "contact_samples_after_takeoff": 0.0},
            {"run_id": "b", "status": "ok", "fh_variation_reduction_pct": 60.0,
             "fh_mean_error_after_nm": -80.0, "contact_samples_after_takeoff": 0.0},
            {"run_id": "c", "status": "diverged", "fh_variation_reduction_pct": math.nan,
             "fh_mean_error_after_nm": 5.0, "contact_samples_after_takeoff": 3.0},
            {"run_id": "d", "status": "failed"}]
    s = S.summarise("flying-height-1650", rows, paper_experiment="flying-height-1650")
    shares = {b["metric"]: (b["met"], b["runs"]) for b in s["bars"]}
    assert shares == {"fh_variation_reduction_pct": (1, 4), "fh_mean_error_after_nm": (2, 4),
                      "contact_samples_after_takeoff": (2, 4), "supervisor_reloads": (0, 4)}
    m = s["metrics"]["fh_variation_reduction_pct"]
    assert m["n"] == 2 and m["worst"] == 60.0 and m["non_finite"] == 2
    assert s["metrics"]["fh_mean_error_after_nm"]["worst"] == -80.0
    assert (s["ok"], s["diverged"], s["failed"]) == (2, 1, 1)
    assert [b.metric for b in S.PAPER_BARS["tracking"]] == [
        "disk_deformation_pp_nm", "tracking_error_peak_nm", "tracking_repeatable_peak_nm",
        "tracking_peak_over_floor", "supervisor_reloads"]


def test_divergence_is_non_finite_signals_metrics_or_contact_after_takeoff():
    from nfodd_bringup.scenarios import load_scenario

    class Result:
        signals = {"/x": np.array([0.0, 1.0, np.nan, 2.0])}

    scn = load_scenario("flying-height-1650", duration_s=1.0)
    reasons = S.divergence_reasons(scn, Result(), {"a": 1.0, "b": math.inf},
                                   {"touchdown_time_s": 0.5})
    assert reasons == ["non-finite /x from t=0.0002 s", "b is inf",
                       "contact after take-off at t=0.5000 s"]
    Result.signals = {"/x": np.zeros(3)}
    # convergence is undefined (not diverged) when the run ends before control starts
    assert S.divergence_reasons(scn, Result(), {"convergence_time_s": math.nan},
                                {"touchdown_time_s": math.nan}) == []


def test_an_aic_that_switched_itself_off_is_a_degraded_row_not_diverged():
    """The clipping slider LDV: AIC off at 0.064 s, so no convergence: degraded, cause first."""
    from nfodd_bringup.scenarios import load_scenario
    scn = load_scenario(str(ROOT / "src" / "nfodd_bringup" / "config" / "faults"
                            / "fault-ldv-saturation.yaml"), duration_s=3.0)
    row = S.run_one({"run_id": "x", "scenario": scn.name, "seed": scn.seed, "duration_s": 3.0,
                     "params": {}, "scenario_json": scn.to_json()})
    assert row["status"] == S.STATUS_DEGRADED, row["error"]
    assert row["error"].startswith("AIC switched itself off at 0.0640 s"), row["error"]
    assert "convergence_time_s is nan" in row["error"]
    assert row["aic_final_state"] == "off" and row["aic_guard_actions"] == 1.0

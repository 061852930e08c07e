"""How `nfodd run` ends when something goes wrong: exit status, one line, data kept.

1. an AIC that switched itself off exits 4 (degraded) with one line, after bag and JSON, in
   both backends, taken from the recorded guard topic (/nfodd/aic/controller_guard);
2. SIGTERM / SIGHUP of an in-process run close the bag (readable, metadata written, the
   samples so far) and exit 128 + signal with one line;
3. the graph recorder on a full disk (a small tmpfs): one line naming the bag file and the
   bytes written, the bag readable up to its last chunk; `nfodd run --backend graph` still
   writes the JSON of the partial bag before it exits 2.

No fixed sleeps: the signal test waits for the run's 25 % progress line.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nfodd_bringup import cli
from nfodd_bringup.analyse import events_in_bag
from nfodd_bringup.bag import read_bag
from nfodd_common import constants as C
from nfodd_common import topics as T
from conditions import domain_env, mount_tmpfs, ros_domain  # tests/conditions.py

ROOT = Path(__file__).resolve().parent.parent
FAULTS = ROOT / "src" / "nfodd_bringup" / "config" / "faults"
NFODD = ROOT / "install" / "nfodd_bringup" / "lib" / "nfodd_bringup" / "nfodd"
DOMAIN = ros_domain("test_faults_cli")  # this module's own, isolated from other runs on this machine


@pytest.fixture(scope="module", autouse=True)
def _domain():
    yield from domain_env(DOMAIN)


def _nfodd(*args, timeout=900):
    return subprocess.run([sys.executable, str(NFODD), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


# ------------------------------------------------------------------------------ degraded
def test_aic_switched_off_exits_4_with_one_line(tmp_path):
    """The clipping slider LDV: the AIC switches itself off (no retract, no contact)."""
    out, js = tmp_path / "run", tmp_path / "m.json"
    p = _nfodd("run", FAULTS / "fault-ldv-saturation.yaml", "--duration", "3", "--out", out,
               "--json", js, "--no-report")
    assert p.returncode == cli.DEGRADED_EXIT_CODE == 4, p.stderr
    assert "Traceback" not in p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("nfodd: degraded: AIC switched itself off at "), last
    assert "LDV invalid for 51 samples" in last and f"bag kept at {out / 'bag'}" in last
    assert [ln for ln in p.stderr.splitlines() if "degraded:" in ln] == [last]
    m = json.loads(js.read_text())["metrics"]
    assert m["supervisor_final_state"] == "ok" and m["contact_samples_after_takeoff"] == 0.0
    data = read_bag(out / "bag")
    assert len(data.float64[T.PZT_DRIVE]) == C.samples(3.0)
    # degraded is what the bag's guard topic says (graph and in-process record the same)
    assert m["aic_final_state"] == "off"
    assert [(a["loop"], a["action"]) for a in m["aic_guard_actions"]] == [
        ("controller", "disable")]
    ev = events_in_bag(data, T.AIC_CONTROLLER_GUARD)
    assert [(e["action"], e["state"]) for e in ev] == [("initial", "ok"), ("disable", "off")]
    assert last.split("switched itself off at ")[1].startswith(
        f"{ev[1]['sample_index'] * C.SAMPLE_PERIOD_S:.4f} s ({ev[1]['reason']})")


def test_a_run_that_ends_frozen_exits_4_degraded(tmp_path):
    """tracking with alpha 2: the guard freezes on the first control sample and stays frozen:
    the AIC stopped adapting, so the run is degraded (exit 4), with one line that says so."""
    text = (ROOT / "src" / "nfodd_bringup" / "config" / "tracking.yaml").read_text()
    assert "    control_start_s: 2.0\n" in text
    scn = tmp_path / "tracking-alpha-2.yaml"
    scn.write_text(text.replace("    control_start_s: 2.0\n",
                                "    control_start_s: 2.0\n    controller_alpha: 2.0\n"))
    out, js = tmp_path / "run", tmp_path / "m.json"
    p = _nfodd("run", scn, "--duration", "2.5", "--out", out, "--json", js, "--no-report")
    assert p.returncode == cli.DEGRADED_EXIT_CODE == 4, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("nfodd: degraded: the AIC froze at "), p.stderr
    assert [ln for ln in p.stderr.splitlines() if "degraded:" in ln] == [last]
    doc = json.loads(js.read_text())
    m = doc["metrics"]
    assert m["aic_final_state"] == "frozen"
    frz = [a for a in m["aic_guard_actions"] if a["action"] == "freeze"]
    assert last.startswith(f"nfodd: degraded: the AIC froze at {frz[-1]['t_s']:.4f} s and "
                           "stayed frozen to the end")
    assert doc["verdict"]["status"] == "degraded" and doc["verdict"]["exit_code"] == 4


def test_aic_frozen_reads_the_final_state():
    from nfodd_bringup.metrics import aic_frozen
    assert aic_frozen({}) is None and aic_frozen({"aic_final_state": "ok"}) is None
    assert aic_frozen({"aic_final_state": "off"}) is None  # degraded: aic_degraded says so
    acts = [{"t_s": 2.5, "loop": "controller", "action": "freeze", "state": "frozen",
             "reason": "weights"},
            {"t_s": 2.7, "loop": "controller", "action": "recovered", "state": "frozen",
             "reason": "ok"}]
    line = aic_frozen({"aic_final_state": "frozen", "aic_guard_actions": acts})
    assert line.startswith("the AIC froze at 2.5000 s and stayed frozen") and "(weights)" in line


def test_graph_aic_switched_off_exits_4_from_the_recorded_guard_topic(tmp_path):
    """
    The graph's degraded exit comes from the bag's /nfodd/aic/controller_guard, not a log line.

    The clipping slider LDV switches the AIC off at 0.064 s (51 invalid samples in a row). The
    bag holds the action with its reason, and `nfodd analyse` of the bag alone (the node logs
    emptied) finds the same actions the run's JSON has.
    """
    pytest.importorskip("rclpy")
    out, js = tmp_path / "run", tmp_path / "m.json"
    p = _nfodd("run", FAULTS / "fault-ldv-saturation.yaml", "--duration", "0.2", "--backend",
               "graph", "--out", out, "--json", js, "--no-report")
    assert p.returncode == cli.DEGRADED_EXIT_CODE, p.stderr
    assert "Traceback" not in p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("nfodd: degraded: AIC switched itself off at 0.0640 s (LDV invalid "
                           "for 51 samples"), last
    data = read_bag(out / "bag")
    ev = events_in_bag(data, T.AIC_CONTROLLER_GUARD)
    assert [(e["sample_index"], e["action"]) for e in ev] == [(0, "initial"), (640, "disable")]
    assert [e["action"] for e in events_in_bag(data, T.AIC_MODEL_GUARD)] == ["initial"]
    m = json.loads(js.read_text())["metrics"]
    assert m["aic_final_state"] == "off" and m["aic_guard_actions"][0]["t_s"] == 0.064
    # `nfodd analyse` of the bag alone finds the same (no log needed)
    for log in (out / "logs").glob("*.log"):
        log.write_text("")
    a = _nfodd("analyse", out / "bag", "--json", tmp_path / "a.json", "--no-report")
    assert a.returncode == 0, a.stderr
    assert json.loads((tmp_path / "a.json").read_text())["metrics"]["aic_guard_actions"] == \
        m["aic_guard_actions"]


def test_run_help_documents_the_exit_status():
    p = _nfodd("run", "--help", timeout=120)
    text = " ".join(p.stdout.split())
    assert "3 fault" in text and "4 degraded (the head flew but the AIC switched itself off" \
        in text and "ended the run frozen" in text and "away from its setpoint" in text
    assert "143 SIGTERM" in text


def test_aic_switched_off_reads_the_controllers_disable_action():
    from nfodd_bringup.metrics import aic_switched_off
    assert aic_switched_off([]) is None
    assert aic_switched_off([(25000, "freeze", "weights"), (27000, "recovered", "ok")]) is None
    line = aic_switched_off([(25000, "freeze", "w"), (45000, "disable", "drive saturated")])
    assert line == "AIC switched itself off at 4.5000 s (drive saturated)"


# ------------------------------------------------------------------------------ signals
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_inprocess_run_stopped_by_a_signal_closes_the_bag(tmp_path, sig):
    out, js = tmp_path / "run", tmp_path / "m.json"
    p = subprocess.Popen([sys.executable, str(NFODD), "run", "flying-height-1650", "--out",
                          str(out), "--json", str(js)], stdin=subprocess.DEVNULL,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # a quarter of the run done (no tty: plain progress lines every 25 %)
        seen = []
        for line in p.stderr:  # ends (EOF) if the process exits first
            seen.append(line)
            if line.startswith("in-process: 25%"):
                break
        assert p.poll() is None, "".join(seen)
        p.send_signal(sig)
        _, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 128 + sig, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"nfodd: {signal.Signals(sig).name}: run stopped at sample "), last
    assert "bag closed with" in last and str(out / "bag") in last
    assert sorted(x.name for x in (out / "bag").iterdir()) == ["bag_0.mcap", "metadata.yaml"]
    data = read_bag(out / "bag")
    assert not data.truncated and not data.warnings
    n = int(last.split("run stopped at sample ")[1].split("/")[0])
    assert C.samples(2.5) <= n < C.samples(10.0)
    for t in (T.PZT_DRIVE, T.PLANT_FLYING_HEIGHT_NM, T.PLANT_SUPERVISOR_STATE):
        assert len(data.float64[t]) == n, t
    assert json.loads(js.read_text())["scenario"] == "flying-height-1650"


# ------------------------------------------------------------------------------ disk full
def test_graph_recorder_on_a_full_disk_is_one_line_and_the_bag_stays_readable(tmp_path):
    """The disk fills during a graph run (another program takes the space at 25 %): the
    recorder closes a complete bag of what fitted, the run exits 2 with one line after the JSON
    of that bag is written."""
    pytest.importorskip("rclpy")
    from test_verdict import _assert_complete_bag, _fill
    disk = tmp_path / "disk"
    mount_tmpfs(disk, "40m")
    try:
        out, js = disk / "o", tmp_path / "m.json"
        p = subprocess.Popen([sys.executable, str(NFODD), "run", "flying-height-1650",
                              "--duration", "5", "--backend", "graph", "--out", str(out),
                              "--json", str(js), "--no-report"], stdin=subprocess.DEVNULL,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            seen = []
            for line in p.stderr:
                seen.append(line)
                if line.startswith("graph: 25%"):
                    break
            assert p.poll() is None, "".join(seen)
            _fill(disk, 1024 * 1024)
            _, err = p.communicate(timeout=900)
        finally:
            if p.poll() is None:
                p.kill()
        err = "".join(seen) + err
        assert p.returncode == 2, err
        assert "Traceback" not in err
        errors = [ln for ln in err.splitlines() if ln.startswith("nfodd: error: ")]
        assert len(errors) == 1, err
        mcap = out / "bag" / "bag_0.mcap"
        assert f"recorder: {mcap}: disk full after " in errors[0], errors[0]
        assert "a complete MCAP file" in errors[0] and "partial bag kept at" in errors[0]
        counts = _assert_complete_bag(out / "bag", aligned=False)
        assert 0 < counts[T.PZT_DRIVE] < C.samples(5.0)
        data = read_bag(out / "bag")
        assert np.all(np.isfinite(data.float64[T.PLANT_FLYING_HEIGHT_NM]))
        # the metrics of what the bag holds were written before the exit
        m = json.loads(js.read_text())["metrics"]
        assert "supervisor_final_state" in m
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)

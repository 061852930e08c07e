"""Process ownership and sample identity of the node graph (real processes over real DDS).

a. SIGTERM / SIGHUP of `nfodd run --backend graph`: every node stops, the bag is finalised,
   exit code 128 + signal, one line;
b. SIGKILL of the launcher: the nodes notice their parent is gone and exit on their own;
c. a stale nfodd node on the domain: the next `nfodd run` refuses with one line;
d. nodes started by hand: SIGKILL the controller -> its peers name the lost input; restarted,
   the controller refuses to rejoin the run in progress (one line, exit 1);
e. the recorder reports a per-sample topic that stops while the others go on.

No fixed sleeps: every wait polls for its condition with a generous deadline; every process
started here is killed in a finally.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from nfodd_bringup import graph as G  # noqa: E402
from nfodd_bringup.bag import BagError, read_bag  # noqa: E402
from nfodd_bringup.run_status import read_status  # noqa: E402
from nfodd_bringup.scenarios import Scenario  # noqa: E402
from nfodd_common import constants as C  # noqa: E402
from nfodd_common import topics as T  # noqa: E402
from conditions import ros_domain, short_scenario  # noqa: E402  tests/conditions.py
from conditions import wait_for as _wait_for  # noqa: E402



#: the module's ROS_DOMAIN_ID; a test that leaves nodes behind or needs an empty domain has its own
BASE = ros_domain("test_ownership")
ROOT = Path(__file__).resolve().parent.parent
CLI = ROOT / "install" / "nfodd_bringup" / "lib" / "nfodd_bringup" / "nfodd"
NODE_EXES = {name: (pkg, exe) for name, pkg, exe in G.NODES}


def wait_for(condition, timeout_s: float = 90.0, what: str = "condition") -> None:
    """Poll ``condition()`` until true; fail after ``timeout_s``."""
    _wait_for(condition, timeout_s, what)


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting for its reaper does not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def procs_mentioning(text: str) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd and alive(int(d.name)):
            out.append(int(d.name))
    return out


def node_pids(marker: str) -> list[int]:
    """The node processes of a run (their command lines hold its params file)."""
    return [pid for pid in procs_mentioning(marker) if "--ros-args" in
            Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")]


def kill_all(pids) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def early_scenario(duration_s: float) -> Scenario:
    """The short flying-height run with control from 0.3 s."""
    return short_scenario(duration_s, identification_end_s=0.2, control_start_s=0.3)


def start_cli(out: Path, domain: int) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "NFODD_PARENT_PID"}
    env["ROS_DOMAIN_ID"] = str(domain)
    return subprocess.Popen([sys.executable, str(CLI), "run", "flying-height-1650", "--backend",
                             "graph", "--duration", "30", "--out", str(out), "--no-report"],
                            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def recorded(status_file: Path) -> int:
    st = read_status(status_file)
    return st.recorded if st is not None else 0


def wait_recording(p: subprocess.Popen, out: Path) -> list:
    """Wait until the run ``p`` (start_cli) recorded 1000 samples; the pids of its nodes."""
    wait_for(lambda: recorded(out / G.STATUS_FILE) >= 1000 or p.poll() is not None,
             what="1000 samples recorded")
    assert p.poll() is None, p.communicate()[1]
    nodes = node_pids(str(out))
    assert len(nodes) == len(G.NODES), nodes
    return nodes


# ------------------------------------------------------------------------------ a
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_sigterm_and_sighup_stop_every_node_and_finalise_the_bag(tmp_path, sig):
    out = tmp_path / "run"
    status_file = out / G.STATUS_FILE
    p = start_cli(out, BASE)
    try:
        nodes = wait_recording(p, out)
        p.send_signal(sig)  # what `timeout` or a closing terminal does: the launcher only
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
        kill_all(node_pids(str(out)))
    assert p.returncode == 128 + sig, err
    assert "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"nfodd: {signal.Signals(sig).name}: every node stopped, bag closed"),\
        err
    assert [pid for pid in nodes if alive(pid)] == []
    assert read_status(status_file).state == "closed"
    data = read_bag(out / "bag")
    assert not data.truncated
    assert len(data.float64[T.PLANT_DISK_NM]) >= 1000


# ------------------------------------------------------------------------------ b
def test_sigkill_of_the_launcher_the_nodes_exit_on_their_own(tmp_path):
    out = tmp_path / "run"
    status_file = out / G.STATUS_FILE
    p = start_cli(out, BASE)
    try:
        nodes = wait_recording(p, out)
        p.kill()
        p.wait(timeout=30)
        wait_for(lambda: not any(alive(pid) for pid in nodes), timeout_s=60,
                 what="every node to exit after its launcher died")
    finally:
        if p.poll() is None:
            p.kill()
        kill_all(node_pids(str(out)))
    for log in (out / "logs").glob("*.log"):
        text = log.read_text(errors="replace")
        assert f"launcher (pid {p.pid}) is gone" in text, log.name
        assert "Traceback" not in text, log.name
    # the recorder, stopped by the death signal, closed its bag
    assert read_status(status_file).state == "closed"
    assert not read_bag(out / "bag").truncated


def test_a_node_whose_launcher_is_already_gone_does_not_start(tmp_path):
    """The runner's parent-pid check: NFODD_PARENT_PID names a process that is not its parent."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain("test_ownership.launcher_gone")),
               NFODD_PARENT_PID=str(os.getpid()))
    wrapper = [sys.executable, "-c", "import subprocess, sys; "
               "sys.exit(subprocess.call(sys.argv[1:]))",
               str(G.executable("nfodd_sensors", "ldv_sensors"))]
    p = subprocess.run(wrapper, capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 1, p.stdout + p.stderr
    assert p.stderr.strip().splitlines() == [
        f"[ldv_sensors] launcher (pid {os.getpid()}) is gone: not starting"], p.stderr


# ------------------------------------------------------------------------------ c
def test_a_stale_node_on_the_domain_is_refused_before_the_run(tmp_path):
    dom = ros_domain("test_ownership.stale_node")
    params = tmp_path / "params.yaml"
    params.write_text(early_scenario(1.0).to_params_yaml())
    stale_log = tmp_path / "stale.log"
    env = {k: v for k, v in os.environ.items() if k != "NFODD_PARENT_PID"}
    env.update(ROS_DOMAIN_ID=str(dom), PYTHONUNBUFFERED="1")
    with open(stale_log, "wb") as f:
        stale = subprocess.Popen([str(G.executable("nfodd_sensors", "ldv_sensors")),
                                  "--ros-args", "--params-file", str(params)],
                                 stdout=f, stderr=subprocess.STDOUT, env=env)
    out = tmp_path / "run"
    p = None
    try:
        wait_for(lambda: b"waiting for subscribers" in stale_log.read_bytes()
                 or stale.poll() is not None, what="the stale node to be up")
        assert stale.poll() is None, stale_log.read_text()
        p = start_cli(out, dom)
        _, err = p.communicate(timeout=120)
    finally:
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(timeout=30)
        stale.kill()
        stale.wait(timeout=30)
        kill_all(node_pids(str(out)))
    assert p.returncode == 2, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    before = (f"nfodd: error: ROS_DOMAIN_ID {dom} already has nfodd nodes (/nfodd/ldv_sensors): "
              f"stop them or pick another domain (ROS_DOMAIN_ID)")
    # The check before the run believes an empty answer after a bounded wait (3 s of DDS
    # discovery); on a loaded machine the stale node may be discovered only later, and then the
    # first node that sees it refuses to join at sample 0 and names it (never a run that mixes
    # with it): either way one line naming the stale node, exit 2.
    at_join = re.fullmatch(r"nfodd: error: node \w+ died \(exit code 1\) at sample 0/\d+: "
                           r"refusing to join: .*ldv_sensors on this domain .*", last)
    assert last == before or at_join, last
    if last == before:  # refused before any node started
        assert not (out / "logs").exists() or not list((out / "logs").iterdir())


# ------------------------------------------------------------------------------ d
def test_hand_started_controller_killed_peers_say_so_restart_refused(tmp_path):
    dom = ros_domain("test_ownership.hand_started")
    params = tmp_path / "params.yaml"
    params.write_text(early_scenario(30.0).to_params_yaml())
    status_file = tmp_path / "status.json"
    env = {k: v for k, v in os.environ.items() if k != "NFODD_PARENT_PID"}
    env.update(ROS_DOMAIN_ID=str(dom), PYTHONUNBUFFERED="1",
               RCUTILS_LOGGING_BUFFERED_STREAM="0")
    procs: dict = {}
    logs: dict = {}

    def start(name: str, tag: str = "") -> subprocess.Popen:
        pkg, exe = NODE_EXES[name]
        # recorded from sample 0: the nodes wait for the recorder (a hand-started node does not
        # by default; a recorder joining it then records from the sample it joins at)
        cmd = [str(G.executable(pkg, exe)), "--ros-args", "--params-file", str(params),
               "-p", "use_sim_time:=true", "-p", "input_lost_grace_s:=600.0",
               "-p", "require_recorder:=true"]
        if name == "recorder":
            cmd += ["-p", f"bag_dir:={tmp_path / 'bag'}", "-p", f"status_file:={status_file}"]
        logs[name + tag] = tmp_path / f"{name}{tag}.log"
        with open(logs[name + tag], "wb") as f:
            procs[name + tag] = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT,
                                                 env=env, stdin=subprocess.DEVNULL)
        return procs[name + tag]

    def text(name: str) -> str:
        return logs[name].read_text(errors="replace")

    try:
        for name, _, _ in G.NODES:
            start(name)
        wait_for(lambda: recorded(status_file) >= 2000
                 or any(q.poll() is not None for q in procs.values()),
                 what="2000 samples recorded by the hand-started graph")
        assert all(q.poll() is None for q in procs.values()), \
            {n: text(n)[-2000:] for n, q in procs.items() if q.poll() is not None}
        procs["inverse_controller"].kill()
        lost = f"input {T.PZT_DRIVE} lost its publisher (inverse_controller)"
        wait_for(lambda: lost in text("adaptive_modeler"),
                 what="adaptive_modeler to report the lost controller")
        # the plant hands a lost drive to its safety supervisor: drive fault, head parked
        wait_for(lambda: "drive fault at sample" in text("plant_sim"),
                 what="plant_sim to report its drive fault")
        again = start("inverse_controller", "_restarted")
        again.wait(timeout=120)
        restarted = text("inverse_controller_restarted")
        assert again.returncode == 1, restarted
        assert "Traceback" not in restarted
        refusals = [ln for ln in restarted.splitlines() if "refusing to join" in ln]
        assert len(refusals) == 1, restarted
        assert "already at sample" in refusals[0] and "start a new run" in refusals[0]
        # the plant parked the head and ended the run with its fault status (exit 3)
        procs["plant_sim"].wait(timeout=120)
        assert procs["plant_sim"].returncode == 3, text("plant_sim")[-2000:]
        assert "fault:" in text("plant_sim")
    finally:
        for q in procs.values():
            if q.poll() is None:
                q.kill()
            q.wait(timeout=30)
    for name in ("plant_sim", "adaptive_modeler", "ldv_sensors", "recorder"):
        assert "Traceback" not in text(name), name


# ------------------------------------------------------------------------------ e
def test_the_recorder_reports_a_topic_that_stops_while_others_go_on(tmp_path):
    scn = early_scenario(20.0)
    box: dict = {}
    progress = {"n": 0}

    def run():
        try:
            G.run_graph(scn, tmp_path, domain_id=BASE, stall_timeout_s=600.0,
                        progress=lambda k, n: progress.__setitem__("n", k),
                        extra_args={"recorder": ["-p", "gap_timeout_s:=1.0"]})
        except BaseException as exc:  # noqa: BLE001
            box["err"] = exc

    th = threading.Thread(target=run, daemon=True)
    th.start()
    marker = str(tmp_path)
    ldv = []
    try:
        wait_for(lambda: progress["n"] >= 2000 or not th.is_alive(), what="2000 samples")
        assert progress["n"] >= 2000, f"no progress: {box.get('err')}"
        ldv = [pid for pid in node_pids(marker) if "ldv_sensors" in
               Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")]
        assert len(ldv) == 1
        os.kill(ldv[0], signal.SIGSTOP)  # its topics stop; the plant's go on (flow window)

        def gaps():
            st = read_status(tmp_path / G.STATUS_FILE)
            return st.gaps if st is not None else ()
        wait_for(lambda: gaps() or not th.is_alive(), what="the recorder to report a gap")
        assert any(t in g for g in gaps() for t in (T.LDV_DISK_NM, T.LDV_SLIDER_NM,
                                                    T.LDV_FLYING_HEIGHT_NM)), gaps()
        os.kill(ldv[0], signal.SIGKILL)
        th.join(timeout=120)
        assert not th.is_alive()
    finally:
        kill_all(ldv)
        th.join(timeout=120)
        kill_all(node_pids(marker))
    assert isinstance(box.get("err"), G.GraphError) and box["err"].node == "ldv_sensors"
    rec_log = (tmp_path / "logs" / "recorder.log").read_text()
    assert "sample gap: /nfodd/ldv/" in rec_log
    data = read_bag(tmp_path / "bag")
    assert any(w.startswith("recorder: sample gap: /nfodd/ldv/") for w in data.warnings)
    # the topics keep their own lengths, aligned from sample 0 (the n-th message is sample n:
    # its log time says so), never lined up shifted
    for t in T.PER_SAMPLE_TOPICS:
        n = len(data.float64[t])
        assert np.array_equal(data.log_time_ns[t], np.arange(n) * C.SAMPLE_PERIOD_NS), t
    assert len({len(data.float64[t]) for t in T.PER_SAMPLE_TOPICS}) > 1
    assert any("different lengths" in w for w in data.warnings)


def test_the_reader_refuses_a_bag_with_shifted_samples(tmp_path):
    from nfodd_bringup import bag as bagmod
    with bagmod.BagWriter(tmp_path / "bag", custom_data={
            "sample_gaps": '["sample misalignment: /nfodd/pzt/drive carried 3 message(s) '
                           'beyond sample 9 (expected 10): its samples are shifted"]'}) as w:
        w.add_topic(T.PZT_DRIVE, T.FLOAT64_TYPE)
        for k in range(10):
            w.write_float64(T.PZT_DRIVE, k, float(k))
    with pytest.raises(BagError) as exc:
        read_bag(tmp_path / "bag")
    assert "shifted" in str(exc.value) and "\n" not in str(exc.value)

"""The ROS 2 node graph: real processes over real DDS (isolated ROS_DOMAIN_ID).

1. graph == in-process, sample for sample (separate processes and composed), bag complete;
2. setpoint changed mid-run through the service; bad setpoints (topic, service, parameter) refused;
3. a node started alone logs what it waits for and exits 0 on SIGINT without a traceback;
4. a node killed mid-run: run_graph raises GraphError naming it, no orphans;
5. the launch file compiles and references existing executables and config files;
6. the launcher follows the recorder's status file (not its log).

No fixed sleeps: every wait polls for its condition with a generous deadline.
"""

from __future__ import annotations

import os
import py_compile
import re
import signal
import subprocess
import sys
import threading
import time
import types
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from nfodd_bringup import graph as G  # noqa: E402
from nfodd_bringup.analyse import events_in_bag  # noqa: E402
from nfodd_bringup.recording import write_inprocess_bag  # noqa: E402
from nfodd_bringup.bag import read_bag  # noqa: E402
from nfodd_bringup.inprocess import run_inprocess  # noqa: E402
from nfodd_bringup.run_status import RunStatus, read_status, write_status  # noqa: E402
from nfodd_bringup.scenarios import SCENARIOS  # noqa: E402
from nfodd_common import constants as C  # noqa: E402
from nfodd_common import topics as T  # noqa: E402
from conditions import assert_bag_equals_run, domain_env  # noqa: E402  tests/conditions.py
from conditions import ros_domain, short_scenario, wait_for as _wait_for  # noqa: E402

DOMAIN = ros_domain("test_graph")  # this module's own, isolated from other runs on this machine
#: nodes started alone (no graph to wait for) get a domain no graph of this module is on
LONE_DOMAIN = ros_domain("test_graph.lone_nodes")
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module", autouse=True)
def _domain():
    yield from domain_env(DOMAIN)


def wait_for(condition, timeout_s: float = 120.0, what: str = "condition") -> None:
    """Poll ``condition()`` until true; fail after ``timeout_s`` (a graph of five processes
    starting on two loaded cores took over 60 s to record its first 1000 samples)."""
    _wait_for(condition, timeout_s, what)


def _procs_mentioning(text: str) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd and int(d.name) != os.getpid():
            out.append(int(d.name))
    return out


# ------------------------------------------------------------------------------ 1
@pytest.mark.parametrize("composed", [False, True], ids=["processes", "composed"])
def test_graph_equals_inprocess(tmp_path, composed):
    scn = short_scenario()
    # speckle dropouts on both beams, so the validity topic is not all zeros
    scn.params.setdefault("ldv_sensors", {}).update(dropout_probability=1e-3,
                                                    dropout_max_samples=20)
    ref = run_inprocess(scn)
    assert np.count_nonzero(ref.signals[T.LDV_VALIDITY]) > 20
    seen = []
    res = G.run_graph(scn, tmp_path, domain_id=DOMAIN, composed=composed,
                      progress=lambda k, n: seen.append(k))
    assert all(rc is not None for rc in res.returncodes.values())
    # the last progress report is the recorder's final status (seen, not assumed)
    assert seen and seen[-1] == C.samples(scn.duration_s)
    final = read_status(tmp_path / G.STATUS_FILE)
    assert final is not None and final.state == "done" and final.recorded == final.total
    assert res.wall_s == final.wall_s > 0
    data = read_bag(res.bag_dir)
    n = C.samples(scn.duration_s)
    # every topic the graph publishes, the plant-side supervisor state included (all ok in this
    # run; tests/test_faults_graph.py has graph runs that retract)
    assert_bag_equals_run(data, ref, n)
    # the accepted setpoint and control_enabled: the same events, at the same samples, as the
    # in-process bag writes them
    inproc = tmp_path / "inprocess-bag"
    write_inprocess_bag(ref, inproc)
    ref_data = read_bag(inproc)
    for topic in T.EVENT_TOPICS:
        assert events_in_bag(data, topic) == events_in_bag(ref_data, topic), topic
        assert np.array_equal(data.log_time_ns[topic], ref_data.log_time_ns[topic]), topic
        assert data.topics[topic] == ref_data.topics[topic] == T.EVENT_TOPICS[topic]
    assert [m["setpoint_nm"] for m in events_in_bag(data, T.ACCEPTED_SETPOINT)] == [1650.0]
    assert data.custom_data["backend"] == "graph"
    # every node got the run's id; the recorder wrote it, and found no gap
    assert res.run_id.startswith("run-") and data.custom_data["run_id"] == res.run_id
    assert final.run_id == res.run_id and final.gaps == ()
    assert data.custom_data["sample_gaps"] == "[]"
    # every process ends with its CPU cost per sample (what benchmarks/bench_graph.py reads)
    logs = sorted((tmp_path / "logs").glob("*.log"))
    assert len(logs) == (1 if composed else len(G.NODES))
    for log in logs:
        m = re.search(r"^\[\w+\] cost: ([0-9.]+) us CPU per sample", log.read_text(), re.M)
        assert m and 0 < float(m.group(1)) < 1e6, log.name
    assert data.custom_data["scenario"] == scn.name
    assert float(data.custom_data["real_time_factor"]) > 0
    assert not data.truncated

    # the bag opens with rosbags (the reference reader) and holds every sample
    from rosbags.highlevel import AnyReader
    with AnyReader([res.bag_dir]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        conn = [c for c in reader.connections if c.topic == T.LDV_SLIDER_NM]
        vals = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages(connections=conn)]
    for topic in T.PER_SAMPLE_TOPICS:
        assert counts[topic] == n, topic
    assert np.array_equal(np.array(vals), ref.signals[T.LDV_SLIDER_NM])


# ------------------------------------------------------------------------------ 2
@pytest.mark.parametrize("composed", [False, True], ids=["processes", "composed"])
def test_setpoint_changes_mid_run(tmp_path, composed):
    from nfodd_interfaces.msg import Status
    from nfodd_interfaces.srv import SetFlyingHeight
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64, UInt64

    # composed runs faster than real time: a longer run leaves the client time for its calls,
    # which must be served while the samples flow (not once the run is over)
    # control on after a 1 s identification: switched on 0.1 s after take-off with a model of
    # 0.2-0.3 s, the loop pulls the head below the supervisor's 200 nm guard on seeds 1-5
    # (in-process, measured) and the head is parked, which this test is not about
    scn = short_scenario(duration_s=5.0 if composed else 2.2, identification_end_s=1.0,
                         control_start_s=1.1)
    box: dict = {}

    def run():
        try:
            box["res"] = G.run_graph(scn, tmp_path, domain_id=DOMAIN, composed=composed)
        except BaseException as exc:  # noqa: BLE001
            box["err"] = exc

    th = threading.Thread(target=run, daemon=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = rclpy.create_node("setpoint_client", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        credit = {"n": 0}
        node.create_subscription(UInt64, T.FLOW_CREDIT, lambda m: credit.__setitem__("n", m.data), 10)
        statuses: list = []
        node.create_subscription(Status, T.STATUS, statuses.append, 10)
        pub = node.create_publisher(Float64, T.FLYING_HEIGHT_SETPOINT, 10)
        cli = node.create_client(SetFlyingHeight, T.SET_FLYING_HEIGHT)
        pcli = node.create_client(SetParameters, "/nfodd/inverse_controller/set_parameters")
        th.start()

        def call(client, req, timeout=10.0):
            fut = client.call_async(req)
            ex.spin_until_future_complete(fut, timeout_sec=timeout)
            assert fut.done(), "service call timed out"
            return fut.result()

        deadline = time.monotonic() + 300  # a condition wait; the graph runs ~0.1x here
        while credit["n"] < 11500 and time.monotonic() < deadline and th.is_alive():
            ex.spin_once(timeout_sec=0.05)
        assert credit["n"] >= 11500, f"graph did not progress: {box.get('err')}"
        assert cli.wait_for_service(timeout_sec=10)

        r = call(cli, SetFlyingHeight.Request(height_nm=1200.0))
        assert r.accepted and r.setpoint_nm == 1200.0, r.message
        changed_at = credit["n"]
        # bad values on the topic: refused, setpoint stays
        for bad in (float("nan"), float("inf"), -5.0, 1e9):
            pub.publish(Float64(data=bad))
        for bad in (float("nan"), float("inf"), -5.0, 1e9):
            r = call(cli, SetFlyingHeight.Request(height_nm=bad))
            assert not r.accepted and r.message, bad
            assert r.setpoint_nm == 1200.0, (bad, r.setpoint_nm)
        # as a parameter: refused too
        assert pcli.wait_for_service(timeout_sec=10)
        for bad in (float("nan"), -5.0, 1e9):
            pr = call(pcli, SetParameters.Request(parameters=[Parameter(
                name="setpoint_nm", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=bad))]))
            assert not pr.results[0].successful, bad
        r = call(cli, SetFlyingHeight.Request(height_nm=float("nan")))
        assert r.setpoint_nm == 1200.0
        # the live status (~10 Hz) shows the new setpoint and the last revolution's numbers
        deadline = time.monotonic() + 60
        while (not any(m.setpoint_nm == 1200.0 for m in statuses) and th.is_alive()
               and time.monotonic() < deadline):
            ex.spin_once(timeout_sec=0.05)
        late = [m for m in statuses if m.setpoint_nm == 1200.0]
        assert late, f"no /nfodd/status with the new setpoint ({len(statuses)} received)"
        assert late[-1].phase == "controlling" and late[-1].control_enabled
        assert 0 < late[-1].flying_height_mean_nm < 5000 and late[-1].flying_height_pp_nm > 0
        assert late[-1].model_error_rms_nm >= 0 and late[-1].sample_index >= 11500
        assert th.is_alive() and credit["n"] < C.samples(scn.duration_s), \
            "the service calls were only answered once the run was over"
        th.join(timeout=120)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert "err" not in box, box.get("err")
    data = read_bag(box["res"].bag_dir)
    fh = data.float64[T.PLANT_FLYING_HEIGHT_NM]
    assert len(fh) == C.samples(scn.duration_s)
    assert changed_at <= len(fh) - 8000, f"setpoint changed too late to settle (sample {changed_at})"
    tail_mean = float(np.mean(fh[-3000:]))
    assert abs(tail_mean - 1200.0) < 0.2 * 1200.0, tail_mean
    # the accepted change is recorded at the sample it applied to; refused ones are not
    sps = events_in_bag(data, T.ACCEPTED_SETPOINT)
    assert [(m["setpoint_nm"], m["source"]) for m in sps] == [(1650.0, "initial"),
                                                              (1200.0, "service")]
    assert sps[0]["sample_index"] == 0 and 11500 <= sps[1]["sample_index"] < len(fh)
    assert data.log_time_ns[T.ACCEPTED_SETPOINT][1] == sps[1]["sample_index"] * C.SAMPLE_PERIOD_NS
    log = (tmp_path / "logs" / ("composed.log" if composed else "inverse_controller.log")).read_text()
    assert "refused" in log and "Traceback" not in log


# ------------------------------------------------------------------------------ 3
def test_node_alone_waits_and_exits_cleanly_on_sigint(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text(short_scenario().to_params_yaml())
    exe = G.executable("nfodd_plant_sim", "plant_sim")
    env = dict(os.environ, ROS_DOMAIN_ID=str(LONE_DOMAIN), PYTHONUNBUFFERED="1")
    p = subprocess.Popen([str(exe), "--ros-args", "--params-file", str(params),
                          "-p", "use_sim_time:=true"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    # a node started by hand does not wait for a recorder (require_recorder false by default)
    expected = f"waiting for subscribers on {T.PLANT_DISK_NM}: ldv_sensors"
    lines: list = []
    reader = threading.Thread(target=lambda: lines.extend(iter(p.stdout.readline, b"")),
                              daemon=True)
    reader.start()
    try:
        # SIGINT only once the node is up and waiting (not while it is still importing)
        wait_for(lambda: any(expected.encode() in ln for ln in lines) or p.poll() is not None,
                 timeout_s=120, what="the 'waiting for subscribers' line")
        assert p.poll() is None, b"".join(lines).decode(errors="replace")
        p.send_signal(signal.SIGINT)
        p.wait(timeout=30)
        reader.join(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    text = b"".join(lines).decode(errors="replace")
    assert p.returncode == 0, text
    assert "Traceback" not in text, text
    assert expected in text and f"{expected}, recorder" not in text, text


def test_config_error_is_one_line(tmp_path):
    exe = G.executable("nfodd_aic", "adaptive_modeler")
    env = dict(os.environ, ROS_DOMAIN_ID=str(LONE_DOMAIN))
    p = subprocess.run([str(exe), "--ros-args", "-p", "model_alpha:=5.0"], capture_output=True, text=True,
                       env=env, timeout=30)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "Traceback" not in p.stderr + p.stdout
    assert "model_alpha" in p.stderr


# ------------------------------------------------------------------------------ 4
def test_killed_node_raises_graph_error_without_orphans(tmp_path):
    scn = short_scenario(duration_s=20.0)
    box: dict = {}
    progress = {"n": 0}

    def run():
        try:
            G.run_graph(scn, tmp_path, domain_id=DOMAIN, progress=lambda k, n: progress.__setitem__("n", k))
        except BaseException as exc:  # noqa: BLE001
            box["err"] = exc

    th = threading.Thread(target=run, daemon=True)
    th.start()
    marker = str(tmp_path)
    wait_for(lambda: progress["n"] >= 2000 or not th.is_alive(), what="2000 samples recorded")
    assert progress["n"] >= 2000, f"no progress seen: {box.get('err')}"
    victims = [pid for pid in _procs_mentioning(marker)
               if "ldv_sensors" in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")]
    assert victims, "ldv_sensors process not found"
    os.kill(victims[0], signal.SIGKILL)
    th.join(timeout=60)
    assert not th.is_alive()
    err = box.get("err")
    assert isinstance(err, G.GraphError), err
    assert "ldv_sensors" in str(err) and err.node == "ldv_sensors"
    assert "\n" not in str(err)
    wait_for(lambda: _procs_mentioning(marker) == [], timeout_s=10, what="no process left")
    # the recorder was stopped first and closed the bag: readable up to where it got
    data = read_bag(tmp_path / "bag")
    assert len(data.float64[T.PLANT_DISK_NM]) > 0


def test_ctrl_c_on_the_cli_closes_the_bag_and_stops_every_node(tmp_path):
    """What a user does: Ctrl-C (SIGINT to the process group) during `nfodd run --backend graph`."""
    out = tmp_path / "run"
    cli = ROOT / "install" / "nfodd_bringup" / "lib" / "nfodd_bringup" / "nfodd"
    p = subprocess.Popen([sys.executable, str(cli), "run", "flying-height-1650", "--backend", "graph",
                          "--duration", "30", "--out", str(out), "--no-report"],
                         env={**os.environ, "ROS_DOMAIN_ID": str(DOMAIN)}, stdin=subprocess.DEVNULL,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    status_file = out / G.STATUS_FILE

    def recorded() -> int:
        st = read_status(status_file)
        return st.recorded if st is not None else 0

    wait_for(lambda: recorded() >= 1000 or p.poll() is not None, what="1000 samples recorded")
    assert p.poll() is None, p.communicate()[1]
    os.killpg(p.pid, signal.SIGINT)  # a terminal's Ctrl-C reaches the whole foreground group
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]  # what SIGTERM says: the samples and the bag
    assert last.startswith("nfodd: SIGINT: every node stopped, bag closed with "), last
    assert last.endswith(f" samples: {out / 'bag'}"), last
    wait_for(lambda: _procs_mentioning(str(out)) == [], timeout_s=10, what="no process left")
    assert read_status(status_file).state == "closed"  # the recorder closed the bag early
    data = read_bag(out / "bag")  # finalised by the recorder, not cut off
    assert not data.truncated
    assert len(data.float64[T.PLANT_DISK_NM]) > 0


# ------------------------------------------------------------------------------ 5
LAUNCH = ROOT / "src" / "nfodd_bringup" / "launch" / "nfodd.launch.py"


def test_launch_file_compiles_and_references_existing_things(tmp_path):
    py_compile.compile(str(LAUNCH), doraise=True, cfile=str(tmp_path / "launch.pyc"))
    for _, pkg, exe in G.NODES:  # the launch file starts the launcher's nodes (its import)
        assert G.executable(pkg, exe).is_file()
    from ament_index_python.packages import get_package_share_directory
    share = Path(get_package_share_directory("nfodd_bringup"))
    assert (share / "launch" / "nfodd.launch.py").is_file()
    for name in SCENARIOS:
        assert (share / "config" / f"{name}.yaml").is_file()

    # run generate_launch_description against stand-ins of launch / launch_ros
    made = []

    class _Rec:
        def __init__(self, *a, **kw):
            self.args, self.kw = a, kw
            made.append(self)

    class _LC:
        values = {"scenario": "flying-height-1650", "bag_dir": "", "record": "true", "composed": "false",
                  "real_time_factor": "0.0"}

        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return self.values[self.name]

    fake = {
        "launch": types.SimpleNamespace(LaunchDescription=lambda actions: actions),
        "launch.actions": types.SimpleNamespace(DeclareLaunchArgument=_Rec, OpaqueFunction=_Rec, Shutdown=_Rec),
        "launch.substitutions": types.SimpleNamespace(LaunchConfiguration=_LC),
        "launch_ros": types.SimpleNamespace(),
        "launch_ros.actions": types.SimpleNamespace(Node=_Rec),
    }
    saved = {k: sys.modules.get(k) for k in fake}
    sys.modules.update({k: types.ModuleType(k) for k in fake})
    for k, v in fake.items():
        sys.modules[k].__dict__.update(vars(v))
    try:
        ns: dict = {}
        exec(compile(LAUNCH.read_text(), str(LAUNCH), "exec"), ns)
        actions = ns["generate_launch_description"]()
        opaque = [a for a in actions if a.kw.get("function")]
        nodes = opaque[0].kw["function"](None)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    assert [(n.kw["name"], n.kw["package"], n.kw["executable"]) for n in nodes] == list(G.NODES)
    for n in nodes:
        assert n.kw["namespace"] == "nfodd"
        cfg = n.kw["parameters"][0]
        assert Path(cfg).is_file() and Path(cfg).name == "flying-height-1650.yaml"
        assert {"use_sim_time": True} in n.kw["parameters"]
        # the experiment's settings, explicit (a node's defaults are those of a live node)
        assert {"require_recorder": True} in n.kw["parameters"]
    plant = next(n for n in nodes if n.kw["name"] == "plant_sim")
    assert {"real_time_factor": 0.0} in plant.kw["parameters"]


# ------------------------------------------------------------------------------ 6
def test_status_file_roundtrip_and_atomic_replace(tmp_path):
    path = tmp_path / G.STATUS_FILE
    assert read_status(path) is None  # not written yet
    write_status(path, RunStatus(state="recording", recorded=1200, total=8000))
    write_status(path, RunStatus(state="done", recorded=8000, total=8000, wall_s=2.5,
                                 real_time_factor=0.32))
    st = read_status(path)
    assert st == RunStatus(state="done", recorded=8000, total=8000, wall_s=2.5,
                           real_time_factor=0.32)
    assert st.closed
    assert [p.name for p in tmp_path.iterdir()] == [G.STATUS_FILE]  # no temporary left
    path.write_text('{"state": "recor')  # not something write_status leaves, but never a crash
    assert read_status(path) is None

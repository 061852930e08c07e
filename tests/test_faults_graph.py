"""Process faults in the node graph (real processes over DDS) and the fault scenarios' CLI runs.

1. SIGKILL / SIGINT of the inverse controller once control is on: the plant's drive watchdog
   (its liveliness lost, or the drive publisher gone) steps without a drive, the supervisor holds, retracts
   and parks the head; the bag is readable and ends parked, no contact after take-off, the
   run's error names the node that died and the plant's fault;
2. SIGSTOP of the controller: its heartbeat stops and its process stays stopped for
   ``liveliness_grace_s`` (a stopped process asserts nothing), the same retract; the plant ends
   the run with its fault line;
3. a ``reset_model`` service call during control: the controller freezes first (a recorded
   guard event), no dive, the bag equal to the in-process run with the reset at that sample;
4. ``nfodd run`` of each shipped fault scenario (in-process) exits 3 with one ``nfodd: fault:``
   line after writing the bag and the JSON.

No fixed sleeps: every wait polls for its condition with a generous deadline.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from nfodd_bringup import graph as G  # noqa: E402
from nfodd_bringup.bag import read_bag  # noqa: E402
from nfodd_bringup.run_status import read_status  # noqa: E402
from nfodd_bringup.scenarios import Scenario  # noqa: E402
from nfodd_common import constants as C  # noqa: E402
from nfodd_common import topics as T  # noqa: E402
from conditions import domain_env, ros_domain, short_scenario  # noqa: E402  tests/conditions.py
from conditions import wait_for as _wait_for  # noqa: E402

DOMAIN = ros_domain("test_faults_graph")  # this module's own, isolated from other runs
ROOT = Path(__file__).resolve().parent.parent
FAULTS = ROOT / "src" / "nfodd_bringup" / "config" / "faults"
CONTROL_START_S = 0.8
#: the supervisor codes of docs/plant.md section 9 (written out: not read from the code)
OK, DEGRADED, RETRACTING, PARKED, RELOADING = 0.0, 1.0, 2.0, 3.0, 5.0  # contact 4


def fault_scenario(duration_s: float = 2.0) -> Scenario:
    """Flying height with control on at 0.8 s after 0.7 s of training (0.45 s of it in flight);
    seed 3 flies without a supervisor event to the end (in-process), so any retract in these
    tests is the fault's. (With 0.3 s of training the supervisor acted on every seed 1-12
    after switch-on: docs/results.md.)"""
    return short_scenario(duration_s, seed=3, identification_end_s=0.7,
                          control_start_s=CONTROL_START_S)


@pytest.fixture(scope="module", autouse=True)
def _domain():
    yield from domain_env(DOMAIN)


def wait_for(condition, timeout_s: float = 120.0, what: str = "condition") -> None:
    """Poll ``condition()`` until true; fail after ``timeout_s``."""
    _wait_for(condition, timeout_s, what)


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(
            errors="replace")
    except OSError:
        return ""


def _procs_mentioning(text: str) -> list[int]:
    return [int(d.name) for d in Path("/proc").iterdir()
            if d.name.isdigit() and int(d.name) != os.getpid() and text in _cmdline(int(d.name))]


def _runs(codes: np.ndarray) -> list[float]:
    """The sequence of distinct consecutive values (the state sequence)."""
    keep = np.concatenate([[True], np.diff(codes) != 0])
    return codes[keep].tolist()


def _graph_in_control(tmp_path, scn: Scenario):
    """
    Start ``run_graph(scn)`` in a thread; return once 50 ms of control are recorded.

    Returns (thread, box: "res" or "err" once it ended, recorded(): samples recorded so far).
    """
    box: dict = {}

    def run():
        try:
            box["res"] = G.run_graph(scn, tmp_path, domain_id=DOMAIN)
        except BaseException as exc:  # noqa: BLE001
            box["err"] = exc

    th = threading.Thread(target=run, daemon=True)
    th.start()
    status_file = tmp_path / G.STATUS_FILE
    on = C.samples(CONTROL_START_S) + 500  # 50 ms of control recorded

    def recorded() -> int:
        st = read_status(status_file)
        return st.recorded if st is not None else 0

    wait_for(lambda: recorded() >= on or not th.is_alive(), what=f"{on} samples recorded")
    assert th.is_alive(), f"the run ended before the fault: {box}"
    return th, box, recorded


def _graph_with_fault(tmp_path, sig):
    """Run the graph, send ``sig`` to the controller once control is on; returns what happened."""
    th, box, recorded = _graph_in_control(tmp_path, fault_scenario())
    victims = [pid for pid in _procs_mentioning(str(tmp_path))
               if "nfodd_aic/inverse_controller" in _cmdline(pid)]
    assert len(victims) == 1, "inverse_controller process not found"
    at = recorded()
    os.kill(victims[0], sig)
    try:
        th.join(timeout=180)
        assert not th.is_alive(), "run_graph did not return after the fault"
    finally:
        if sig == signal.SIGSTOP:  # clean up the stopped process whatever happened
            for s in (signal.SIGCONT, signal.SIGKILL):
                try:
                    os.kill(victims[0], s)
                except ProcessLookupError:
                    pass
    wait_for(lambda: _procs_mentioning(str(tmp_path)) == [], timeout_s=30,
             what="no process left")
    return box.get("err"), at


def _check_bag_parked(tmp_path, fault_after: int):
    data = read_bag(tmp_path / "bag")
    assert not data.truncated
    codes = data.float64[T.PLANT_SUPERVISOR_STATE]
    fh = data.float64[T.PLANT_FLYING_HEIGHT_NM]
    # every sample the plant published is in the bag: the plant waits (bounded) for the
    # recorder's acknowledgements before it exits, the launcher for the recorder's counts to
    # stand still before it stops it
    assert min(len(codes), len(fh)) > fault_after
    assert len(codes) == len(fh)  # neither topic lost its last samples
    assert _runs(codes) == [OK, DEGRADED, RETRACTING, PARKED]
    first_bad = int(np.argmax(codes != OK))
    assert first_bad >= fault_after  # the watchdog's retract, after the controller went
    assert np.all(codes[-500:] == PARKED)  # the plant went on stepping after parking
    # the plant published beyond the controller's last sample (it no longer needs drives)
    assert len(fh) > len(data.float64[T.AIC_SYSTEM_ERROR_NM])
    # no contact after take-off (the slider flies from ~0.25 s; 0.3 s is after take-off)
    assert np.all(fh[C.samples(0.3):] > 0.0)
    return data


@pytest.mark.parametrize("sig,cause", [
    # killed: its DDS participant lingers until its lease ends, but its writer's liveliness
    # lease (1 s) runs out first
    (signal.SIGKILL, f"the publisher of {T.PZT_DRIVE} (inverse_controller) lost its liveliness"),
    # a clean exit removes its publisher at once: the publisher count drops to zero
    (signal.SIGINT, f"the publisher of {T.PZT_DRIVE} (inverse_controller) disappeared")],
                         ids=["sigkill", "sigint"])
def test_controller_death_parks_the_head_and_keeps_the_bag(tmp_path, sig, cause):
    err, at = _graph_with_fault(tmp_path, sig)
    assert isinstance(err, G.GraphError), err
    msg = str(err)
    assert "\n" not in msg
    assert err.node == "inverse_controller" and "node inverse_controller died" in msg
    assert f"plant_sim fault: {cause}" in msg and "inverse_controller" in msg.split("fault:")[1]
    assert "head parked at" in msg
    _check_bag_parked(tmp_path, at)
    plant_log = (tmp_path / "logs" / "plant_sim.log").read_text()
    assert "Traceback" not in plant_log
    assert "supervisor: degraded -> retracting" in plant_log  # the transition, logged once
    assert plant_log.count("-> retracting") == 1


def test_controller_stopped_times_out_and_parks_the_head(tmp_path):
    err, at = _graph_with_fault(tmp_path, signal.SIGSTOP)
    assert isinstance(err, G.GraphError), err
    msg = str(err)
    assert "\n" not in msg
    # the controller's process exists but asserts nothing: the plant's watchdog ends the run
    # (exit code 3)
    assert err.node == "plant_sim" and "exit code 3" in msg
    assert (f"fault: the publisher of {T.PZT_DRIVE} (inverse_controller) lost its liveliness"
            in msg)
    assert "supervisor retracted at" in msg and "head parked at" in msg
    _check_bag_parked(tmp_path, at)


# ------------------------------------------------------------------------------ reset_model
def _call_once(srv_type, name: str, request=None):
    """Call service ``name`` once from a client of its own on DOMAIN; return the response."""
    from rclpy.executors import SingleThreadedExecutor
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    try:
        ex = SingleThreadedExecutor(context=ctx)
        client_node = rclpy.create_node("nfodd_test_client", context=ctx)
        ex.add_node(client_node)
        client = client_node.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=60.0), f"{name} is not offered"
        fut = client.call_async(srv_type.Request() if request is None else request)
        ex.spin_until_future_complete(fut, timeout_sec=120.0)
        assert fut.done(), f"{name} did not answer"
        return fut.result()
    finally:
        rclpy.shutdown(context=ctx)


def test_reset_model_service_during_control_freezes_first_and_equals_inprocess(tmp_path):
    """
    A real service call to /nfodd/aic/reset_model while the loop controls (a reset
    without the freeze dived the head to 42 nm): the controller freezes at the sample it would take the reset model (a
    guard event in the bag), the head flies on, and the bag equals the in-process run given
    the reset at the sample the service answered with. On the same running graph, `ros2 param
    set` of drive_limit_nm, controller_alpha and model_gamma is refused (read-only).
    """
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from std_srvs.srv import Trigger
    from nfodd_bringup.analyse import events_in_bag
    from nfodd_bringup.inprocess import run_inprocess
    from nfodd_plant_sim.plant import plant_config_from_mapping

    # 2.2 s of control after the switch-on: room for the service call to reach a loaded graph
    scn = fault_scenario(duration_s=3.0)
    th, box, _ = _graph_in_control(tmp_path, scn)
    # `ros2 param set` of the table's parameters on the running graph: refused, nothing changes
    # (the bag below equals the in-process run that never had them)
    for node_name, name, value in (("inverse_controller", "drive_limit_nm", 1.0),
                                   ("inverse_controller", "controller_alpha", 2.0),
                                   ("adaptive_modeler", "model_gamma", 0.0)):
        req = SetParameters.Request()
        req.parameters = [Parameter(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=value))]
        (res,) = _call_once(SetParameters, f"{T.NAMESPACE}/{node_name}/set_parameters",
                            req).results
        assert not res.successful and "read-only" in res.reason, (name, res.reason)
    resp = _call_once(Trigger, T.RESET_MODEL)  # as `ros2 service call` does
    assert resp.success, resp.message
    k = int(resp.message.split("at sample ")[1].split()[0])
    th.join(timeout=900)
    assert not th.is_alive(), "run_graph did not return"
    assert "err" not in box, box.get("err")
    n = C.samples(scn.duration_s)
    assert C.samples(CONTROL_START_S) < k < n - 300  # during control, the freeze inside the run
    data = read_bag(tmp_path / "bag")
    fh = data.float64[T.PLANT_FLYING_HEIGHT_NM]
    sup = plant_config_from_mapping({}).supervisor
    assert fh[C.samples(0.3):].min() > sup.min_flying_height_nm + sup.guard_margin_nm
    assert np.all(data.float64[T.PLANT_SUPERVISOR_STATE] < RETRACTING)  # never had to act
    # frozen first: at the sample the first snapshot made after the reset would be taken
    P = C.MODEL_COPY_PERIOD_SAMPLES
    due = k + (-(k + 1)) % P + C.MODEL_COPY_LATENCY_SAMPLES
    ev = events_in_bag(data, T.AIC_CONTROLLER_GUARD)
    assert [(m["sample_index"], m["action"]) for m in ev[:2]] == [(0, "initial"),
                                                                  (due, "freeze")]
    assert "model copy norm fell" in ev[1]["reason"] and ev[1]["state"] == "frozen"
    # the same run in-process, the reset given at the sample the node answered with
    ref = run_inprocess(scn, commands=[(k, "reset_model", None)])
    for topic in T.PER_SAMPLE_TOPICS:
        assert np.array_equal(data.float64[topic], ref.signals[topic]), topic
    for topic in (T.AIC_CONTROLLER_GUARD, T.AIC_MODEL_GUARD):
        assert [(m["sample_index"], m["action"], m["state"], m["reason"])
                for m in events_in_bag(data, topic)] == ref.events[topic], topic


# ------------------------------------------------------------------------------ in-process CLI
@pytest.mark.parametrize("name,retract_s,parked_s,why", [
    ("fault-alpha-2", (2.5, 2.51), (2.5, 2.51), "drive limited"),
    # 2.8 s + drive_hold_s (2 ms), then one ramp step of 5000 nm
    ("fault-drive-loss", (2.802, 2.802), (2.8021, 2.8021), "no valid drive"),
])
def test_cli_run_of_a_fault_scenario_exits_with_the_cause(tmp_path, name, retract_s, parked_s,
                                                          why):
    out, js = tmp_path / "run", tmp_path / "m.json"
    cli = ROOT / "install" / "nfodd_bringup" / "lib" / "nfodd_bringup" / "nfodd"
    p = subprocess.run([sys.executable, str(cli), "run", str(FAULTS / f"{name}.yaml"),
                        "--out", str(out), "--json", str(js), "--no-report"],
                       stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=600)
    assert p.returncode == 3, p.stderr
    assert "Traceback" not in p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("nfodd: fault: supervisor retracted at "), last
    assert why in last and "head parked at" in last and f"bag kept at {out / 'bag'}" in last
    assert [ln for ln in p.stderr.splitlines() if ln.startswith("nfodd: fault")] == [last]
    # the data was written before the exit
    m = json.loads(js.read_text())["metrics"]
    assert m["supervisor_final_state"] == "parked"
    assert m["contact_samples_after_takeoff"] == 0.0
    trs = m["supervisor_transitions"]
    assert [t["state"] for t in trs] == ["degraded", "retracting", "parked"]
    assert all(t["reason"] for t in trs)
    assert retract_s[0] <= trs[1]["t_s"] <= retract_s[1]
    assert parked_s[0] <= trs[2]["t_s"] <= parked_s[1]
    data = read_bag(out / "bag")
    codes = data.float64[T.PLANT_SUPERVISOR_STATE]
    assert len(codes) == C.samples(5.0) and codes[-1] == PARKED
    k_park = int(round(trs[2]["t_s"] / C.SAMPLE_PERIOD_S))
    assert codes[k_park] == PARKED and codes[k_park - 1] == RETRACTING
    fh = data.float64[T.PLANT_FLYING_HEIGHT_NM]
    assert np.all(fh[C.samples(0.3):] > 0.0)

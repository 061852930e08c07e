"""Setpoints on the node graph: real processes over DDS (isolated ROS_DOMAIN_ID).

1. a scenario's ``setpoint_schedule`` is applied by the inverse_controller node at the same
   samples as by the in-process runner: the bag equals the in-process run bit for bit and the
   accepted setpoints are recorded at the same samples;
2. no setpoint is accepted and ignored: once the divergence guard switched the AIC off, the
   service answers accepted=False naming reset_controller, the topic path logs the same
   refusal, /nfodd/status and /diagnostics say ``fault`` together; enable_control and the
   parameter control_enabled mirror each other, every change is logged, and /diagnostics
   values are plain numbers and words.

No fixed sleeps: every wait polls for its condition with a generous deadline.
"""

from __future__ import annotations

import dataclasses

import pytest

rclpy = pytest.importorskip("rclpy")

from nfodd_bringup import graph as G  # noqa: E402
from nfodd_bringup.analyse import events_in_bag  # noqa: E402
from nfodd_bringup.bag import read_bag  # noqa: E402
from nfodd_bringup.inprocess import run_inprocess  # noqa: E402
from nfodd_common import constants as C  # noqa: E402
from nfodd_common import topics as T  # noqa: E402
from conditions import assert_bag_equals_run, domain_env, ros_domain  # noqa: E402
from conditions import graph_thread, short_scenario, wait_for  # noqa: E402

DOMAIN = ros_domain("test_setpoint_graph")


@pytest.fixture(scope="module", autouse=True)
def _domain():
    yield from domain_env(DOMAIN)


def _short(duration_s: float):
    """flying-height-1650 seed 3, 0.7 s of training, control from 0.8 s (with 0.3 s of training
    the supervisor acts after switch-on on every seed tried: docs/results.md)."""
    return short_scenario(duration_s=duration_s, identification_end_s=0.7, control_start_s=0.8)


def _with_controller(scn, **values):
    params = {k: dict(v) for k, v in scn.params.items()}
    params.setdefault("inverse_controller", {}).update(values)
    return dataclasses.replace(scn, params=params)


# ------------------------------------------------------------------------------ 1
def test_setpoint_schedule_graph_equals_inprocess(tmp_path):
    # control from 0.8 s (0.7 s of training); steps down and up under control, each a ramp
    scn = _with_controller(_short(1.2), setpoint_schedule=[0.9, 1200.0, 1.02, 1900.0])
    ref = run_inprocess(scn)
    want = [(k, v) for k, v, _ in ref.events[T.ACCEPTED_SETPOINT]]
    assert want == [(0, 1650.0), (9000, 1200.0), (10200, 1900.0)]
    res = G.run_graph(scn, tmp_path, domain_id=DOMAIN)
    data = read_bag(res.bag_dir)
    n = C.samples(scn.duration_s)
    assert_bag_equals_run(data, ref, n)
    got = [(m["sample_index"], m["setpoint_nm"], m["source"])
           for m in events_in_bag(data, T.ACCEPTED_SETPOINT)]
    assert got == [(0, 1650.0, "initial"), (9000, 1200.0, "schedule"),
                   (10200, 1900.0, "schedule")]
    log = (tmp_path / "logs" / "inverse_controller.log").read_text()
    assert "setpoint_schedule: flying-height setpoint 1200 nm" in log, log[-2000:]


# ------------------------------------------------------------------------------ 2
def test_no_setpoint_accepted_and_ignored_while_the_aic_is_off(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from nfodd_interfaces.msg import Status
    from nfodd_interfaces.srv import SetFlyingHeight
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64
    from std_srvs.srv import SetBool, Trigger

    # a guard that trips as soon as it is armed and gives up at once: the AIC is switched off
    # a few ms after control starts (the state this test is about, not how it came about)
    # (control from 0.4 s, seed 3: in-process the guard freezes at sample 4090 and, given one
    # sample to recover, switches the AIC off at 4091, with no supervisor action)
    scn = _with_controller(short_scenario(duration_s=6.0), guard_settle_s=0.01,
                           guard_error_ratio=1.5, guard_error_floor_nm=1.0,
                           guard_recover_samples=1)
    th, box = graph_thread(scn, tmp_path, DOMAIN)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = rclpy.create_node("setpoint_refusal_client", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ctrl = "/nfodd/inverse_controller"
    try:
        statuses: list = []
        diags: list = []
        node.create_subscription(Status, T.STATUS, statuses.append, 10)
        node.create_subscription(DiagnosticArray, T.DIAGNOSTICS, diags.append, 50)
        pub = node.create_publisher(Float64, T.FLYING_HEIGHT_SETPOINT, 10)
        sp_cli = node.create_client(SetFlyingHeight, T.SET_FLYING_HEIGHT)
        en_cli = node.create_client(SetBool, T.ENABLE_CONTROL)
        reset_cli = node.create_client(Trigger, T.RESET_CONTROLLER)
        par_cli = node.create_client(GetParameters, f"{ctrl}/get_parameters")
        th.start()

        def until(cond, what, timeout_s=300.0):
            def check():
                ex.spin_once(timeout_sec=0.05)
                return cond() or "err" in box
            wait_for(check, timeout_s=timeout_s, what=what)
            assert "err" not in box, box["err"]

        def call(client, req):
            assert client.wait_for_service(timeout_sec=30)
            fut = client.call_async(req)
            until(fut.done, "a service answer", timeout_s=60)
            return fut.result()

        def ctrl_diag():
            out = []
            for m in diags:
                for st in m.status:
                    if st.name == ctrl:
                        out.append({kv.key: kv.value for kv in st.values})
            return out

        def param(name):
            return call(par_cli, GetParameters.Request(names=[name])).values[0].bool_value

        until(lambda: any(m.phase == "fault" for m in statuses), "/nfodd/status phase fault")
        # the same state on /diagnostics (published once a second)
        n_diag = len(ctrl_diag())
        until(lambda: len(ctrl_diag()) > n_diag, "a later /diagnostics status")
        d = ctrl_diag()[-1]
        assert d["phase"] == "fault" and d["guard_state"] == "off", d
        assert d["control_enabled"] == "true", d
        for k, v in d.items():  # plain numbers and words, never a Python repr
            assert "{" not in v and "None" not in v and "'" not in v, (k, v)

        # the service refuses, with the reason and the recovery
        r = call(sp_cli, SetFlyingHeight.Request(height_nm=1200.0))
        assert not r.accepted and r.setpoint_nm == 1650.0, r.message
        assert T.RESET_CONTROLLER in r.message and "switched the AIC off" in r.message
        # the topic path logs the same refusal
        log_path = tmp_path / "logs" / "inverse_controller.log"
        pub.publish(Float64(data=1300.0))
        until(lambda: f"setpoint on {T.FLYING_HEIGHT_SETPOINT}: refused" in
              log_path.read_text(errors="replace"), "the topic setpoint's refusal in the log")
        line = next(ln for ln in log_path.read_text(errors="replace").splitlines()
                    if f"setpoint on {T.FLYING_HEIGHT_SETPOINT}: refused" in ln)
        assert T.RESET_CONTROLLER in line, line

        # enable_control and the parameter say the same thing, and the change is logged
        assert param("control_enabled") is True
        assert call(en_cli, SetBool.Request(data=False)).success
        assert param("control_enabled") is False
        until(lambda: any(not m.control_enabled for m in statuses), "status control off")
        r = call(sp_cli, SetFlyingHeight.Request(height_nm=1200.0))
        assert not r.accepted and T.RESET_CONTROLLER in r.message, r.message
        assert call(en_cli, SetBool.Request(data=True)).success
        assert param("control_enabled") is True
        text = log_path.read_text(errors="replace")
        assert "control_enabled true -> false" in text and "control_enabled false -> true" in text
        # reset_controller is the way back: the guard starts over
        assert call(reset_cli, Trigger.Request()).success
        until(lambda: "controller reset at sample" in log_path.read_text(errors="replace"),
              "the reset in the log")
        th.join(timeout=600)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert "err" not in box, box.get("err")
    data = read_bag(box["res"].bag_dir)
    # nothing refused was recorded as accepted
    assert [m["setpoint_nm"] for m in events_in_bag(data, T.ACCEPTED_SETPOINT)] == [1650.0]
    ens = [(m["enabled"], m["source"]) for m in events_in_bag(data, T.CONTROL_ENABLED)]
    assert ens == [(True, "initial"), (False, "service"), (True, "service")]

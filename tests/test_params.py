"""Parameters mean what they say, with real rclpy nodes in this process.

1. every node parameter is read-only unless the node applies it at run time (an explicit
   per-field opt-in); ``set_parameters`` on a read-only one fails with a reason and changes
   nothing;
2. the run-time ones (setpoint_nm, control_enabled) are applied, with the start's validation;
3. types are strict and equal on both backends: the scenario loader (in-process) refuses
   exactly what a node refuses at declaration, and an int for a float is a float on both.
"""

from __future__ import annotations

import math

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402

from nfodd_aic.adaptive_modeler_node import AdaptiveModelerNode  # noqa: E402
from nfodd_aic.inverse_controller_node import InverseControllerNode  # noqa: E402
from nfodd_bringup.inprocess import build_stages  # noqa: E402
from nfodd_bringup.scenarios import Scenario, check_node_params  # noqa: E402
from nfodd_common.params import ConfigError  # noqa: E402
from nfodd_plant_sim.plant_sim_node import PlantSimNode  # noqa: E402
from nfodd_sensors.ldv_sensors_node import LdvSensorsNode  # noqa: E402
from conditions import ros_domain  # noqa: E402  tests/conditions.py

DOMAIN = ros_domain("test_params")  # nothing is spun or published to; isolated all the same

#: (node, parameter) the nodes apply at run time; everything else must be read-only
RUNTIME = {("inverse_controller", "setpoint_nm"), ("inverse_controller", "control_enabled")}

NODE_CLASSES = {"plant_sim": PlantSimNode, "ldv_sensors": LdvSensorsNode,
                "adaptive_modeler": AdaptiveModelerNode,
                "inverse_controller": InverseControllerNode}


@pytest.fixture(scope="module")
def ctx():
    c = rclpy.Context()
    rclpy.init(context=c, domain_id=DOMAIN)
    yield c
    rclpy.shutdown(context=c)


def make(ctx, node: str, **overrides):
    params = [Parameter(k, value=v) for k, v in overrides.items()]
    return NODE_CLASSES[node](context=ctx, parameter_overrides=params)


@pytest.mark.parametrize("node", sorted(NODE_CLASSES))
def test_every_parameter_is_read_only_unless_applied_at_run_time(ctx, node):
    n = make(ctx, node)
    try:
        names = n.list_parameters([], 0).names
        assert len(names) > 5
        writable = {name for name in names
                    if not n.describe_parameter(name).read_only and name != "use_sim_time"}
        assert writable == {p for (nd, p) in RUNTIME if nd == node}
    finally:
        n.destroy_node()


@pytest.mark.parametrize("node,name,value", [
    ("inverse_controller", "drive_limit_nm", 1.0),
    ("inverse_controller", "controller_alpha", 0.5),
    ("adaptive_modeler", "model_gamma", 0.5),
    ("plant_sim", "spindle_rpm", 3000.0),
    ("ldv_sensors", "slider_displacement_range_nm", 1000.0),
    ("ldv_sensors", "adc_bits", 4),  # the unprefixed both-beams key too
    ("inverse_controller", "seed", 7),
])
def test_param_set_on_a_read_only_parameter_is_refused(ctx, node, name, value):
    n = make(ctx, node)
    try:
        before = n.get_parameter(name).value
        (result,) = n.set_parameters([Parameter(name, value=value)])
        assert not result.successful
        assert "read-only" in result.reason or "read only" in result.reason, result.reason
        assert n.get_parameter(name).value == before
    finally:
        n.destroy_node()


def test_setpoint_and_control_enabled_are_applied_at_run_time(ctx):
    n = make(ctx, "inverse_controller")
    try:
        (r,) = n.set_parameters([Parameter("setpoint_nm", value=1700.0)])
        assert r.successful and n.ctrl.setpoint_nm == 1700.0
        (r,) = n.set_parameters([Parameter("setpoint_nm", value=1800)])  # an int: a double
        assert r.successful and n.ctrl.setpoint_nm == 1800.0
        assert n.get_parameter("setpoint_nm").type_ == Parameter.Type.DOUBLE
        for bad in (5000.0, 99.0, math.nan, math.inf):
            (r,) = n.set_parameters([Parameter("setpoint_nm", value=bad)])
            assert not r.successful and r.reason, bad
            assert n.ctrl.setpoint_nm == 1800.0
        (r,) = n.set_parameters([Parameter("control_enabled", value=False)])
        assert r.successful and n.ctrl.control_enabled is False
        (r,) = n.set_parameters([Parameter("control_enabled", value=1.0)])
        assert not r.successful and n.ctrl.control_enabled is False
    finally:
        n.destroy_node()


def test_an_int_for_a_float_parameter_is_a_float_at_declaration(ctx):
    n = make(ctx, "inverse_controller", setpoint_nm=1234, drive_limit_nm=20000)
    try:
        assert n.get_parameter("setpoint_nm").value == 1234.0
        assert n.get_parameter("setpoint_nm").type_ == Parameter.Type.DOUBLE
        assert n.ctrl.setpoint_nm == 1234.0
        assert n.ctrl.config.drive_limit_nm == 20000.0
    finally:
        n.destroy_node()


def _node_accepts(ctx, node, name, value) -> bool:
    try:
        n = make(ctx, node, **{name: value})
    except ConfigError:
        return False
    n.destroy_node()
    return True


def _inprocess_accepts(node, name, value) -> bool:
    try:
        params = {node: check_node_params(node, {name: value})}
        build_stages(Scenario(name="t", seed=1, duration_s=0.1, params=params))
    except ConfigError:
        return False
    return True


@pytest.mark.parametrize("node,name,value,ok", [
    ("inverse_controller", "setpoint_nm", 1650, True),      # int for a float
    ("inverse_controller", "setpoint_nm", 1650.0, True),
    ("inverse_controller", "setpoint_nm", 50.0, False),     # out of range
    ("inverse_controller", "controller_taps", 64, True),
    ("inverse_controller", "controller_taps", 64.0, False),  # a float for an int
    ("inverse_controller", "controller_taps", 1.7, False),
    ("inverse_controller", "controller_alpha", True, False),  # a bool is not a number
    ("inverse_controller", "mode", 3, False),
    ("adaptive_modeler", "model_gamma", "one", False),
    ("adaptive_modeler", "model_alpha", 3.0, False),
    ("plant_sim", "spindle_rpm", 5400, True),
    ("ldv_sensors", "adc_bits", 12.0, False),
    ("ldv_sensors", "slider_adc_bits", 12, True),
])
def test_both_backends_accept_and_refuse_the_same(ctx, node, name, value, ok):
    assert _inprocess_accepts(node, name, value) is ok
    assert _node_accepts(ctx, node, name, value) is ok

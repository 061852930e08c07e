# Copyright 2026 nfodd maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
ROS 2 parameters from the declarative metadata of :mod:`nfodd_common.params`.

A core's config fields (``describe()`` entries: name, default, type, description, range,
read-only) become declared parameters with a ``ParameterDescriptor``; rclpy then type- and
range-checks every ``--params-file`` / ``-p`` override at declaration, and a violation becomes
a :class:`~nfodd_common.params.ConfigError` (one log line, exit code 2).

Declared parameters are read-only unless their entry says ``read_only: False`` (the node
applies those at run time), so ``ros2 param set`` refuses a change the node would ignore. An
integer for a double parameter is taken as a double, at declaration and at ``param set``, as
the in-process runner takes it (:func:`nfodd_common.params.coerce_entry`).
"""

from __future__ import annotations

from typing import Iterable
import weakref

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.node import Node
from rclpy.parameter import Parameter

from nfodd_common.params import ConfigError, RUN_PARAMS

_PTYPE = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


def descriptor(d: dict) -> ParameterDescriptor:
    """Build the ParameterDescriptor of a ``describe()`` entry (description, range, read_only)."""
    kind = d.get("type", type(d["default"]))
    pd = ParameterDescriptor(name=d["name"],
                             type=_PTYPE.get(kind, ParameterType.PARAMETER_NOT_SET),
                             description=str(d.get("description", "")),
                             read_only=bool(d.get("read_only", True)))
    lo, hi = d.get("lo"), d.get("hi")
    if kind is float and lo is not None and hi is not None:
        pd.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                      step=0.0)]
    elif kind is int and lo is not None and hi is not None:
        pd.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
    return pd


def _declare_double_from_int(node: Node, d: dict):
    """
    Declare a double parameter whose override is an integer (``setpoint_nm: 1650``).

    Returns the parameter, or None when the override is not an integer (the caller reports
    the original error).
    """
    name = d["name"]
    probe = node.declare_parameter(name, None, ParameterDescriptor(name=name,
                                                                   dynamic_typing=True))
    value = probe.value
    node.undeclare_parameter(name)
    if isinstance(value, bool) or not isinstance(value, int):
        return None
    return node.declare_parameter(name, float(value), descriptor(d), ignore_override=True)


#: node -> the names of its double parameters declared by :func:`declare_params` (one pre-set
#: callback per node reads it)
_DOUBLES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def declare_params(node: Node, entries: Iterable[dict]) -> list[str]:
    """
    Declare each ``describe()`` entry as a parameter; returns the names.

    Overrides from ``--params-file`` are type- and range-checked by rclpy at declaration; a
    violation is turned into a :class:`ConfigError` (one clear line). An integer override of
    a double parameter is taken as a double, at declaration and at run time.
    """
    names = []
    doubles = set(_DOUBLES.get(node, ()))
    for d in entries:
        kind = d.get("type", type(d["default"]))
        try:
            try:
                node.declare_parameter(d["name"], d["default"], descriptor(d))
            except Exception:  # noqa: BLE001 - InvalidParameterTypeException and others
                if kind is not float or _declare_double_from_int(node, d) is None:
                    raise
        except Exception as exc:  # InvalidParameterTypeException, InvalidParameterValueException
            raise ConfigError(f"{node.get_name()}: parameter '{d['name']}': {exc}") from None
        if kind is float:
            doubles.add(d["name"])
        names.append(d["name"])
    if node not in _DOUBLES:
        def int_to_double(params, node=weakref.ref(node)):
            """Pre-set callback: an integer for a declared double parameter becomes a double."""
            now = _DOUBLES.get(node(), ())
            return [Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
                    if p.name in now and p.type_ == Parameter.Type.INTEGER
                    else p for p in params]
        node.add_pre_set_parameters_callback(int_to_double)
    _DOUBLES[node] = doubles
    return names


def read_params(node: Node, names: Iterable[str]) -> dict:
    """{name: value} of declared parameters."""
    return {n: node.get_parameter(n).value for n in names}


def declare_optional(node: Node, name: str, description: str, read_only: bool = True):
    """
    Declare ``name`` without a default and any type; returns its override or None.

    For keys that only matter when the user gives them (e.g. a value that sets both LDV beams).
    Read-only unless ``read_only=False``: the node reads it once, at start.
    """
    try:
        p = node.declare_parameter(name, None, ParameterDescriptor(
            name=name, dynamic_typing=True, description=description, read_only=read_only))
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(f"{node.get_name()}: parameter '{name}': {exc}") from None
    return p.value


def given_params(node: Node, names: Iterable[str]) -> set[str]:
    """
    Which of the not yet declared ``names`` the user gave (params file or ``-p``).

    rclpy 7.1 keeps the overrides private (``Node._parameter_overrides``), and a declared
    parameter's value cannot tell "given" from "given equal to the default". So each name is
    declared once without a default (the override shows, or None), then undeclared again;
    the caller declares it for real afterwards.
    """
    given = set()
    for name in names:
        if declare_optional(node, name, "probe", read_only=False) is not None:
            given.add(name)
        node.undeclare_parameter(name)
    return given


def declare_run_params(node: Node) -> dict:
    """Declare scenario, seed, duration_s, require_recorder, run_id, input_lost_grace_s."""
    return read_params(node, declare_params(node, RUN_PARAMS))

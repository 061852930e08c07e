"""
ROS 2 parameters from the declarative metadata of :mod:`nfodd_common.params`.

A core's config fields (``describe()`` entries: name, default, type, description, range,
read-only) become declared parameters with a ``ParameterDescriptor``; rclpy then type- and
range-checks every ``--params-file`` / ``-p`` override at declaration, and a violation becomes
a :class:`~nfodd_common.params.ConfigError` (one log line, exit code 2).
"""

from __future__ import annotations

from typing import Iterable

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.node import Node

from nfodd_common.params import ConfigError

_PTYPE = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


def descriptor(d: dict) -> ParameterDescriptor:
    """Build the ParameterDescriptor of a ``describe()`` entry (description, range, read_only)."""
    kind = d.get("type", type(d["default"]))
    pd = ParameterDescriptor(name=d["name"],
                             type=_PTYPE.get(kind, ParameterType.PARAMETER_NOT_SET),
                             description=str(d.get("description", "")),
                             read_only=bool(d.get("read_only", False)))
    lo, hi = d.get("lo"), d.get("hi")
    if kind is float and lo is not None and hi is not None:
        pd.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi),
                                                      step=0.0)]
    elif kind is int and lo is not None and hi is not None:
        pd.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
    return pd


def declare_params(node: Node, entries: Iterable[dict]) -> list[str]:
    """
    Declare each ``describe()`` entry as a parameter; returns the names.

    Overrides from ``--params-file`` are type- and range-checked by rclpy at declaration; a
    violation is turned into a :class:`ConfigError` (one clear line).
    """
    names = []
    for d in entries:
        try:
            node.declare_parameter(d["name"], d["default"], descriptor(d))
        except Exception as exc:  # InvalidParameterTypeException, InvalidParameterValueException
            raise ConfigError(f"{node.get_name()}: parameter '{d['name']}': {exc}") from None
        names.append(d["name"])
    return names


def read_params(node: Node, names: Iterable[str]) -> dict:
    """{name: value} of declared parameters."""
    return {n: node.get_parameter(n).value for n in names}


def declare_optional(node: Node, name: str, description: str):
    """
    Declare ``name`` without a default and any type; returns its override or None.

    For keys that only matter when the user gives them (e.g. a value that sets both LDV beams).
    """
    try:
        p = node.declare_parameter(name, None, ParameterDescriptor(
            name=name, dynamic_typing=True, description=description))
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
        if declare_optional(node, name, "probe") is not None:
            given.add(name)
        node.undeclare_parameter(name)
    return given


#: Parameters every node of a run reads (the scenario file sets them for all nodes).
RUN_PARAMS = (
    {"name": "scenario", "default": "", "type": str,
     "description": "scenario name (from the params file)", "read_only": True},
    {"name": "seed", "default": 1, "type": int,
     "description": "run seed; each core adds its SEED_OFFSET_*", "lo": 0, "hi": 2**31 - 1,
     "read_only": True},
    {"name": "duration_s", "default": 10.0, "type": float,
     "description": "simulated duration (s)", "lo": 1e-4, "hi": 1e6, "read_only": True},
    {"name": "require_recorder", "default": True, "type": bool,
     "description": "wait for the recorder's subscriptions before publishing", "read_only": True},
    {"name": "run_id", "default": "", "type": str,
     "description": "the run this node belongs to (the nfodd launcher sets it; empty: adopt "
                    "the id of the graph it joins)", "read_only": True},
    {"name": "input_lost_grace_s", "default": 5.0, "type": float, "lo": 0.0, "hi": 3600.0,
     "description": "wall-clock seconds a node waits after an input lost its publisher before "
                    "it stops with exit code 1", "read_only": True},
)


def declare_run_params(node: Node) -> dict:
    """Declare scenario, seed, duration_s, require_recorder, run_id, input_lost_grace_s."""
    return read_params(node, declare_params(node, RUN_PARAMS))

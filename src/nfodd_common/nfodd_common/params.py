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
Declarative parameters: one dataclass per core carries defaults, descriptions and ranges.

A core's configuration is a dataclass whose fields are made with :func:`param`. The same
metadata feeds the ROS 2 node (``ParameterDescriptor`` with description and range), the YAML
files in ``share/`` and the in-process runner, so a default lives in exactly one place.
Nothing here imports ROS.

Parameters are read-only by default: a node reads its config once, at start, so a change at run
time would be accepted and ignored. A field the node does apply at run time (with the same
validation as at start) opts in with ``param(..., read_only=False)``.

Types are strict and the same on both backends: a bool is not a number, an integer parameter
takes an integer only (``1.7`` and ``2.0`` are refused, as rclpy refuses a double for an integer
parameter), and a float parameter takes an integer, converted to a float (``setpoint_nm: 1650``;
:func:`coerce_entry` does this before a value reaches a ROS parameter file or ``param set``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Optional, TypeVar

from .constants import SAMPLE_PERIOD_S, samples

T = TypeVar("T")


class ConfigError(ValueError):
    """A user-supplied configuration value is unknown, of the wrong type or out of range."""


def param(default: Any, description: str, lo: Optional[float] = None, hi: Optional[float] = None,
          read_only: bool = True) -> Any:
    """
    Make a dataclass field with a description and an optional closed range [lo, hi].

    ``read_only=False``: the node applies a change at run time (``ros2 param set``).
    """
    return dataclasses.field(
        default=default,
        metadata={"description": description, "lo": lo, "hi": hi, "read_only": read_only},
    )


def describe(cfg_type: type) -> list[dict]:
    """Field name, default, type, description and range for each field of a config class."""
    out = []
    for f in dataclasses.fields(cfg_type):
        out.append({
            "name": f.name,
            "default": f.default,
            "type": type(f.default),
            "description": f.metadata.get("description", ""),
            "lo": f.metadata.get("lo"),
            "hi": f.metadata.get("hi"),
            "read_only": f.metadata.get("read_only", True),
        })
    return out


def _range_text(lo: Any, hi: Any) -> str:
    def text(v, none):
        return none if v is None else (str(v) if isinstance(v, int) else f"{v:g}")
    return f"[{text(lo, '-inf')}, {text(hi, 'inf')}]"


def check_entry(d: Mapping[str, Any], value: Any) -> Any:
    """
    Validate ``value`` against a :func:`describe` entry (type and range); return it coerced.

    A bool is not a number; an integer parameter takes an integer only; a float parameter takes
    a finite int or float (returned as a float).
    """
    name = d["name"]
    kind = d.get("type", type(d.get("default")))
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"parameter '{name}' must be true or false, got {value!r}")
        return value
    if kind in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"parameter '{name}' must be a number, got {value!r}")
        if kind is int and not isinstance(value, int):
            raise ConfigError(f"parameter '{name}' must be an integer, got {value!r}")
        if kind is float:
            if not math.isfinite(value):
                raise ConfigError(f"parameter '{name}' must be finite, got {value!r}")
            value = float(value)
        lo, hi = d.get("lo"), d.get("hi")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ConfigError(f"parameter '{name}' = {value!r} is outside its range "
                              f"{_range_text(lo, hi)}")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"parameter '{name}' must be a string, got {value!r}")
        return value
    if kind is tuple:
        return number_list(name, value)
    return value


def number_list(name: str, value: Any) -> tuple:
    """
    Return a number-list parameter as a flat tuple of floats (a ROS double array).

    Takes a flat list or a list of lists (pairs such as ``[[7.0, 3000], [9.0, 300]]`` are
    flattened in order); None is the empty list. Every entry is a finite number.
    """
    if value is None:
        return ()
    if isinstance(value, (str, bytes, bool)) or not hasattr(value, "__iter__"):
        raise ConfigError(f"parameter '{name}' must be a list of numbers, got {value!r}")
    flat = []
    for item in value:
        inner = item if isinstance(item, (list, tuple)) else (item,)
        for v in inner:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"parameter '{name}' must be a list of finite numbers, got "
                                  f"{v!r} in {value!r}")
            flat.append(float(v))
    return tuple(flat)


def coerce_entry(d: Mapping[str, Any], value: Any) -> Any:
    """Return ``value`` as the ROS type of entry ``d``: an int for a float parameter as float."""
    kind = d.get("type", type(d.get("default")))
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind is tuple:
        return list(number_list(d["name"], value))  # a double array in a params file
    return value


def check_value(cfg_type: type, name: str, value: Any) -> Any:
    """Validate one value against a field's type and range; return it coerced to the type."""
    entries = {d["name"]: d for d in describe(cfg_type)}
    if name not in entries:
        raise ConfigError(f"{cfg_type.__name__}: unknown parameter '{name}' "
                          f"(known: {', '.join(sorted(entries))})")
    return check_entry(entries[name], value)


def from_mapping(cfg_type: type[T], values: Optional[Mapping[str, Any]] = None) -> T:
    """Build a config from defaults overridden by ``values``; every override is validated."""
    values = dict(values or {})
    checked = {k: check_value(cfg_type, k, v) for k, v in values.items()}
    return cfg_type(**checked)


def to_mapping(cfg: Any) -> dict:
    """Return the config as a plain dict (for YAML, JSON and ROS parameter overrides)."""
    return dataclasses.asdict(cfg)


#: ``duration_s`` of an unbounded run: the nodes run until Ctrl-C (SIGINT), the recorder
#: records until then and closes the bag. What a node started by hand does; an experiment
#: (a scenario file, ``nfodd run``, the launch file) has a duration.
UNBOUNDED_DURATION_S = 0.0
#: the sample count of an unbounded run: no run reaches it (4.6e14 s at 10 kHz), so the
#: nodes' ``k < n_total`` tests need no special case
UNBOUNDED_SAMPLES = 1 << 62

#: Run-level parameters every node of a run reads (the ``/**`` section of a scenario file).
#: The duration's upper bound keeps a run within memory (the in-process runner holds every
#: sample: 10 minutes = 6e6 samples x 12 signals x 8 bytes = 0.6 GB); 0 is unbounded (the
#: graph's nodes only: they keep no per-sample history).
RUN_PARAMS = (
    {"name": "scenario", "default": "", "type": str,
     "description": "scenario name (from the params file)", "lo": None, "hi": None,
     "read_only": True},
    {"name": "seed", "default": 1, "type": int,
     "description": "run seed; each core adds its SEED_OFFSET_*", "lo": 0, "hi": 2**31 - 1,
     "read_only": True},
    {"name": "duration_s", "default": UNBOUNDED_DURATION_S, "type": float,
     "description": "simulated duration (s); 0: unbounded, until Ctrl-C (a node started by "
                    "hand; experiments set theirs)", "lo": 0.0, "hi": 600.0, "read_only": True},
    {"name": "require_recorder", "default": False, "type": bool,
     "description": "wait for the recorder's subscriptions before publishing (no sample lost "
                    "from sample 0: nfodd run and the launch file set it); false: publish as "
                    "soon as the inputs flow, a recorder may join later", "lo": None,
     "hi": None, "read_only": True},
    {"name": "run_id", "default": "", "type": str,
     "description": "the run this node belongs to (the nfodd launcher sets it; empty: adopt "
                    "the id of the graph it joins)", "lo": None, "hi": None, "read_only": True},
    {"name": "input_lost_grace_s", "default": 5.0, "type": float, "lo": 0.0, "hi": 3600.0,
     "description": "wall-clock seconds a node waits after an input lost its publisher before "
                    "it stops with exit code 1 (an experiment; a live session waits for it to "
                    "come back)", "read_only": True},
    {"name": "liveliness_grace_s", "default": 10.0, "type": float, "lo": 1.0, "hi": 3600.0,
     "description": "wall-clock seconds a silent peer is waited for before it counts as lost: "
                    "a stopped process (SIGSTOP) on this host, or any peer on another host. A "
                    "killed peer on this host is lost once its 1 s liveliness lease lapsed and "
                    "its process is gone; a running one is late, never lost by silence (a "
                    "loaded machine)", "read_only": True},
)


def run_entry(name: str) -> dict:
    """Return the :data:`RUN_PARAMS` entry ``name``."""
    for d in RUN_PARAMS:
        if d["name"] == name:
            return dict(d)
    raise KeyError(name)


def run_samples(duration_s: float) -> int:
    """
    Return the sample count of a run of ``duration_s``; :data:`UNBOUNDED_SAMPLES` for 0.

    A duration shorter than one sample (but not 0) is a :class:`ConfigError`.
    """
    if duration_s == UNBOUNDED_DURATION_S:
        return UNBOUNDED_SAMPLES
    n = samples(duration_s)
    if n < 1:
        raise ConfigError(f"parameter 'duration_s' = {duration_s!r} is shorter than one sample "
                          f"({SAMPLE_PERIOD_S:g} s); 0 runs unbounded")
    return n


def samples_text(n: int) -> str:
    """``n`` for a log line, ``unbounded`` for :data:`UNBOUNDED_SAMPLES`."""
    return "unbounded" if n >= UNBOUNDED_SAMPLES else str(n)

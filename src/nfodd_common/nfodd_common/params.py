"""
Declarative parameters: one dataclass per core carries defaults, descriptions and ranges.

A core's configuration is a dataclass whose fields are made with :func:`param`. The same
metadata feeds the ROS 2 node (``ParameterDescriptor`` with description and range), the YAML
files in ``share/`` and the in-process runner, so a default lives in exactly one place.
Nothing here imports ROS.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Optional, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A user-supplied configuration value is unknown, of the wrong type or out of range."""


def param(default: Any, description: str, lo: Optional[float] = None, hi: Optional[float] = None,
          read_only: bool = False) -> Any:
    """Make a dataclass field with a description and an optional closed range [lo, hi]."""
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
            "read_only": f.metadata.get("read_only", False),
        })
    return out


def check_value(cfg_type: type, name: str, value: Any) -> Any:
    """Validate one value against a field's type and range; return it coerced to the type."""
    fields = {f.name: f for f in dataclasses.fields(cfg_type)}
    if name not in fields:
        raise ConfigError(f"{cfg_type.__name__}: unknown parameter '{name}' "
                          f"(known: {', '.join(sorted(fields))})")
    f = fields[name]
    kind = type(f.default)
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"parameter '{name}' must be true or false, got {value!r}")
        return value
    if kind in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"parameter '{name}' must be a number, got {value!r}")
        if kind is int and float(value) != int(value):
            raise ConfigError(f"parameter '{name}' must be an integer, got {value!r}")
        value = kind(value)
        if not math.isfinite(value):
            raise ConfigError(f"parameter '{name}' must be finite, got {value!r}")
        lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ConfigError(f"parameter '{name}' = {value} is outside its range [{lo}, {hi}]")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"parameter '{name}' must be a string, got {value!r}")
        return value
    return value


def from_mapping(cfg_type: type[T], values: Optional[Mapping[str, Any]] = None) -> T:
    """Build a config from defaults overridden by ``values``; every override is validated."""
    values = dict(values or {})
    checked = {k: check_value(cfg_type, k, v) for k, v in values.items()}
    return cfg_type(**checked)


def to_mapping(cfg: Any) -> dict:
    """Return the config as a plain dict (for YAML, JSON and ROS parameter overrides)."""
    return dataclasses.asdict(cfg)

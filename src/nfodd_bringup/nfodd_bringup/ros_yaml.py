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
YAML scalars read as ROS 2's own parameter-file parser reads them (rcl_yaml_param_parser).

A node started with ``--params-file FILE`` or ``-p name:=value`` gets its values from
rcl_yaml_param_parser, which does not use YAML's type resolution: a quoted scalar or one tagged
``!!str`` is a string; any other scalar is, in this order, a bool if it is one of ``y Y yes Yes
YES true True TRUE on On ON`` (false: ``n N no No NO false False FALSE off Off OFF``), an
integer if C's ``strtoll(text, base 0)`` reads all of it without overflow (``42``, ``-7``,
``0x1F``, ``010`` = 8), a double if ``strtod`` reads all of it without overflow or underflow
(``4e-3``, ``1.0e9``, ``.5``, ``5.``, ``inf``, ``nan``, hex ``0x1p3``) or it is one of YAML's
``.inf .Inf .INF +.inf ... -.INF .nan .NaN .NAN``, and else a string (``1_000``, ``null``,
``~``, ``1e999``). A key without a value is refused by rcl ("No value"); here it loads as
``None`` and the parameter check names it.

PyYAML's YAML 1.1 resolver reads several of these differently (``4e-3`` and ``1.0e9`` are
strings to it, ``1_000`` and ``1:30`` integers, ``null`` None, ``y`` a string), so the scenario
files and ``--set`` values go through :func:`load` and :func:`scalar`: the same file means the
same on both backends, and the same as ``--params-file`` gives a node.
"""

from __future__ import annotations

import math
import re
from typing import Any, Optional

import yaml

_TRUE = frozenset("Y y yes Yes YES true True TRUE on On ON".split())
_FALSE = frozenset("N n no No NO false False FALSE off Off OFF".split())
_YAML_SPECIAL = {".nan": math.nan, ".NaN": math.nan, ".NAN": math.nan}
for _s in ("", "+", "-"):
    for _w in (".inf", ".Inf", ".INF"):
        _YAML_SPECIAL[_s + _w] = -math.inf if _s == "-" else math.inf

# C strtoll with base 0 on a whole string: optional sign, then 0x/0X hex digits, 0 octal
# digits or decimal digits (strtoll also skips leading white space: a YAML plain scalar has
# none).
_C_INT = re.compile(r"[+-]?(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)")
# C strtod on a whole string: decimal (digits with an optional point and exponent), hex
# (0x digits, optional point, optional binary exponent p), inf/infinity, nan/nan(chars)
_C_DEC = re.compile(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?")
_C_HEX = re.compile(r"[+-]?0[xX]([0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)([pP][+-]?[0-9]+)?")
_C_INF_NAN = re.compile(r"[+-]?(inf|infinity|nan(\([0-9A-Za-z_]*\))?)", re.IGNORECASE)
_INT64 = (-(1 << 63), (1 << 63) - 1)
_DBL_MIN = 2.2250738585072014e-308


def _strtod(text: str) -> Optional[float]:
    """Return the double C's strtod reads from all of ``text``; None if it does not, or ERANGE."""
    if _C_INF_NAN.fullmatch(text):
        low = text.lower()
        v = math.nan if "nan" in low else math.inf
        return -v if low.startswith("-") else v
    if _C_HEX.fullmatch(text):
        sign = -1.0 if text.startswith("-") else 1.0
        body = text.lstrip("+-")
        if "p" not in body.lower():
            body += "p0"
        try:
            v = sign * float.fromhex(body)
        except OverflowError:
            return None
    elif _C_DEC.fullmatch(text):
        v = float(text)
    else:
        return None
    if math.isinf(v):
        return None  # overflow: strtod sets ERANGE, rcl takes the text as a string
    if v != 0.0 and abs(v) < _DBL_MIN:
        return None  # underflow (a subnormal result): ERANGE as well
    if v == 0.0 and any(c in "123456789" for c in re.split(r"[eEpP]", text.lower())[0]
                        .replace("0x", "")):
        return None  # a non-zero mantissa that underflowed to 0: ERANGE
    return v


def scalar(text: str) -> Any:
    """
    Return the value rcl_yaml_param_parser gives a plain (unquoted, untagged) YAML scalar ``text``.

    None for an empty one (rcl refuses it: "No value").
    """
    if text == "":
        return None
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    if _C_INT.fullmatch(text):
        sign = -1 if text.startswith("-") else 1
        body = text.lstrip("+-")
        v = sign * (int(body, 16) if body[:2] in ("0x", "0X") else
                    int(body, 8) if body.startswith("0") else int(body))
        if _INT64[0] <= v <= _INT64[1]:
            return v
        # overflow: strtoll sets ERANGE, rcl tries strtod next
    if text in _YAML_SPECIAL:
        return _YAML_SPECIAL[text]
    v = _strtod(text)
    return text if v is None else v


_STR_TAG = "tag:yaml.org,2002:str"
_PLAIN_TAG = "tag:nfodd,ros-plain-scalar"


class RosLoader(yaml.SafeLoader):
    """A SafeLoader whose scalars are typed as rcl_yaml_param_parser types them."""

    def resolve(self, kind, value, implicit):  # noqa: D102
        if kind is yaml.ScalarNode and implicit[0]:
            return _PLAIN_TAG
        return super().resolve(kind, value, implicit)

    def construct_mapping(self, node, deep=False):  # noqa: D102
        # keys are names: their text as written (rcl reads keys as strings)
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)
        out = {}
        for key_node, value_node in node.value:
            key = (key_node.value if isinstance(key_node, yaml.ScalarNode)
                   else self.construct_object(key_node, deep=deep))
            try:
                hash(key)
            except TypeError:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark, "found unhashable key",
                    key_node.start_mark) from None
            out[key] = self.construct_object(value_node, deep=deep)
        return out


def _construct_ros_scalar(loader: RosLoader, node: yaml.ScalarNode) -> Any:
    if node.style in ("'", '"'):
        return node.value  # quoted: a string, whatever its tag says
    return scalar(node.value)


def _construct_str(loader: RosLoader, node: yaml.ScalarNode) -> Any:
    return node.value


RosLoader.add_constructor(_PLAIN_TAG, _construct_ros_scalar)
RosLoader.add_constructor(_STR_TAG, _construct_str)
# an explicit !!int, !!float, !!bool or !!null tag does not change rcl's reading
for _tag in ("int", "float", "bool", "null", "timestamp"):
    RosLoader.add_constructor(f"tag:yaml.org,2002:{_tag}", _construct_ros_scalar)
RosLoader.add_constructor("tag:yaml.org,2002:map",
                          lambda loader, node: loader.construct_mapping(node))


def load(text: str) -> Any:
    """Load a YAML document with rcl's scalar types (:class:`RosLoader`)."""
    return yaml.load(text, Loader=RosLoader)  # noqa: S506 - a SafeLoader subclass

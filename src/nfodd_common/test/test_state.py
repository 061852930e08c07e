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

"""nfodd_common.state: named records over a packed buffer, seen alike by a kernel and Python."""

import numpy as np
import pytest

from nfodd_common.kernels import njit, view1
from nfodd_common.state import StateLayout, array_slots, as_record, pack_named, record_view, \
    state_field

LAYOUT = StateLayout("test", {"a": "first", ("pos", 3): "a sub-array", "b": "last"})
_DT = LAYOUT.dtype
SLOTS = array_slots("Slots", "x", "rec")


@njit
def _kernel(A):
    r = record_view(A, SLOTS.rec, _DT)
    x = view1(A, SLOTS.x)
    r.a += x[1]
    r.pos[2] = r.b * 2.0
    return r.a


@njit
def _kernel_1d(arr):
    r = as_record(arr, _DT)
    r.b = -r.pos[0]
    return r.b


class _Owner:
    a = state_field("rec", "a", int)
    b = state_field("rec", "b", float, none=-1.0)


def test_layout_declares_float64_fields_and_sub_arrays():
    assert LAYOUT.fields == ("a", "pos", "b") and LAYOUT.size == 5
    with pytest.raises(ValueError):
        StateLayout("twice", {"a": "x", ("a", 2): "y"})
    with pytest.raises(ValueError):
        LAYOUT.record(np.zeros(4))


def test_kernel_and_python_share_the_record_memory():
    A, views = pack_named(SLOTS, {"rec": LAYOUT.zeros(), "x": np.array([0.0, 2.5])})
    rec = LAYOUT.record(views["rec"])
    rec["a"], rec["b"] = 1.0, 4.0
    assert _kernel(A) == 3.5
    assert rec["a"] == 3.5 and list(rec["pos"]) == [0.0, 0.0, 8.0]
    # the float64 layout: a, pos[0..2], b
    assert list(views["rec"]) == [3.5, 0.0, 0.0, 8.0, 4.0]
    rec["pos"][0] = 7.0
    assert _kernel_1d(views["rec"]) == -7.0 and views["rec"][4] == -7.0


def test_pack_named_needs_exactly_the_declared_arrays():
    with pytest.raises(ValueError):
        pack_named(SLOTS, {"x": np.zeros(2)})


def test_state_field_converts_and_maps_none():
    arr = LAYOUT.zeros()
    o = _Owner()
    o.rec = LAYOUT.record(arr)
    o.a = 3
    o.b = None
    assert o.a == 3 and isinstance(o.a, int) and arr[4] == -1.0 and o.b is None

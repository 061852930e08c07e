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
Named state of the compiled cores: declared once per core, read by name in kernels and Python.

A core keeps its state in one packed float64 buffer (:func:`nfodd_common.kernels.pack_arrays`:
one kernel argument, one unboxing per call). Two declarations name what is in it:

* :func:`array_slots` names the arrays of the buffer: ``PLANT = array_slots("plant", "gs",
  "book", ...)`` is a namedtuple of their positions; a kernel writes ``view1(A, PLANT.gs)``
  (numba freezes a global namedtuple into constants) and :func:`pack_named` packs a mapping
  name -> array in that order;
* :class:`StateLayout` names the scalars of one of those arrays (field -> description), as a
  numpy structured dtype of float64 fields; a kernel reads and writes them as a record over the
  buffer, ``b = record_view(A, PLANT.book, BOOK.dtype)`` then ``b.k += 1.0``, and Python reads
  the same memory through :meth:`StateLayout.record` (``rec["k"]``) or :func:`state_field`.

A record over the buffer costs what an indexed float array costs (the field is a constant offset:
benchmarks/bench_state_layouts.py, docs/architecture.md), and a field can be a fixed-length
float64 sub-array (``("pos", 4)``: ``b.pos[i]``), and a table of rows (a 2-D array, e.g. one row
per channel) is read as an array of records (:func:`as_records`, :meth:`StateLayout.records`:
``h[i].mag``). Integers and booleans are stored as float64
(exact up to 2**53).
"""

from __future__ import annotations

import collections
from typing import Any, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from numba import carray
from numba.core import types as _types
from numba.extending import intrinsic as _intrinsic

from .kernels import njit, pack_arrays

FieldSpec = Union[str, Tuple[str, int]]


class StateLayout:
    """
    The named float64 scalars of one state array: declared once, shared by kernels and Python.

    ``fields`` maps a name, or ``(name, n)`` for a sub-array of n values, to its description.
    ``dtype`` is the structured dtype a kernel's :func:`record_view` / :func:`as_record` takes;
    ``size`` the number of float64 values (the array to pack is :meth:`zeros`).
    """

    def __init__(self, name: str, fields: Mapping[FieldSpec, str]):
        self.name = name
        spec, self.doc = [], {}
        for key, doc in fields.items():
            fname, n = (key, 0) if isinstance(key, str) else key
            if fname in self.doc:
                raise ValueError(f"{name}: field {fname} declared twice")
            spec.append((fname, np.float64, (n,)) if n else (fname, np.float64))
            self.doc[fname] = doc
        self.fields = tuple(self.doc)
        self.dtype = np.dtype(spec)
        self.size = self.dtype.itemsize // 8

    def zeros(self) -> np.ndarray:
        """Return a float64 array of :attr:`size` values at 0 (what the owner packs)."""
        return np.zeros(self.size)

    def record(self, array: np.ndarray):
        """Return the structured record over ``array`` (a view: writes reach the kernel)."""
        if array.dtype != np.float64 or array.size != self.size or not array.flags.c_contiguous:
            raise ValueError(f"{self.name}: need {self.size} contiguous float64 values")
        return array.view(self.dtype)[0]

    def records(self, array: np.ndarray):
        """Return the rows of the 2-D float64 ``array`` as a structured array (views)."""
        if (array.dtype != np.float64 or array.ndim != 2 or array.shape[1] != self.size
                or not array.flags.c_contiguous):
            raise ValueError(f"{self.name}: need rows of {self.size} contiguous float64 values")
        return array.view(self.dtype)[:, 0]

    def __repr__(self) -> str:
        return f"StateLayout({self.name!r}, {', '.join(self.fields)})"


def array_slots(name: str, *names: str):
    """Return a namedtuple ``name`` of the positions 0, 1, ... of the arrays ``names``."""
    return collections.namedtuple(name, names)(*range(len(names)))


def pack_named(slots, arrays: Mapping[str, Any]) -> Tuple[np.ndarray, dict]:
    """
    Pack ``arrays`` (name -> array, exactly the names of ``slots``) in the slots' order.

    Returns (buffer, name -> view); the owner rebinds its attributes to the views.
    """
    if set(arrays) != set(slots._fields):
        raise ValueError(f"{type(slots).__name__}: arrays {sorted(arrays)} do not match the "
                         f"declared slots {list(slots._fields)}")
    buf, views = pack_arrays([arrays[n] for n in slots._fields])
    return buf, dict(zip(slots._fields, views))


@_intrinsic
def _record_pointer(typingctx, address, dtype):
    """Return the integer ``address`` as a pointer to a record of ``dtype``."""
    sig = _types.CPointer(dtype.dtype)(_types.intp, dtype)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

    return sig, codegen


@njit
def record_view(buf, i, dtype):
    """
    Return array ``i`` of a :func:`pack_arrays` buffer as a record of ``dtype`` (kernels only).

    As :func:`nfodd_common.kernels.view1`: a view without a reference to the buffer's owner,
    used while the caller holds the buffer and never kept.
    """
    o = int(buf[3 * i])
    return carray(_record_pointer(buf.ctypes.data + 8 * o, dtype), 1)[0]


@njit
def as_record(arr, dtype):
    """Return the contiguous float64 array ``arr`` as a record of ``dtype`` (kernels only)."""
    return carray(_record_pointer(arr.ctypes.data, dtype), 1)[0]


@njit
def as_records(arr, dtype):
    """Return the rows of the contiguous 2-D float64 ``arr`` as records of ``dtype`` (kernels)."""
    return carray(_record_pointer(arr.ctypes.data, dtype), arr.shape[0])


def state_field(record_attr: str, name: str, kind=float, none: Optional[float] = None,
                doc: str = ""):
    """
    Return a property over field ``name`` of the record attribute ``record_attr``.

    Reads convert with ``kind``; ``none`` is the stored value that stands for None (e.g. -1.0,
    or NaN), so Python keeps its Optional attributes while a kernel steps the record.
    """
    nan_none = none is not None and none != none

    def get(self):
        v = getattr(self, record_attr)[name]
        if none is not None and (v != v if nan_none else v == none):
            return None
        return kind(v)

    def set_(self, value):
        getattr(self, record_attr)[name] = none if value is None else value

    return property(get, set_, doc=doc)


__all__: Sequence[str] = ("StateLayout", "array_slots", "pack_named", "record_view",
                          "as_record", "as_records", "state_field")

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
Compiled per-sample kernels: the numba entry point and the BLAS-order vector primitives.

Every per-sample core (plant, sensors, modeler, controller) keeps its state in packed float64
arrays and steps it with one ``@njit`` kernel per core. Both backends call the same kernels
(the in-process runner and the ROS nodes build the same core objects), so graph and in-process
runs stay bit-exact, and the numpy/scipy tests are the reference each kernel matches.

Bit-exactness with the numpy/scipy code the kernels replace:

* scalar arithmetic: numba compiles without ``fastmath`` (no reassociation, no contraction
  into fused multiply-adds), so a kernel's float operations are those of the Python code,
  operation by operation;
* :func:`dot` is ``np.dot`` inside numba, which calls scipy's BLAS ``ddot``
  (``scipy.linalg.cython_blas``): the same kernel, hence the same summation order, as
  ``scipy.linalg.blas.ddot`` and ``np.dot`` outside;
* :func:`axpy` is ``y += a x`` with one fused multiply-add per element (:func:`fma`): each
  element rounded once, on every CPU. OpenBLAS's ``daxpy`` does the same on kernels with FMA
  and rounds twice on others (e.g. ``OPENBLAS_CORETYPE=Haswell``), so against another library
  the two agree within one rounding per element (src/nfodd_aic/test/test_nlms.py); both
  backends run this kernel, so graph and in-process stay bit-exact whatever BLAS kernel the
  CPU picks.

``cache=True`` everywhere: the compiled code is written next to each module (its
``__pycache__`` in ./install) by the warm-up step of ``scripts/setup.sh``
(``scripts/warm_kernels.py``), so neither a node start nor a run compiles.
"""

from __future__ import annotations

import numpy as np
from numba import carray
from numba import njit as _njit
from numba.core import types as _types
from numba.extending import intrinsic as _intrinsic


def njit(*args, **kwargs):
    """``numba.njit`` with the project's options: cached, no fastmath (bit-exact floats)."""
    kwargs.setdefault("cache", True)
    kwargs.setdefault("fastmath", False)
    kwargs.setdefault("nogil", True)
    kwargs.setdefault("error_model", "numpy")
    if args and callable(args[0]):
        return _njit(**kwargs)(args[0])
    return _njit(*args, **kwargs)


@_intrinsic
def fma(typingctx, a, b, c):
    """Return a * b + c rounded once (LLVM ``fma``), as the BLAS kernels compute it."""
    sig = _types.float64(_types.float64, _types.float64, _types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


@njit
def dot(x, y):
    """Return the inner product of x and y with scipy's BLAS ddot, in its summation order."""
    return np.dot(x, y)


@njit
def axpy(a, x, y):
    """Add a times x to y in place, as BLAS daxpy does (one fused multiply-add per element)."""
    for i in range(y.size):
        y[i] = fma(a, x[i], y[i])


@njit
def np_sum(a):
    """
    Return ``a.sum()`` of a contiguous float64 vector as numpy sums it, for up to 128 values.

    numpy's pairwise summation: below 8 values one by one, up to 128 in 8 interleaved partial
    sums combined as ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7)), then the rest (longer
    vectors split in halves, not done here: no recursion in cached kernels).
    """
    n = a.size
    if n > 128:
        raise ValueError("np_sum: more than 128 values")
    res = 0.0
    if n < 8:
        for i in range(n):
            res += a[i]
        return 0.0 + res
    r0, r1, r2, r3 = a[0], a[1], a[2], a[3]
    r4, r5, r6, r7 = a[4], a[5], a[6], a[7]
    i = 8
    m = n - n % 8
    while i < m:
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[i]
        i += 1
    return 0.0 + res


# --- one packed buffer per core ---------------------------------------------------------------
# A compiled call costs ~80 ns per array argument on top of ~0.3 us (numba's dispatcher types
# and unboxes each one), so a core's kernel takes one buffer holding all its arrays: a header
# of three numbers per array (offset, rows, columns; 0 columns = 1-D), then the data. The
# core's components keep working on views of that buffer (:func:`pack_arrays`), so Python
# code and the kernel see the same state.

def pack_arrays(arrays):
    """
    Copy float64 arrays (1-D or 2-D) into one buffer; return (buffer, views).

    The views have the arrays' shapes and contents; the owner rebinds its attributes to them.
    A kernel gets array ``i`` back with :func:`view1` / :func:`view2`.
    """
    arrays = [np.asarray(a, dtype=np.float64) for a in arrays]
    head = 3 * len(arrays)
    size = head + sum(a.size for a in arrays)
    buf = np.zeros(size)
    views = []
    off = head
    for i, a in enumerate(arrays):
        if a.ndim not in (1, 2):
            raise ValueError("pack_arrays: 1-D or 2-D arrays only")
        rows, cols = (a.shape[0], 0) if a.ndim == 1 else a.shape
        buf[3 * i:3 * i + 3] = (off, rows, cols)
        v = buf[off:off + a.size].reshape(a.shape)
        v[...] = a
        views.append(v)
        off += a.size
    return buf, views


@_intrinsic
def _f64_pointer(typingctx, address):
    """Return the integer ``address`` as a float64 pointer (for :func:`numba.carray`)."""
    sig = _types.CPointer(_types.float64)(_types.intp)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

    return sig, codegen


@njit
def view1(buf, i):
    """
    Return the 1-D array ``i`` of a :func:`pack_arrays` buffer (a view, for kernels only).

    The view is a :func:`numba.carray` over the buffer's memory, without a reference to the
    buffer's owner: numba then counts no references on it (an atomic increment and decrement
    per view and call, ~25 % of a sample's time with the ~100 views a sample takes). A kernel
    uses its views while its caller holds the buffer and never keeps one.
    """
    o = int(buf[3 * i])
    return carray(_f64_pointer(buf.ctypes.data + 8 * o), int(buf[3 * i + 1]))


@njit
def view2(buf, i):
    """Return the 2-D array ``i`` of a :func:`pack_arrays` buffer (as :func:`view1`)."""
    o = int(buf[3 * i])
    return carray(_f64_pointer(buf.ctypes.data + 8 * o),
                  (int(buf[3 * i + 1]), int(buf[3 * i + 2])))


def packed_field(array: str, index: int, kind=float, none=None, doc: str = ""):
    """
    Return a property over element ``index`` of the packed state array attribute ``array``.

    Reads convert with ``kind``; ``none`` is the stored value that stands for None (e.g. -1.0,
    or NaN), so the Python code keeps its Optional attributes while a kernel steps the array.
    """
    nan_none = none is not None and none != none

    def get(self):
        v = getattr(self, array)[index]
        if none is not None and (v != v if nan_none else v == none):
            return None
        return kind(v)

    def set_(self, value):
        getattr(self, array)[index] = none if value is None else value

    return property(get, set_, doc=doc)

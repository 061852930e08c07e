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
* :func:`axpy` is ``y += a x`` with one fused multiply-add per element (:func:`fma`), which
  is what OpenBLAS's ``daxpy`` computes on x86-64 with FMA (checked bit for bit against
  ``scipy.linalg.blas.daxpy`` for n = 1 ... 399 in tests/test_nlms.py).

``cache=True`` everywhere: the compiled code is written next to each module (its
``__pycache__`` in ./install) by the warm-up step of ``scripts/setup.sh``
(:func:`nfodd_common.warmup`), so neither a node start nor a run compiles.
"""

from __future__ import annotations

import numpy as np
from numba import njit as _njit
from numba.core import types as _types
from numba.extending import intrinsic as _intrinsic


def njit(*args, **kwargs):
    """``numba.njit`` with the project's options: cached, no fastmath (bit-exact floats)."""
    kwargs.setdefault("cache", True)
    kwargs.setdefault("fastmath", False)
    kwargs.setdefault("nogil", True)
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

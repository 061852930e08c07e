#!/usr/bin/env python3
"""How a core's state is handed to its compiled kernel: the cost per call of each candidate.

    python benchmarks/bench_state_layouts.py [--calls N] [--repeat R]

One kernel call per "sample" reads and writes 16 scalar state fields and steps 6 small
arrays (a core of the plant's size), called from Python as a core's ``step`` calls it. The
candidates:

* ``slots``: one packed float64 buffer, arrays found through its header, scalars at integer
  slots (the layout before nfodd_common.state);
* ``record``: the same buffer, the scalars read as a numpy structured record over it (named
  fields; nfodd_common.state);
* ``namedtuple``: a namedtuple of the 6 arrays and a 1-element structured array, as one
  argument;
* ``structref``: a ``numba.experimental.structref`` holding the 6 arrays and the scalars.

Prints the median ns per call of --repeat timings (process CPU clock).
"""

import argparse
import collections
import statistics
import time

import numpy as np
from numba.core import types
from numba.experimental import structref

from nfodd_common.kernels import njit, pack_arrays, view1
from nfodd_common.state import StateLayout, record_view

N_ARR, N_SCALAR, ARR_LEN = 6, 16, 8
SCALARS = tuple(f"s{i}" for i in range(N_SCALAR))
LAYOUT = StateLayout("bench", {name: "a scalar" for name in SCALARS})
DTYPE = LAYOUT.dtype


@njit
def _work(arrs_sum, s0, s1):
    return arrs_sum * 0.5 + s0 - s1


@njit
def k_slots(A):
    acc = 0.0
    for i in range(N_ARR):
        a = view1(A, i)
        a[0] += 1.0
        acc += a[ARR_LEN - 1]
    s = view1(A, N_ARR)
    s[0] = _work(acc, s[0], s[1])
    for j in range(2, N_SCALAR):
        s[j] = s[j] + s[j - 1] * 1e-9
    return s[0]


@njit
def k_record(A):
    acc = 0.0
    for i in range(N_ARR):
        a = view1(A, i)
        a[0] += 1.0
        acc += a[ARR_LEN - 1]
    r = record_view(A, N_ARR, DTYPE)
    r.s0 = _work(acc, r.s0, r.s1)
    r.s2 += r.s1 * 1e-9
    r.s3 += r.s2 * 1e-9
    r.s4 += r.s3 * 1e-9
    r.s5 += r.s4 * 1e-9
    r.s6 += r.s5 * 1e-9
    r.s7 += r.s6 * 1e-9
    r.s8 += r.s7 * 1e-9
    r.s9 += r.s8 * 1e-9
    r.s10 += r.s9 * 1e-9
    r.s11 += r.s10 * 1e-9
    r.s12 += r.s11 * 1e-9
    r.s13 += r.s12 * 1e-9
    r.s14 += r.s13 * 1e-9
    r.s15 += r.s14 * 1e-9
    return r.s0


NT = collections.namedtuple("NT", [f"a{i}" for i in range(N_ARR)] + ["rec"])


@njit
def k_namedtuple(t):
    acc = 0.0
    for a in (t.a0, t.a1, t.a2, t.a3, t.a4, t.a5):
        a[0] += 1.0
        acc += a[ARR_LEN - 1]
    r = t.rec[0]
    r.s0 = _work(acc, r.s0, r.s1)
    r.s2 += r.s1 * 1e-9
    r.s3 += r.s2 * 1e-9
    r.s15 += r.s14 * 1e-9
    return r.s0


@structref.register
class _SRType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((n, types.unliteral(t)) for n, t in fields)


class SR(structref.StructRefProxy):
    pass


structref.define_proxy(SR, _SRType, [f"a{i}" for i in range(N_ARR)] + list(SCALARS))


@njit(cache=False)
def k_structref(t):
    acc = 0.0
    for a in (t.a0, t.a1, t.a2, t.a3, t.a4, t.a5):
        a[0] += 1.0
        acc += a[ARR_LEN - 1]
    t.s0 = _work(acc, t.s0, t.s1)
    t.s2 += t.s1 * 1e-9
    t.s3 += t.s2 * 1e-9
    t.s15 += t.s14 * 1e-9
    return t.s0


def timed(f, arg, calls):
    f(arg)
    t0 = time.process_time()
    for _ in range(calls):
        f(arg)
    return (time.process_time() - t0) / calls * 1e9


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    arrays = [np.zeros(ARR_LEN) for _ in range(N_ARR)]
    A, _ = pack_arrays(arrays + [np.zeros(N_SCALAR)])
    rec = np.zeros(1, dtype=DTYPE)
    nt = NT(*[np.zeros(ARR_LEN) for _ in range(N_ARR)], rec)
    sr = SR(*[np.zeros(ARR_LEN) for _ in range(N_ARR)], *([0.0] * N_SCALAR))
    cands = {"slots": (k_slots, A), "record": (k_record, A),
             "namedtuple": (k_namedtuple, nt), "structref": (k_structref, sr)}
    res = {n: [] for n in cands}
    for _ in range(a.repeat):  # interleaved
        for n, (f, arg) in cands.items():
            res[n].append(timed(f, arg, a.calls))
    for n, v in res.items():
        print(f"{n:11s} {statistics.median(v):7.0f} ns/call  (runs: "
              f"{', '.join(f'{x:.0f}' for x in v)})")


if __name__ == "__main__":
    main()

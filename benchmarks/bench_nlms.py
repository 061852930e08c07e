"""Per-sample cost of the hot paths (not a test): NLMS predict+adapt at 100 taps, DualLdv.step.

Run:  PYTHONPATH=src/nfodd_common:src/nfodd_sensors:src/nfodd_aic python benchmarks/bench_nlms.py
The real-time budget is 100 us per sample for everything (10 kHz); these are pure-Python calls.
"""

import os
import sys
import time

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for _pkg in ("nfodd_common", "nfodd_sensors", "nfodd_aic"):
    _p = os.path.join(_ROOT, "src", _pkg)
    if _p not in sys.path:
        sys.path.insert(0, _p)

import numpy as np  # noqa: E402

from nfodd_aic.nlms import LmsFilter, NlmsFilter, TapDelayLine  # noqa: E402
from nfodd_sensors.ldv import DualLdv, DualLdvConfig  # noqa: E402


def best_us(fn, n, repeat=5):
    """Best of `repeat` runs of fn(n), in microseconds per iteration."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(n)
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def main():
    n = 20000
    rng = np.random.default_rng(0)
    x = (rng.standard_normal(n) * 0.5).tolist()
    d = (rng.standard_normal(n) * 0.5).tolist()

    nlms = NlmsFilter(100)
    lms = LmsFilter(100, mu=1e-4)
    tdl = TapDelayLine(100)
    for v in x[:200]:
        tdl.push(v)
    X = tdl.regressor
    energy = tdl.energy

    def predict_adapt(flt):
        def run(m):
            for k in range(m):
                flt.predict(X)
                flt.adapt(d[k], X, energy)
        return run

    def update_only(m):
        for k in range(m):
            nlms.update(d[k], X, energy)

    def push_update(m):
        for k in range(m):
            Xk = tdl.push(x[k])
            nlms.update(d[k], Xk, tdl.energy)

    def push_only(m):
        for k in range(m):
            tdl.push(x[k])

    print(f"NLMS predict + adapt (100 taps, energy given): {best_us(predict_adapt(nlms), n):6.2f} us")
    print(f"LMS  predict + adapt (100 taps):               {best_us(predict_adapt(lms), n):6.2f} us")
    print(f"NLMS update (= predict+adapt, one dot):         {best_us(update_only, n):6.2f} us")
    print(f"TapDelayLine.push (100 taps):                   {best_us(push_only, n):6.2f} us")
    print(f"TapDelayLine.push + NLMS update:                {best_us(push_update, n):6.2f} us")

    t = np.arange(n) * 1e-4
    disk = (1000.0 * np.sin(2 * np.pi * 90 * t)).tolist()
    slider = [v + 1500.0 for v in disk]
    for label, cfg in (("defaults", DualLdvConfig()),):
        ldv = DualLdv(cfg, seed=0)

        def ldv_step(m):
            for k in range(m):
                ldv.step(disk[k], slider[k])

        print(f"DualLdv.step ({label}):                       {best_us(ldv_step, n):6.2f} us")


if __name__ == "__main__":
    main()

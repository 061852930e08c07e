"""Harmonic channels' plant response G_h against the true plant's, per seed (not a test).

For each seed, an in-process tracking run records the G_h every harmonic channel uses
(``controller._harm`` after each sample); the true plant's response at the same orders comes
from replaying the run's recorded drive through a fresh PlantSim of the same seed, once as is
and once with a 10 nm sinusoid added from control start, and locking in on the difference of
the slider positions (0.3 s after control start to the end). Prints, per seed and order, the
largest phase error of the channels' G_h over the first 0.6 s of control and how long it was
beyond 90 degrees (where a filtered-x channel moves away from its solution), and the tracking
peak of fig. 10. docs/harmonic-gain.md quotes it:

    source scripts/env.sh
    python benchmarks/harmonic_phase.py --seeds 1-50 --estimate model
    python benchmarks/harmonic_phase.py --seeds 36,50 --estimate data
"""

from __future__ import annotations

import argparse
import multiprocessing as mp

import numpy as np

from nfodd_aic.controller import InverseController
from nfodd_aic.harmonic import H_ARG, H_MAG
from nfodd_bringup.inprocess import run_inprocess
from nfodd_bringup.metrics import compute_metrics
from nfodd_bringup.scenarios import load_scenario
from nfodd_bringup.sweep.plan import parse_seeds
from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_plant_sim.plant import PlantSim, plant_config_from_mapping

WINDOW_S = 0.6
PROBE_NM = 10.0


def true_response(scn, drive_nm, orders_hz, t0_s):
    """Plant response (slider per drive) at each frequency, by a replay with a small sinusoid."""
    def replay(extra):
        plant = PlantSim(plant_config_from_mapping(scn.node_params("plant_sim")),
                         seed=scn.seed + C.SEED_OFFSET_PLANT)
        return np.array([plant.step(u + x).slider_nm for u, x in zip(drive_nm, extra)])

    k = np.arange(drive_nm.size)
    base = replay(np.zeros(drive_nm.size))
    lock = slice(C.samples(t0_s + 0.3), drive_nm.size)
    out = []
    for f in orders_hz:
        probe = np.where(k >= C.samples(t0_s), PROBE_NM * np.cos(2 * np.pi * f * k * C.SAMPLE_PERIOD_S),
                         0.0)
        y = replay(probe) - base
        out.append(2.0 * np.mean(y[lock] * np.exp(-2j * np.pi * f * k[lock] * C.SAMPLE_PERIOD_S))
                   / PROBE_NM)
    return np.array(out)


def one(args):
    seed, estimate = args
    scn = load_scenario("tracking", seed=seed)
    scn.params.setdefault("inverse_controller", {})["harmonic_gain_estimate"] = estimate
    log, ctrls = [], []
    step = InverseController.step

    def logged(self, *a, **kw):
        out = step(self, *a, **kw)
        if not ctrls:
            ctrls.append(self)
        log.append(self._harm[:, [H_MAG, H_ARG]].copy())
        return out

    InverseController.step = logged
    try:
        res = run_inprocess(scn)
    finally:
        InverseController.step = step
    ctrl = ctrls[0]
    t0 = ctrl.config.control_start_s
    f0 = 1.0 / (ctrl._preview.period_samples * C.SAMPLE_PERIOD_S)
    n_h = ctrl.config.harmonic_orders
    g_true = true_response(scn, res.signals[T.PZT_DRIVE], f0 * np.arange(1, n_h + 1), t0)
    g = np.array(log)[C.samples(t0):C.samples(t0 + WINDOW_S)]
    used = g[:, :, 0] * np.exp(1j * g[:, :, 1])
    err = np.abs(np.degrees(np.angle(used / g_true)))
    m = compute_metrics(scn.metrics_spec(), res.signals)
    return seed, m["tracking_error_peak_nm"], g_true, err.max(axis=0), (err > 90.0).sum(axis=0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="1-50")
    ap.add_argument("--estimate", default="model", choices=("model", "data"))
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    seeds = parse_seeds(a.seeds)
    with mp.get_context("spawn").Pool(a.workers) as pool:
        rows = pool.map(one, [(s, a.estimate) for s in seeds])
    print(f"harmonic_gain_estimate {a.estimate}: per order, the channels' largest phase error "
          f"against the true plant over {WINDOW_S:g} s after switch-on / ms beyond 90 degrees")
    for seed, peak, g_true, worst, beyond in sorted(rows, key=lambda r: -r[1]):
        cells = " ".join(f"h{i + 1} {w:3.0f}/{b * C.SAMPLE_PERIOD_S * 1e3:3.0f}"
                         for i, (w, b) in enumerate(zip(worst, beyond)))
        print(f"seed {seed:3d}  peak {peak:6.1f} nm  {cells}")
    g = np.array([r[2] for r in rows])
    print("true |G_h| (median over seeds):", " ".join(f"{v:.4f}" for v in np.median(np.abs(g), 0)),
          " arg (deg):", " ".join(f"{v:.0f}" for v in np.degrees(np.median(np.angle(g), 0))))
    for h in range(g.shape[1]):
        n = sum(1 for r in rows if r[4][h] > 0)
        print(f"order {h + 1}: beyond 90 degrees at some time on {n}/{len(rows)} seeds")


if __name__ == "__main__":
    main()

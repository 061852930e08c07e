"""The cores through a live session's loss, hold and resume, as the graph's nodes take them.

Not a test module: tests/test_live_resume.py runs it. One sample at a time through the four
cores (plant, dual LDV, modeler, controller), as ``nfodd_bringup.inprocess`` runs them with
``per_sample``, until ``loss_k``; then what the plant node does when a node of the loop is lost
(``plant_sim_node``: the drive fault, steps without a drive until the head is parked, holds at a
multiple of the model copy period R), and what each node does at the resume (``on_resume`` of
``ldv_sensors``, ``adaptive_modeler``, ``inverse_controller``): the lost node is a fresh core, the
survivors continue at sample R with nothing of the samples in between, the controller's
pipeline is refilled with its initial drives and the supervisor reloads the head
(``Supervisor.reload_now``). A restarted LDV zeroes on the plant's sample 0
(``DualLdv.zero_at``), a restarted modeler starts from the controller's model copy
(``AdaptiveModeler.load_weights``), a restarted controller's first model copy is the
modeler's first snapshot after the resume (it queues none of the latched older ones), and
every modeler starts its signal history over once the
reload ends (``AdaptiveModeler.resume``): ``restart_as_nodes`` False leaves the first two out
(a fresh core as it powers on), ``modeler_resume`` False the last, to show what they are for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nfodd_bringup.inprocess import build_stages
from nfodd_bringup.scenarios import Scenario
from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_plant_sim.plant_sim_node import FAULT_RUN_ON_SAMPLES
from nfodd_plant_sim.supervisor import PARKED

#: the parameters of tests/test_live_session.py: early phases (a session controls from 0.3 s)
#: The modeler's step is eq. 41 throughout (model_energy_memory_s 0): with the running-mean
#: normaliser after a 0.2 s identification, seed 1007 diverges before any loss (an immature
#: model's harmonic step; docs/results.md), which is not what these tests are about.
LIVE_PARAMS = {"inverse_controller": {"identification_end_s": 0.2, "control_start_s": 0.3,
                                      "guard_weight_floor": 2.0},
               "adaptive_modeler": {"model_energy_memory_s": 0.0}}


@dataclass
class Resumed:
    """What a replay gives: the resume sample, per-sample columns from 0, the cores."""

    resume_k: int
    measured_fh_nm: np.ndarray   # the LDV's flying height (what /nfodd/status averages)
    true_fh_nm: np.ndarray
    supervisor_code: np.ndarray
    ctrl: object
    modeler: object
    supervisor: object
    #: the controller's guard state and the last revolution's mean (LDV) when the node was lost
    guard_before: str = ""
    mean_before_nm: float = float("nan")


def replay(victim: str, seed: int = 1, loss_k: int = 30000, after: int = 30000,
           restart_as_nodes: bool = True, params=None, modeler_resume: bool = True,
           ctrl_resume: bool = True) -> Resumed:
    """Lose ``victim`` at sample ``loss_k``, hold, resume; run ``after`` samples past it."""
    scn = Scenario(name="live", seed=seed, duration_s=0.0,
                   params=params if params is not None else LIVE_PARAMS)
    plant, ldv, modeler, ctrl = build_stages(scn)
    L = ctrl.config.drive_latency_samples
    ring = dict(enumerate(ctrl.initial_drives()))
    over_code = T.SUPERVISOR_DRIVE_OVERRIDDEN_CODE
    cols = []
    zero = []

    def sample(k: int, u: float) -> None:
        s = plant.step(u)
        if k == 0:
            zero.extend([s.disk_nm, s.slider_nm])  # what plant_sim announces (ldv_zero_nm)
        dm, sm, _ = ldv.step(s.disk_nm, s.slider_nm)
        v = ldv.last_validity
        over = s.supervisor_state >= over_code
        modeler.step(u, sm, not v & T.LDV_SLIDER_INVALID, over)
        snap = modeler.pop_snapshot()
        if snap is not None:
            ctrl.queue_model_weights(*snap)

        ring[k + L] = ctrl.step(k, dm, sm, s.spindle_index, v, over)[0]
        cols.append((sm - dm, s.flying_height_nm, s.supervisor_state))

    k = 0
    while k < loss_k:
        sample(k, ring.pop(k))
        k += 1
    guard_before = ctrl.guard.state
    mean_before = float(np.mean([c[0] for c in cols[-round(C.SAMPLES_PER_REV):]]))
    # the drive fault: the plant steps without a drive (the survivors' LDV measures it; the
    # modeler and the controller get none of it) until parked, then holds at a period multiple
    sup = plant.supervisor
    parked_at = None
    while True:
        if parked_at is None and sup.state == PARKED:
            parked_at = k
        if (parked_at is not None and k > parked_at + FAULT_RUN_ON_SAMPLES
                and k % C.MODEL_COPY_PERIOD_SAMPLES == 0):
            break
        s = plant.step(None)
        if victim != "ldv_sensors":
            ldv.step(s.disk_nm, s.slider_nm)
        cols.append((np.nan, s.flying_height_nm, s.supervisor_state))
        k += 1
    resume_k = k
    _, ldv2, modeler2, ctrl2 = build_stages(scn)
    if victim == "ldv_sensors":
        ldv = ldv2
        if restart_as_nodes:
            ldv.zero_at(*zero)
    elif victim == "adaptive_modeler":
        modeler = modeler2
        if restart_as_nodes:
            modeler.load_weights(ctrl.model_copy)
    elif victim == "inverse_controller":
        ctrl = ctrl2
    else:
        raise ValueError(f"no such node of the loop: {victim}")
    if ctrl_resume:
        ctrl.resume(resume_k)
    if modeler_resume:
        modeler.resume(resume_k)
    else:  # only the snapshot schedule moved: the signal history of before the gap goes on
        modeler.k = resume_k - 1
    assert sup.reload_now(resume_k, "resume")
    ring = {resume_k + i: u for i, u in enumerate(ctrl.initial_drives())}
    while k < resume_k + after:
        sample(k, ring.pop(k))
        k += 1
    a = np.array(cols)
    return Resumed(resume_k, a[:, 0], a[:, 1], a[:, 2], ctrl, modeler, sup, guard_before,
                   mean_before)


def revolution_means(fh_nm: np.ndarray, start: int, stop: int) -> np.ndarray:
    """Means of ``fh_nm`` over consecutive revolutions (round(SAMPLES_PER_REV) samples each)."""
    rev = int(round(C.SAMPLES_PER_REV))
    n = (stop - start) // rev
    return fh_nm[start:start + n * rev].reshape(n, rev).mean(axis=1)


def settling_s(r: Resumed, setpoint_nm: float, after: int, band: float = 0.05) -> float:
    """Seconds from the resume to the revolution from which every mean is within the band."""
    means = revolution_means(r.measured_fh_nm, r.resume_k, r.resume_k + after)
    out = np.abs(means - setpoint_nm) > band * setpoint_nm
    if out[-1]:
        return float("nan")  # not settled
    last_out = int(np.nonzero(out)[0][-1]) + 1 if out.any() else 0
    return last_out * round(C.SAMPLES_PER_REV) * C.SAMPLE_PERIOD_S


def main(argv=None) -> None:
    """Print the resume of each node over seeds: ``python tests/live_resume.py 1-5 1000-1004``."""
    import argparse
    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("seeds", nargs="+", help="seed ranges, e.g. 1-5 1000-1004")
    ap.add_argument("--loss-s", type=float, nargs="+", default=[1.0, 3.0],
                    help="when the node is lost (s of simulated time)")
    ap.add_argument("--after-s", type=float, default=2.0, help="replayed after the resume (s)")
    ap.add_argument("--paper-phases", action="store_true",
                    help="the nodes' default phases (identification 0-2 s, control from 6 s) "
                         "instead of LIVE_PARAMS")
    a = ap.parse_args(argv)
    params = {} if a.paper_phases else None
    seeds = [s for r in a.seeds for s in range(int(r.split("-")[0]), int(r.split("-")[-1]) + 1)]
    after = C.samples(a.after_s)
    for victim in ("ldv_sensors", "adaptive_modeler", "inverse_controller"):
        for loss_s in a.loss_s:
            rows = []
            for seed in seeds:
                r = replay(victim, seed=seed, loss_k=C.samples(loss_s), after=after,
                           params=params)
                end = r.resume_k + after
                tail = revolution_means(r.measured_fh_nm, end - 5000, end)
                ev = [e.action for e in r.ctrl.guard_events if e.sample >= r.resume_k]
                healthy = (r.guard_before == "ok"
                           and abs(r.mean_before_nm - 1650.0) <= 0.05 * 1650.0)
                if not healthy:
                    print(f"  {victim} seed {seed}: not at its setpoint with the AIC on when "
                          f"lost (guard {r.guard_before}, mean {r.mean_before_nm:.0f} nm): "
                          "left out", flush=True)
                    continue
                rows.append((seed, settling_s(r, 1650.0, after),
                             float(np.max(np.abs(tail - 1650.0))), ev, r.ctrl.guard.state))
            if not rows:
                continue
            st = np.array([x[1] for x in rows])
            print(f"{victim} lost at {loss_s:g} s, {len(rows)} seeds of {a.seeds}: settling (s) "
                  "p5/p50/p95/worst "
                  f"{' / '.join(f'{v:.3f}' for v in np.nanpercentile(st, [5, 50, 95, 100]))}, "
                  f"not settled {int(np.isnan(st).sum())}; worst |tail mean - setpoint| "
                  f"{max(x[2] for x in rows):.1f} nm; guard actions "
                  f"{sum(len(x[3]) for x in rows)}; guard not ok at the end: "
                  f"{[x[0] for x in rows if x[4] != 'ok']}", flush=True)


if __name__ == "__main__":
    main()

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
In-process runner: the four cores wired by function calls.

They run in the dataflow order of docs/architecture.md. The node graph runs the same objects in
separate processes and must give the same samples; this is the reference it is tested against.

The loop is compiled (:func:`run_block`): blocks of samples run the cores' compiled common
samples (``plant_fast``, ``dual_ldv_fast``, ``modeler_fast``, ``controller_fast``, the same
functions the cores' ``step`` methods try first) and write the rows directly; a sample a core
declines or leaves to Python (a supervisor transition, a noise block refill, an LDV-invalid
sample, a weight snapshot or model copy, a guard action, a phase edge) is finished in Python
from that stage on with the cores' normal methods, and the next block starts after it. Blocks
also end at a command and at a progress mark.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence, Tuple

import numpy as np

from nfodd_aic import guard as G
from nfodd_aic.controller import ControllerConfig, InverseController
from nfodd_aic.controller_kernels import CTRL, CTRL_DECLINED, CTRL_GUARD, controller_fast, \
    controller_queue
from nfodd_aic.modeler import (MF_OVERRIDDEN, MF_VALID, MODELER, AdaptiveModeler,
                               ModelerConfig, modeler_fast)
from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.kernels import njit, view1
from nfodd_common.state import StateLayout, as_record
from nfodd_common.params import from_mapping
from nfodd_plant_sim.plant import (PLANT_DECLINED, PLANT_HALF, PlantSim, plant_config_from_mapping,
                                   plant_fast)
from nfodd_sensors.ldv import DualLdv, dual_ldv_config_from_mapping, dual_ldv_fast

from .scenarios import Scenario

#: Per-sample topics in the order the runner fills its columns.
COLUMNS = (T.PLANT_DISK_NM, T.PLANT_SLIDER_NM, T.PLANT_FLYING_HEIGHT_NM, T.SPINDLE_INDEX,
           T.LDV_DISK_NM, T.LDV_SLIDER_NM, T.LDV_FLYING_HEIGHT_NM, T.PZT_DRIVE,
           T.AIC_COMMAND_NM, T.AIC_SYSTEM_ERROR_NM, T.AIC_MODEL_ERROR_NM,
           T.PLANT_SUPERVISOR_STATE, T.LDV_VALIDITY)


def build_stages(scn: Scenario):
    """Build the four core objects of a scenario, seeded as the graph's nodes seed them."""
    plant = PlantSim(plant_config_from_mapping(scn.node_params("plant_sim")),
                     seed=scn.seed + C.SEED_OFFSET_PLANT)
    ldv = DualLdv(dual_ldv_config_from_mapping(scn.node_params("ldv_sensors")),
                  seed=scn.seed + C.SEED_OFFSET_SENSORS)
    modeler = AdaptiveModeler(from_mapping(ModelerConfig, scn.node_params("adaptive_modeler")))
    ctrl = InverseController(from_mapping(ControllerConfig, scn.node_params("inverse_controller")),
                             seed=scn.seed + C.SEED_OFFSET_CONTROLLER)
    return plant, ldv, modeler, ctrl


#: A run-time command of an in-process run: (sample, name, value) with name ``setpoint_nm``,
#: ``control_enabled``, ``reset_model`` or ``reset_controller`` (value ignored); applied before
#: sample ``sample`` is processed, as the graph's node applies a setpoint topic, service call or
#: parameter between two samples.
Command = Tuple[int, str, object]


@dataclass
class RunResult:
    scenario: Scenario
    signals: dict  # topic -> np.ndarray (per sample)
    weights: dict = field(default_factory=dict)  # topic -> (sample indices, 2-D weights)
    #: T.ACCEPTED_SETPOINT / T.CONTROL_ENABLED -> [(sample, value, source)], as the graph's
    #: controller publishes them (the state at sample 0, then each accepted change)
    events: dict = field(default_factory=dict)
    wall_s: float = 0.0
    stats: dict = field(default_factory=dict)
    #: the KeyboardInterrupt (e.g. graph.RunStopped of a SIGTERM) that stopped the run early;
    #: the signals then hold the samples completed before it
    interrupted: Optional[BaseException] = None
    #: samples completed (a run with a ``sink`` keeps no signals: they went to the sink)
    samples: int = 0

    @property
    def n_samples(self) -> int:
        return self.samples

    @property
    def real_time_factor(self) -> float:
        return (self.n_samples * C.SAMPLE_PERIOD_S / self.wall_s if self.wall_s > 0
                else float("nan"))


#: Where :func:`run_block` stopped in sample k: the stage Python finishes it from. The whole
#: sample; the plant's supervisor half (:meth:`PlantSim.finish_step`); the sensors on; the
#: modeler's guard / snapshot part (``AdaptiveModeler.finish_sample``) on; the controller; the
#: controller's guard action; or no sample (the block's end).
AT_PLANT, AT_PLANT_HALF, AT_LDV, AT_MODELER_AFTER, AT_CTRL, AT_CTRL_GUARD = 0, 1, 2, 3, 4, 5
AT_END = 6
#: The values :func:`run_block` leaves for the stage Python finishes (``out``).
HANDOFF = StateLayout("block loop hand-off", {
    "d": "disk (nm)", "z": "slider (nm)", "h": "flying height (nm)", "idx": "spindle index",
    "contact": "1: contact", "y": "head displacement (um)", "vprev": "voltage held (V)",
    "w": "omega (rad/s)", "th": "theta (rad)", "dm": "disk measurement (nm)",
    "sm": "slider measurement (nm)", "v": "LDV validity mask", "e": "model error (nm)",
    "mcode": "the modeler's guard code", "mwn": "the modeler's weight norm",
    "mk": "the modeler's snapshot sample", "snap": "1: a snapshot is due",
    "ccode": "the controller's guard code", "cwn": "the controller's weight norm"})
_X = HANDOFF.dtype
#: One row of the run's per-sample table, in the order of COLUMNS.
ROW = StateLayout("run row", {
    "disk": T.PLANT_DISK_NM, "slider": T.PLANT_SLIDER_NM, "fh": T.PLANT_FLYING_HEIGHT_NM,
    "index": T.SPINDLE_INDEX, "ldv_disk": T.LDV_DISK_NM, "ldv_slider": T.LDV_SLIDER_NM,
    "ldv_fh": T.LDV_FLYING_HEIGHT_NM, "drive": T.PZT_DRIVE, "command": T.AIC_COMMAND_NM,
    "system_error": T.AIC_SYSTEM_ERROR_NM, "model_error": T.AIC_MODEL_ERROR_NM,
    "supervisor": T.PLANT_SUPERVISOR_STATE, "validity": T.LDV_VALIDITY})
assert tuple(ROW.doc.values()) == COLUMNS
_ROW = ROW.dtype
#: Longest block (samples): a KeyboardInterrupt is seen between blocks.
MAX_BLOCK = 20000
#: Rows a run with a ``sink`` holds (samples): the window handed to the sink when full.
ROW_WINDOW = 2 * MAX_BLOCK

#: Where the rows of a streamed run go: ``sink(k0, rows)`` gets the rows of samples
#: k0 .. k0 + len(rows) - 1 (columns in :data:`COLUMNS` order) once, in sample order; the
#: array is reused after the call returns.
RowSink = Callable[[int, np.ndarray], None]
#: Where the weight snapshots of a streamed run go: ``weights_sink(k, model_w, controller_w)``
#: gets the samples of some snapshots (int64), the modeler's P_hat weights and the
#: controller's C_hat weights at each (one row a snapshot), in sample order, once each; the
#: arrays are reused after the call returns.
WeightsSink = Callable[[np.ndarray, np.ndarray, np.ndarray], None]

_OVERRIDDEN = T.SUPERVISOR_DRIVE_OVERRIDDEN_CODE
_SLIDER_INVALID = T.LDV_SLIDER_INVALID
_UNIT = C.AIC_UNIT_NM


@njit
def run_block(pA, quiet_ok, sup_code, dA, sA, mA, cA, ring, rows, base, k0, k1, out, start,
              snaps, snap_mw, snap_cw):
    """
    Run samples k0 .. k1-1 of the loop compiled, in dataflow order; return (k, AT_* stage).

    Plant, sensors, modeler, controller through their compiled common samples; the drive of
    sample k is ``ring[k % L]`` (the pipeline of L drives) and the controller's drive for k + L
    replaces it; the row of sample k is ``rows[k - base]``. ``quiet_ok`` / ``sup_code``: the
    supervisor may take a quiet sample, its state code (both constant over the block: a sample
    that changes them is not a quiet one). Stops at the first sample a core declines or leaves
    to Python, with the values computed so far in ``out`` (HANDOFF), or at k1 (AT_END).
    ``start`` AT_LDV / AT_CTRL: sample k0 resumes at the sensors / the controller, on the
    values in ``out`` (Python did the plant's / the modeler's part of it). The modeler's weight
    snapshots go to the controller's queue and to the run's snapshot arrays (``snaps``:
    count then sample indices; ``snap_mw`` / ``snap_cw``: P_hat and C_hat weights).
    """
    L = ring.size
    for k in range(k0, k1):
        u = ring[k % L]
        if k == k0 and start == AT_CTRL:
            x = as_record(out, _X)
            d, z, h, idx = x.d, x.z, x.h, x.idx
            dm, sm, v, e = x.dm, x.sm, int(x.v), x.e
        else:
            d, z, h, idx, dm, sm, v, e, at = _block_sample(
                pA, quiet_ok, sup_code, dA, sA, mA, cA, u, out, snaps, snap_mw, snap_cw,
                k == k0 and start == AT_LDV)
            if at != AT_END:
                return k, at
        over = sup_code >= _OVERRIDDEN
        cst, drive, cmd, es, _, ccode, cwn = controller_fast(cA, k, dm, sm, idx, v, over)
        if cst == CTRL_DECLINED:
            return k, AT_CTRL
        ring[k % L] = drive
        r = as_record(rows[k - base], _ROW)
        r.disk = d
        r.slider = z
        r.fh = h
        r.index = idx
        r.ldv_disk = dm
        r.ldv_slider = sm
        r.ldv_fh = sm - dm
        r.drive = u
        r.command = cmd
        r.system_error = es
        r.model_error = e
        r.supervisor = sup_code
        r.validity = v
        if cst == CTRL_GUARD:
            x = as_record(out, _X)
            x.ccode = ccode
            x.cwn = cwn
            return k, AT_CTRL_GUARD
    return k1, AT_END


@njit
def _block_sample(pA, quiet_ok, sup_code, dA, sA, mA, cA, u, out, snaps, snap_mw, snap_cw,
                  plant_done):
    """Plant, sensors and modeler of one sample of :func:`run_block`; AT_END: all done."""
    x = as_record(out, _X)
    if plant_done:
        d, z, h, idx = x.d, x.z, x.h, x.idx
    else:
        st, d, z, h, idx, contact, y, vprev, w, th = plant_fast(pA, u, quiet_ok, sup_code)
        if st == PLANT_DECLINED:
            return d, z, h, idx, 0.0, 0.0, 0, 0.0, AT_PLANT
        x.d = d
        x.z = z
        x.h = h
        x.idx = idx
        x.contact = 1.0 if contact else 0.0
        x.y = y
        x.vprev = vprev
        x.w = w
        x.th = th
        if st == PLANT_HALF:
            return d, z, h, idx, 0.0, 0.0, 0, 0.0, AT_PLANT_HALF
    ok, dm, sm, v = dual_ldv_fast(dA, sA, d, z)
    if not ok:
        return d, z, h, idx, dm, sm, v, 0.0, AT_LDV
    x.dm = dm
    x.sm = sm
    x.v = v
    over = sup_code >= _OVERRIDDEN
    flags = (0 if v & _SLIDER_INVALID else MF_VALID) | (MF_OVERRIDDEN if over else 0)
    e, mcode, mwn, mk, snap = modeler_fast(mA, u, sm, flags)
    x.e = e
    if snap and mcode == 0:
        # the weight snapshot after sample k: to the controller's queue and the run's record
        mw = view1(mA, MODELER.w)
        if controller_queue(cA, mk, mw):
            i = int(snaps[0])
            snaps[0] = i + 1
            snaps[1 + i] = mk
            snap_mw[i, :] = mw
            snap_cw[i, :] = view1(cA, CTRL.w)
            snap = False
    if mcode != 0 or snap:
        x.mcode = mcode
        x.mwn = mwn
        x.mk = mk
        x.snap = 1.0 if snap else 0.0
        return d, z, h, idx, dm, sm, v, e, AT_MODELER_AFTER
    return d, z, h, idx, dm, sm, v, e, AT_END


_kernels_loaded = False


def load_kernels(scn: Scenario) -> None:
    """
    Load the compiled kernels of a run from their cache (once per process).

    So that the first run's timed loop does not: one sample through a throwaway set of the
    scenario's stages (their ``step`` methods), and :func:`run_block` on no samples.
    """
    global _kernels_loaded
    if _kernels_loaded:
        return
    plant, ldv, modeler, ctrl = build_stages(scn)
    u = float(ctrl.initial_drives()[0])
    s = plant.step(u)
    dm, sm, _ = ldv.step(s.disk_nm, s.slider_nm)
    v = ldv.last_validity
    over = s.supervisor_state >= T.SUPERVISOR_DRIVE_OVERRIDDEN_CODE
    modeler.step(u, sm, not v & T.LDV_SLIDER_INVALID, over)
    ctrl.step(0, dm, sm, s.spindle_index, v, over)
    f1 = np.zeros(1)
    run_block(f1, True, 0.0, f1, f1, f1, f1, f1, np.zeros((1, len(COLUMNS))), 0, 0, 0,
              f1, AT_PLANT, f1, np.zeros((1, 1)), np.zeros((1, 1)))
    _kernels_loaded = True


def _apply_command(ctrl: InverseController, k: int, name: str, value, events: dict,
                   modeler: AdaptiveModeler) -> None:
    """Apply one command as the nodes do: refused setpoints leave no event."""
    if name == "setpoint_nm":
        ok, why = ctrl.set_setpoint(value)
        if ok:
            events[T.ACCEPTED_SETPOINT].append((k, float(ctrl.setpoint_nm), "schedule"))
        else:  # what the node logs
            events.setdefault("refused_setpoints", []).append((k, value, why))
    elif name == "control_enabled":
        if bool(value) != bool(ctrl.control_enabled):
            ctrl.control_enabled = bool(value)
            events[T.CONTROL_ENABLED].append((k, bool(value), "schedule"))
    elif name == "reset_model":
        modeler.reset_model()  # the adaptive_modeler's service
    elif name == "reset_controller":
        ctrl.reset_controller()  # the inverse_controller's service
    else:
        raise ValueError(f"unknown run-time command '{name}' (setpoint_nm, control_enabled, "
                         "reset_model, reset_controller)")


def run_inprocess(scn: Scenario,
                  progress: Optional[Callable[[int, int], None]] = None,
                  commands: Sequence[Command] = (), keep_on_interrupt: bool = False,
                  per_sample: bool = False, sink: Optional[RowSink] = None,
                  weights_sink: Optional[WeightsSink] = None) -> RunResult:
    """
    Play a scenario without ROS; deterministic for the scenario's seed.

    ``commands``: run-time changes (:data:`Command`), e.g. ``[(12000, "setpoint_nm", 1200.0)]``.
    ``keep_on_interrupt``: a KeyboardInterrupt (SIGINT, or the CLI's SIGTERM / SIGHUP handler
    raising ``graph.RunStopped``) stops the loop and the result holds the samples completed so
    far and the exception in ``interrupted``, so the caller can still write the bag (otherwise
    it propagates). ``per_sample``: every sample through the cores' ``step`` methods, as the
    nodes run them, instead of the compiled block loop (the same numbers; tests compare them).
    ``sink``: stream the rows (:data:`RowSink`) instead of keeping them: the run then holds
    :data:`ROW_WINDOW` rows whatever its length, and ``signals`` is empty (``wall_s`` includes
    the sink's time, also in ``stats["sink_s"]``). ``weights_sink``: stream the weight
    snapshots too (:data:`WeightsSink`, with each window of rows; only with ``sink``):
    ``weights`` is then empty and the run holds a window's snapshots.
    """
    if weights_sink is not None and sink is None:
        raise ValueError("weights_sink needs a sink")
    load_kernels(scn)
    plant, ldv, modeler, ctrl = build_stages(scn)
    n = C.samples(scn.duration_s)
    events = {T.ACCEPTED_SETPOINT: [(0, float(ctrl.setpoint_nm), "initial")],
              T.CONTROL_ENABLED: [(0, bool(ctrl.control_enabled), "initial")]}
    # the scenario's setpoint_schedule first at a sample, as the node applies it before the
    # sample's setpoint calls
    sched = [(k, "setpoint_nm", v) for k, v in ctrl.setpoint_schedule]
    todo = sorted(((int(k), i, name, v) for i, (k, name, v) in enumerate(sched + list(commands))),
                  key=lambda c: (c[0], c[1]))
    next_cmd = todo[0][0] if todo else n
    # one row per sample (a contiguous write): every sample, or a window a sink empties
    window = n if sink is None else max(1, min(n, ROW_WINDOW))
    rows = np.empty((window, len(COLUMNS)))
    base = 0  # the sample of rows[0]
    sink_s = 0.0
    # the modeler's weight snapshots (one every copy period) and C_hat's at the same samples
    period = modeler.config.copy_period_samples
    # one a copy period (the schedule follows the sample count): a window's worth, streamed
    n_snap = (n if weights_sink is None else window) // period + 2
    snaps = np.zeros(1 + n_snap)  # count, then the sample of each
    snap_mw = np.zeros((n_snap, modeler.config.model_taps))
    snap_cw = np.zeros((n_snap, ctrl.config.controller_taps))
    ring = np.array(ctrl.initial_drives(), dtype=float)  # drive of sample k at k % L
    L = ring.size
    out = HANDOFF.zeros()
    x = HANDOFF.record(out)
    every = max(1, n // 100)
    plant_step, ldv_step, model_step, ctrl_step = plant.step, ldv.step, modeler.step, ctrl.step
    pop_snapshot = modeler.pop_snapshot
    slider_invalid, overridden = T.LDV_SLIDER_INVALID, T.SUPERVISOR_DRIVE_OVERRIDDEN_CODE
    sup = plant.supervisor
    pA, dA, sA = plant.packed, ldv.disk.packed, ldv.slider.packed

    def snapshot(k: int) -> None:
        """Hand the modeler's weight snapshot of sample k, if one is due, to the controller."""
        snap = pop_snapshot()
        if snap is not None:
            ctrl.queue_model_weights(*snap)
            i = int(snaps[0])
            snaps[0] = i + 1
            snaps[1 + i] = snap[0]
            snap_mw[i] = snap[1]
            snap_cw[i] = ctrl.weights
            if i + 2 >= n_snap:
                flush_snaps(k + 1)

    def modeler_after(k: int) -> None:
        """Run the modeler's Python part of sample k (run_block stopped at AT_MODELER_AFTER)."""
        modeler.finish_sample(int(x["mcode"]), int(x["mk"]), float(x["mwn"]), bool(x["snap"]))
        snapshot(k)

    def plant_part(k: int, at: int):
        """Run the plant's sample k in Python from stage ``at``; leave its values in ``out``."""
        u = float(ring[k % L])
        if at == AT_PLANT:
            s = plant_step(u)
        else:
            s = plant.finish_step(u, float(x["d"]), float(x["z"]), float(x["h"]), float(x["idx"]),
                                  bool(x["contact"]), float(x["y"]), float(x["vprev"]),
                                  float(x["w"]), float(x["th"]))
        x["d"], x["z"], x["h"], x["idx"] = (s.disk_nm, s.slider_nm, s.flying_height_nm,
                                            s.spindle_index)
        return s

    def finish(k: int, at: int) -> None:
        """Sample k in Python from stage ``at`` on (the cores' methods), as the nodes run it."""
        u = float(ring[k % L])
        if at <= AT_PLANT_HALF:
            s = plant_part(k, at)
            d, z, h, idx, code = s.disk_nm, s.slider_nm, s.flying_height_nm, s.spindle_index, \
                s.supervisor_state
        else:
            d, z, h, idx = float(x["d"]), float(x["z"]), float(x["h"]), float(x["idx"])
            code = sup.code
        if at <= AT_LDV:
            dm, sm, _ = ldv_step(d, z)
            v = ldv.last_validity
        else:
            dm, sm, v = float(x["dm"]), float(x["sm"]), int(x["v"])
        over = code >= overridden
        if at <= AT_LDV:
            e = model_step(u, sm, not v & slider_invalid, over)
            snapshot(k)
        elif at == AT_MODELER_AFTER:
            modeler_after(k)
            e = modeler.last_error_nm
        else:
            e = float(x["e"])
        if at == AT_CTRL_GUARD:
            ctrl.apply_guard_code(k, int(x["ccode"]), float(x["cwn"]))
            return
        drive, cmd, es, _ = ctrl_step(k, dm, sm, idx, v, over)
        ring[k % L] = drive
        rows[k - base] = (d, z, h, idx, dm, sm, sm - dm, u, cmd, es, e, code, v)

    def flush_snaps(upto: int, last: bool = False) -> None:
        """
        Hand the weight snapshots of samples before ``upto`` to the weights sink.

        ``last``: the run's end (a later snapshot, of an interrupted sample, is dropped).
        """
        nonlocal sink_s
        m = int(snaps[0])
        if weights_sink is None or m == 0:
            return
        ks = snaps[1:1 + m].astype(np.int64)
        give = int(np.count_nonzero(ks < upto))  # in sample order
        rest = 0 if last else m - give
        ts = time.perf_counter()
        try:
            if give:
                weights_sink(ks[:give], snap_mw[:give], snap_cw[:give])
        finally:  # handed over once, even if the sink raises
            snaps[1:1 + rest] = snaps[1 + give:1 + m][:rest]
            snap_mw[:rest] = snap_mw[give:m][:rest]
            snap_cw[:rest] = snap_cw[give:m][:rest]
            snaps[0] = rest
            sink_s += time.perf_counter() - ts

    def flush(upto: int, last: bool = False) -> None:
        """Hand the rows of samples base .. upto - 1 (and their snapshots) to the sinks."""
        nonlocal base, sink_s
        lo, base = base, upto  # handed over once, even if the sink raises
        if upto > lo:
            ts = time.perf_counter()
            try:
                sink(lo, rows[:upto - lo])
            finally:
                sink_s += time.perf_counter() - ts
        flush_snaps(upto, last)

    t0 = time.perf_counter()
    k = 0
    interrupted = None
    try:
        while k < n:
            if k - base >= window:
                flush(k)
            if k >= next_cmd:
                while todo and todo[0][0] <= k:
                    _, _, name, v = todo.pop(0)
                    _apply_command(ctrl, k, name, v, events, modeler)
                next_cmd = todo[0][0] if todo else n
            if per_sample or ctrl.packed is None:
                at = AT_PLANT
            else:
                # up to the next command, progress mark (sample k1 - 1) or MAX_BLOCK samples
                k1 = min(next_cmd, n, k + MAX_BLOCK, base + window)
                if weights_sink is not None and int(snaps[0]) + (k1 - k) // period + 2 > n_snap:
                    flush_snaps(k)  # room for the block's snapshots (a window holds its own)
                if progress is not None:
                    k1 = min(k1, -(-k // every) * every + 1)
                mA, cA = modeler.packed, ctrl.packed
                start = AT_PLANT
                while True:
                    k, at = run_block(pA, sup.quiet_ok, float(sup.code), dA,
                                      sA, mA, cA, ring, rows, base, k, k1, out, start, snaps,
                                      snap_mw, snap_cw)
                    # Python's part of sample k (the plant's, the modeler's), then sample k
                    # resumes compiled
                    if at == AT_MODELER_AFTER:
                        modeler_after(k)
                        start = AT_CTRL
                    elif at <= AT_PLANT_HALF:
                        plant_part(k, at)
                        start = AT_LDV
                    else:
                        break
            if at != AT_END:
                finish(k, at)
                k += 1
            if progress is not None and (k - 1) % every == 0:
                progress(k - 1, n)
    except KeyboardInterrupt as exc:
        if not keep_on_interrupt:
            raise
        interrupted = exc
    done = k if interrupted is not None else n  # sample k was under way: not kept
    if sink is not None:
        flush(done, last=True)
    # the guards' actions as the nodes publish them (nfodd_aic.guard records)
    events[T.AIC_CONTROLLER_GUARD] = [G.initial_record(ctrl.config.guard_enabled)] + [
        G.action_record(ev) for ev in ctrl.guard_events]
    events[T.AIC_MODEL_GUARD] = [G.initial_record(modeler.config.guard_enabled)] + [
        G.action_record(ev) for ev in modeler.guard_events]
    wall = time.perf_counter() - t0
    cols = rows[:done].T.copy() if sink is None else np.zeros((len(COLUMNS), 0))
    snap_k = snaps[1:1 + int(snaps[0])].astype(np.int64)
    if interrupted is not None:
        snap_k = snap_k[snap_k < done]
        events = {t: [ev for ev in evs if ev[0] < max(done, 1)] for t, evs in events.items()}
    elif progress is not None:
        progress(n, n)
    signals = {name: cols[i] for i, name in enumerate(COLUMNS)} if sink is None else {}
    weights = {}
    if snap_k.size:
        weights = {T.MODEL_WEIGHTS: (snap_k, snap_mw[:snap_k.size].copy()),
                   T.CONTROLLER_WEIGHTS: (snap_k.copy(), snap_cw[:snap_k.size].copy())}
    stats = {"plant": plant.stats(), "drive_limited_samples": ctrl.drive_limited_samples,
             "supervisor": plant.supervisor.stats(),
             # the AIC guards' actions: (sample, action, reason) (nfodd_aic.guard)
             "controller_guard_events": [tuple(ev) for ev in ctrl.guard_events],
             "modeler_guard_events": [tuple(ev) for ev in modeler.guard_events],
             # refused setpoint commands: (sample, value, reason), as the node logs them
             "refused_setpoints": events.pop("refused_setpoints", []),
             "sink_s": sink_s}
    return RunResult(scenario=scn, signals=signals, weights=weights, wall_s=wall, stats=stats,
                     events=events, interrupted=interrupted, samples=done)

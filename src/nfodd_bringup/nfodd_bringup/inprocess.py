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

    @property
    def n_samples(self) -> int:
        return len(next(iter(self.signals.values())))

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

_OVERRIDDEN = T.SUPERVISOR_DRIVE_OVERRIDDEN_CODE
_SLIDER_INVALID = T.LDV_SLIDER_INVALID
_UNIT = C.AIC_UNIT_NM


@njit
def run_block(pA, quiet_ok, sup_code, dA, sA, mA, cA, ring, rows, k0, k1, out, start, snaps,
              snap_mw, snap_cw):
    """
    Run samples k0 .. k1-1 of the loop compiled, in dataflow order; return (k, AT_* stage).

    Plant, sensors, modeler, controller through their compiled common samples; the drive of
    sample k is ``ring[k % L]`` (the pipeline of L drives) and the controller's drive for k + L
    replaces it. ``quiet_ok`` / ``sup_code``: the supervisor may take a quiet sample, its state
    code (both constant over the block: a sample that changes them is not a quiet one). Stops
    at the first sample a core declines or leaves to Python, with the values computed so far
    in ``out`` (HANDOFF), or at k1 (AT_END). ``start`` AT_LDV / AT_CTRL: sample k0 resumes at the
    sensors / the controller, on the values in ``out`` (Python did the plant's / the modeler's
    part of it). The modeler's
    weight snapshots go to the controller's queue and to the run's snapshot arrays (``snaps``:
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
        r = as_record(rows[k], _ROW)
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
                  per_sample: bool = False) -> RunResult:
    """
    Play a scenario without ROS; deterministic for the scenario's seed.

    ``commands``: run-time changes (:data:`Command`), e.g. ``[(12000, "setpoint_nm", 1200.0)]``.
    ``keep_on_interrupt``: a KeyboardInterrupt (SIGINT, or the CLI's SIGTERM / SIGHUP handler
    raising ``graph.RunStopped``) stops the loop and the result holds the samples completed so
    far and the exception in ``interrupted``, so the caller can still write the bag (otherwise
    it propagates). ``per_sample``: every sample through the cores' ``step`` methods, as the
    nodes run them, instead of the compiled block loop (the same numbers; tests compare them).
    """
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
    rows = np.empty((n, len(COLUMNS)))  # one row per sample (a contiguous write)
    # the modeler's weight snapshots (one every copy period) and C_hat's at the same samples
    n_snap = n // modeler.config.copy_period_samples + 1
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
        rows[k] = (d, z, h, idx, dm, sm, sm - dm, u, cmd, es, e, code, v)

    t0 = time.perf_counter()
    k = 0
    interrupted = None
    try:
        while k < n:
            if k >= next_cmd:
                while todo and todo[0][0] <= k:
                    _, _, name, v = todo.pop(0)
                    _apply_command(ctrl, k, name, v, events, modeler)
                next_cmd = todo[0][0] if todo else n
            if per_sample or ctrl.packed is None:
                at = AT_PLANT
            else:
                # up to the next command, progress mark (sample k1 - 1) or MAX_BLOCK samples
                k1 = min(next_cmd, n, k + MAX_BLOCK)
                if progress is not None:
                    k1 = min(k1, -(-k // every) * every + 1)
                mA, cA = modeler.packed, ctrl.packed
                start = AT_PLANT
                while True:
                    k, at = run_block(pA, sup.quiet_ok, float(sup.code), dA,
                                      sA, mA, cA, ring, rows, k, k1, out, start, snaps, snap_mw,
                                      snap_cw)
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
    # the guards' actions as the nodes publish them (nfodd_aic.guard records)
    events[T.AIC_CONTROLLER_GUARD] = [G.initial_record(ctrl.config.guard_enabled)] + [
        G.action_record(ev) for ev in ctrl.guard_events]
    events[T.AIC_MODEL_GUARD] = [G.initial_record(modeler.config.guard_enabled)] + [
        G.action_record(ev) for ev in modeler.guard_events]
    wall = time.perf_counter() - t0
    cols = rows[:done].T.copy()
    snap_k = snaps[1:1 + int(snaps[0])].astype(np.int64)
    if interrupted is not None:
        snap_k = snap_k[snap_k < done]
        events = {t: [ev for ev in evs if ev[0] < max(done, 1)] for t, evs in events.items()}
    elif progress is not None:
        progress(n, n)
    signals = {name: cols[i] for i, name in enumerate(COLUMNS)}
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
             "refused_setpoints": events.pop("refused_setpoints", [])}
    return RunResult(scenario=scn, signals=signals, weights=weights, wall_s=wall, stats=stats,
                     events=events, interrupted=interrupted)

"""
In-process runner: the four cores wired by function calls.

They run in the dataflow order of docs/architecture.md. The node graph runs the same objects in
separate processes and must give the same samples; this is the reference it is tested against.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence, Tuple

import numpy as np

from nfodd_aic import guard as G
from nfodd_aic.controller import ControllerConfig, InverseController
from nfodd_aic.modeler import AdaptiveModeler, ModelerConfig
from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.params import from_mapping
from nfodd_plant_sim.plant import PlantSim, plant_config_from_mapping
from nfodd_sensors.ldv import DualLdv, dual_ldv_config_from_mapping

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


def _apply_command(ctrl: InverseController, k: int, name: str, value, events: dict,
                   modeler: AdaptiveModeler) -> None:
    """Apply one command as the nodes do: refused setpoints leave no event."""
    if name == "setpoint_nm":
        if ctrl.set_setpoint(value)[0]:
            events[T.ACCEPTED_SETPOINT].append((k, float(ctrl.setpoint_nm), "schedule"))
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
                  commands: Sequence[Command] = (), keep_on_interrupt: bool = False) -> RunResult:
    """
    Play a scenario without ROS; deterministic for the scenario's seed.

    ``commands``: run-time changes (:data:`Command`), e.g. ``[(12000, "setpoint_nm", 1200.0)]``.
    ``keep_on_interrupt``: a KeyboardInterrupt (SIGINT, or the CLI's SIGTERM / SIGHUP handler
    raising ``graph.RunStopped``) stops the loop and the result holds the samples completed so
    far and the exception in ``interrupted``, so the caller can still write the bag (otherwise
    it propagates).
    """
    plant, ldv, modeler, ctrl = build_stages(scn)
    n = C.samples(scn.duration_s)
    events = {T.ACCEPTED_SETPOINT: [(0, float(ctrl.setpoint_nm), "initial")],
              T.CONTROL_ENABLED: [(0, bool(ctrl.control_enabled), "initial")]}
    todo = sorted(((int(k), i, name, v) for i, (k, name, v) in enumerate(commands)),
                  key=lambda c: (c[0], c[1]))
    next_cmd = todo[0][0] if todo else n
    rows = np.empty((n, len(COLUMNS)))  # one row per sample (a contiguous write)
    model_w: list = []
    ctrl_w: list = []
    drives = deque(ctrl.initial_drives())
    every = max(1, n // 100)
    plant_step, ldv_step, model_step, ctrl_step = plant.step, ldv.step, modeler.step, ctrl.step
    pop_snapshot = modeler.pop_snapshot
    slider_invalid, overridden = T.LDV_SLIDER_INVALID, T.SUPERVISOR_DRIVE_OVERRIDDEN_CODE
    t0 = time.perf_counter()
    k = 0
    interrupted = None
    try:
        for k in range(n):
            if k >= next_cmd:
                while todo and todo[0][0] <= k:
                    _, _, name, v = todo.pop(0)
                    _apply_command(ctrl, k, name, v, events, modeler)
                next_cmd = todo[0][0] if todo else n
            u = drives.popleft()
            s = plant_step(u)
            dm, sm, fhm = ldv_step(s.disk_nm, s.slider_nm)
            v = ldv.last_validity
            over = s.supervisor_state >= overridden
            e = model_step(u, sm, not v & slider_invalid, over)
            snap = pop_snapshot()
            if snap is not None:
                ctrl.queue_model_weights(*snap)
                model_w.append(snap)
                ctrl_w.append((k, ctrl.weights.copy()))
            drive, cmd, es, _ = ctrl_step(k, dm, sm, s.spindle_index, v, over)
            drives.append(drive)
            rows[k] = (s.disk_nm, s.slider_nm, s.flying_height_nm, s.spindle_index,
                       dm, sm, fhm, u, cmd, es, e, s.supervisor_state, v)
            if progress is not None and k % every == 0:
                progress(k, n)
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
    if interrupted is not None:
        model_w = [s for s in model_w if s[0] < done]
        ctrl_w = ctrl_w[:len(model_w)]
        events = {t: [ev for ev in evs if ev[0] < max(done, 1)] for t, evs in events.items()}
    elif progress is not None:
        progress(n, n)
    signals = {name: cols[i] for i, name in enumerate(COLUMNS)}
    weights = {}
    for topic, snaps in ((T.MODEL_WEIGHTS, model_w), (T.CONTROLLER_WEIGHTS, ctrl_w)):
        if snaps:
            weights[topic] = (np.array([s[0] for s in snaps]), np.array([s[1] for s in snaps]))
    stats = {"plant": plant.stats(), "drive_limited_samples": ctrl.drive_limited_samples,
             "supervisor": plant.supervisor.stats(),
             # the AIC guards' actions: (sample, action, reason) (nfodd_aic.guard)
             "controller_guard_events": [tuple(ev) for ev in ctrl.guard_events],
             "modeler_guard_events": [tuple(ev) for ev in modeler.guard_events]}
    return RunResult(scenario=scn, signals=signals, weights=weights, wall_s=wall, stats=stats,
                     events=events, interrupted=interrupted)

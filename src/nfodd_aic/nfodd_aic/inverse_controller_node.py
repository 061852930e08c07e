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
``inverse_controller``: the adaptive inverse controller C_hat (InverseController) as a node.

It first publishes the L initial drives (``initial_drives()``); then sample k is processed as
soon as the measured disk, slider (LDV), their validity, the spindle index and the plant
supervisor's state of sample k arrived and every
model snapshot the controller's model copy needs by sample k (sample_index +
MODEL_COPY_LATENCY_SAMPLES <= k) was received, so the result does not depend on timing. The
m-th message on /nfodd/pzt/drive is the drive of sample m.

Inputs: /nfodd/flying_height_setpoint (std_msgs/Float64, nm), service /nfodd/set_flying_height
(nfodd_interfaces/SetFlyingHeight), parameter ``setpoint_nm`` at run time; start/stop
identification (std_srvs/Trigger), enable control (std_srvs/SetBool), reset controller
(std_srvs/Trigger: the drive ramps from where it is, never steps). The divergence guard's
actions are logged with their reasons and published on /nfodd/aic/controller_guard
(nfodd_interfaces/GuardEvent, latched, recorded: a ``disable`` is what makes a run degraded);
its state is in the diagnostics. Bad setpoints (NaN,
inf, out of range) are refused with a warning and the
previous setpoint stays.

Outputs besides the per-sample ones: the accepted setpoint (/nfodd/aic/setpoint,
nfodd_interfaces/Setpoint) and the control_enabled state (/nfodd/aic/control_enabled,
nfodd_interfaces/ControlEnabled), each once at the start and once per accepted change with the
first sample it applies to (latched: a late recorder gets them); and the live status
(/nfodd/status, nfodd_interfaces/Status) at ~10 Hz wall clock from a timer, its per-sample part
four stores in :class:`~nfodd_aic.status.LiveStatus`.
"""

from __future__ import annotations

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from std_msgs.msg import Float64
from std_srvs.srv import SetBool, Trigger

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.cdr import encode_float64
from nfodd_common.params import ConfigError, describe, from_mapping
from nfodd_interfaces.msg import ControlEnabled, FilterWeights, Setpoint, Status
from nfodd_interfaces.srv import SetFlyingHeight
from nfodd_ros.events import GuardEvents, weights_msg
from nfodd_ros.parameters import declare_params, read_params
from nfodd_ros.qos import (LATCHED_EVENT_QOS, MODEL_COPY_QOS, SETPOINT_QOS, STATUS_QOS,
                           WEIGHTS_QOS)
from nfodd_ros.runner import main_for
from nfodd_ros.sample_node import SampleNode
from nfodd_ros.watch import steady_timer

from . import guard as G
from .controller import ControllerConfig, InverseController
from .status import LiveStatus, status_phase

PERIOD = C.MODEL_COPY_PERIOD_SAMPLES
LATENCY = C.MODEL_COPY_LATENCY_SAMPLES


def snapshots_needed(k: int) -> int:
    """How many model snapshots (due at s with (s+1) % PERIOD == 0) have s + LATENCY <= k."""
    return max(0, (k - LATENCY + 1) // PERIOD)


class InverseControllerNode(SampleNode):
    """Measured disk, slider and spindle index in; drive, command and system error out."""

    def __init__(self, **kw):
        super().__init__("inverse_controller",
                         inputs=(T.LDV_DISK_NM, T.LDV_SLIDER_NM, T.SPINDLE_INDEX,
                                 T.LDV_VALIDITY, T.PLANT_SUPERVISOR_STATE),
                         outputs=(T.PZT_DRIVE, T.AIC_COMMAND_NM, T.AIC_SYSTEM_ERROR_NM), **kw)
        names = declare_params(self, describe(ControllerConfig))
        cfg = from_mapping(ControllerConfig, read_params(self, names))
        try:
            self.ctrl = InverseController(cfg, seed=self.seed + C.SEED_OFFSET_CONTROLLER)
        except ValueError as exc:
            raise ConfigError(f"inverse_controller: {exc}") from None
        #: model snapshots received
        self.snapshots = 0
        #: a live session: the first sample of this epoch (older snapshots are not queued)
        self._epoch_k = 0
        #: the guard's actions: logged, and published on /nfodd/aic/controller_guard
        self.guard_events = GuardEvents(self, T.AIC_CONTROLLER_GUARD,
                                        G.initial_record(cfg.guard_enabled), G.action_record)
        self.limit = self.samples_allowed()
        #: setpoint_schedule: the changes still to come, and the first one's sample
        self._schedule = list(self.ctrl.setpoint_schedule)
        self._next_scheduled = self._schedule[0][0] if self._schedule else -1
        #: True while the node itself writes ``setpoint_nm`` (not a user request)
        self._syncing = False
        self._w_pub = self.create_publisher(FilterWeights, T.CONTROLLER_WEIGHTS, WEIGHTS_QOS)
        self.gate.add(T.CONTROLLER_WEIGHTS, self._w_pub)
        self.create_subscription(FilterWeights, T.MODEL_WEIGHTS, self._on_weights, WEIGHTS_QOS)
        self._copy_pub = self.create_publisher(FilterWeights, T.MODEL_COPY, MODEL_COPY_QOS)
        self.create_subscription(Float64, T.FLYING_HEIGHT_SETPOINT, self._on_setpoint_topic,
                                 SETPOINT_QOS)
        self.create_service(SetFlyingHeight, T.SET_FLYING_HEIGHT, self._on_set_srv)
        self.create_service(Trigger, T.START_IDENTIFICATION, self._on_start_ident)
        self.create_service(Trigger, T.STOP_IDENTIFICATION, self._on_stop_ident)
        self.create_service(SetBool, T.ENABLE_CONTROL, self._on_enable)
        self.create_service(Trigger, T.RESET_CONTROLLER, self._on_reset)
        self.add_on_set_parameters_callback(self._on_params)
        # accepted setpoint and control_enabled: their state at sample 0, then every change
        self._sp_pub = self.create_publisher(Setpoint, T.ACCEPTED_SETPOINT, LATCHED_EVENT_QOS)
        self._ce_pub = self.create_publisher(ControlEnabled, T.CONTROL_ENABLED, LATCHED_EVENT_QOS)
        self._publish_setpoint("initial")
        self._publish_control_enabled("initial")
        self.live = LiveStatus(model_taps=C.MODEL_TAPS,
                               drive_latency_samples=cfg.drive_latency_samples)
        self._status_pub = self.create_publisher(Status, T.STATUS, STATUS_QOS)
        self._status_timer = steady_timer(self, 1.0 / T.STATUS_RATE_HZ, self._publish_status)

    # ------------------------------------------------------------------ dataflow
    def on_start(self) -> None:
        # the pipeline's initial content: drives of samples 0 .. L-1
        drive = self.sample_pubs[T.PZT_DRIVE]
        for u in self.ctrl.initial_drives():
            drive.publish(encode_float64(u))

    def on_resume(self, sample: int) -> None:
        # a live session resumes at ``sample`` (a multiple of the copy period) after the head
        # was parked and reloaded: every snapshot due before it counts as had (the model copy
        # in use goes on: the plant did not change), the modeler's next one is tagged
        # sample + PERIOD - 1; C_hat and its guard go on; on_start then refills the drive
        # pipeline
        # (a restarted controller: C_hat starts from zero on the modeler's next snapshot). The
        # model copy goes on /nfodd/aic/model_copy for a restarted modeler (zero: none)
        restarted = self.ctrl.k < 0
        self.ctrl.resume(sample)
        self._epoch_k = sample
        self.snapshots = sample // PERIOD
        self.limit = self.samples_allowed()
        self._copy_pub.publish(weights_msg(sample, self.ctrl.model_copy))
        if restarted:
            # its first model copy is the modeler's first snapshot of this epoch; the latched
            # ones of the session so far were dropped (_on_weights)
            self.get_logger().info(
                f"resume at sample {sample}: C_hat starts from zero on the modeler's model (its "
                f"snapshot of sample {sample + PERIOD - 1}); setpoint "
                f"{self.ctrl.setpoint_nm:g} nm")
        else:
            self.get_logger().info(f"resume at sample {sample}: C_hat and its model copy go on, "
                                   "its guard watches again as from a switch-on")

    def step(self, disk_nm: float, slider_nm: float, index: float, validity: float,
             supervisor: float):
        k = self.k
        if k == self._next_scheduled:
            self._apply_scheduled(k)
        if (k + 1) % PERIOD == 0:
            self._w_pub.publish(weights_msg(k, self.ctrl.weights))
        # (drive, command, system error, phase): the first three are the outputs
        out = self.ctrl.step(k, disk_nm, slider_nm, index, int(validity),
                             supervisor >= T.SUPERVISOR_DRIVE_OVERRIDDEN_CODE)
        self.live.push(k, disk_nm, slider_nm, not validity, out[0])
        if len(self.ctrl.guard_events) > self.guard_events.count:
            self.guard_events.update(self.ctrl.guard_events)
        return out

    def _apply_scheduled(self, k: int) -> None:
        """Apply the setpoint_schedule entries of sample k (before the sample, as a call)."""
        while self._schedule and self._schedule[0][0] <= k:
            _, v = self._schedule.pop(0)
            if self._apply_setpoint(v, "setpoint_schedule", "schedule")[0]:
                self._sync_param()
        self._next_scheduled = self._schedule[0][0] if self._schedule else -1

    def samples_allowed(self) -> int:
        """Return the index below which every sample has the model snapshots it needs."""
        # sample k needs the snapshots due by k - LATENCY: (k - LATENCY + 1) // PERIOD of them
        return min(self.n_total, (self.snapshots + 1) * PERIOD + LATENCY - 1)

    def stall_extra(self):
        if self.snapshots < snapshots_needed(self.k):
            return [f"{T.MODEL_WEIGHTS} (snapshot {self.snapshots})"]
        return []

    def _on_weights(self, msg) -> None:
        k = int(msg.sample_index)
        if self.awaiting_resume or not self.input_subs:
            # not joined yet, or rejoining: a restarted controller gets the latched snapshots
            # of the session so far (the last 100) with the subscription, of samples that are
            # gone; taken in turn, an early session's falling norms froze it as collapsed
            # copies. (A first start gets none before it joins: the modeler needs its drives.)
            return
        if k < self._epoch_k:
            return  # of an earlier epoch (its samples are gone)
        self.ctrl.queue_model_weights(k, np.asarray(msg.weights, dtype=float))
        self.snapshots += 1
        self.limit = self.samples_allowed()
        self.process_ready()

    # ------------------------------------------------------------------ status
    def status_phase(self) -> str:
        """Return the phase /nfodd/status and /diagnostics show (one mapping for both)."""
        c = self.ctrl
        phase = c.phase(self.k + c.config.drive_latency_samples) if self.k else "start"
        return status_phase(phase, c.guard.state == G.OFF)

    def diag_values(self) -> dict:
        c = self.ctrl
        forced = c.identification_forced
        last = c.guard_events[-1] if c.guard_events else None
        return {"phase": self.status_phase(), "setpoint_nm": f"{c.setpoint_nm:g}",
                "control_enabled": "true" if c.control_enabled else "false",
                "identification_forced": ("schedule" if forced is None
                                          else "on" if forced else "off"),
                "snapshots": self.snapshots,
                "system_error_nm": f"{c.last_system_error_nm:.3f}",
                "drive_limited_samples": c.drive_limited_samples,
                "guard_state": c.guard.state, "guard_events": len(c.guard_events),
                "guard_last": f"{last.action} at sample {last.sample}" if last else "none"}

    def _publish_status(self) -> None:
        """Publish /nfodd/status (timer, ~10 Hz): the last revolution's numbers, the phase."""
        if not self.started:
            return
        c = self.ctrl
        s = self.live.summary(c.model_copy)
        m = Status()
        m.sample_index = int(s["sample_index"])
        m.time_s = m.sample_index * C.SAMPLE_PERIOD_S
        m.flying_height_mean_nm = s["flying_height_mean_nm"]
        m.flying_height_pp_nm = s["flying_height_pp_nm"]
        m.setpoint_nm = float(c.setpoint_nm)
        m.phase = self.status_phase()
        m.control_enabled = bool(c.control_enabled)
        m.guard_state = str(c.guard.state)
        m.model_error_rms_nm = s["model_error_rms_nm"]
        self._status_pub.publish(m)

    # ------------------------------------------------------------------ setpoints and services
    def _publish_setpoint(self, source: str) -> None:
        m = Setpoint()
        m.sample_index = int(self.k)
        m.setpoint_nm = float(self.ctrl.setpoint_nm)
        m.source = source
        self._sp_pub.publish(m)

    def _publish_control_enabled(self, source: str) -> None:
        m = ControlEnabled()
        m.sample_index = int(self.k)
        m.enabled = bool(self.ctrl.control_enabled)
        m.source = source
        self._ce_pub.publish(m)

    def _apply_control_enabled(self, enabled: bool, source: str) -> None:
        """Apply control_enabled from ``source``: log every change and publish it."""
        enabled, old = bool(enabled), bool(self.ctrl.control_enabled)
        if enabled != old:
            self.ctrl.control_enabled = enabled
            self._publish_control_enabled(source.split(" ", 1)[0])
            self.get_logger().info(f"{source}: control_enabled {str(old).lower()} -> "
                                   f"{str(enabled).lower()} from sample {self.k}")
        else:
            self.get_logger().info(f"{source}: control_enabled stays {str(enabled).lower()}")

    def _set_control_enabled(self, enabled: bool, source: str) -> None:
        """Apply control_enabled and mirror it in the parameter of the same name."""
        self._apply_control_enabled(enabled, source)
        if self.get_parameter("control_enabled").value != bool(enabled):
            self._syncing = True
            try:
                self.set_parameters([Parameter("control_enabled", Parameter.Type.BOOL,
                                               bool(enabled))])
            finally:
                self._syncing = False

    def _apply_setpoint(self, value, source: str, kind: str) -> tuple[bool, str]:
        ok, msg = self.ctrl.set_setpoint(value)
        if ok:
            self.get_logger().info(f"{source}: {msg} (from sample {self.k})")
            self._publish_setpoint(kind)
        else:
            self.get_logger().warning(f"{source}: refused: {msg}; setpoint stays "
                                      f"{self.ctrl.setpoint_nm:g} nm")
        return ok, msg

    def _sync_param(self) -> None:
        v = float(self.ctrl.setpoint_nm)
        if self.get_parameter("setpoint_nm").value != v:
            self._syncing = True
            try:
                self.set_parameters([Parameter("setpoint_nm", Parameter.Type.DOUBLE, v)])
            finally:
                self._syncing = False

    def _on_setpoint_topic(self, msg) -> None:
        ok, _ = self._apply_setpoint(msg.data, f"setpoint on {T.FLYING_HEIGHT_SETPOINT}",
                                     "topic")
        if ok:
            self._sync_param()

    def _on_set_srv(self, request, response):
        try:
            ok, msg = self._apply_setpoint(request.height_nm, f"service {T.SET_FLYING_HEIGHT}",
                                           "service")
        except Exception as exc:  # noqa: BLE001  never crash on a request
            ok, msg = False, f"error: {exc}"
        if ok:
            self._sync_param()
        response.accepted = bool(ok)
        response.message = msg
        response.setpoint_nm = float(self.ctrl.setpoint_nm)
        return response

    def _on_params(self, params):
        if self._syncing:
            return SetParametersResult(successful=True)
        for p in params:
            if p.name == "setpoint_nm":
                v = p.value
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    msg = f"setpoint {v!r} is not a number"
                    self.get_logger().warning(f"parameter setpoint_nm: refused: {msg}")
                    return SetParametersResult(successful=False, reason=msg)
                ok, msg = self._apply_setpoint(v, "parameter setpoint_nm", "parameter")
                if not ok:
                    return SetParametersResult(successful=False, reason=msg)
            elif p.name == "control_enabled" and isinstance(p.value, bool):
                self._apply_control_enabled(p.value, "parameter control_enabled")
        return SetParametersResult(successful=True)

    def _on_start_ident(self, request, response):
        self.ctrl.identification_forced = True
        self.get_logger().info(f"identification forced on from sample {self.k}")
        response.success, response.message = True, f"training signal on from sample {self.k}"
        return response

    def _on_stop_ident(self, request, response):
        self.ctrl.identification_forced = None
        self.get_logger().info(f"identification back to the schedule from sample {self.k}")
        response.success = True
        response.message = f"training signal follows the schedule from sample {self.k}"
        return response

    def _on_enable(self, request, response):
        self._set_control_enabled(bool(request.data), f"service {T.ENABLE_CONTROL}")
        what = f"control {'enabled' if request.data else 'disabled'} at sample {self.k}"
        if request.data and self.ctrl.guard.state == G.OFF:
            what += (f"; the divergence guard keeps the AIC off: call {T.RESET_CONTROLLER} "
                     "to start it over")
        response.success = True
        response.message = what
        return response

    def _on_reset(self, request, response):
        self.ctrl.reset_controller()
        self.get_logger().info(f"controller reset at sample {self.k} (drive ramps from "
                               f"{self.ctrl.last_drive_nm:g} nm, guard re-armed)")
        response.success = True
        response.message = f"controller weights reset at sample {self.k}; the drive ramps"
        if not self.ctrl.control_enabled:
            response.message += f"; control is disabled: call {T.ENABLE_CONTROL} to drive"
        return response


def main(args=None) -> None:
    main_for(InverseControllerNode, "inverse_controller")


if __name__ == "__main__":
    main()

"""``inverse_controller``: the adaptive inverse controller C_hat (InverseController) as a ROS 2 node.

It first publishes the L initial drives (``initial_drives()``); then sample k is processed as
soon as the measured disk, slider (LDV) and the spindle index of sample k arrived and every
model snapshot the controller's model copy needs by sample k (sample_index +
MODEL_COPY_LATENCY_SAMPLES <= k) was received, so the result does not depend on timing. The
m-th message on /nfodd/pzt/drive is the drive of sample m.

Inputs: /nfodd/flying_height_setpoint (std_msgs/Float64, nm), service /nfodd/set_flying_height
(nfodd_interfaces/SetFlyingHeight), parameter ``setpoint_nm`` at run time; start/stop
identification (std_srvs/Trigger), enable control (std_srvs/SetBool), reset controller
(std_srvs/Trigger). Bad setpoints (NaN, inf, out of range) are refused with a warning and the
previous setpoint stays.
"""

from __future__ import annotations


from nfodd_common import constants as C
from nfodd_common import ros_node_utils as U
from nfodd_common import topics as T
from nfodd_common.params import describe, from_mapping

from .adaptive_modeler_node import weights_msg
from .controller import ControllerConfig, InverseController

PERIOD = C.MODEL_COPY_PERIOD_SAMPLES
LATENCY = C.MODEL_COPY_LATENCY_SAMPLES


def snapshots_needed(k: int) -> int:
    """How many model snapshots (due at s with (s+1) % PERIOD == 0) have s + LATENCY <= k."""
    return max(0, (k - LATENCY + 1) // PERIOD)


class InverseControllerNode(U.Node):
    def __init__(self, **kw):
        super().__init__("inverse_controller", namespace=T.NAMESPACE, **kw)
        from nfodd_interfaces.msg import FilterWeights
        from nfodd_interfaces.srv import SetFlyingHeight
        from std_msgs.msg import Float64
        from std_srvs.srv import SetBool, Trigger
        run = U.declare_run_params(self)
        names = U.declare_params(self, describe(ControllerConfig))
        cfg = from_mapping(ControllerConfig, U.read_params(self, names))
        try:
            self.ctrl = InverseController(cfg, seed=int(run["seed"]) + C.SEED_OFFSET_CONTROLLER)
        except ValueError as exc:
            raise U.ConfigError(f"inverse_controller: {exc}") from None
        self.n_total = C.samples(run["duration_s"])
        self.k = 0
        self.snapshots = 0
        self.started = False
        self._disk = U.deque()
        self._slider = U.deque()
        self._index = U.deque()
        self._pubs = {t: self.create_publisher(Float64, t, U.SAMPLE_QOS)
                      for t in (T.PZT_DRIVE, T.AIC_COMMAND_NM, T.AIC_SYSTEM_ERROR_NM)}
        self._w_pub = self.create_publisher(FilterWeights, T.CONTROLLER_WEIGHTS, U.WEIGHTS_QOS)
        self._p_drive = self._pubs[T.PZT_DRIVE].publish
        self._p_cmd = self._pubs[T.AIC_COMMAND_NM].publish
        self._p_es = self._pubs[T.AIC_SYSTEM_ERROR_NM].publish
        self.gate = U.SubscriberGate(self, {**self._pubs, T.CONTROLLER_WEIGHTS: self._w_pub},
                                     bool(run["require_recorder"]))
        self.create_subscription(Float64, T.LDV_DISK_NM, self._on_disk, U.SAMPLE_QOS, raw=True)
        self.create_subscription(Float64, T.LDV_SLIDER_NM, self._on_slider, U.SAMPLE_QOS, raw=True)
        self.create_subscription(Float64, T.SPINDLE_INDEX, self._on_index, U.SAMPLE_QOS, raw=True)
        self.create_subscription(FilterWeights, T.MODEL_WEIGHTS, self._on_weights, U.WEIGHTS_QOS)
        self.create_subscription(Float64, T.FLYING_HEIGHT_SETPOINT, self._on_setpoint_topic, U.SETPOINT_QOS)
        self.create_service(SetFlyingHeight, T.SET_FLYING_HEIGHT, self._on_set_srv)
        self.create_service(Trigger, T.START_IDENTIFICATION, self._on_start_ident)
        self.create_service(Trigger, T.STOP_IDENTIFICATION, self._on_stop_ident)
        self.create_service(SetBool, T.ENABLE_CONTROL, self._on_enable)
        self.create_service(Trigger, T.RESET_CONTROLLER, self._on_reset)
        self.add_on_set_parameters_callback(self._on_params)
        self.stall = U.StallWatch(self, {T.LDV_DISK_NM: self._disk, T.LDV_SLIDER_NM: self._slider,
                                         T.SPINDLE_INDEX: self._index})
        self._tick = U.steady_timer(self, 0.25, self._on_tick)
        self.diag = U.Diagnostics(self, lambda: self.k, self.state, self._diag_values)

    # ------------------------------------------------------------------ status
    def state(self) -> str:
        if not self.gate.open:
            return "waiting for subscribers"
        return "done" if self.k >= self.n_total else "running"

    def _diag_values(self) -> dict:
        c = self.ctrl
        return {"phase": c.phase(self.k + c.config.drive_latency_samples) if self.k else "start",
                "setpoint_nm": c.setpoint_nm, "control_enabled": c.control_enabled,
                "identification_forced": c.identification_forced, "snapshots": self.snapshots,
                "system_error_nm": f"{c.last_system_error_nm:.3f}",
                "drive_limited_samples": c.drive_limited_samples}

    # ------------------------------------------------------------------ setpoints and services
    def _apply_setpoint(self, value, source: str) -> tuple[bool, str]:
        ok, msg = self.ctrl.set_setpoint(value)
        if ok:
            self.get_logger().info(f"{source}: {msg} (from sample {self.k})")
        else:
            self.get_logger().warning(f"{source}: refused: {msg}; setpoint stays "
                                      f"{self.ctrl.setpoint_nm:g} nm")
        return ok, msg

    def _sync_param(self) -> None:
        from rclpy.parameter import Parameter
        v = float(self.ctrl.setpoint_nm)
        if self.get_parameter("setpoint_nm").value != v:
            self._syncing = True
            try:
                self.set_parameters([Parameter("setpoint_nm", Parameter.Type.DOUBLE, v)])
            finally:
                self._syncing = False

    def _on_setpoint_topic(self, msg) -> None:
        ok, _ = self._apply_setpoint(msg.data, f"setpoint on {T.FLYING_HEIGHT_SETPOINT}")
        if ok:
            self._sync_param()

    def _on_set_srv(self, request, response):
        try:
            ok, msg = self._apply_setpoint(request.height_nm, f"service {T.SET_FLYING_HEIGHT}")
        except Exception as exc:  # noqa: BLE001  never crash on a request
            ok, msg = False, f"error: {exc}"
        if ok:
            self._sync_param()
        response.accepted = bool(ok)
        response.message = msg
        response.setpoint_nm = float(self.ctrl.setpoint_nm)
        return response

    def _on_params(self, params):
        from rcl_interfaces.msg import SetParametersResult
        if getattr(self, "_syncing", False):
            return SetParametersResult(successful=True)
        for p in params:
            if p.name == "setpoint_nm":
                v = p.value
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    msg = f"setpoint {v!r} is not a number"
                    self.get_logger().warning(f"parameter setpoint_nm: refused: {msg}")
                    return SetParametersResult(successful=False, reason=msg)
                ok, msg = self._apply_setpoint(v, "parameter setpoint_nm")
                if not ok:
                    return SetParametersResult(successful=False, reason=msg)
            elif p.name == "control_enabled" and isinstance(p.value, bool):
                self.ctrl.control_enabled = p.value
        return SetParametersResult(successful=True)

    def _on_start_ident(self, request, response):
        self.ctrl.identification_forced = True
        self.get_logger().info(f"identification forced on from sample {self.k}")
        response.success, response.message = True, f"training signal on from sample {self.k}"
        return response

    def _on_stop_ident(self, request, response):
        self.ctrl.identification_forced = None
        self.get_logger().info(f"identification back to the schedule from sample {self.k}")
        response.success, response.message = True, f"training signal follows the schedule from sample {self.k}"
        return response

    def _on_enable(self, request, response):
        self.ctrl.control_enabled = bool(request.data)
        self.get_logger().info(f"control {'enabled' if request.data else 'disabled'} at sample {self.k}")
        response.success = True
        response.message = f"control {'enabled' if request.data else 'disabled'} at sample {self.k}"
        return response

    def _on_reset(self, request, response):
        self.ctrl.reset_controller()
        self.get_logger().info(f"controller reset at sample {self.k}")
        response.success, response.message = True, f"controller weights reset at sample {self.k}"
        return response

    # ------------------------------------------------------------------ dataflow
    def _on_weights(self, msg) -> None:
        import numpy as np
        self.ctrl.queue_model_weights(int(msg.sample_index), np.asarray(msg.weights, dtype=float))
        self.snapshots += 1
        self._run()

    def _on_disk(self, data) -> None:
        self._disk.append(U.float64_from_cdr(data))
        self._run()

    def _on_slider(self, data) -> None:
        self._slider.append(U.float64_from_cdr(data))
        self._run()

    def _on_index(self, data) -> None:
        self._index.append(U.float64_from_cdr(data))
        self._run()

    def _on_tick(self) -> None:
        if not self.gate.ready():
            return
        self._run()
        extra = ([f"{T.MODEL_WEIGHTS} (snapshot {self.snapshots})"]
                 if self.snapshots < snapshots_needed(self.k) else [])
        self.stall(self.k, self.n_total, extra)

    def _run(self) -> None:
        if not self.started:
            if not self.gate.check():
                return
            self.started = True
            for u in self.ctrl.initial_drives():
                self._p_drive(U.float64_cdr(u))
        dq, sq, iq = self._disk, self._slider, self._index
        step = self.ctrl.step
        pack, hdr = U._F64.pack, U._CDR_LE
        p_drive, p_cmd, p_es = self._p_drive, self._p_cmd, self._p_es
        k = self.k
        while dq and sq and iq:
            if (k - LATENCY + 1) // PERIOD > self.snapshots:
                break  # wait for the model snapshot this sample's model copy needs
            if (k + 1) % PERIOD == 0:
                self._w_pub.publish(weights_msg(k, self.ctrl.weights))
            drive, cmd, es, _ = step(k, dq.popleft(), sq.popleft(), iq.popleft())
            p_drive(pack(hdr, drive))
            p_cmd(pack(hdr, cmd))
            p_es(pack(hdr, es))
            k += 1
            self.k = k
        self.k = k


def main(args=None) -> None:
    U.main_for(InverseControllerNode, "inverse_controller")


if __name__ == "__main__":
    main()

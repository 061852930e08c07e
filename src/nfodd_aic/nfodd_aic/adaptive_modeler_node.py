"""``adaptive_modeler``: the adaptive plant model P_hat (AdaptiveModeler) as a ROS 2 node.

Sample k is processed as soon as drive(k) (/nfodd/pzt/drive) and the measured slider of
sample k (/nfodd/ldv/slider_displacement_nm) arrived. Publishes the modelling error per sample
and, every ``copy_period_samples``, a weight snapshot (nfodd_interfaces/FilterWeights,
sample_index = the snapshot's sample, header.stamp = its simulated time).
Service /nfodd/aic/reset_model (std_srvs/Trigger) forgets the model.
"""

from __future__ import annotations


from nfodd_common import constants as C
from nfodd_common import ros_node_utils as U
from nfodd_common import topics as T
from nfodd_common.params import describe, from_mapping

from .modeler import AdaptiveModeler, ModelerConfig



def weights_msg(sample_index: int, weights):
    from nfodd_interfaces.msg import FilterWeights
    m = FilterWeights()
    ns = int(sample_index) * C.SAMPLE_PERIOD_NS
    m.header.stamp.sec = ns // 1_000_000_000
    m.header.stamp.nanosec = ns % 1_000_000_000
    m.sample_index = int(sample_index)
    m.weights = [float(x) for x in weights]
    return m


class AdaptiveModelerNode(U.Node):
    def __init__(self, **kw):
        super().__init__("adaptive_modeler", namespace=T.NAMESPACE, **kw)
        from nfodd_interfaces.msg import FilterWeights
        from std_msgs.msg import Float64
        from std_srvs.srv import Trigger
        run = U.declare_run_params(self)
        names = U.declare_params(self, describe(ModelerConfig))
        self.modeler = AdaptiveModeler(from_mapping(ModelerConfig, U.read_params(self, names)))
        self.n_total = C.samples(run["duration_s"])
        self.k = 0
        self.snapshots = 0
        self._drive = U.deque()
        self._slider = U.deque()
        self._err_pub = self.create_publisher(Float64, T.AIC_MODEL_ERROR_NM, U.SAMPLE_QOS)
        self._w_pub = self.create_publisher(FilterWeights, T.MODEL_WEIGHTS, U.WEIGHTS_QOS)
        self.gate = U.SubscriberGate(self, {T.AIC_MODEL_ERROR_NM: self._err_pub, T.MODEL_WEIGHTS: self._w_pub},
                                     bool(run["require_recorder"]))
        self.create_subscription(Float64, T.PZT_DRIVE, self._on_drive, U.SAMPLE_QOS, raw=True)
        self.create_subscription(Float64, T.LDV_SLIDER_NM, self._on_slider, U.SAMPLE_QOS, raw=True)
        self.create_service(Trigger, T.RESET_MODEL, self._on_reset)
        self.stall = U.StallWatch(self, {T.PZT_DRIVE: self._drive, T.LDV_SLIDER_NM: self._slider})
        self._tick = U.steady_timer(self, 0.25, self._on_tick)
        self.diag = U.Diagnostics(self, lambda: self.k, self.state,
                                  lambda: {"snapshots": self.snapshots,
                                           "model_error_nm": f"{self.modeler.last_error_nm:.3f}"})

    def state(self) -> str:
        if not self.gate.open:
            return "waiting for subscribers"
        return "done" if self.k >= self.n_total else "running"

    def _on_reset(self, request, response):
        self.modeler.reset()
        # keep counting samples: the snapshot schedule follows the sample index
        self.modeler.k = self.k - 1
        self.get_logger().info(f"model reset at sample {self.k}")
        response.success = True
        response.message = f"model weights reset at sample {self.k}"
        return response

    def _on_drive(self, data) -> None:
        self._drive.append(U.float64_from_cdr(data))
        if self._slider:
            self._run()

    def _on_slider(self, data) -> None:
        self._slider.append(U.float64_from_cdr(data))
        if self._drive:
            self._run()

    def _on_tick(self) -> None:
        if not self.gate.ready():
            return
        self._run()
        self.stall(self.k, self.n_total)

    def _run(self) -> None:
        if not self.gate.open and not self.gate.check():
            return
        uq, dq = self._drive, self._slider
        m = self.modeler
        step, pop = m.step, m.pop_snapshot
        pub = self._err_pub.publish
        pack, hdr = U._F64.pack, U._CDR_LE
        k = self.k
        while uq and dq:
            e = step(uq.popleft(), dq.popleft())
            pub(pack(hdr, e))
            k += 1
            snap = pop()
            if snap is not None:
                self._w_pub.publish(weights_msg(*snap))
                self.snapshots += 1
        self.k = k


def main(args=None) -> None:
    U.main_for(AdaptiveModelerNode, "adaptive_modeler")


if __name__ == "__main__":
    main()

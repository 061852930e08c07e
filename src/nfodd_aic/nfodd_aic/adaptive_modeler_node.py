"""
``adaptive_modeler``: the adaptive plant model P_hat (AdaptiveModeler) as a ROS 2 node.

Sample k is processed as soon as drive(k) (/nfodd/pzt/drive), the measured slider of
sample k (/nfodd/ldv/slider_displacement_nm), its LDV validity and the plant supervisor's state
of sample k arrived (a drive the supervisor overrode is not learnt from). Publishes the
modelling error per sample and, every ``copy_period_samples``, a weight snapshot
(nfodd_interfaces/FilterWeights, sample_index = the snapshot's sample, header.stamp = its
simulated time).
Service /nfodd/aic/reset_model (std_srvs/Trigger) forgets the model; during control the
inverse controller does not take the collapsed model copy and freezes on its old one (see
``InverseController``), so a reset does not drop the head. The divergence guard's actions are
logged with their reasons, published on /nfodd/aic/model_guard (nfodd_interfaces/GuardEvent,
latched, recorded) and its state is in the diagnostics.
"""

from __future__ import annotations

from std_srvs.srv import Trigger

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.params import describe, from_mapping
from nfodd_interfaces.msg import FilterWeights, GuardEvent
from nfodd_ros.parameters import declare_params, read_params
from nfodd_ros.qos import LATCHED_EVENT_QOS, WEIGHTS_QOS
from nfodd_ros.runner import main_for
from nfodd_ros.sample_node import SampleNode

from . import guard as G
from .modeler import AdaptiveModeler, ModelerConfig


def guard_event_msg(record) -> GuardEvent:
    """Make the GuardEvent of a record (sample, action, state, reason) of nfodd_aic.guard."""
    m = GuardEvent()
    k, m.action, m.state, m.reason = record
    m.sample_index = int(k)
    return m


class GuardEvents:
    """
    One adaptive loop's guard actions, each logged as a warning and published on ``topic``.

    The topic is latched (a late recorder gets the history); its first message is the guard's
    state at the start (:func:`nfodd_aic.guard.initial_record`), published at construction.
    """

    def __init__(self, node, topic: str, guard_enabled: bool):
        self._node = node
        self._pub = node.create_publisher(GuardEvent, topic, LATCHED_EVENT_QOS)
        self._pub.publish(guard_event_msg(G.initial_record(guard_enabled)))
        #: the guard events logged and published so far
        self.count = 0

    def update(self, events) -> None:
        """Log and publish the events from ``self.count`` on."""
        for ev in events[self.count:]:
            self._node.get_logger().warning(
                f"guard: {ev.action} at sample {ev.sample}: {ev.reason}")
            self._pub.publish(guard_event_msg(G.action_record(ev)))
        self.count = len(events)


def weights_msg(sample_index: int, weights) -> FilterWeights:
    """Make the FilterWeights snapshot of ``sample_index`` (stamped with its simulated time)."""
    m = FilterWeights()
    ns = int(sample_index) * C.SAMPLE_PERIOD_NS
    m.header.stamp.sec = ns // 1_000_000_000
    m.header.stamp.nanosec = ns % 1_000_000_000
    m.sample_index = int(sample_index)
    m.weights = [float(x) for x in weights]
    return m


class AdaptiveModelerNode(SampleNode):
    """drive and measured slider in; modelling error (and weight snapshots) out."""

    def __init__(self, **kw):
        super().__init__("adaptive_modeler", inputs=(T.PZT_DRIVE, T.LDV_SLIDER_NM, T.LDV_VALIDITY,
                                                     T.PLANT_SUPERVISOR_STATE),
                         outputs=(T.AIC_MODEL_ERROR_NM,), **kw)
        names = declare_params(self, describe(ModelerConfig))
        self.modeler = AdaptiveModeler(from_mapping(ModelerConfig, read_params(self, names)))
        self.snapshots = 0
        self.guard_events = GuardEvents(self, T.AIC_MODEL_GUARD,
                                        self.modeler.config.guard_enabled)
        self._w_pub = self.create_publisher(FilterWeights, T.MODEL_WEIGHTS, WEIGHTS_QOS)
        self.gate.add(T.MODEL_WEIGHTS, self._w_pub)
        self.create_service(Trigger, T.RESET_MODEL, self._on_reset)

    def step(self, drive_nm: float, slider_nm: float, validity: float, supervisor: float):
        """Process one sample: modelling error out, a weight snapshot when one is due."""
        e = self.modeler.step(drive_nm, slider_nm, not int(validity) & T.LDV_SLIDER_INVALID,
                              supervisor >= T.SUPERVISOR_DRIVE_OVERRIDDEN_CODE)
        snap = self.modeler.pop_snapshot()
        if snap is not None:
            self._w_pub.publish(weights_msg(*snap))
            self.snapshots += 1
        if len(self.modeler.guard_events) > self.guard_events.count:
            self.guard_events.update(self.modeler.guard_events)
        return (e,)

    def on_resume(self, sample: int) -> None:
        # a live session resumes at ``sample``: the snapshot schedule follows the sample index
        self.modeler.k = sample - 1
        G.restart(self.modeler.guard, sample, "live session resumed")
        self.guard_events.update(self.modeler.guard_events)

    def diag_values(self) -> dict:
        """Return the diagnostics of the modeler (snapshots, error, guard)."""
        g = self.modeler.guard
        return {"snapshots": self.snapshots,
                "model_error_nm": f"{self.modeler.last_error_nm:.3f}",
                "guard_state": g.state, "guard_events": len(g.events)}

    def _on_reset(self, request, response):
        self.modeler.reset_model()  # between samples self.k - 1 and self.k
        self.get_logger().info(f"model reset at sample {self.k} (during control the inverse "
                               "controller keeps its model copy and freezes)")
        response.success = True
        response.message = (f"model weights reset at sample {self.k} (during control the "
                            "inverse controller keeps its model copy and freezes)")
        return response


def main(args=None) -> None:
    main_for(AdaptiveModelerNode, "adaptive_modeler")


if __name__ == "__main__":
    main()

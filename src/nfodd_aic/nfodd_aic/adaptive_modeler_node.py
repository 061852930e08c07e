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
``adaptive_modeler``: the adaptive plant model P_hat (AdaptiveModeler) as a ROS 2 node.

Sample k is processed as soon as drive(k) (/nfodd/pzt/drive), the measured slider of
sample k (/nfodd/ldv/slider_displacement_nm), its LDV validity and the plant supervisor's state
of sample k arrived (a drive the supervisor overrode is not learnt from). Publishes the
modelling error per sample and, every ``copy_period_samples``, a weight snapshot
(nfodd_interfaces/FilterWeights, sample_index = the snapshot's sample, header.stamp = its
simulated time).
In a live session a restarted modeler starts from the controller's model copy
(/nfodd/aic/model_copy, published at the resume). Service /nfodd/aic/reset_model
(std_srvs/Trigger) forgets the model; during control the
inverse controller does not take the collapsed model copy and freezes on its old one (see
``InverseController``), so a reset does not drop the head. The divergence guard's actions are
logged with their reasons, published on /nfodd/aic/model_guard (nfodd_interfaces/GuardEvent,
latched, recorded) and its state is in the diagnostics.
"""

from __future__ import annotations

from std_srvs.srv import Trigger

from nfodd_common import topics as T
from nfodd_common.params import describe, from_mapping
from nfodd_interfaces.msg import FilterWeights
from nfodd_ros.events import GuardEvents, weights_msg
from nfodd_ros.parameters import declare_params, read_params
from nfodd_ros.qos import MODEL_COPY_QOS, WEIGHTS_QOS
from nfodd_ros.runner import main_for
from nfodd_ros.sample_node import SampleNode

from . import guard as G
from .modeler import AdaptiveModeler, ModelerConfig


class AdaptiveModelerNode(SampleNode):
    """drive and measured slider in; modelling error (and weight snapshots) out."""

    def __init__(self, **kw):
        super().__init__("adaptive_modeler", inputs=(T.PZT_DRIVE, T.LDV_SLIDER_NM, T.LDV_VALIDITY,
                                                     T.PLANT_SUPERVISOR_STATE),
                         outputs=(T.AIC_MODEL_ERROR_NM,), **kw)
        names = declare_params(self, describe(ModelerConfig))
        self.modeler = AdaptiveModeler(from_mapping(ModelerConfig, read_params(self, names)))
        self.snapshots = 0
        self.guard_events = GuardEvents(
            self, T.AIC_MODEL_GUARD, G.initial_record(self.modeler.config.guard_enabled),
            G.action_record)
        self._w_pub = self.create_publisher(FilterWeights, T.MODEL_WEIGHTS, WEIGHTS_QOS)
        self.gate.add(T.MODEL_WEIGHTS, self._w_pub)
        self.create_service(Trigger, T.RESET_MODEL, self._on_reset)
        #: a live session: the controller's model copy of the latest resume (sample, weights),
        #: and the resume sample a restarted modeler waits for it at (None: not waiting)
        self._copy = None
        self._copy_for = None
        self.create_subscription(FilterWeights, T.MODEL_COPY, self._on_model_copy,
                                 MODEL_COPY_QOS)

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
        # and the signal history starts over once the head flies (AdaptiveModeler.resume).
        # The model goes on (the plant did not change); a restarted modeler (no sample
        # processed yet) starts from the controller's model copy, which the controller
        # publishes at its resume: nothing is processed before it is here
        restarted = self.modeler.k < 0
        self.modeler.resume(sample)
        if not restarted:
            self.get_logger().info(f"resume at sample {sample}: P_hat goes on, its signal "
                                   "history starts over when the reload ends")
            return
        self._copy_for = sample
        self.limit = sample
        self._take_copy()

    def stall_extra(self):
        if self._copy_for is not None:
            return [f"{T.MODEL_COPY} (the controller's copy for the resume at sample "
                    f"{self._copy_for})"]
        return []

    def _on_model_copy(self, msg) -> None:
        self._copy = (int(msg.sample_index), list(msg.weights))
        self._take_copy()

    def _take_copy(self) -> None:
        """Start a restarted modeler from the controller's copy of this resume, once here."""
        if self._copy_for is None or self._copy is None or self._copy[0] < self._copy_for:
            return
        sample, w = self._copy_for, self._copy[1]
        self._copy_for = None
        if any(w):
            self.modeler.load_weights(w)
            norm = sum(x * x for x in w) ** 0.5
            self.get_logger().info(f"resume at sample {sample}: P_hat starts from the "
                                   f"controller's model copy (norm {norm:.4g})")
        else:
            self.get_logger().info(f"resume at sample {sample}: the controller has no model "
                                   "copy: P_hat learns anew")
        self.limit = self.n_total
        self.process_ready()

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

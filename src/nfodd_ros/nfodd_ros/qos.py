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

"""QoS profiles of the nfodd graph's topics (publishers and subscribers use the same ones)."""

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile
from rclpy.qos import ReliabilityPolicy

from nfodd_common.constants import SAMPLE_LIVELINESS_LEASE_S
from nfodd_common.topics import SETPOINT_HISTORY

#: Depth of the per-sample topics' history: several times the plant's flow window.
SAMPLE_QOS_DEPTH = 10000
#: Per-sample Float64 topics: reliable (REP 2003: best-effort sensor-data subscribers still
#: match), deep enough to hold the flow-control window several times over, and an automatic
#: liveliness lease of SAMPLE_LIVELINESS_LEASE_S: the nodes' subscriptions ask for it, so a
#: killed or stopped publisher is seen within about a second (a slow one is not). A subscriber
#: with default QoS (``ros2 topic echo``, ``ros2 bag record``) asks for an infinite lease and
#: matches too; a publisher with default QoS offers an infinite lease and does not match the
#: nodes' inputs.
SAMPLE_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                        depth=SAMPLE_QOS_DEPTH, durability=DurabilityPolicy.VOLATILE,
                        liveliness=LivelinessPolicy.AUTOMATIC,
                        liveliness_lease_duration=Duration(
                            nanoseconds=int(SAMPLE_LIVELINESS_LEASE_S * 1e9)))
#: Setpoint input topic (default QoS).
SETPOINT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                          depth=10, durability=DurabilityPolicy.VOLATILE)
#: Weight snapshots (publishers): reliable, the last 100 kept for late joiners.
WEIGHTS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                         depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The controller's model copy at a resume (latched: a restarted modeler gets the last one).
MODEL_COPY_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                            history=HistoryPolicy.KEEP_LAST, depth=1,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Flow credit (recorder -> plant): only the latest matters.
CREDIT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                        depth=10, durability=DurabilityPolicy.VOLATILE)
#: Accepted setpoint and control_enabled (publishers and the recorder): reliable and latched
#: (transient local), the last SETPOINT_HISTORY changes kept for late joiners (ros2 bag record).
LATCHED_EVENT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                               history=HistoryPolicy.KEEP_LAST, depth=SETPOINT_HISTORY,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Live status (/nfodd/status): default QoS, only the latest matters.
STATUS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                        depth=10, durability=DurabilityPolicy.VOLATILE)

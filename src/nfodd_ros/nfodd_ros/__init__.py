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
The rclpy glue of the nfodd nodes (the cores never import it; it holds no physics).

One module per concern:

* :mod:`.qos`: the QoS profiles of the graph's topics.
* :mod:`.parameters`: ROS 2 parameters declared from :mod:`nfodd_common.params` metadata.
* :mod:`.watch`: rate-limited "waiting for ..." lines, the subscriber gate, the stall watch.
* :mod:`.diagnostics`: 1 Hz ``/diagnostics`` per node (state, real-time factor, CPU per sample).
* :mod:`.bus`: the composed process's intra-process delivery (rclpy has none).
* :mod:`.node`: :class:`~.node.Node`, the rclpy Node every nfodd node derives from (bus
  routing, and what the runner reads at the end: ``done``, ``exit_code``, ``diag``, ``finish``).
* :mod:`.sample_node`: :class:`~.sample_node.SampleNode`, the skeleton of the four per-sample
  nodes (input queues, gate, "process every complete sample", stall tick, diagnostics).
* :mod:`.runner`: the standard ``main()`` (:func:`~.runner.run_nodes`, :func:`~.runner.main_for`).
"""

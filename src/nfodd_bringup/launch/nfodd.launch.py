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
Start the nfodd node graph on a ROS 2 install.

    ros2 launch nfodd_bringup nfodd.launch.py scenario:=flying-height-1650 [bag_dir:=DIR]
        [composed:=false] [record:=true] [real_time_factor:=0.0]

The same processes and the same YAML (share/nfodd_bringup/config/<scenario>.yaml, or a .yaml
path) as ``nfodd run --backend graph``: namespace /nfodd, use_sim_time true, the experiment's
settings given explicitly (a node's defaults are those of a node started by hand):
``require_recorder`` true (no sample lost from sample 0; false with ``record:=false``) and the
plant's ``real_time_factor`` 0.0 (as fast as the graph can; 1.0 paces to the wall clock). When
the recorder has finalised the bag it exits and the launch shuts the other nodes down. Every
node gets the launch's ``run_id`` (see docs/architecture.md, run identity).
"""

import os
import uuid

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from ament_index_python.packages import get_package_share_directory
from nfodd_bringup.graph import NODES  # (node name, package, executable), as nfodd run starts them
from nfodd_common.topics import NAMESPACE as _TOPIC_NAMESPACE

NAMESPACE = _TOPIC_NAMESPACE.lstrip("/")


def _config_file(scenario: str) -> str:
    if scenario.endswith((".yaml", ".yml")):
        return os.path.abspath(scenario)
    return os.path.join(get_package_share_directory("nfodd_bringup"), "config", scenario + ".yaml")


def _truthy(text: str) -> bool:
    return text.strip().lower() in ("1", "true", "yes", "on")


def _nodes(context, *args, **kwargs):
    scenario = LaunchConfiguration("scenario").perform(context)
    params_file = _config_file(scenario)
    if not os.path.isfile(params_file):
        raise RuntimeError(f"scenario file {params_file} does not exist")
    bag_dir = LaunchConfiguration("bag_dir").perform(context)
    if not bag_dir:
        stem = os.path.splitext(os.path.basename(scenario))[0]
        bag_dir = os.path.join(os.getcwd(), "runs", f"{stem}-launch", "bag")
    record = _truthy(LaunchConfiguration("record").perform(context))
    composed = _truthy(LaunchConfiguration("composed").perform(context))
    # one run id for every node of this launch (a node of another run refuses to join it);
    # no NFODD_PARENT_PID: launch's own shutdown stops these nodes, not the nfodd launcher
    rtf_text = LaunchConfiguration("real_time_factor").perform(context)
    try:
        rtf = float(rtf_text)
    except ValueError:
        raise RuntimeError(f"real_time_factor:={rtf_text} is not a number") from None
    # the nodes' own defaults are those of a node started by hand (live, paced): an
    # experiment sets its settings explicitly
    common = [params_file, {"use_sim_time": True}, {"run_id": f"launch-{uuid.uuid4().hex}"},
              {"require_recorder": record}]
    pacing = [{"real_time_factor": rtf}]
    recorder_params = [{"bag_dir": bag_dir, "scenario_path": params_file}]
    if composed:
        # no name=: a __node remap would rename all five nodes of the process and their
        # parameter-file sections would no longer match
        return [Node(package="nfodd_bringup", executable="composed", namespace=NAMESPACE,
                     parameters=common + recorder_params + pacing, output="screen",
                     on_exit=Shutdown())]
    actions = []
    for name, package, executable in NODES:
        if name == "recorder" and not record:
            continue
        kw = {}
        params = list(common)
        if name == "recorder":
            params += recorder_params
            kw["on_exit"] = Shutdown(reason="recorder finished the bag")
        if name == "plant_sim":
            params += pacing
        actions.append(Node(package=package, executable=executable, name=name, namespace=NAMESPACE,
                            parameters=params, output="screen", emulate_tty=True, **kw))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("scenario", default_value="flying-height-1650",
                              description="scenario name (share/nfodd_bringup/config/"
                                          "<name>.yaml) or a .yaml file"),
        DeclareLaunchArgument("bag_dir", default_value="",
                              description="bag directory the recorder creates (default "
                                          "runs/<scenario>-launch/bag)"),
        DeclareLaunchArgument("record", default_value="true", description="start the recorder"),
        DeclareLaunchArgument("composed", default_value="false",
                              description="all nodes in one process (the composed executable)"),
        DeclareLaunchArgument("real_time_factor", default_value="0.0",
                              description="plant pacing: 0 as fast as possible (experiments), "
                                          "1.0 real time"),
        OpaqueFunction(function=_nodes),
    ])

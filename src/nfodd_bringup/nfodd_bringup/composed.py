"""``composed``: the five nfodd nodes in one process on one EventsExecutor.

Same parameters as the separate executables (``--ros-args --params-file FILE -p bag_dir:=...``);
the process exits with the recorder once the bag is complete (or on Ctrl-C, bag closed).
"""

from __future__ import annotations

import sys


def factories():
    from nfodd_aic.adaptive_modeler_node import AdaptiveModelerNode
    from nfodd_aic.inverse_controller_node import InverseControllerNode
    from nfodd_plant_sim.plant_sim_node import PlantSimNode
    from nfodd_sensors.ldv_sensors_node import LdvSensorsNode

    from .recorder_node import RecorderNode
    # subscribers first, so the publishers find them matched as early as possible
    return [RecorderNode, InverseControllerNode, AdaptiveModelerNode, LdvSensorsNode, PlantSimNode]


#: Topics whose publisher and subscribers all live in this process: delivered by function call.
def intra_process_topics():
    from nfodd_common import topics as T
    return list(T.PER_SAMPLE_TOPICS) + [T.MODEL_WEIGHTS, T.CONTROLLER_WEIGHTS, T.FLOW_CREDIT]


def main(args=None) -> None:
    from nfodd_common.ros_node_utils import enable_intra_process, run_nodes
    if "--no-intra-process" in sys.argv:
        sys.argv.remove("--no-intra-process")
    else:
        enable_intra_process(intra_process_topics())
    sys.exit(run_nodes(factories(), name="composed"))


if __name__ == "__main__":
    main()

"""
``plant_sim``: the rig's plant (PlantSim) as a ROS 2 node.

Sample k is computed as soon as drive(k) arrived on /nfodd/pzt/drive (the n-th drive message is
the drive of sample n) and the recorder's flow credit allows it: the plant never runs more than
``flow_window_samples`` ahead of the samples the recorder wrote. Publishes the per-sample
disk / slider / flying height / spindle index (std_msgs/Float64, one message per sample) and
/clock every ``clock_period_samples`` samples. Stops after ``duration_s``.
"""

from __future__ import annotations

import dataclasses

from rosgraph_msgs.msg import Clock
from std_msgs.msg import UInt64

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_common.params import describe
from nfodd_ros.parameters import declare_params, read_params
from nfodd_ros.qos import CREDIT_QOS, SAMPLE_QOS_DEPTH
from nfodd_ros.runner import main_for
from nfodd_ros.sample_node import SampleNode

from .plant import PlantConfig, PlantSim, plant_config_from_mapping

NODE_EXTRA_PARAMS = (
    {"name": "flow_window_samples", "default": 2000, "type": int, "lo": 1,
     "hi": SAMPLE_QOS_DEPTH // 2,
     "description": "the plant runs at most this many samples ahead of the recorder's progress",
     "read_only": True},
    {"name": "clock_period_samples", "default": 100, "type": int, "lo": 1, "hi": 100000,
     "description": "publish /clock every N samples", "read_only": True},
)


def plant_param_entries() -> list[dict]:
    """Flat plant parameters (unique field names across the plant's config sections)."""
    sections = PlantConfig()
    out = []
    for f in dataclasses.fields(PlantConfig):
        out.extend(describe(type(getattr(sections, f.name))))
    return out


class PlantSimNode(SampleNode):
    """drive in; true disk, slider, flying height and spindle index out."""

    def __init__(self, **kw):
        super().__init__("plant_sim", inputs=(T.PZT_DRIVE,),
                         outputs=(T.PLANT_DISK_NM, T.PLANT_SLIDER_NM, T.PLANT_FLYING_HEIGHT_NM,
                                  T.SPINDLE_INDEX), **kw)
        names = declare_params(self, plant_param_entries())
        cfg = plant_config_from_mapping(read_params(self, names))
        extra = read_params(self, declare_params(self, NODE_EXTRA_PARAMS))
        self.plant = PlantSim(cfg, seed=self.seed + C.SEED_OFFSET_PLANT)
        self.window = int(extra["flow_window_samples"])
        self.clock_period = int(extra["clock_period_samples"])
        #: samples the recorder wrote (None: no recorder, no flow control)
        self.credit = 0 if self.require_recorder else None
        if self.credit is not None:
            self.limit = min(self.n_total, self.credit + self.window)
        self._clock_pub = self.create_publisher(Clock, T.CLOCK, 10)
        self._clock_msg = Clock()
        self.create_subscription(UInt64, T.FLOW_CREDIT, self._on_credit, CREDIT_QOS)
        self.get_logger().info(f"plant_sim: {self.n_total} samples, flow window {self.window}, "
                               f"seed {self.seed}")

    def step(self, drive_nm: float):
        # PlantSample starts with disk, slider, flying height, spindle index: the outputs
        s = self.plant.step(drive_nm)
        if (self.k + 1) % self.clock_period == 0:
            self._publish_clock(self.k + 1)
        return s

    def stall_extra(self):
        held = (self.inputs[T.PZT_DRIVE] and self.credit is not None
                and self.k >= self.credit + self.window)
        return [f"{T.FLOW_CREDIT} (recorded {self.credit})"] if held else []

    def diag_values(self) -> dict:
        return {"credit": self.credit, "drive_backlog": len(self.inputs[T.PZT_DRIVE]),
                **self.plant.stats()}

    def _on_credit(self, msg) -> None:
        if self.credit is None or msg.data > self.credit:
            self.credit = int(msg.data)
            self.limit = min(self.n_total, self.credit + self.window)
            self.process_ready()

    def _publish_clock(self, k: int) -> None:
        ns = k * C.SAMPLE_PERIOD_NS
        self._clock_msg.clock.sec = ns // 1_000_000_000
        self._clock_msg.clock.nanosec = ns % 1_000_000_000
        self._clock_pub.publish(self._clock_msg)


def main(args=None) -> None:
    main_for(PlantSimNode, "plant_sim")


if __name__ == "__main__":
    main()

"""``plant_sim``: the rig's plant (PlantSim) as a ROS 2 node.

Sample k is computed as soon as drive(k) arrived on /nfodd/pzt/drive (the n-th drive message is
the drive of sample n) and the recorder's flow credit allows it: the plant never runs more than
``flow_window_samples`` ahead of the samples the recorder wrote. Publishes the per-sample
disk / slider / flying height / spindle index (std_msgs/Float64, one message per sample) and
/clock every ``clock_period_samples`` samples. Stops after ``duration_s``.
"""

from __future__ import annotations


from nfodd_common import constants as C
from nfodd_common import ros_node_utils as U
from nfodd_common import topics as T
from nfodd_common.params import describe

from .plant import _SECTIONS, PlantSim, plant_config_from_mapping

NODE_EXTRA_PARAMS = (
    {"name": "flow_window_samples", "default": 2000, "type": int, "lo": 1, "hi": U.SAMPLE_QOS_DEPTH // 2,
     "description": "the plant runs at most this many samples ahead of the recorder's progress",
     "read_only": True},
    {"name": "clock_period_samples", "default": 100, "type": int, "lo": 1, "hi": 100000,
     "description": "publish /clock every N samples", "read_only": True},
)


def plant_param_entries() -> list[dict]:
    """Flat plant parameters (unique field names across the plant's config sections)."""
    out = []
    for typ in _SECTIONS.values():
        out.extend(describe(typ))
    return out


class PlantSimNode(U.Node):
    def __init__(self, **kw):
        super().__init__("plant_sim", namespace=T.NAMESPACE, **kw)
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64, UInt64
        run = U.declare_run_params(self)
        names = U.declare_params(self, plant_param_entries())
        extra = U.read_params(self, U.declare_params(self, NODE_EXTRA_PARAMS))
        cfg = plant_config_from_mapping(U.read_params(self, names))
        self.plant = PlantSim(cfg, seed=int(run["seed"]) + C.SEED_OFFSET_PLANT)
        self.n_total = C.samples(run["duration_s"])
        self.window = int(extra["flow_window_samples"])
        self.clock_period = int(extra["clock_period_samples"])
        self.require_recorder = bool(run["require_recorder"])
        self.credit = 0 if self.require_recorder else None
        self.k = 0
        self.drives = U.deque()

        self._pubs = {t: self.create_publisher(Float64, t, U.SAMPLE_QOS)
                      for t in (T.PLANT_DISK_NM, T.PLANT_SLIDER_NM, T.PLANT_FLYING_HEIGHT_NM, T.SPINDLE_INDEX)}
        self._p_disk = self._pubs[T.PLANT_DISK_NM].publish
        self._p_slider = self._pubs[T.PLANT_SLIDER_NM].publish
        self._p_fh = self._pubs[T.PLANT_FLYING_HEIGHT_NM].publish
        self._p_idx = self._pubs[T.SPINDLE_INDEX].publish
        self._clock_pub = self.create_publisher(Clock, T.CLOCK, 10)
        self._clock_msg = Clock()
        self.gate = U.SubscriberGate(self, self._pubs, self.require_recorder)
        self.create_subscription(Float64, T.PZT_DRIVE, self._on_drive, U.SAMPLE_QOS, raw=True)
        self.create_subscription(UInt64, T.FLOW_CREDIT, self._on_credit, U.CREDIT_QOS)
        self.stall = U.StallWatch(self, {T.PZT_DRIVE: self.drives})
        self._tick = U.steady_timer(self, 0.25, self._on_tick)
        self.diag = U.Diagnostics(self, lambda: self.k, self.state,
                                  lambda: {"credit": self.credit, "drive_backlog": len(self.drives),
                                           **self.plant.stats()})
        self.get_logger().info(f"plant_sim: {self.n_total} samples, flow window {self.window}, "
                               f"seed {run['seed']}")

    def state(self) -> str:
        if not self.gate.open:
            return "waiting for subscribers"
        if self.k >= self.n_total:
            return "done"
        return "running"

    def _on_credit(self, msg) -> None:
        if self.credit is None or msg.data > self.credit:
            self.credit = int(msg.data)
            self._run()

    def _on_drive(self, data) -> None:
        self.drives.append(U.float64_from_cdr(data))
        self._run()

    def _on_tick(self) -> None:
        if not self.gate.ready():
            return
        self._run()
        held = self.drives and self.credit is not None and self.k >= self.credit + self.window
        self.stall(self.k, self.n_total, [f"{T.FLOW_CREDIT} (recorded {self.credit})"] if held else [])

    def _run(self) -> None:
        if not self.gate.open and not self.gate.check():
            return
        drives = self.drives
        k, n = self.k, self.n_total
        limit = n if self.credit is None else min(n, self.credit + self.window)
        step = self.plant.step
        pack = U._F64.pack
        hdr = U._CDR_LE
        p_disk, p_slider, p_fh, p_idx = self._p_disk, self._p_slider, self._p_fh, self._p_idx
        cp = self.clock_period
        while drives and k < limit:
            s = step(drives.popleft())
            p_disk(pack(hdr, s.disk_nm))
            p_slider(pack(hdr, s.slider_nm))
            p_fh(pack(hdr, s.flying_height_nm))
            p_idx(pack(hdr, s.spindle_index))
            k += 1
            if k % cp == 0:
                self.k = k
                self._publish_clock(k)
        self.k = k

    def _publish_clock(self, k: int) -> None:
        ns = k * C.SAMPLE_PERIOD_NS
        self._clock_msg.clock.sec = ns // 1_000_000_000
        self._clock_msg.clock.nanosec = ns % 1_000_000_000
        self._clock_pub.publish(self._clock_msg)


def main(args=None) -> None:
    U.main_for(PlantSimNode, "plant_sim")


if __name__ == "__main__":
    main()

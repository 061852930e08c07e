"""``ldv_sensors``: the dual laser Doppler vibrometer + A/D (DualLdv) as a ROS 2 node.

Sample k is measured as soon as the plant's true disk and slider displacement of sample k
arrived (the n-th message on each is sample n). Publishes the measured disk, slider and flying
height, one std_msgs/Float64 per sample.

Parameters: ``slider_<field>`` / ``disk_<field>`` per beam, and the unprefixed ``<field>`` (unset
by default) that sets both beams; a per-beam value given in the params file wins.
"""

from __future__ import annotations

import dataclasses

from rcl_interfaces.msg import ParameterDescriptor

from nfodd_common import constants as C
from nfodd_common import ros_node_utils as U
from nfodd_common import topics as T
from nfodd_common.params import ConfigError

from .ldv import DualLdv, LdvConfig, describe_dual_ldv_config, dual_ldv_config_from_mapping



def ldv_mapping_from_node(node) -> dict:
    """Declare the beam parameters and return the overrides mapping for dual_ldv_config_from_mapping."""
    entries = describe_dual_ldv_config()
    names = U.declare_params(node, entries)
    defaults = {d["name"]: d["default"] for d in entries}
    overrides = getattr(node, "_parameter_overrides", None)
    mapping = {}
    for f in dataclasses.fields(LdvConfig):
        try:
            p = node.declare_parameter(f.name, None, ParameterDescriptor(
                name=f.name, dynamic_typing=True,
                description=f"both beams: {f.metadata.get('description', '')} (unset: per-beam values)"))
        except Exception as exc:  # noqa: BLE001
            raise ConfigError(f"ldv_sensors: parameter '{f.name}': {exc}") from None
        if p.value is not None:
            mapping[f.name] = p.value
    for name in names:
        v = node.get_parameter(name).value
        given = (name in overrides) if overrides is not None else (v != defaults[name])
        if given:
            mapping[name] = v
    return mapping


class LdvSensorsNode(U.Node):
    def __init__(self, **kw):
        super().__init__("ldv_sensors", namespace=T.NAMESPACE, **kw)
        from std_msgs.msg import Float64
        run = U.declare_run_params(self)
        cfg = dual_ldv_config_from_mapping(ldv_mapping_from_node(self))
        self.ldv = DualLdv(cfg, seed=int(run["seed"]) + C.SEED_OFFSET_SENSORS)
        self.n_total = C.samples(run["duration_s"])
        self.k = 0
        self._disk = U.deque()
        self._slider = U.deque()
        self._pubs = {t: self.create_publisher(Float64, t, U.SAMPLE_QOS)
                      for t in (T.LDV_DISK_NM, T.LDV_SLIDER_NM, T.LDV_FLYING_HEIGHT_NM)}
        self._p_d = self._pubs[T.LDV_DISK_NM].publish
        self._p_s = self._pubs[T.LDV_SLIDER_NM].publish
        self._p_f = self._pubs[T.LDV_FLYING_HEIGHT_NM].publish
        self.gate = U.SubscriberGate(self, self._pubs, bool(run["require_recorder"]))
        self.create_subscription(Float64, T.PLANT_DISK_NM, self._on_disk, U.SAMPLE_QOS, raw=True)
        self.create_subscription(Float64, T.PLANT_SLIDER_NM, self._on_slider, U.SAMPLE_QOS, raw=True)
        self.stall = U.StallWatch(self, {T.PLANT_DISK_NM: self._disk, T.PLANT_SLIDER_NM: self._slider})
        self._tick = U.steady_timer(self, 0.25, self._on_tick)
        self.diag = U.Diagnostics(self, lambda: self.k, self.state,
                                  lambda: {"backlog": f"{len(self._disk)}/{len(self._slider)}",
                                           **self.ldv.status()})

    def state(self) -> str:
        if not self.gate.open:
            return "waiting for subscribers"
        return "done" if self.k >= self.n_total else "running"

    def _on_disk(self, data) -> None:
        self._disk.append(U.float64_from_cdr(data))
        if self._slider:
            self._run()

    def _on_slider(self, data) -> None:
        self._slider.append(U.float64_from_cdr(data))
        if self._disk:
            self._run()

    def _on_tick(self) -> None:
        if not self.gate.ready():
            return
        self._run()
        self.stall(self.k, self.n_total)

    def _run(self) -> None:
        if not self.gate.open and not self.gate.check():
            return
        dq, sq = self._disk, self._slider
        step = self.ldv.step
        pack, hdr = U._F64.pack, U._CDR_LE
        p_d, p_s, p_f = self._p_d, self._p_s, self._p_f
        k = self.k
        while dq and sq:
            dm, sm, fhm = step(dq.popleft(), sq.popleft())
            p_d(pack(hdr, dm))
            p_s(pack(hdr, sm))
            p_f(pack(hdr, fhm))
            k += 1
        self.k = k


def main(args=None) -> None:
    U.main_for(LdvSensorsNode, "ldv_sensors")


if __name__ == "__main__":
    main()

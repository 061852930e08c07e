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
``ldv_sensors``: the dual laser Doppler vibrometer + A/D (DualLdv) as a ROS 2 node.

Sample k is measured as soon as the plant's true disk and slider displacement of sample k
arrived (the n-th message on each is sample n). Publishes the measured disk, slider and flying
height, and the sample's validity bit mask (``/nfodd/ldv/validity``, 0.0 = both beams valid,
bits ``LDV_*_DROPOUT`` / ``LDV_*_CLIPPED`` of ``nfodd_common.topics``), one std_msgs/Float64 each
per sample.

Parameters: ``slider_<field>`` / ``disk_<field>`` per beam, and the unprefixed ``<field>`` (unset
by default) that sets both beams; a per-beam value given in the params file wins.
"""

from __future__ import annotations

import dataclasses

from nfodd_common import constants as C
from nfodd_common import topics as T
from nfodd_ros.parameters import declare_optional, declare_params, given_params
from nfodd_ros.membership import EPOCH_OWNER
from nfodd_ros.runner import main_for
from nfodd_ros.sample_node import SampleNode

from .ldv import DualLdv, LdvConfig, describe_dual_ldv_config, dual_ldv_config_from_mapping


def ldv_mapping_from_node(node) -> dict:
    """Declare the beam parameters; returns the mapping for dual_ldv_config_from_mapping."""
    entries = describe_dual_ldv_config()
    given = given_params(node, [d["name"] for d in entries])
    names = declare_params(node, entries)
    mapping = {}
    for f in dataclasses.fields(LdvConfig):
        both = f.metadata.get("description", "")
        v = declare_optional(node, f.name, f"both beams: {both} (unset: per-beam values)")
        if v is not None:
            mapping[f.name] = v
    for name in names:
        if name in given:
            mapping[name] = node.get_parameter(name).value
    return mapping


class LdvSensorsNode(SampleNode):
    """True disk and slider in; measured disk, slider, flying height and validity out."""

    def __init__(self, **kw):
        super().__init__("ldv_sensors", inputs=(T.PLANT_DISK_NM, T.PLANT_SLIDER_NM),
                         outputs=(T.LDV_DISK_NM, T.LDV_SLIDER_NM, T.LDV_FLYING_HEIGHT_NM,
                                  T.LDV_VALIDITY), **kw)
        cfg = dual_ldv_config_from_mapping(ldv_mapping_from_node(self))
        self.ldv = DualLdv(cfg, seed=self.seed + C.SEED_OFFSET_SENSORS)
        self._ldv_step = self.ldv.step

    def step(self, disk_nm: float, slider_nm: float):
        d, s, fh = self._ldv_step(disk_nm, slider_nm)
        return d, s, fh, float(self.ldv.last_validity)

    def on_resume(self, sample: int) -> None:
        # a live session resumes at ``sample``; a restarted node's LDV has not measured yet:
        # zeroed on its first sample (the parked head) it would read the flying height off by
        # the park displacement, so it zeroes where the session's LDV did (the plant's sample 0)
        if self.ldv.started:
            return
        plant = self.membership.peers.get(EPOCH_OWNER) if self.membership else None
        zero = plant.get("ldv_zero_nm") if plant else None
        if not zero:
            self.get_logger().warning(
                f"resume at sample {sample}: {EPOCH_OWNER} announced no LDV zero: the LDV zeroes "
                "on its first sample (the parked head), so it reads the flying height off by the "
                "park displacement")
            return
        disk_nm, slider_nm = (float(x) for x in zero)
        self.ldv.zero_at(disk_nm, slider_nm)
        self.get_logger().info(
            f"resume at sample {sample}: the LDV zeroes where the session's did (true disk "
            f"{disk_nm:.1f} nm, slider {slider_nm:.1f} nm at sample 0), not on the parked head")

    def diag_values(self) -> dict:
        backlog = "/".join(str(len(q)) for q in self.inputs.values())
        return {"backlog": backlog, **self.ldv.status()}


def main(args=None) -> None:
    main_for(LdvSensorsNode, "ldv_sensors")


if __name__ == "__main__":
    main()

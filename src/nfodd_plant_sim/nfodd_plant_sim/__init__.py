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
NFODD plant physics: numba-compiled per-sample kernels over named numpy state.

Head G_p and compensator C_p, PZT hysteresis, disk runout/spin-up/index, air bearing, and
the composed PlantSim.

The public names of :mod:`nfodd_plant_sim.plant` are re-exported lazily (PEP 562) so that
``python -m nfodd_plant_sim.head_analysis`` / ``.plant_report`` run without a double import.
"""

_PLANT_NAMES = ("PlantConfig", "PlantSample", "PlantSim", "plant_config_from_mapping",
                "plant_config_to_mapping")

__all__ = list(_PLANT_NAMES)


def __getattr__(name):
    if name in _PLANT_NAMES:
        from . import plant
        return getattr(plant, name)
    raise AttributeError(f"module 'nfodd_plant_sim' has no attribute {name!r}")

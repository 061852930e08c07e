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

"""nfodd_plant_sim.plant_report: the hysteresis experiment of docs/plant.md."""

import pytest

from nfodd_plant_sim.plant_report import hysteresis_experiment


def test_open_loop_plant_shows_15pct_and_closed_loop_removes_it():
    opened = hysteresis_experiment(50.0, {"head_loop": "open"}, cycles=2)
    closed = hysteresis_experiment(50.0, {"head_loop": "closed"}, cycles=2)
    assert opened["slider_width_pct"] == pytest.approx(15.0, abs=1.5)
    assert closed["slider_width_pct"] < 2.0

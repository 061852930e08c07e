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

"""nfodd_plant_sim.head: G_p's discretisation and the per-sample compensated head loop."""

import numpy as np
import pytest

from nfodd_plant_sim.head import (COMPENSATOR_CORRECTED, COMPENSATOR_PAPER, HeadConfig, HeadLoop,
                                  head_dc_gain_um_per_v, head_discrete)
from nfodd_plant_sim.head_analysis import closed_loop_block


def test_head_dc_gain():
    b, a = head_discrete()
    assert head_dc_gain_um_per_v() == pytest.approx(4.4534, abs=1e-4)
    # ZOH keeps the DC gain
    assert np.sum(b) / np.sum(a) == pytest.approx(head_dc_gain_um_per_v(), rel=1e-9)


@pytest.mark.parametrize("comp", [COMPENSATOR_PAPER, COMPENSATOR_CORRECTED])
def test_per_sample_loop_matches_lfilter(comp):
    loop = HeadLoop(HeadConfig(compensator=comp.name), hysteresis=None)
    r = np.random.default_rng(3).standard_normal(3000)
    y = []
    for x in r:
        y.append(loop.displacement_um())
        loop.step(float(x))
    assert np.max(np.abs(np.array(y) - closed_loop_block(r, comp))) < 1e-6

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

"""nfodd_plant_sim.disk: spindle index, runout amplitude and geometry."""

import numpy as np
import pytest

from nfodd_common.constants import SAMPLES_PER_REV
from nfodd_plant_sim.disk import Disk, DiskConfig


def test_spindle_index_at_90hz():
    disk = Disk(DiskConfig(spinup_profile="none"), np.random.default_rng(0))
    n = 20000
    idx = np.array([disk.step()[3] for _ in range(n)])
    pos = np.flatnonzero(idx == 1.0)
    assert set(np.unique(idx)) <= {0.0, 1.0}
    assert len(pos) == pytest.approx(n / SAMPLES_PER_REV, abs=1)
    assert np.mean(np.diff(pos)) == pytest.approx(SAMPLES_PER_REV, abs=0.02)
    assert set(np.diff(pos)) <= {111, 112}


def test_disk_runout_amplitude_and_geometry():
    disk = Disk(DiskConfig(spinup_profile="none", nonrepeatable_pp_frac=0.0),
                np.random.default_rng(5))
    d = np.array([disk.step()[0] for _ in range(2000)])
    assert np.ptp(d) == pytest.approx(2.0, rel=0.02)
    th = np.linspace(0, 2 * np.pi, 50)
    assert [disk.runout_um(x) for x in th] == pytest.approx(
        [disk.runout_um(x + 2 * np.pi) for x in th], abs=1e-12)

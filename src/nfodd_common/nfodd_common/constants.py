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
Shared physical and timing constants of the NFODD rig (one source of truth).

Every package imports these rather than re-typing numbers. Units are in the names.
"""

#: A/D-D/A sample period of the rig (paper section 4: "the sampling rate is 10 kHz").
SAMPLE_PERIOD_S = 1.0e-4
SAMPLE_RATE_HZ = 10_000.0
SAMPLE_PERIOD_NS = 100_000

#: Spindle speed (paper section 4: 5400 rpm).
SPINDLE_RPM = 5400.0
SPINDLE_HZ = SPINDLE_RPM / 60.0  # 90 Hz
#: Non-integer on purpose: 10 kHz / 90 Hz = 111.11 samples per revolution.
SAMPLES_PER_REV = SAMPLE_RATE_HZ / SPINDLE_HZ

#: Highest corner a digital filter of the simulation is designed for (bilinear, pre-warped):
#: clearly below the 5 kHz Nyquist frequency.
FILTER_CORNER_MAX_HZ = 0.45 * SAMPLE_RATE_HZ

#: Reference model M(z) = z^-20 (paper section 4).
REFERENCE_DELAY_SAMPLES = 20

#: Adaptive filters (paper eq. 40-41 and section 4).
MODEL_TAPS = 100
CONTROLLER_TAPS = 100
NLMS_ALPHA = 0.004
NLMS_GAMMA = 1.0

#: Pipeline latency of the outer AIC loop: the drive computed from the measurements of
#: sample k is applied by the D/A at sample k + DRIVE_LATENCY_SAMPLES. A real DSP needs at
#: least one sample; more lets the node graph pipeline samples across processes. The
#: in-process runner uses the same value, so both backends compute the same samples.
DRIVE_LATENCY_SAMPLES = 10

#: The modeler publishes its weights every MODEL_COPY_PERIOD_SAMPLES samples; the
#: controller's model copy takes them MODEL_COPY_LATENCY_SAMPLES after the sample they were
#: computed at (the "copy" of figure 4, refreshed at a fixed, deterministic schedule).
MODEL_COPY_PERIOD_SAMPLES = 100
MODEL_COPY_LATENCY_SAMPLES = 100

#: Unit scale used inside the adaptive filters. With gamma = 1 (eq. 41) the NLMS step
#: depends on signal units; in micrometres X^T X of a 100-tap line of ~1 um signals is
#: ~100, so gamma is a small regulariser as intended. Topics carry nanometres.
AIC_UNIT_NM = 1000.0

#: Flying-height setpoint limits accepted by topic and service (nm).
SETPOINT_MIN_NM = 100.0
SETPOINT_MAX_NM = 3000.0


def samples(duration_s: float) -> int:
    """Return the number of whole samples in a duration."""
    return int(round(duration_s / SAMPLE_PERIOD_S))


#: Each node draws its random numbers from the run's seed plus its own offset, so the graph
#: and the in-process runner give every component the same stream.
SEED_OFFSET_PLANT = 0
SEED_OFFSET_SENSORS = 1
SEED_OFFSET_CONTROLLER = 2

#: Liveliness lease (s) the per-sample topics' publishers offer (DDS AUTOMATIC liveliness:
#: the publishing process's middleware asserts it, whatever its executor is doing). A
#: subscriber that asks for it learns within about this long that a publisher's process was
#: killed or stopped, while a process that is only slow (a loaded machine) stays alive.
SAMPLE_LIVELINESS_LEASE_S = 1.0

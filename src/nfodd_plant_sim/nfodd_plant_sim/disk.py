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
Disk under the beam spot: spin-up, rotation angle, axial runout and spindle index.

The repeatable runout is geometric: a warped disk presents the same surface height at the
same angle every revolution, so it is a function of theta only (fundamental at the spindle
frequency plus harmonics with fixed, seeded phases) and is present even at standstill.
The non-repeatable part models disk flutter: band-limited noise whose amplitude grows with
speed (the flutter is excited by the air flow), pre-generated in blocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from nfodd_common.constants import SAMPLE_PERIOD_S, SPINDLE_RPM
from nfodd_common.kernels import njit
from nfodd_common.params import ConfigError, param
from nfodd_common.state import StateLayout, as_record

TWO_PI = 2.0 * math.pi
_BLOCK = 8192
_PROFILES = {"none": 0.0, "ramp": 1.0, "first_order": 2.0}

#: The disk's parameters as :func:`spin` / :func:`disk_step` read them.
DISK_PARAMS = StateLayout("disk parameters", {
    "profile": "spin-up profile code (_PROFILES)", "omega_f": "final speed (rad/s)",
    "spinup_t": "spin-up time constant or ramp duration (s)", "ts": "sample period (s)"})
#: The disk's state.
DISK_STATE = StateLayout("disk state", {
    "rev": "revolution of the last sample (the index is set when it grows)",
    "next": "index of the next sample (:attr:`Disk.next_sample`)"})
_PRM, _ST = DISK_PARAMS.dtype, DISK_STATE.dtype


@njit
def spin(prm, t):
    """(omega, theta) at time t, closed form; ``prm``: :data:`DISK_PARAMS`."""
    p = as_record(prm, _PRM)
    wf = p.omega_f
    if p.profile == 0.0:
        return wf, wf * t
    T = p.spinup_t
    if p.profile == 1.0:
        om = wf * t / T if t < T else wf
        th = 0.5 * wf * t * t / T if t < T else 0.5 * wf * T + wf * (t - T)
        return om, th
    return wf * (1.0 - math.exp(-t / T)), wf * (t - T * (1.0 - math.exp(-t / T)))


@njit
def runout(harm, theta):
    """Repeatable runout at angle theta; ``harm`` rows: amplitudes, phases (order 1, 2, ...)."""
    d = 0.0
    for i in range(harm.shape[1]):
        d += harm[0, i] * math.cos((i + 1) * theta + harm[1, i])
    return d


@njit
def disk_step(prm, harm, buf, st, k):
    """
    Disk sample k: (disk_um, omega, theta, index); the state's ``rev`` updated.

    ``buf`` is the flutter block holding sample k at ``k % len(buf)`` (refilled by the caller);
    the state's ``next`` (:attr:`Disk.next_sample`) is the caller's.
    """
    p = as_record(prm, _PRM)
    s = as_record(st, _ST)
    t = k * p.ts
    omega, theta = spin(prm, t)
    wf = p.omega_f
    speed = omega / wf if wf > 0 else 0.0
    d = runout(harm, theta) + buf[k % buf.size] * speed
    rev = int(theta // TWO_PI)
    # index on the first sample at or after theta passes a multiple of 2 pi
    index = 1.0 if rev > s.rev else 0.0
    s.rev = rev
    return d, omega, theta, index


@dataclass
class DiskConfig:
    disk_deformation_pp_um: float = param(
        2.0, "repeatable axial runout under the spot, peak-to-peak (um; paper 4.2: 2 um)",
        0.0, 50.0)
    runout_harmonics: int = param(
        4, "number of runout harmonics of the spindle frequency (1 = pure once-around)", 1, 16)
    harmonic_decay: float = param(
        0.35, "amplitude ratio of harmonic n+1 to harmonic n (a warped disk is dominated by the "
        "once-around)", 0.0, 1.0)
    nonrepeatable_pp_frac: float = param(
        0.03, "non-repeatable (flutter) runout at full speed, ~6 sigma p-p as a fraction of "
        "disk_deformation_pp_um", 0.0, 1.0)
    nonrepeatable_low_hz: float = param(150.0, "flutter band lower edge (Hz)", 1.0, 4000.0)
    nonrepeatable_high_hz: float = param(1500.0, "flutter band upper edge (Hz)", 2.0, 4900.0)
    spindle_rpm: float = param(
        SPINDLE_RPM, "final spindle speed (rpm; paper: 5400). A drive's disk spins: a stopped "
        "disk (0) is no scenario; the slowest declared speed, 600 rpm (10 Hz once-around), "
        "still flies and converges", 600.0, 20000.0)
    spinup_profile: str = param(
        "first_order", "'ramp': constant angular acceleration (current-limited spindle motor) up "
        "to spindle_rpm in spinup_time_s; 'first_order': omega = omega_f (1 - exp(-t / "
        "spinup_time_s)); 'none': already at speed at t = 0")
    spinup_time_s: float = param(
        0.4, "time constant for 'first_order' (99.3 % of speed at 2 s), or ramp duration (s)",
        1e-3, 100.0)

    def __post_init__(self):
        if self.spinup_profile not in ("ramp", "first_order", "none"):
            raise ConfigError("spinup_profile must be 'ramp', 'first_order' or 'none', "
                              f"got {self.spinup_profile!r}")
        if self.nonrepeatable_low_hz >= self.nonrepeatable_high_hz:
            raise ConfigError("nonrepeatable_low_hz must be below nonrepeatable_high_hz")


class Disk:
    """
    Per-sample disk.

    ``step()`` returns (disk_um, omega_rad_s, theta_rad, index) of the current sample k and
    advances to k+1. theta and omega are closed-form in t (no accumulated rounding), so the
    index pattern is exact.
    """

    def __init__(self, config: DiskConfig, rng: np.random.Generator, ts: float = SAMPLE_PERIOD_S):
        self.config = config
        self.ts = ts
        self.omega_full = config.spindle_rpm / 60.0 * TWO_PI
        n = config.runout_harmonics
        self._amps = [config.harmonic_decay ** i for i in range(n)]
        # fixed, seeded phases: one draw at construction, independent of run length
        self._phases = [float(p) for p in rng.uniform(0.0, TWO_PI, n)]
        # scale so the repeatable runout is exactly disk_deformation_pp_um peak-to-peak
        th = np.linspace(0.0, TWO_PI, 8192, endpoint=False)
        shape = sum(a * np.cos((i + 1) * th + p)
                    for i, (a, p) in enumerate(zip(self._amps, self._phases)))
        span = float(shape.max() - shape.min())
        scale = config.disk_deformation_pp_um / span if span > 0 else 0.0
        self._amps = [a * scale for a in self._amps]
        # flutter: white noise through a band-pass, normalised to unit std at steady state
        self._nrro_rng = np.random.default_rng(rng.integers(2 ** 63))
        nyq = 0.5 / ts
        self._sos = signal.butter(2, [config.nonrepeatable_low_hz / nyq,
                                      min(config.nonrepeatable_high_hz / nyq, 0.99)],
                                  btype="bandpass", output="sos")
        imp = signal.sosfilt(self._sos, np.r_[1.0, np.zeros(1 << 16)])
        self._nrro_gain = (config.nonrepeatable_pp_frac * config.disk_deformation_pp_um / 6.0
                           / float(np.sqrt(np.sum(imp ** 2))))
        self._zi = np.zeros((self._sos.shape[0], 2))
        #: kernel arguments (:func:`disk_step`): parameters (:data:`DISK_PARAMS`), harmonics,
        #: flutter block (sample k at k % _BLOCK) and state (:data:`DISK_STATE`)
        self.rebind(np.array([_PROFILES[config.spinup_profile], self.omega_full,
                              config.spinup_time_s, ts]),
                    np.array([self._amps, self._phases], dtype=float).reshape(2, n),
                    np.zeros(_BLOCK), DISK_STATE.zeros())

    def rebind(self, prm: np.ndarray, harm: np.ndarray, buf: np.ndarray,
               st: np.ndarray) -> None:
        """Use these arrays (same values, e.g. views of a packed buffer) from now on."""
        self.prm, self.harm, self.buf, self.st = prm, harm, buf, st
        self._rec = DISK_STATE.record(st)

    # --- closed-form spin-up ---------------------------------------------------------------
    def omega_at(self, t: float) -> float:
        return spin(self.prm, float(t))[0]

    def theta_at(self, t: float) -> float:
        return spin(self.prm, float(t))[1]

    def runout_um(self, theta: float) -> float:
        """Repeatable (geometric) runout at rotation angle theta."""
        return runout(self.harm, float(theta))

    @property
    def next_sample(self) -> int:
        """Index of the next disk sample (in the state, so a compiled caller steps it)."""
        return int(self._rec["next"])

    @next_sample.setter
    def next_sample(self, k: int) -> None:
        self._rec["next"] = k

    def refill_due(self) -> bool:
        """Return True if the next :meth:`step` needs a new flutter block (:meth:`refill`)."""
        return self.next_sample % _BLOCK == 0

    def take_sample(self) -> int:
        """Return the index of the next sample and advance it (refilling the block if due)."""
        k = self.next_sample
        if k % _BLOCK == 0:
            self.refill()
        self._rec["next"] = k + 1
        return k

    def refill(self) -> None:
        """Draw the next flutter block (every _BLOCK samples, before the first of them)."""
        x = self._nrro_rng.standard_normal(_BLOCK)
        y, self._zi = signal.sosfilt(self._sos, x, zi=self._zi)
        self.buf[:] = y * self._nrro_gain

    def step(self) -> tuple[float, float, float, float]:
        k = self.take_sample()
        return disk_step(self.prm, self.harm, self.buf, self.st, k)

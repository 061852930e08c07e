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
Training signals for the identification phase (paper section 4: 0-2 s).

"AIC only drives the PZT bender without control by using a training signal so as to capture
plant dynamics P(z)".

Two kinds, both seeded and available per sample (:meth:`TrainingSignal.step`) or as arrays
(:meth:`TrainingSignal.generate`, bit-identical to repeated ``step``):

* ``"noise"`` - band-limited white Gaussian noise: white N(0, 1) through a Butterworth
  low-pass (``band_low_hz`` = 0) or band-pass, scaled so the *stationary* rms is ``rms_nm``
  (the scale uses the filter's exact noise-power gain sum(h^2), not the sample rms of a
  record, so the per-sample generator needs no look-ahead). The filter is warmed up at
  reset, so the signal is stationary from its first sample.
* ``"prbs"`` - a maximum-length sequence (MLS) of ``prbs_bits`` bits, values +/- rms_nm,
  each bit held ``prbs_clock_divider`` samples. The seed only picks the starting phase of
  the (unique per length) sequence.

Why they are persistently exciting (so W converges to W0 = R^-1 P, eq. 21)
-------------------------------------------------------------------------
The NLMS/LMS weight error decays mode by mode with the eigenvalues of R = E{X X^T}
(eq. 27-33); a mode with lambda_i = 0 is never corrected. A signal is persistently exciting
of order N when its N x N autocorrelation matrix R is positive definite. The eigenvalues of
the Toeplitz R lie between the minimum and maximum of the signal's power spectral density
and sample it across the band, so:

* band-limited noise has a continuous, positive PSD over its passband - every FIR mode whose
  frequency lies in the passband is excited with lambda comparable to the in-band PSD. Put
  the passband over the plant band (the compensated head has its resonances at 2000 and
  10 000 rad/s = 318 and 1592 Hz; the default passband 0-3000 Hz covers both with margin and
  the spindle harmonics of the disk runout at 90 Hz k). Modes above the passband are only
  weakly excited (the Butterworth skirt is small but non-zero, so R stays positive
  definite), so the model outside the band converges slowly and stays near its initial
  value - harmless, since the command signals the controller sees are in band as well.
  ``band_high_hz`` = 0 gives white noise up to Nyquist: R = sigma^2 I, all modes equal,
  the fastest and most uniform convergence, at the price of spending drive power where the
  plant does not respond.
* an MLS of period L = 2^n - 1 has the two-valued periodic autocorrelation r(0) = a^2,
  r(m) = -a^2 / L (m != 0 mod L): its R is a^2 ((1 + 1/L) I - (1/L) 1 1^T), positive definite
  for any N <= L, i.e. it is persistently exciting of order L with a flat line spectrum
  (lines at multiples of f_s / L). Choose L >= N (100 taps: n >= 7; default n = 10,
  L = 1023). Holding each bit m samples shapes the spectrum as sinc^2 with nulls at
  multiples of f_s / m - keep f_s / m above the plant band.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Union

import numpy as np
from scipy import signal

from nfodd_common.biquad import SosFilter
from nfodd_common.constants import FILTER_CORNER_MAX_HZ, SAMPLE_RATE_HZ
from nfodd_common.kernels import njit
from nfodd_common.params import ConfigError, param
from nfodd_common.random_stream import BlockStream
from nfodd_common.state import StateLayout, as_record, state_field

_WARMUP_SAMPLES = 4096  # settles the shaping filter before sample 0 (>= 0.4 s of its dynamics)
#: step() hands noise out of blocks filtered by sosfilt (bit-identical to per-sample filtering,
#: nfodd_common.biquad) of this many samples
_STEP_BLOCK = 1024

KINDS = ("noise", "prbs")


@dataclass
class TrainingConfig:
    """Identification training signal (drive to the compensated head loop, nm)."""

    kind: str = param(
        "noise", "'noise' (band-limited white Gaussian) or 'prbs' (maximum-length sequence)")
    rms_nm: float = param(500.0, "rms amplitude of the training signal (nm); prbs: +/- this value",
                          0.0, 1.0e6)
    band_low_hz: float = param(0.0, "noise: lower band edge (Hz); 0 = low-pass (includes DC)", 0.0,
                               FILTER_CORNER_MAX_HZ)
    band_high_hz: float = param(
        3000.0, "noise: upper band edge (Hz); 0 = white up to Nyquist", 0.0, FILTER_CORNER_MAX_HZ)
    filter_order: int = param(4, "noise: Butterworth order of the band-limiting filter", 1, 10)
    prbs_bits: int = param(10, "prbs: register length n, period 2^n - 1 bits", 2, 20)
    prbs_clock_divider: int = param(
        1, "prbs: samples per bit (spectral nulls at multiples of 10 kHz / this)", 1, 1000)
    duration_s: float = param(
        2.0, "length of the identification phase (s); paper: 0-2 s", 0.0, 3600.0)


#: The position ``TrainingSignal.tst`` of the noise block ``blk``.
TRAINING_POS = StateLayout("training signal position", {
    "pos": "next sample of the block", "samples": "samples handed out so far"})
_TS = TRAINING_POS.dtype


@njit
def training_exhausted(blk, tst):
    """Return True when the block is used up (:meth:`TrainingSignal.step` refills it)."""
    return as_record(tst, _TS).pos >= blk.size


@njit
def training_take(blk, tst):
    """Return the next sample of a block that is not exhausted (a compiled caller's step)."""
    t = as_record(tst, _TS)
    pos = int(t.pos)
    t.pos = pos + 1
    t.samples += 1.0
    return blk[pos]


class TrainingSignal:
    """
    Per-sample or block generator of a training signal (nm); deterministic for a seed.

    ``step`` (noise) hands out the float64 block ``blk`` at the position ``tst``
    (:data:`TRAINING_POS`): arrays a compiled caller (the controller's kernel) can read and step
    too (:func:`training_take`), refilled here when exhausted.
    """

    samples = state_field("_tpos", "samples", int, doc="samples handed out so far")
    _pos = state_field("_tpos", "pos", int)

    @property
    def _tpos(self):
        return TRAINING_POS.record(self.tst)  # tst may be rebound to a view of a packed buffer

    def __init__(self, config: Optional[TrainingConfig] = None,
                 seed: Union[int, np.random.SeedSequence, None] = 0):
        self.config = config if config is not None else TrainingConfig()
        c = self.config
        if c.kind not in KINDS:
            raise ConfigError(f"training kind must be one of {KINDS}, got {c.kind!r}")
        self._seed_seq = (seed if isinstance(seed, np.random.SeedSequence)
                          else np.random.SeedSequence(seed))
        self._sos = None
        self._scale = 0.0
        if c.kind == "noise":
            self._sos = _band_filter(c.band_low_hz, c.band_high_hz, c.filter_order)
            if self._sos is None:
                self._scale = c.rms_nm
            else:
                # Exact noise-power gain of the filter: sum of the squared impulse response.
                imp = np.zeros(1 << 16)
                imp[0] = 1.0
                h = signal.sosfilt(self._sos, imp)
                self._scale = c.rms_nm / float(np.sqrt(np.dot(h, h)))
        self.reset()

    def reset(self) -> None:
        """Restart the sequence from the seed."""
        c = self.config
        self.tst = TRAINING_POS.zeros()
        self.blk = np.zeros(_STEP_BLOCK)  # samples filtered ahead for step()
        self._pos = _STEP_BLOCK  # exhausted: filtered before its first use
        self.samples = 0
        gen = np.random.Generator(np.random.PCG64(self._seed_seq))
        if c.kind == "noise":
            self._noise = BlockStream(gen.standard_normal)
            if self._sos is not None:
                _, zf = signal.sosfilt(self._sos, self._noise.take(_WARMUP_SAMPLES),
                                       zi=np.zeros((self._sos.shape[0], 2)))
                self._filter = SosFilter(self._sos, zi=zf)
        else:
            state = gen.integers(0, 2, size=c.prbs_bits).astype(np.int8)
            if not state.any():
                state[0] = 1  # the all-zero state is the LFSR's fixed point
            bits, _ = signal.max_len_seq(c.prbs_bits, state=state)
            seq = np.where(bits > 0, c.rms_nm, -c.rms_nm)
            self._period = np.repeat(seq, c.prbs_clock_divider).astype(float)
            self._period_list = self._period.tolist()

    @property
    def n_samples(self) -> int:
        """Return the samples in the configured identification phase (duration_s at 10 kHz)."""
        return int(round(self.config.duration_s * SAMPLE_RATE_HZ))

    # --------------------------------------------------------------- output
    def step(self) -> float:
        """Return the next sample (nm)."""
        k = self.samples
        self.samples = k + 1
        if self.config.kind == "prbs":
            p = self._period_list
            return p[k % len(p)]
        i = self._pos
        if i >= _STEP_BLOCK:
            self.blk[:] = self._filtered(_STEP_BLOCK)
            i = 0
        self._pos = i + 1
        return float(self.blk[i])

    def _filtered(self, n: int) -> np.ndarray:
        """Return the next n noise samples, scaled and filtered (whole-record sosfilt)."""
        x = self._noise.take(n)
        if self._sos is not None:
            x, self._filter.zi = signal.sosfilt(self._sos, x, zi=self._filter.zi)
        return self._scale * x

    def generate(self, n: Optional[int] = None) -> np.ndarray:
        """Return the next n samples (default: the identification phase) as an array."""
        n = self.n_samples if n is None else int(n)
        k = self.samples
        self.samples = k + n
        if self.config.kind == "prbs":
            return self._period[np.arange(k, k + n) % self._period.size]
        i = self._pos
        ahead = self.blk[i:i + n].copy()  # filtered ahead by step()
        self._pos = i + len(ahead)
        if len(ahead) == n:
            return ahead
        return np.concatenate((ahead, self._filtered(n - len(ahead))))


def _band_filter(low_hz: float, high_hz: float, order: int) -> Optional[np.ndarray]:
    if high_hz <= 0.0 and low_hz <= 0.0:
        return None
    if high_hz <= 0.0:
        return signal.butter(order, low_hz, btype="highpass", fs=SAMPLE_RATE_HZ, output="sos")
    if low_hz <= 0.0:
        return signal.butter(order, high_hz, btype="lowpass", fs=SAMPLE_RATE_HZ, output="sos")
    if not low_hz < high_hz:
        raise ConfigError(f"band_low_hz ({low_hz}) must be below band_high_hz ({high_hz})")
    return signal.butter(order, [low_hz, high_hz], btype="bandpass", fs=SAMPLE_RATE_HZ,
                         output="sos")


def band_limited_noise(n: int, rms_nm: float = 500.0, band_hz: tuple = (0.0, 3000.0),
                       order: int = 4, seed: int = 0) -> np.ndarray:
    """Return n samples of band-limited white Gaussian noise (nm); see :class:`TrainingSignal`."""
    cfg = TrainingConfig(kind="noise", rms_nm=rms_nm, band_low_hz=band_hz[0],
                         band_high_hz=band_hz[1], filter_order=order)
    return TrainingSignal(cfg, seed).generate(n)


def prbs(n: int, rms_nm: float = 500.0, bits: int = 10, clock_divider: int = 1,
         seed: int = 0) -> np.ndarray:
    """Return n samples of a +/- rms_nm maximum-length sequence; see :class:`TrainingSignal`."""
    cfg = TrainingConfig(kind="prbs", rms_nm=rms_nm, prbs_bits=bits,
                         prbs_clock_divider=clock_divider)
    return TrainingSignal(cfg, seed).generate(n)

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
Dual laser Doppler vibrometer (LDV) and A/D card of the nfodd rig (paper section 4, fig. 5/11).

Beam 1 looks at the slider (pickup head), beam 2 at the disk surface under the head. Each
beam's displacement output is sampled by an A/D card at 10 kHz; the flying height is beam 1
minus beam 2 (sign convention of ``nfodd_common.topics``: slider minus disk).

What is modelled, per beam, in signal order (each stage is a config field; 0 disables it)
-----------------------------------------------------------------------------------------
The plant hands us the true displacement x(k) at the sample instants t_k = k x 100 us.

1. **Doppler / velocity channel.** An LDV senses velocity: the Doppler shift
   f_D = 2 v / lambda. In discrete time the motion between two samples is the increment
   dx(k) = x(k) - x(k-1) = v_mean(k) * T_s, so the decoder is simulated on dx (nm per
   sample = velocity x T_s). Before the first sample the surface is taken to be at rest
   (dx(0) = 0), which is also the only start-up transient of the model.
2. **Velocity (tracking) range** ``velocity_range_m_per_s``: a decoder can only follow
   Doppler frequencies up to its range (e.g. 0.5 m/s). Faster motion is clipped to the
   range - the excess motion is lost (a slew-rate limit on the displacement output) and
   the sample is flagged as saturated.
3. **Decoder bandwidth** ``decoder_bandwidth_hz``: the demodulator's output low-pass, a
   2nd-order Butterworth (default 20 kHz, a typical velocity-decoder bandwidth). A 20 kHz
   filter is above the 5 kHz Nyquist frequency of this 10 kHz simulation and cannot be
   realised as such; what it does in band is a group delay of sqrt(2) / (2 pi f_c)
   (11.3 us = 0.11 samples at 20 kHz) with a magnitude within 0.03 % of 1 up to 3 kHz. So
   for f_c > 0.45 f_s the decoder is realised as a first-order Thiran all-pass with exactly
   that DC group delay D (in samples): H(z) = (a + z^-1) / (1 + a z^-1), a = (1 - D)/(1 + D)
   - unit magnitude, phase delay within 0.3 % of the true filter's at 318 Hz, 3 % at 1 kHz
   and 9 % at 1.6 kHz (the head resonances), i.e. phase errors below 0.6 degree in band.
   For f_c <= 0.45 f_s it is a digital (bilinear, pre-warped) Butterworth. 0 = ideal. Both
   have unity DC gain and are linear, so filtering the velocity and then integrating equals
   filtering the displacement: no drift.
4. **Velocity noise floor** ``velocity_noise_um_per_s_rms``: white noise at the decoder
   output, rms over the sampled band 0 ... f_s/2 (density = rms / sqrt(f_s/2)). It is
   *integrated* by step 5, so it produces a random walk of the displacement
   (std grows as T_s * rms * sqrt(k)). Default 0, see "drift" below.
5. **Integration to displacement** (the displacement decoder):
   x_d(k) = a * x_d(k-1) + dx(k) with a = exp(-2 pi f_leak T_s). With
   ``integrator_leak_hz`` = 0 (default) a = 1 exactly and, with the other stages ideal,
   the rectangular sum of the backward differences returns x(k) - x(0) to float rounding.
6. **Calibration** ``zero_at_start`` / ``zero_offset_nm``: an interferometer measures
   displacement *changes* only, so the displacement decoder is reset at start: the first
   sample reads ``zero_offset_nm`` and later samples read x(k) - x(0) + zero_offset_nm.
   With the slider resting on the disk at start (contact start-stop, before spin-up)
   both beams zero at the contact position and the measured flying height is the true
   gap. ``zero_at_start`` = False instead initialises the decoder with the true value
   x(0) + ``zero_offset_nm`` (an idealised absolute calibration, e.g. against a reference
   gauge; not something an LDV does by itself, but convenient for simulation).
7. **Displacement noise floor** ``displacement_noise_nm_rms``: the decoder's resolution
   (phase noise of the fringe interpolation + output electronics), white, not integrated.
8. **Displacement output range** ``displacement_range_nm``: the analog output clips at
   +/- range (e.g. +/- 10 V for +/- 20 um); clipped samples are flagged.
9. **Anti-alias filter** (optional, ``antialias_cutoff_hz`` > 0): Butterworth of
   ``antialias_order`` in front of the A/D. As for the decoder, content above Nyquist
   never reaches this model (the plant is already sampled), so only the filter's in-band
   magnitude and phase are reproduced (bilinear, pre-warped). Its state starts in steady
   state at the calibrated start value, so it adds no start-up transient.
10. **Sample-and-hold + A/D** ``adc_bits`` / ``adc_full_scale_nm``: the track-and-hold
    takes the analog value at t_k (one conversion per 100 us, held until the next; the
    D/A-side ZOH is the plant's business). A mid-tread quantiser with step
    q = 2 * full_scale / 2**bits maps to codes round(x / q) (round half to even) clipped
    to [-2**(bits-1), 2**(bits-1) - 1]; over-range samples are flagged. ``adc_bits`` = 0
    is an ideal converter (no quantisation, no over-range).
11. **Speckle dropout** ``dropout_probability`` / ``dropout_max_samples``: on a rough or
    moving surface the speckle pattern can put a dark speckle on the detector and the
    Doppler signal fades. At every sample that is not already in a dropout a dropout
    starts with probability p; it lasts 1 ... ``dropout_max_samples`` samples (uniform).
    During a dropout the acquisition holds the last good sample (the signal-level monitor
    flags "no signal", the sample is held) and ``dropout`` is True; ``dropout_count``
    counts onsets. ``dropout_loses_motion`` chooses what the decoder does meanwhile:
    False (default) - the fade is shallow enough for the decoder to stay in lock, so the
    output rejoins the true displacement when the signal returns; True - the decoder
    loses the fringe count, the motion during the dropout is missing forever (a
    permanent offset, as with a real fringe counter; bled off only by a leaky
    integrator). No dropout can start at the very first (calibration) sample.

Validity
--------
Every sample carries its validity: per beam ``dropout`` (every held sample of a dropout) and
``saturated`` (clipped: stage 2, 8 or 10 saturated), and for both beams the bit mask
``DualLdv.last_validity`` with the bits of ``nfodd_common.topics`` (``LDV_DISK_DROPOUT`` ...),
which the node publishes on ``/nfodd/ldv/validity``. The measured value of an invalid sample
is still what the instrument outputs (the held or the clipped value); consumers decide.

Drift, honestly
---------------
Integrating an analog velocity signal drifts (noise -> random walk, bias -> ramp). A
displacement decoder avoids that by counting/interpolating the interference phase, which
*is* the displacement; its noise is bounded and white (stage 7). That is what the paper's
LDVs are used as ("a single laser beam for displacement sensing"), and it is what we
model by default: the integrator of stage 5 is exact (no leak) and only integrates the
noise-free Doppler increments, so the default instrument is DC-coupled and drift-free -
which matters, because the controller regulates the *average* flying height, a DC value
that a high-pass (leaky integrator) would erase. If you switch on the velocity noise
(studying a velocity-integrating instrument) you get the physical random walk; a leak
``integrator_leak_hz`` bounds it at the price of high-passing the displacement with that
corner (keep it far below the 90 Hz spindle frequency, and know the mean flying height
then decays towards zero with time constant 1 / (2 pi f_leak)).

Configuration
-------------
:class:`LdvConfig` per beam, :class:`DualLdvConfig` with ``slider`` (beam 1) and ``disk``
(beam 2). Flat overrides (YAML, ROS parameters) via :func:`dual_ldv_config_from_mapping`:
``<field>`` sets both beams, ``slider_<field>`` / ``disk_<field>`` one beam (and wins).

Randomness and speed
--------------------
Every noise source of every beam has its own ``numpy.random.Generator`` spawned from one
``SeedSequence(seed)``; numbers are drawn in blocks and consumed one per sample (or, for
the dropout length, one per onset), so a stream's values do not depend on how the run is
cut into blocks. Disabled sources draw nothing. ``step`` works on Python floats only.

Size (over 500 lines, on purpose): the stages above are one beam's signal chain, documented here
with their theory and run by one numba kernel per sample on packed state; splitting the chain
would separate each stage's description from the code that implements it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Union

import numpy as np
from scipy import signal

from nfodd_common.biquad import SosFilter, sos_step
from nfodd_common import topics as T
from nfodd_common.constants import FILTER_CORNER_MAX_HZ, SAMPLE_PERIOD_S, SAMPLE_RATE_HZ
from nfodd_common.kernels import njit, view1, view2
from nfodd_common.params import ConfigError, check_value, describe, param
from nfodd_common.random_stream import BLOCK
from nfodd_common.state import StateLayout, array_slots, as_record, pack_named, record_view, \
    state_field

SeedLike = Union[int, np.random.SeedSequence, None]


@dataclass
class LdvConfig:
    """One LDV beam plus its A/D channel. 0 disables a stage (see the module docstring)."""

    velocity_range_m_per_s: float = param(
        0.5, "velocity decoder tracking range (m/s); faster motion is clipped and flagged; 0 = "
        "unlimited", 0.0, 100.0)
    decoder_bandwidth_hz: float = param(
        20000.0, "velocity decoder bandwidth (Hz), 2nd-order Butterworth; above 4.5 kHz realised "
        "as its in-band group delay (Thiran all-pass), below as a digital Butterworth; 0 = "
        "ideal; a corner below 0.01 Hz is designed at 0.01 Hz",
        0.0, 1.0e6)
    velocity_noise_um_per_s_rms: float = param(
        0.0, "white velocity noise at the decoder output, rms over 0..5 kHz (um/s); integrated, "
        "so it random-walks the displacement", 0.0, 1.0e6)
    integrator_leak_hz: float = param(
        0.0, "corner of the leaky displacement integrator (Hz); 0 = exact, DC-coupled integration",
        0.0, 10.0)
    zero_at_start: bool = param(
        True, "true: the displacement decoder is reset at the first sample (reads "
        "zero_offset_nm); false: it starts at the true displacement + zero_offset_nm")
    zero_offset_nm: float = param(
        0.0, "reading of the first sample relative to the calibration (nm)", -1.0e7, 1.0e7)
    displacement_noise_nm_rms: float = param(
        1.0, "white displacement noise of the displacement decoder output, rms (nm)", 0.0, 1.0e5)
    displacement_range_nm: float = param(
        20000.0, "displacement output range, +/- (nm); beyond it the output clips and is flagged; "
        "0 = unlimited", 0.0, 1.0e8)
    antialias_cutoff_hz: float = param(
        0.0, "anti-alias Butterworth low-pass cutoff (Hz) in front of the A/D; 0 = no filter; "
        "a corner below 0.01 Hz is designed at 0.01 Hz",
        0.0, FILTER_CORNER_MAX_HZ)
    antialias_order: int = param(2, "anti-alias filter order", 1, 8)
    adc_bits: int = param(
        16, "A/D resolution (bits); 0 = ideal converter (no quantisation, no over-range)", 0, 32)
    adc_full_scale_nm: float = param(
        10000.0, "A/D full scale, +/- (nm); quantisation step = 2 * full scale / 2**bits",
        1.0e-3, 1.0e8)
    dropout_probability: float = param(
        1.0e-5, "probability per sample (outside a dropout) that a speckle dropout starts",
        0.0, 0.5)
    dropout_max_samples: int = param(4, "a dropout lasts 1..this many samples (uniform)", 1, 10000)
    dropout_loses_motion: bool = param(
        False, "true: the decoder loses the fringe count during a dropout (permanent offset); "
        "false: only the A/D sample is held and the output rejoins the truth")


def _disk_beam_default() -> LdvConfig:
    # The disk beam looks at a rotating surface: the speckle pattern sweeps across the
    # detector, so signal fades are more frequent than on the (nearly still) slider.
    return LdvConfig(dropout_probability=5.0e-5)


@dataclass
class DualLdvConfig:
    """Beam 1 (slider) and beam 2 (disk); flat overrides: :func:`dual_ldv_config_from_mapping`."""

    slider: LdvConfig = dataclasses.field(
        default_factory=LdvConfig, metadata={"description": "beam 1, on the slider (pickup head)"})
    disk: LdvConfig = dataclasses.field(
        default_factory=_disk_beam_default,
        metadata={"description": "beam 2, on the disk surface"})


BEAMS = ("slider", "disk")


def dual_ldv_config_from_mapping(values: Optional[Mapping[str, Any]] = None) -> DualLdvConfig:
    """
    Build a :class:`DualLdvConfig` from defaults and a flat (YAML / ROS parameter) mapping.

    Scheme: ``<field>`` (an :class:`LdvConfig` field name, e.g. ``adc_bits``) sets both beams;
    ``slider_<field>`` / ``disk_<field>`` set one beam and win over the unprefixed key,
    whatever the order. Nested ``{"slider": {...}, "disk": {...}}`` mappings are accepted
    too. Every value is validated (type and range); unknown keys raise ``ConfigError``.
    """
    values = dict(values or {})
    common: dict = {}
    per_beam: dict = {b: {} for b in BEAMS}
    field_names = {f.name for f in dataclasses.fields(LdvConfig)}
    for key, value in values.items():
        if key in BEAMS and isinstance(value, Mapping):
            for sub, v in value.items():
                per_beam[key][sub] = check_value(LdvConfig, sub, v)
            continue
        for beam in BEAMS:
            prefix = beam + "_"
            if key.startswith(prefix) and key[len(prefix):] in field_names:
                name = key[len(prefix):]
                per_beam[beam][name] = check_value(LdvConfig, name, value)
                break
        else:
            if key not in field_names:
                raise ConfigError(
                    f"DualLdvConfig: unknown parameter '{key}' (use <field>, slider_<field> or "
                    f"disk_<field> with <field> one of: {', '.join(sorted(field_names))})")
            common[key] = check_value(LdvConfig, key, value)
    defaults = DualLdvConfig()
    beams = {}
    for beam in BEAMS:
        merged = dataclasses.asdict(getattr(defaults, beam))
        merged.update(common)
        merged.update(per_beam[beam])
        beams[beam] = LdvConfig(**merged)
    return DualLdvConfig(**beams)


def dual_ldv_config_to_mapping(cfg: DualLdvConfig) -> dict:
    """Return the config as a flat ``slider_<field>`` / ``disk_<field>`` dict (the inverse)."""
    out = {}
    for beam in BEAMS:
        for name, value in dataclasses.asdict(getattr(cfg, beam)).items():
            out[f"{beam}_{name}"] = value
    return out


def describe_dual_ldv_config() -> list[dict]:
    """Flat parameter metadata (name, default, type, description, lo, hi) for node declarations."""
    defaults = DualLdvConfig()
    out = []
    for beam in BEAMS:
        beam_default = getattr(defaults, beam)
        for d in describe(LdvConfig):
            d = dict(d)
            d["default"] = getattr(beam_default, d["name"])
            label = "1 (slider)" if beam == "slider" else "2 (disk)"
            d["description"] = f"beam {label}: {d['description']}"
            d["name"] = f"{beam}_{d['name']}"
            out.append(d)
    return out


#: Lowest corner a filter is designed for (Hz): a positive corner below it is designed at it
#: (both pass DC only over any run; scipy cannot design 1e-300 Hz: the safety audit).
FILTER_CORNER_MIN_HZ = 0.01


def _sos_or_none(cutoff_hz: float, order: int) -> Optional[np.ndarray]:
    if cutoff_hz <= 0.0:
        return None
    cutoff_hz = max(cutoff_hz, FILTER_CORNER_MIN_HZ)
    return signal.butter(order, cutoff_hz, btype="low", fs=SAMPLE_RATE_HZ, output="sos")


def _decoder_sos(cutoff_hz: float) -> Optional[np.ndarray]:
    """Velocity decoder as one second-order section (see stage 3 of the module docstring)."""
    if cutoff_hz <= 0.0:
        return None
    cutoff_hz = max(cutoff_hz, FILTER_CORNER_MIN_HZ)
    if cutoff_hz <= FILTER_CORNER_MAX_HZ:
        return signal.butter(2, cutoff_hz, btype="low", fs=SAMPLE_RATE_HZ, output="sos")
    # DC group delay of a 2nd-order Butterworth, sqrt(2)/omega_c, in samples (< 0.5 here).
    delay = math.sqrt(2.0) / (2.0 * math.pi * cutoff_hz * SAMPLE_PERIOD_S)
    a = (1.0 - delay) / (1.0 + delay)
    return np.array([[a, 1.0, 0.0, 1.0, a, 0.0]])


#: One beam's parameters as :func:`ldv_step` reads them (nm per sample for the Doppler
#: increments).
LDV_PARAMS = StateLayout("LDV beam parameters", {
    "dx_max": "velocity range as an increment (nm per sample; 0: unlimited)",
    "vn_sigma": "velocity noise as an increment (nm per sample, rms)",
    "leak": "integrator factor a (1: exact integration)",
    "dn_sigma": "displacement noise (nm rms)", "range": "output range (nm; 0: unlimited)",
    "q": "A/D step (nm; 0: ideal converter)", "code_min": "lowest A/D code",
    "code_max": "highest A/D code", "p_drop": "dropout onset probability per sample",
    "drop_max": "longest dropout (samples)", "loses_motion": "1: a dropout loses the motion",
    "dropout_bit": "validity bit of a dropout", "clipped_bit": "validity bit of a clip"})
#: One beam's state and counters (:func:`ldv_step`), the positions in its noise rows, and
#: the samples the noise blocks surely last and whether the beam is calibrated
#: (:meth:`Ldv.prepare_sample`).
LDV_STATE = StateLayout("LDV beam state", {
    "prev_true": "true displacement of the last sample (nm)",
    "x_int": "displacement decoder's integrator (nm)", "offset": "calibration offset (nm)",
    "drop_left": "held samples left in the current dropout",
    "last_out": "last output (nm; a dropout holds it)",
    "dropout": "1: the last sample is held", "saturated": "1: a stage saturated",
    "validity": "validity bit mask of the last sample", "dropout_count": "dropout onsets",
    "dropout_samples": "held samples", "vel_sat": "velocity range clips",
    "range_sat": "output range clips", "adc_over": "A/D over-range samples",
    "samples": "samples", "sat_samples": "samples with any stage saturated",
    ("pos", 4): "next position in each noise row",
    "safe": "samples the noise blocks surely last", "started": "1: calibrated"})
#: The arrays of a beam's packed buffer (:attr:`Ldv.packed`): parameters, state, noise
#: blocks, decoder and anti-alias sections.
LDV = array_slots("LdvArrays", "prm", "st", "noise", "dec", "aa")
_PRM, _ST = LDV_PARAMS.dtype, LDV_STATE.dtype
#: Rows of the noise blocks: velocity noise, displacement noise, dropout onset, dropout length.
R_VN, R_DN, R_DU, R_DL = 0, 1, 2, 3


@njit
def _draw(s, noise, row):
    i = int(s.pos[row])
    s.pos[row] = i + 1
    return noise[row, i]


@njit
def ldv_step(prm, st, noise, dec, aa, true_nm, first):
    """
    One sample of one beam (:meth:`Ldv.step`): measured displacement (nm); state in place.

    ``dec``/``aa``: packed sections of the decoder and anti-alias filters (0 rows: none);
    ``noise``: the beam's blocks of random numbers, one row per stream, each with room for
    this sample's draw (the caller refills an exhausted row first); ``first``: the first
    sample (the caller calibrated the start, :meth:`Ldv.prepare_sample`). ``prm`` / ``st``:
    :data:`LDV_PARAMS` / :data:`LDV_STATE`.
    """
    p = as_record(prm, _PRM)
    s = as_record(st, _ST)
    if first:
        dx = 0.0  # at rest before the first sample
    else:
        dx = true_nm - s.prev_true
    s.prev_true = true_nm
    sat = False
    # (2) Doppler frequency beyond the decoder's tracking range is lost.
    m = p.dx_max
    if m > 0.0 and (dx > m or dx < -m):
        dx = m if dx > 0.0 else -m
        sat = True
        s.vel_sat += 1
    # (3) decoder output low-pass.
    if dec.shape[0] > 0:
        dx = sos_step(dec, dx)
    # (4) velocity noise floor at the decoder output.
    if p.vn_sigma > 0.0:
        dx = dx + p.vn_sigma * _draw(s, noise, R_VN)
    # (11) speckle dropout: one onset draw per sample; length drawn at onset.
    drop = False
    if p.p_drop > 0.0:
        u = _draw(s, noise, R_DU)
        if s.drop_left > 0:
            s.drop_left -= 1
            drop = True
        elif u < p.p_drop and not first:
            s.drop_left = int(_draw(s, noise, R_DL) * p.drop_max)  # length - 1
            drop = True
            s.dropout_count += 1
        if drop:
            s.dropout_samples += 1
            if p.loses_motion != 0.0:
                dx = 0.0
    # (5) displacement decoder: (leaky) integration of the increments.
    x = s.x_int * p.leak + dx
    s.x_int = x
    x = x + s.offset
    # (7) displacement noise floor.
    if p.dn_sigma > 0.0:
        x = x + p.dn_sigma * _draw(s, noise, R_DN)
    # (8) output range.
    r = p.range
    if r > 0.0 and (x > r or x < -r):
        x = r if x > 0.0 else -r
        sat = True
        s.range_sat += 1
    # (9) anti-alias filter.
    if aa.shape[0] > 0:
        x = sos_step(aa, x)
    # (10) sample-and-hold + quantiser (round half to even, as Python's round).
    q = p.q
    if q > 0.0:
        code = np.rint(x / q)
        if code > p.code_max or code < p.code_min:
            code = p.code_max if code > 0 else p.code_min
            sat = True
            s.adc_over += 1
        x = code * q
    if drop:
        x = s.last_out
    s.last_out = x
    s.dropout = drop
    s.saturated = sat
    dbit = int(p.dropout_bit)
    cbit = int(p.clipped_bit)
    if sat:
        s.sat_samples += 1
        s.validity = (cbit | dbit) if drop else cbit
    else:
        s.validity = dbit if drop else 0
    s.samples += 1
    return x


@njit
def dual_ldv_step(dprm, dst, dnoise, ddec, daa, dtrue, dfirst,
                  sprm, sst, snoise, sdec, saa, strue, sfirst):
    """Both beams of one sample (:meth:`DualLdv.step`): (disk, slider, validity mask)."""
    d = ldv_step(dprm, dst, dnoise, ddec, daa, dtrue, dfirst)
    s = ldv_step(sprm, sst, snoise, sdec, saa, strue, sfirst)
    return d, s, int(as_record(dst, _ST).validity) | int(as_record(sst, _ST).validity)


@njit
def dual_ldv_step_packed(dA, dtrue, dfirst, sA, strue, sfirst):
    """:func:`dual_ldv_step` on the beams' packed buffers (:attr:`Ldv.packed`)."""
    return dual_ldv_step(view1(dA, LDV.prm), view1(dA, LDV.st), view2(dA, LDV.noise),
                         view2(dA, LDV.dec), view2(dA, LDV.aa), dtrue, dfirst,
                         view1(sA, LDV.prm), view1(sA, LDV.st), view2(sA, LDV.noise),
                         view2(sA, LDV.dec), view2(sA, LDV.aa), strue, sfirst)


@njit
def dual_ldv_fast(dA, sA, disk_true_nm, slider_true_nm):
    """
    Run the common sample of :meth:`DualLdv.step` compiled, or decline it with no side effect.

    Declines (first value False) when a beam is not calibrated yet or a noise block may run
    out (Python refills it, :meth:`Ldv.prepare_sample`). Returns (done, disk, slider, validity).
    """
    ds = record_view(dA, LDV.st, _ST)
    ss = record_view(sA, LDV.st, _ST)
    if ds.safe <= 0.0 or ss.safe <= 0.0 or ds.started == 0.0 or ss.started == 0.0:
        return False, 0.0, 0.0, 0
    ds.safe -= 1.0
    ss.safe -= 1.0
    d, s, v = dual_ldv_step_packed(dA, disk_true_nm, False, sA, slider_true_nm, False)
    return True, d, s, v


def _counter(name: str, kind=int, doc: str = ""):
    return property(lambda self: kind(self._rec[name]), doc=doc)


class Ldv:
    """
    One LDV beam + A/D channel. ``step(true_nm) -> measured_nm`` once per 100 us sample.

    Per-sample flags of the last sample: ``dropout``, ``saturated`` (any of velocity range,
    displacement range, A/D over-range), and both as the int bit mask ``validity``: 0 for a
    valid sample, ``dropout_bit`` for a dropout (the held sample), ``clipped_bit`` for a
    saturated one (both bits if both). The bits default to the disk beam's of
    ``nfodd_common.topics`` (1, 2); :class:`DualLdv` gives the slider beam its own. Counters:
    ``dropout_count`` (onsets), ``dropout_samples``, ``velocity_saturation_count``,
    ``range_saturation_count``, ``adc_overrange_count``, ``samples``.
    """

    def __init__(self, config: Optional[LdvConfig] = None, seed: SeedLike = 0,
                 dropout_bit: int = T.LDV_DISK_DROPOUT, clipped_bit: int = T.LDV_DISK_CLIPPED):
        self.config = config if config is not None else LdvConfig()
        self.dropout_bit = dropout_bit
        self.clipped_bit = clipped_bit
        seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        # Spawned once: SeedSequence.spawn is stateful, reset() must re-seed the same children.
        self._stream_seqs = seq.spawn(4)
        c = self.config
        # Units inside: nm per sample for the Doppler increments (velocity x T_s).
        self._dx_max = c.velocity_range_m_per_s * 1.0e9 * SAMPLE_PERIOD_S
        self._vn_sigma = c.velocity_noise_um_per_s_rms * 1.0e3 * SAMPLE_PERIOD_S
        self._leak = math.exp(-2.0 * math.pi * c.integrator_leak_hz * SAMPLE_PERIOD_S) \
            if c.integrator_leak_hz > 0.0 else 1.0
        self._dn_sigma = c.displacement_noise_nm_rms
        self._range = c.displacement_range_nm
        dec_sos = _decoder_sos(c.decoder_bandwidth_hz)
        self._aa_sos = _sos_or_none(c.antialias_cutoff_hz, c.antialias_order)
        self._dec = SosFilter(dec_sos) if dec_sos is not None else None
        self._aa = SosFilter(self._aa_sos) if self._aa_sos is not None else None
        none = np.zeros((0, 7))
        self._dec_sec = self._dec.sec if self._dec is not None else none
        self._aa_sec = self._aa.sec if self._aa is not None else none
        if c.adc_bits > 0:
            self.quantisation_step_nm = 2.0 * c.adc_full_scale_nm / (2 ** c.adc_bits)
            self._code_min = -(2 ** (c.adc_bits - 1))
            self._code_max = 2 ** (c.adc_bits - 1) - 1
        else:
            self.quantisation_step_nm = 0.0
            self._code_min = self._code_max = 0
        self._p_drop = c.dropout_probability
        self._drop_max = c.dropout_max_samples
        #: parameters (:data:`LDV_PARAMS`), state (:data:`LDV_STATE`) and noise blocks (R_*)
        #: of :func:`ldv_step`
        self.prm = np.array([self._dx_max, self._vn_sigma, self._leak, self._dn_sigma,
                             self._range, self.quantisation_step_nm, self._code_min,
                             self._code_max, self._p_drop, self._drop_max,
                             float(c.dropout_loses_motion), dropout_bit, clipped_bit], dtype=float)
        #: the kernel's arrays in one buffer (:data:`LDV`); the attributes are views
        self.packed, v = pack_named(LDV, {"prm": self.prm, "st": LDV_STATE.zeros(),
                                          "noise": np.zeros((4, BLOCK)), "dec": self._dec_sec,
                                          "aa": self._aa_sec})
        self.prm, self.st, self.noise = v["prm"], v["st"], v["noise"]
        self._dec_sec, self._aa_sec = v["dec"], v["aa"]
        self._rec = LDV_STATE.record(self.st)
        if self._dec is not None:
            self._dec.sec = self._dec_sec
        if self._aa is not None:
            self._aa.sec = self._aa_sec
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to power-on: streams restart from the seed, decoder not yet zeroed."""
        gens = [np.random.Generator(np.random.PCG64(s)) for s in self._stream_seqs]
        # velocity noise, displacement noise, dropout onset (one per sample), dropout length
        self._draws = (gens[0].standard_normal, gens[1].standard_normal, gens[2].random,
                       gens[3].random)
        self.st[:] = 0.0  # not calibrated yet (started 0)
        self._rec["pos"][:] = BLOCK  # every block exhausted: drawn before its first use
        self._safe = 0  # samples the blocks surely last (each takes at most one per row)
        #: the true displacement the decoder reads as ``zero_offset_nm`` (None: its first
        #: sample's, the power-on calibration; :meth:`zero_at`)
        self.zero_reference_nm: Optional[float] = None
        for f in (self._dec, self._aa):
            if f is not None:
                f.reset()

    def _start(self, true0: float) -> None:
        # Calibration (stage 6): the decoder is zeroed at the first sample.
        c = self.config
        rec = self._rec
        if not c.zero_at_start:
            rec["offset"] = true0 + c.zero_offset_nm
        elif self.zero_reference_nm is not None:
            rec["offset"] = true0 - self.zero_reference_nm + c.zero_offset_nm
        else:
            rec["offset"] = c.zero_offset_nm
        rec["prev_true"] = true0
        if self._aa is not None:
            # Steady state at the start level: the anti-alias filter adds no start transient.
            self._aa.zi = signal.sosfilt_zi(self._aa_sos) * rec["offset"]
        self._started = True

    def prepare_sample(self, true_nm: float) -> bool:
        """Before a kernel step: calibrate on the first sample, refill exhausted noise blocks."""
        first = not self._started
        if first:
            self._start(true_nm)
        if self._safe <= 0:
            pos = self._rec["pos"]
            for row in range(4):
                if pos[row] >= BLOCK:
                    # blocks of BLOCK draws, as nfodd_common.random_stream.BlockStream draws them
                    self.noise[row] = self._draws[row](BLOCK)
                    pos[row] = 0
            self._safe = BLOCK - int(pos.max())
        self._safe -= 1
        return first

    def zero_at(self, reference_nm: float) -> None:
        """
        Calibrate on ``reference_nm`` instead of the first sample (before the first sample).

        The decoder then reads x(k) - reference + ``zero_offset_nm``: what an instrument
        zeroed where the true displacement was ``reference_nm`` reads (a node started again
        in a live session measures on the zero of the session's first sample). No effect
        with ``zero_at_start`` false (absolute calibration).
        """
        if self._started:
            raise RuntimeError("the LDV is calibrated at its first sample: zero_at comes before")
        self.zero_reference_nm = float(reference_nm)

    _started = state_field("_rec", "started", bool)
    _safe = state_field("_rec", "safe", int)
    dropout = _counter("dropout", bool, "the last sample is a held (dropout) sample")
    saturated = _counter("saturated", bool, "a stage saturated on the last sample")
    validity = _counter("validity", int, "validity bit mask of the last sample")
    dropout_count = _counter("dropout_count")
    dropout_samples = _counter("dropout_samples")
    velocity_saturation_count = _counter("vel_sat")
    range_saturation_count = _counter("range_sat")
    adc_overrange_count = _counter("adc_over")
    samples = _counter("samples")

    @property
    def saturation_count(self) -> int:
        """Count the samples on which any stage saturated (velocity, range or A/D)."""
        return int(self._rec["sat_samples"])

    def kernel_args(self, true_nm: float) -> tuple:
        """Arguments of :func:`ldv_step` for the next sample (calibrates, refills)."""
        first = self.prepare_sample(true_nm)
        return (self.prm, self.st, self.noise, self._dec_sec, self._aa_sec, float(true_nm),
                first)

    # ------------------------------------------------------------------ per sample
    def step(self, true_nm: float) -> float:
        """Measured displacement (nm) of one sample, given the true displacement (nm) at t_k."""
        return ldv_step(*self.kernel_args(true_nm))


class DualLdv:
    """
    Beam 1 on the slider and beam 2 on the disk; flying height = beam 1 - beam 2 (nm).

    ``last_validity``: the validity bit mask of the last sample (int, 0 = both beams valid;
    bits ``LDV_DISK_DROPOUT``, ``LDV_DISK_CLIPPED``, ``LDV_SLIDER_DROPOUT``,
    ``LDV_SLIDER_CLIPPED`` of ``nfodd_common.topics``), set by :meth:`step`. A dropout flags
    every held sample; a clipped sample is one on which any stage of the beam saturated.
    """

    def __init__(self, config: Optional[DualLdvConfig] = None, seed: SeedLike = 0):
        self.config = config if config is not None else DualLdvConfig()
        seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        slider_seq, disk_seq = seq.spawn(2)
        self.slider = Ldv(self.config.slider, slider_seq,
                          dropout_bit=T.LDV_SLIDER_DROPOUT, clipped_bit=T.LDV_SLIDER_CLIPPED)
        self.disk = Ldv(self.config.disk, disk_seq,
                        dropout_bit=T.LDV_DISK_DROPOUT, clipped_bit=T.LDV_DISK_CLIPPED)

    def reset(self) -> None:
        """Reset both beams to power-on (see :meth:`Ldv.reset`)."""
        self.slider.reset()
        self.disk.reset()

    def zero_at(self, disk_reference_nm: float, slider_reference_nm: float) -> None:
        """Calibrate both beams on these true displacements (:meth:`Ldv.zero_at`)."""
        self.disk.zero_at(disk_reference_nm)
        self.slider.zero_at(slider_reference_nm)

    @property
    def started(self) -> bool:
        """Return whether the beams measured a sample (and so are calibrated)."""
        return self.disk._started

    @property
    def last_validity(self) -> int:
        """Return the validity bit mask of the last sample (both beams' bits; 0 = valid)."""
        return self.disk.validity | self.slider.validity

    def step(self, disk_true_nm: float, slider_true_nm: float) -> tuple[float, float, float]:
        """
        Measure one 100 us sample: (disk_meas_nm, slider_meas_nm, flying_height_meas_nm).

        Sets :attr:`last_validity` to the sample's validity bit mask.
        """
        dk, sl = self.disk, self.slider
        ok, d, s, _ = dual_ldv_fast(dk.packed, sl.packed, float(disk_true_nm),
                                    float(slider_true_nm))
        if not ok:
            d, s, _ = dual_ldv_step_packed(
                dk.packed, float(disk_true_nm), dk.prepare_sample(disk_true_nm),
                sl.packed, float(slider_true_nm), sl.prepare_sample(slider_true_nm))
        return d, s, s - d

    @property
    def dropout(self) -> bool:
        """Either beam is in a dropout on the last sample."""
        return self.disk.dropout or self.slider.dropout

    @property
    def saturated(self) -> bool:
        """Either beam saturated on the last sample."""
        return self.disk.saturated or self.slider.saturated

    def status(self) -> dict:
        """Counters and flags per beam (for diagnostics)."""
        out = {}
        for name in BEAMS:
            b: Ldv = getattr(self, name)
            out[name] = {
                "samples": b.samples,
                "dropout": b.dropout,
                "saturated": b.saturated,
                "dropout_count": b.dropout_count,
                "dropout_samples": b.dropout_samples,
                "saturation_count": b.saturation_count,
                "velocity_saturation_count": b.velocity_saturation_count,
                "range_saturation_count": b.range_saturation_count,
                "adc_overrange_count": b.adc_overrange_count,
            }
        return out

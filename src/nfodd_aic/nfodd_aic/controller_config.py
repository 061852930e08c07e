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
Configuration of the adaptive inverse controller (:class:`ControllerConfig`) and its checks.

The parameters of paper sections 3.2 and 4 plus the guard, preview, training, setpoint and
harmonic-assist settings; the node declares them from this dataclass (nfodd_common.params).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from nfodd_common import constants as C
from nfodd_common.params import param

MODES = ("flying_height", "tracking", "hysteresis")
#: Values of ``harmonic_gain_estimate``.
HARMONIC_GAIN_ESTIMATES = ("model", "data")


@dataclass
class ControllerConfig:
    """Inverse controller parameters (section 3.2 and 4)."""

    mode: str = param(
        "flying_height",
        "command: flying_height (disk + setpoint), tracking (disk + gap held at control start) "
        "or hysteresis (sine, disk ignored)")
    setpoint_nm: float = param(
        1650.0, "flying-height setpoint (nm)", C.SETPOINT_MIN_NM, C.SETPOINT_MAX_NM,
        read_only=False)  # applied at run time (inverse_controller_node)
    controller_taps: int = param(C.CONTROLLER_TAPS, "FIR length of C_hat", 1, 2000, read_only=True)
    controller_alpha: float = param(
        C.NLMS_ALPHA, "NLMS alpha of the filtered-x update (section 4: as the model)", 0.0, 2.0)
    controller_gamma: float = param(
        C.NLMS_GAMMA, "NLMS gamma of the filtered-x update (um^2)", 0.0, 1.0e6)
    reference_delay_samples: int = param(
        C.REFERENCE_DELAY_SAMPLES, "reference model M(z) = z^-n (section 4: 20)",
        0, 99, read_only=True)
    drive_latency_samples: int = param(
        C.DRIVE_LATENCY_SAMPLES,
        "samples between the measurement a drive is computed from and the sample it is applied "
        "at", 1, 100, read_only=True)
    identification_start_s: float = param(0.0, "training signal from (s)", 0.0, 3600.0)
    identification_end_s: float = param(
        2.0, "training signal until (s); paper: 0-2 s", 0.0, 3600.0)
    control_start_s: float = param(
        6.0, "AIC takes the PZT at (s); paper: 2 s (tracking), 6 s (flying height)", 0.0, 3600.0)
    control_enabled: bool = param(True, "AIC drives the PZT once control_start_s is reached",
                                  read_only=False)  # applied at run time (inverse_controller_node)
    setpoint_schedule: tuple = param(
        (), "flying_height mode: timed setpoint changes, pairs [time_s, setpoint_nm] in "
        "increasing time (a flat list t0, sp0, t1, sp1, ... as a ROS double array; a scenario "
        "file may write [[7.0, 3000], [9.0, 300]]); each is applied before its first sample "
        "as a service call would be (refused ones are logged and leave no change)")
    setpoint_rate_nm_per_s: float = param(
        20000.0, "flying_height mode: a setpoint change reaches the command as a ramp of at "
        "most this rate (nm/s), never a step (a step is a step of the system error: 1350 nm "
        "tripped the guard's error watch); 20000 = 2 nm per sample, a 2850 nm step in 0.14 s, "
        "which the bias channel follows within a few hundred nm", 1.0, 1.0e9)
    setpoint_floor_nm: float = param(
        200.0, "flying_height mode: a setpoint change is refused when setpoint - 3 x the "
        "rms of the system error about its mean (the ripple the loop leaves, over ~0.1 s "
        "under control) would fall below this (nm); 200 = the "
        "plant supervisor's default min_flying_height_nm + guard_margin_nm, its near-contact "
        "band: keep it at least there (scenarios are checked), or an accepted setpoint is a "
        "retract", 0.0, 3000.0)
    split_dc: bool = param(
        True, "train C_hat on the command's variation and give the drive's constant part a "
        "separate one-weight NLMS channel on a constant reference (a bias; not in hysteresis "
        "mode, whose sine has no constant part); False = the paper's single FIR on x")
    dc_reference_um: float = param(
        1.0, "split_dc: the bias channel's constant reference (um); its weight is the bias "
        "drive per um of reference, so its step does not depend on where the LDV's zero puts "
        "the command's mean; with 1 um its filtered reference (the model's DC gain, 0.2-0.9) "
        "is small against controller_gamma and the bias follows at a rate that goes with the "
        "gain squared (~50 ms at 1650 nm, ~0.5 s near 150 nm); 10 um normalises the step "
        "(the same rate at every height: the setpoint-steps scenario) but follows a wrong "
        "model DC gain 10x faster too (flying-height-1650 seed 1009 diverged)", 0.01, 100.0)
    harmonic_orders: int = param(
        0, "spindle-synchronous assist beside the FIR: cancel the residual at harmonics 1..n of "
        "the spindle by a 2-weight filtered-x NLMS each, normalised by the model's gain there "
        "(0 = off, the paper's FIR alone)", 0, 40)
    harmonic_alpha: float = param(0.004, "NLMS alpha of each harmonic channel", 0.0, 1.0)
    harmonic_gain_floor: float = param(
        0.1,
        "a harmonic channel's step is normalised by max(|G_h|, floor x max_h |G_h|)^2: orders "
        "where the model is weak (and least trustworthy) adapt slower instead of with a huge "
        "step", 0.0, 1.0)
    harmonic_gain_estimate: str = param(
        "model",
        "the plant response G_h a harmonic channel's filtered reference and step use: model "
        "(the P_hat copy's response at the order, recomputed for every new copy) or data (the "
        "copy's response as the prior, within +-floor x max_h |G_h|, combined with G_h "
        "measured from the error's response to the drive's changes, revolution by revolution: "
        "Delta e_h = -G_h Delta u_h, where the repeatable disturbance cancels)")
    harmonic_estimate_noise_nm: float = param(
        3.0, "harmonic_gain_estimate data: rms of the per-revolution change of the error's "
        "phasor at an order when the drive does not change (nm; flutter and sensor noise)",
        0.01, 1.0e4)
    harmonic_estimate_transient: float = param(
        0.5, "harmonic_gain_estimate data: a revolution pair's noise at an order also counts "
        "this share of the change of the error at the other orders and of its mean (rms): "
        "after a large change of the drive the response is not yet the steady G_h U_h (the "
        "head loop settles in ~2 revolutions) and its transient leaks into every order", 0.0,
        100.0)
    preview: bool = param(
        True, "lead the command by the reference delay using the previous revolution")
    preview_average_revs: int = param(
        16, "revolutions averaged for the spindle period estimate", 1, 1000)
    preview_smoothing_revs: float = param(
        4.0, "revolution preview: time constant (revolutions) of the per-angle average of the "
        "disk measurement the command is read from; 1 = the previous revolution alone; more "
        "keeps non-repeatable runout and sensor dropouts out of the command", 1.0, 1000.0)
    training_kind: str = param("noise", "training signal: noise (band-limited) or prbs")
    training_rms_nm: float = param(
        1000.0, "training signal rms (nm); at most 5000 (the 50 um hysteresis bench run's): a "
        "larger one spans several flying heights and, in flight, pushed the slider into the "
        "disk faster than a retract lifts it (the safety audit: 20 um rms touched down)",
        0.0, 5000.0)
    training_band_hz: float = param(
        500.0,
        "training noise upper band edge (Hz); the compensated head has ~120 Hz bandwidth, so "
        "power above ~500 Hz is wasted against the disturbance", 10.0, 4500.0)
    drive_limit_nm: float = param(
        30000.0, "PZT amplifier range: |drive| is limited to this (nm)", 1.0, 1.0e6)
    hysteresis_amplitude_nm: float = param(
        25000.0, "hysteresis mode: sine amplitude (nm); 25000 = 50 um pp", 0.0, 1.0e6)
    hysteresis_frequency_hz: float = param(
        1.0, "hysteresis mode: sine frequency (Hz)", 0.01, 1000.0)
    open_loop_start_s: float = param(
        0.0, "hysteresis mode: command drives the PZT directly from (s)", 0.0, 3600.0)
    open_loop_end_s: float = param(
        0.0, "hysteresis mode: ... until (s); equal to start = no open-loop phase", 0.0, 3600.0)
    guard_enabled: bool = param(
        True, "divergence guard of the control loop (README, adaptive loop guard): freeze, fall "
        "back to the last good weights, then AIC off; false = the unguarded paper loop")
    guard_settle_s: float = param(
        0.1, "guard: weight and error watchdogs arm this long after control starts (s); "
        "saturation and a weight norm above floor x ratio act at once", 0.0, 3600.0)
    guard_baseline_s: float = param(
        0.5, "guard: time constant of the running baselines of weight norm and error energy "
        "(s)", 1.0e-3, 3600.0)
    guard_fast_samples: int = param(
        20, "guard: averaging length of the error energy compared to its baseline (samples)",
        1, 100000)
    guard_weight_ratio: float = param(
        10.0, "guard: trip when |W_c| exceeds this x its baseline (and the floor)", 1.5, 1.0e6)
    guard_weight_floor: float = param(
        0.5, "guard: |W_c| below this never trips (um/um); the shipped runs converge to ~0.1",
        1.0e-6, 1.0e6)
    guard_error_ratio: float = param(
        16.0, "guard: trip when the error energy exceeds this x its baseline (and the floor "
        "squared)", 1.5, 1.0e9)
    guard_error_floor_nm: float = param(
        200.0, "guard: an error rms below this never trips (nm)", 1.0, 1.0e6)
    guard_saturation_samples: int = param(
        5, "guard: consecutive drive samples at drive_limit_nm or slew-limited that trip (the "
        "plant's supervisor retracts after 10)", 1, 100000)
    guard_slew_nm: float = param(
        5000.0, "guard: a drive step of this or more per sample counts as slew-limited (nm; "
        "the supervisor's default slew limit x Ts)", 1.0, 1.0e6)
    guard_recover_samples: int = param(
        2000, "guard: samples on the last good weights to bring the error back before AIC is "
        "switched off", 1, 10000000)
    guard_ramp_nm_per_sample: float = param(
        50.0, "after a guard action or a reset the drive moves at most this per sample (nm): "
        "a ramp, never a step; AIC off ramps the drive to 0; 50 nm = 0.5 um/ms, slow enough "
        "for the supervisor's 1 ms time-to-contact guard", 1.0, 1.0e6)
    guard_model_ratio: float = param(
        0.5, "during control a model copy whose norm falls below this x the copy in use (a "
        "reset model) is not taken and the controller freezes on the old one", 0.0, 1.0)
    dropout_limit_samples: int = param(
        50, "consecutive invalid LDV samples bridged (no adaptation); a longer dropout is a "
        "fault: AIC off, drive ramped to 0", 1, 1000000)


def setpoint_schedule_samples(schedule) -> list[tuple[int, float]]:
    """
    Return ``setpoint_schedule`` (flat or pairs) as [(first sample, setpoint_nm)], checked.

    Raises ValueError (one line) for an odd count, a time not after the one before (or not
    above 0) and a setpoint outside the declared range.
    """
    from nfodd_common.params import number_list
    flat = number_list("setpoint_schedule", schedule)
    if len(flat) % 2:
        raise ValueError(f"setpoint_schedule: {len(flat)} numbers, not [time_s, setpoint_nm] "
                         "pairs")
    out: list[tuple[int, float]] = []
    last = 0.0
    for i in range(0, len(flat), 2):
        t, v = flat[i], flat[i + 1]
        where = f"setpoint_schedule entry {i // 2 + 1} [{t:g}, {v:g}]"
        if not t > last:
            raise ValueError(f"{where}: time {t:g} s must be after "
                             f"{'the previous entry' if out else '0 s'}")
        if not (C.SETPOINT_MIN_NM <= v <= C.SETPOINT_MAX_NM):
            raise ValueError(f"{where}: setpoint {v:g} nm is outside "
                             f"[{C.SETPOINT_MIN_NM:g}, {C.SETPOINT_MAX_NM:g}] nm")
        out.append((first_sample_at(t), v))
        last = t
    return out


def first_sample_at(t_s: float) -> int:
    if not t_s > 0.0:
        return 0
    j = int(math.ceil(t_s / C.SAMPLE_PERIOD_S))
    while j > 0 and (j - 1) * C.SAMPLE_PERIOD_S >= t_s:
        j -= 1
    while j * C.SAMPLE_PERIOD_S < t_s:
        j += 1
    return j

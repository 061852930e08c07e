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
Slider on the gas film: nonlinear air-bearing spring and squeeze-film damper, contact.

z axis up (nfodd_common.topics), z = 0 is the surface of the undeformed, stopped disk.
Forces on the slider (mass m), with h = z - d the flying height and y the bender tip:

  suspension   F_s  = -F_p - k_s (z - y) - c_s (dz/dt - dy/dt)   preload + bender spring
  air bearing  F_ab = s(omega) F_0 ((h_n + h_0) / (h + h_0))^n      h >= 0, held at h = 0 below
  squeeze film F_sq = -c_0 ((h_n + h_0) / (h + h_0))^3 dh/dt        Reynolds squeeze ~ 1/h^3
  meniscus     F_m  = -F_adh min(1, 1 - h / h_m)                     0 <= h < h_m, else 0
  contact      F_c  = -k_c h - c_c dh/dt                              h < 0 only

s(omega) = (omega / omega_f)^p: the film pressure scales with the bearing number
Lambda ~ omega (p = 1 in the low-Lambda, incompressible limit). F_0 = F_p + k_s h_n makes
h_n the equilibrium at full speed, zero drive, flat disk. h_0 regularises the film law at
h = 0 (asperity/glide height). The meniscus force is why the slider stays on the disk
until the lift exceeds preload plus stiction (contact start-stop), which sets the
take-off time. The contact spring is stiff but finite so contact is a state that is
detected and reported (h <= 0), never a clip.

The exponent n and the ratio k_s / F_p are deliberately "soft" so that the slider only
partly follows the 2 um runout, as the paper's 900-2200 nm free-flying height shows; the
quasi-static flying-height authority of the bender is dh/dy = k_s / (k_s + k_ab), with
k_ab = n F_ab / (h + h_0).

Integration: linearised trapezoidal rule (A-stable, no numerical damping of the flying
mode) on sub-steps of Ts / air_bearing_substeps, with the stiff terms (film, contact, squeeze
damping, which grows ~4500x towards contact) taken implicitly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nfodd_common.constants import SAMPLE_PERIOD_S
from nfodd_common.kernels import njit
from nfodd_common.params import param
from nfodd_common.state import StateLayout, as_record, state_field

NM = 1e-9
UM = 1e-6


@dataclass
class AirBearingConfig:
    air_bearing_enabled: bool = param(
        True, "slider loaded on the disk (false: head on the bench, no disk under it: the "
        "slider displacement is the bender displacement of G_p and contact is not evaluated)")
    slider_mass_mg: float = param(
        20.0, "slider + lens + bender tip effective mass (mg)", 0.01, 10000.0)
    suspension_stiffness_n_per_m: float = param(
        2000.0, "k_s, stiffness between bender tip and slider (N/m)", 1.0, 1e6)
    suspension_damping_n_s_per_m: float = param(
        0.005, "c_s, structural damping of k_s (N s/m)", 0.0, 100.0)
    preload_mn: float = param(
        0.6, "F_p, suspension preload (gram load) pushing the slider to the disk (mN)",
        0.0, 1000.0)
    flying_height_nominal_nm: float = param(
        1550.0, "h_n, equilibrium flying height at full speed, zero drive, flat disk (nm)",
        10.0, 20000.0)
    film_offset_nm: float = param(
        100.0, "h_0, regularisation of the film law at h = 0 (nm)", 1.0, 5000.0)
    pressure_exponent: float = param(0.6, "n in F_ab ~ (1/(h + h_0))^n", 0.05, 4.0)
    speed_exponent: float = param(1.0, "p in s(omega) = (omega / omega_f)^p", 0.1, 4.0)
    squeeze_damping_n_s_per_m: float = param(
        0.15, "c_0, squeeze-film damping at the nominal flying height (N s/m)", 0.0, 100.0)
    contact_stiffness_n_per_m: float = param(
        1e6, "k_c, contact stiffness for h < 0 (N/m)", 1e3, 1e9)
    contact_damping_n_s_per_m: float = param(
        6.0, "c_c, contact damping for h < 0 (N s/m)", 0.0, 1e4)
    meniscus_force_mn: float = param(
        10.0, "F_adh, stiction/meniscus force (about 1 gf) holding a resting slider on the disk "
        "(mN); sets the take-off speed (calibrated: take-off ~0.26 s with the default spin-up)",
        0.0, 1000.0)
    meniscus_range_nm: float = param(
        20.0, "h_m, height over which the meniscus force vanishes (nm)", 0.1, 1000.0)
    air_bearing_substeps: int = param(4, "integration sub-steps per sample", 1, 64)


#: The slider's parameters as :func:`slider_advance` reads them (SI units, see the module doc).
SLIDER_PARAMS = StateLayout("slider parameters", {
    "enabled": "1: slider on the disk; 0: on the bench (the slider is the bender tip)",
    "ts": "sample period (s)", "n_sub": "integration sub-steps per sample",
    "dt": "sub-step (s)", "m": "mass (kg)", "ks": "suspension stiffness k_s (N/m)",
    "cs": "suspension damping c_s (N s/m)", "fp": "preload F_p (N)",
    "hn0": "h_n + h_0 (m)", "h0": "film offset h_0 (m)", "n": "pressure exponent",
    "f0": "film force at h_n, full speed (N)", "c0": "squeeze damping c_0 (N s/m)",
    "kc": "contact stiffness (N/m)", "cc": "contact damping (N s/m)",
    "fadh": "meniscus force F_adh (N)", "hm": "meniscus range h_m (m)",
    "omega_full": "spindle speed of the full film force (rad/s)",
    "p": "speed exponent of s(omega)"})
#: The slider's state.
SLIDER_STATE = StateLayout("slider state", {"z": "position (m)", "v": "velocity (m/s)"})
_PRM, _ST = SLIDER_PARAMS.dtype, SLIDER_STATE.dtype


@njit
def speed_factor(p, omega):
    """Film pressure scale s(omega) = (omega / omega_f)^p (0 at standstill)."""
    prm = as_record(p, _PRM)
    wf = prm.omega_full
    if wf <= 0.0 or omega <= 0.0:
        return 0.0
    return (omega / wf) ** prm.p


@njit
def slider_advance(p, st, y0_um, y1_um, d0_um, d1_um, s0, s1):
    """
    Integrate the slider state ``st`` = (z, v) over [t_k, t_k+1) in place (see the module doc).

    ``p``: the parameters (:data:`SLIDER_PARAMS`). Returns True if h <= 0 on any sub-step.
    """
    prm = as_record(p, _PRM)
    sr = as_record(st, _ST)
    z = sr.z
    v = sr.v
    ts = prm.ts
    n_sub = int(prm.n_sub)
    dt = prm.dt
    m = prm.m
    y0, dy = y0_um * UM, (y1_um - y0_um) * UM
    d0, dd = d0_um * UM, (d1_um - d0_um) * UM
    yd, ddot = dy / ts, dd / ts
    ks, cs, fp = prm.ks, prm.cs, prm.fp
    touched = False
    if prm.enabled == 0.0:
        # bench: G_p was identified on the head itself, so the slider is the bender tip
        sr.z = y0 + dy
        sr.v = yd
        return False
    hn0, h0, n, f0, c0 = prm.hn0, prm.h0, prm.n, prm.f0, prm.c0
    kc, cc, fadh, hm = prm.kc, prm.cc, prm.fadh, prm.hm
    ds = s1 - s0
    for j in range(n_sub):
        frac = (j + 0.5) / n_sub
        y = y0 + dy * frac
        d = d0 + dd * frac
        s = s0 + ds * frac
        h = z - d
        F = -fp - ks * (z - y) - cs * (v - yd)
        K = ks
        C = cs
        he = h if h > 0.0 else 0.0
        g = hn0 / (he + h0)
        if s > 0.0:
            fab = s * f0 * g ** n
            F += fab
            if h > 0.0:
                K += n * fab / (h + h0)
        c = c0 * g * g * g
        F -= c * (v - ddot)
        C += c
        if h < hm:
            F -= fadh if h <= 0.0 else fadh * (1.0 - h / hm)
        if h <= 0.0:
            touched = True
            if h < 0.0:
                F -= kc * h + cc * (v - ddot)
                K += kc
                C += cc
        dv = dt * (F - K * dt * v * 0.5) / (m + dt * dt * K * 0.25 + dt * C * 0.5)
        z += dt * (v + 0.5 * dv)
        v += dv
    sr.z = z
    sr.v = v
    return touched


class AirBearingSlider:
    """
    Slider state in SI (z in m).

    ``advance`` integrates over one sample interval with the bender tip and disk surface
    moving linearly between their sample values (the bender's ZOH model gives exact samples;
    linear interpolation between them is second order).
    """

    def __init__(self, config: AirBearingConfig, omega_full_rad_s: float,
                 ts: float = SAMPLE_PERIOD_S):
        c = config
        self.config = c
        self.enabled = c.air_bearing_enabled
        self.ts = ts
        self.n_sub = c.air_bearing_substeps
        self.dt = ts / c.air_bearing_substeps
        self.m = c.slider_mass_mg * 1e-6
        self.ks = c.suspension_stiffness_n_per_m
        self.cs = c.suspension_damping_n_s_per_m
        self.fp = c.preload_mn * 1e-3 if self.enabled else 0.0
        self.hn0 = (c.flying_height_nominal_nm + c.film_offset_nm) * NM
        self.h0 = c.film_offset_nm * NM
        self.n = c.pressure_exponent
        self.p = c.speed_exponent
        self.f0 = self.fp + self.ks * c.flying_height_nominal_nm * NM
        self.c0 = c.squeeze_damping_n_s_per_m
        self.kc = c.contact_stiffness_n_per_m
        self.cc = c.contact_damping_n_s_per_m
        self.fadh = c.meniscus_force_mn * 1e-3
        self.hm = c.meniscus_range_nm * NM
        self.omega_full = omega_full_rad_s
        #: parameters (:data:`SLIDER_PARAMS`) and state (:data:`SLIDER_STATE`) of
        #: :func:`slider_advance`; :meth:`rebind` moves them into a core's packed buffer
        self.rebind(np.array([float(getattr(self, f)) for f in SLIDER_PARAMS.fields]),
                    SLIDER_STATE.zeros())

    def rebind(self, params: np.ndarray, state: np.ndarray) -> None:
        """Use ``params`` / ``state`` (same values, e.g. views of a packed buffer) from now on."""
        self.params, self.state = params, state
        self._rec = SLIDER_STATE.record(state)

    z = state_field("_rec", "z", float, doc="slider position (m)")
    v = state_field("_rec", "v", float, doc="slider velocity (m/s)")

    def speed_factor(self, omega: float) -> float:
        return speed_factor(self.params, float(omega))

    def rest_on(self, d_um: float, y_um: float = 0.0) -> None:
        """Put the slider at rest on the stopped disk: preload + stiction on the contact spring."""
        if not self.enabled:
            self.z, self.v = y_um * UM, 0.0
            return
        d = d_um * UM
        # -F_p - k_s (d + h - y) - F_adh - k_c h = 0
        h = -(self.fp + self.ks * (d - y_um * UM) + self.fadh) / (self.ks + self.kc)
        self.z, self.v = d + min(h, 0.0), 0.0

    def advance(self, y0_um: float, y1_um: float, d0_um: float, d1_um: float,
                s0: float, s1: float) -> bool:
        """
        Integrate over [t_k, t_k+1).

        Returns True if the slider touched (h <= 0) on any sub-step.
        """
        return slider_advance(self.params, self.state, float(y0_um), float(y1_um),
                              float(d0_um), float(d1_um), float(s0), float(s1))

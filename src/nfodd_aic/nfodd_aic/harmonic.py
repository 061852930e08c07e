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
Spindle-synchronous assist of the inverse controller: one 2-weight NLMS channel per harmonic.

Each order h of the spindle frequency gets a cos / sin weight pair, adapted on the system error
with its filtered reference (the plant response G_h at that order) and a step normalised by
|G_h|^2 (:func:`harmonic_step`). G_h is the P_hat copy's response (``harmonic_gain_estimate:
model``, :func:`set_harmonic_gains`) or that response as the prior of an estimate from the data,
revolution by revolution (``data``: :func:`harmonic_estimate`, :func:`harmonic_steps`).
"""

from __future__ import annotations

import math

import numpy as np

from nfodd_common import constants as C
from nfodd_common.kernels import njit
from nfodd_common.state import StateLayout, as_records

from .preview import pv_angle, pv_period

#: A harmonic channel's row (``harm``, :func:`harmonic_step`): the weights (um), the
#: response G_h the channel uses (magnitude, phase) and its NLMS step; then, for
#: ``harmonic_gain_estimate: data``, G_h (re, im), the model copy's G_h and its variance (the
#: prior), the data's information sums (b = sum conj(x) y / s^2, I = sum |x|^2 / s^2), the
#: error's and the drive's phasor sums of the open revolution, the drive's phasor of the last
#: closed revolution and the previous (error, drive) pair. Per channel set, in row 0 only: the
#: sample count of the open revolution, its length, the flags (error block clean, drive block
#: ready, previous pair held, drive blocks complete), the noise variance, the transient share,
#: alpha, the floor ratio, the data switch and the error's sum and previous mean (its DC part).
HARMONIC_CHANNEL = StateLayout("harmonic channel", {
    "wc": "cos weight (um)",
    "ws": "sin weight (um)",
    "mag": "|G_h| the channel uses",
    "arg": "arg G_h the channel uses (rad)",
    "mu": "NLMS step",
    "g_re": "data estimate of G_h (re)",
    "g_im": "data estimate of G_h (im)",
    "m_re": "model copy's G_h (re; the prior)",
    "m_im": "model copy's G_h (im)",
    "m_var": "the prior's variance",
    "b_re": "information sum b = sum conj(x) y / s^2 (re)",
    "b_im": "information sum b (im)",
    "info": "information I = sum |x|^2 / s^2",
    "eacc_re": "error's phasor sum of the open revolution (re)",
    "eacc_im": "... (im)",
    "uacc_re": "drive's phasor sum of the open revolution (re)",
    "uacc_im": "... (im)",
    "u_re": "drive's phasor of the last closed revolution (re)",
    "u_im": "... (im)",
    "ep_re": "previous error phasor (re)",
    "ep_im": "... (im)",
    "up_re": "previous drive phasor (re)",
    "up_im": "... (im)",
    "count": "row 0: samples of the open revolution",
    "block": "row 0: its length (samples)",
    "e_ok": "row 0: 1: the error block is clean",
    "u_ready": "row 0: 1: the drive block is ready",
    "paired": "row 0: 1: the previous pair is held",
    "u_full": "row 0: 1: the drive blocks are complete",
    "noise": "row 0: noise variance",
    "transient": "row 0: transient share",
    "alpha": "row 0: harmonic_alpha",
    "floor": "row 0: harmonic_gain_floor",
    "data": "row 0: 1: harmonic_gain_estimate data",
    "eacc_dc": "row 0: the error's sum over the open revolution",
    "ep_dc": "row 0: the error's previous mean",
})
_H = HARMONIC_CHANNEL.dtype
#: The channel row's weights (cos, sin): its first two values.
HARMONIC_WEIGHTS = slice(0, 2)
assert HARMONIC_CHANNEL.fields[HARMONIC_WEIGHTS] == ("wc", "ws")
#: data estimate: a revolution pair is used only if its error change exceeds this x the noise
ESTIMATE_GATE = 2.0


@njit
def harmonic_step(harm, pv, k, e_s, adapt, latency, base_drive):
    """
    Spindle-synchronous assist: adapt the channels on e_s(k), return their drive for k + L.

    Each order h drives a_h cos(h theta) + b_h sin(h theta) at the spindle angle theta of the
    sample the drive is applied at; its filtered reference is the same pair shifted by the
    plant response G_h at that frequency (the plant seen by the drive), and the NLMS step is
    normalised by |G_h|^2, so every order converges at about the same rate - unlike one FIR
    over the whole command, whose normalisation the once-around dominates. Nothing adapts
    unless ``adapt``. ``base_drive``: the rest of this sample's drive (FIR and bias), which
    with the channels' gives the drive whose phasors the data estimate needs
    (:func:`harmonic_estimate`).
    """
    ch = as_records(harm, _H)
    theta_k = pv_angle(pv, k)
    theta_j = theta_k + 2.0 * math.pi * latency / pv_period(pv)
    es = e_s if adapt else 0.0
    drive = 0.0
    for i in range(harm.shape[0]):
        h = i + 1
        # filtered references: the response at sample k to unit cos / sin channels
        step = ch[i].mu * es * ch[i].mag
        ph = h * theta_k + ch[i].arg
        ch[i].wc += step * math.cos(ph)
        ch[i].ws += step * math.sin(ph)
        drive += ch[i].wc * math.cos(h * theta_j) + ch[i].ws * math.sin(h * theta_j)
    if harm.shape[0] and ch[0].data != 0.0:
        harmonic_estimate(harm, theta_k, theta_j, e_s, adapt, latency, base_drive + drive,
                          pv_period(pv))
    return drive


@njit
def harmonic_estimate(harm, theta_k, theta_j, e_s, adapt, latency, drive, period):
    """
    Estimate each order's plant response G_h from the data, one revolution at a time.

    Per order, the phasors over a revolution of the system error, E_h = 2/N sum e_s(k)
    exp(-i h theta_k), and of the drive applied over the same samples, U_h (``drive`` is for
    sample k + L, so its revolution closes L samples earlier), obey E_h = D_h - G_h U_h with
    D_h the repeatable disturbance's part. Between two revolutions D_h cancels:
    E_h' - E_h = -G_h (U_h' - U_h): each such pair x = U_h' - U_h, y = E_h - E_h' adds to
    the least-squares sums b += conj(x) y / s^2, I += |x|^2 / s^2 (complex scalar; the prior is
    the model copy's G_h, :func:`harmonic_steps`). s^2 is the steady noise (``noise``) plus
    ``transient``^2 x the change of the error at the other orders and of its mean. A pair whose
    change |y| is within 2 x the noise is skipped, and a revolution with a sample that did not
    adapt (invalid LDV, frozen) is not paired, nor one after a change of the revolution's
    length (``period``, in samples: the spindle speeds up). After each revolution the
    channels' |G_h|, arg G_h and steps are recomputed (the floor as in model mode, on the
    largest |G_h|).
    """
    ch = as_records(harm, _H)
    n = harm.shape[0]
    c1, s1 = math.cos(theta_k), math.sin(theta_k)
    cj1, sj1 = math.cos(theta_j), math.sin(theta_j)
    ck, sk, cj, sj = c1, s1, cj1, sj1
    for i in range(n):
        # cos / sin of h theta by rotation (h = i + 1)
        ch[i].eacc_re += e_s * ck
        ch[i].eacc_im -= e_s * sk
        ch[i].uacc_re += drive * cj
        ch[i].uacc_im -= drive * sj
        ck, sk = ck * c1 - sk * s1, ck * s1 + sk * c1
        cj, sj = cj * cj1 - sj * sj1, cj * sj1 + sj * cj1
    ch[0].eacc_dc += e_s
    if not adapt:
        ch[0].e_ok = 0.0
    ch[0].count += 1.0
    count, block = ch[0].count, ch[0].block
    scale = 2.0 / block
    if count == block - latency:
        # the drive's revolution that is applied over the error's open revolution
        for i in range(n):
            ch[i].u_re = ch[i].uacc_re * scale
            ch[i].u_im = ch[i].uacc_im * scale
            ch[i].uacc_re = ch[i].uacc_im = 0.0
        ch[0].u_ready = ch[0].u_full  # the first drive block after switch-on is short
        ch[0].u_full = 1.0
    if count < block:
        return
    ok = ch[0].e_ok != 0.0 and ch[0].u_ready != 0.0
    # a pair's noise at order h: the phasors' steady noise, plus a share of the change of the
    # error at the other orders and of its mean: a drive that changed leaves a transient (the
    # head loop settles in ~2 revolutions) that is not yet G U and leaks into every order
    dc = ch[0].eacc_dc / block
    d0 = 2.0 * (dc - ch[0].ep_dc)  # on the phasors' scale
    change = d0 * d0
    for i in range(n):
        ch[i].eacc_re *= scale
        ch[i].eacc_im *= scale
        dr, di = ch[i].eacc_re - ch[i].ep_re, ch[i].eacc_im - ch[i].ep_im
        change += dr * dr + di * di
    ch[0].ep_dc = dc
    ch[0].eacc_dc = 0.0
    k2 = ch[0].transient * ch[0].transient
    gate = ESTIMATE_GATE * ESTIMATE_GATE * ch[0].noise
    for i in range(n):
        er, ei = ch[i].eacc_re, ch[i].eacc_im
        ch[i].eacc_re = ch[i].eacc_im = 0.0
        ur, ui = ch[i].u_re, ch[i].u_im
        xr, xi = ur - ch[i].up_re, ui - ch[i].up_im
        yr, yi = ch[i].ep_re - er, ch[i].ep_im - ei  # -(E' - E) = G (U' - U)
        # a change within the noise is skipped: there the drive's change is the channel's
        # answer to the noise of E itself, which would bias G_h (closed-loop identification)
        if ok and ch[0].paired != 0.0 and yr * yr + yi * yi > gate:
            noise = ch[0].noise + k2 * max(0.0, change - (yr * yr + yi * yi))
            ch[i].b_re += (xr * yr + xi * yi) / noise
            ch[i].b_im += (xr * yi - xi * yr) / noise
            ch[i].info += (xr * xr + xi * xi) / noise
        ch[i].ep_re, ch[i].ep_im = er, ei
        ch[i].up_re, ch[i].up_im = ur, ui
    # the next revolution's length from the spindle's period now; while it changes (spin-up)
    # the disturbance D_h is not the same from one revolution to the next: no pair across it
    block_next = float(math.floor(period + 0.5))
    ch[0].paired = 1.0 if ok and block_next == block else 0.0
    ch[0].block = block_next
    ch[0].count = 0.0
    ch[0].e_ok = 1.0
    ch[0].u_ready = 0.0
    harmonic_steps(harm)


@njit
def harmonic_steps(harm):
    """
    Set each channel's G_h, |G_h|, arg G_h and NLMS step (data mode).

    G_h = (G_m / V_m + b) / (1 / V_m + I): the model copy's G_m with variance V_m as the prior,
    combined with the least-squares information of the revolution pairs (b, I); an order the
    data has not seen follows the model copy, as in model mode.
    """
    ch = as_records(harm, _H)
    top = 0.0
    for i in range(harm.shape[0]):
        v = ch[i].m_var
        den = 1.0 + v * ch[i].info
        ch[i].g_re = (ch[i].m_re + v * ch[i].b_re) / den
        ch[i].g_im = (ch[i].m_im + v * ch[i].b_im) / den
        ch[i].mag = math.hypot(ch[i].g_re, ch[i].g_im)
        ch[i].arg = math.atan2(ch[i].g_im, ch[i].g_re)
        top = max(top, ch[i].mag)
    floor = ch[0].floor * top
    for i in range(harm.shape[0]):
        m = max(ch[i].mag, floor)
        ch[i].mu = ch[0].alpha / (1e-12 + m * m)


def set_harmonic_gains(hm: np.ndarray, model_copy: np.ndarray, orders: np.ndarray,
                       period_samples: float, c) -> None:
    """
    Set the channels' response G_h and NLMS steps from a P_hat copy (once per new copy).

    ``hm``: the channels' rows (:data:`HARMONIC_CHANNEL`), ``orders`` 1..n, ``period_samples``
    the spindle period now, ``c`` the :class:`~nfodd_aic.controller_config.ControllerConfig`.
    ``harmonic_gain_estimate: data``: the copy's response is the prior of each order's
    estimate, combined with what the revolution pairs measured so far
    (:func:`harmonic_estimate`, :func:`harmonic_steps`). Its variance is (floor x max_h
    |G_h|)^2 at every order: an FIR identified from broadband training has about the same
    absolute error at every frequency, and the floor is that error's size, so the prior
    holds the strong once-around within ~10-20 % and leaves the weak orders (3 and up,
    |G_h| near or below the floor) to the data (a prior of 100 % at every order let the
    first, transient revolutions after switch-on turn the once-around's phase).
    """
    r = HARMONIC_CHANNEL.records(hm)
    w = model_copy
    g = np.exp(-1j * np.outer(2.0 * math.pi * orders / period_samples,
                              np.arange(w.size))) @ w
    mag = np.abs(g)
    floor = c.harmonic_gain_floor * mag.max()
    if c.harmonic_gain_estimate != "data":
        r["mag"] = mag
        r["arg"] = np.angle(g)
        r["mu"] = c.harmonic_alpha / (1e-12 + np.maximum(mag, floor) ** 2)
        return
    r["m_re"], r["m_im"] = g.real, g.imag
    r["m_var"] = floor ** 2
    if r["data"][0] == 0.0:
        # the first copy under control: the revolutions start here
        r["block"][0] = float(round(period_samples))
        r["count"][0] = r["u_ready"][0] = r["paired"][0] = r["u_full"][0] = 0.0
        r["e_ok"][0] = 1.0
        r["noise"][0] = (c.harmonic_estimate_noise_nm / C.AIC_UNIT_NM) ** 2
        r["transient"][0] = c.harmonic_estimate_transient
        r["alpha"][0], r["floor"][0] = c.harmonic_alpha, c.harmonic_gain_floor
        r["data"][0] = 1.0
    harmonic_steps(hm)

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

from .preview import PV_PERIOD, pv_angle

#: Columns of a harmonic channel's row (``harm``, :func:`harmonic_step`): the weights (um), the
#: response G_h the channel uses (magnitude, phase) and its NLMS step; then, for
#: ``harmonic_gain_estimate: data``, G_h (re, im), the model copy's G_h and its variance (the
#: prior), the data's information sums (b = sum conj(x) y / s^2, I = sum |x|^2 / s^2), the
#: error's and the drive's phasor sums of the open revolution, the drive's phasor of the last
#: closed revolution and the previous (error, drive) pair. Per channel set, in row 0 only: the
#: sample count of the open revolution, its length, the flags (error block clean, drive block
#: ready, previous pair held, drive blocks complete), the noise variance, the transient share,
#: alpha, the floor ratio, the data switch and the error's sum and previous mean (its DC part).
(H_WC, H_WS, H_MAG, H_ARG, H_MU, H_G_RE, H_G_IM, H_M_RE, H_M_IM, H_M_VAR, H_B_RE, H_B_IM,
 H_INFO, H_EACC_RE, H_EACC_IM, H_UACC_RE, H_UACC_IM, H_U_RE, H_U_IM, H_EP_RE, H_EP_IM, H_UP_RE,
 H_UP_IM, H_COUNT, H_BLOCK, H_E_OK, H_U_READY, H_PAIRED, H_U_FULL, H_NOISE, H_TRANSIENT,
 H_ALPHA, H_FLOOR, H_DATA, H_EACC_DC, H_EP_DC) = range(36)
HARM_COLUMNS = 36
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
    theta_k = pv_angle(pv, k)
    theta_j = theta_k + 2.0 * math.pi * latency / pv[PV_PERIOD]
    es = e_s if adapt else 0.0
    drive = 0.0
    for i in range(harm.shape[0]):
        h = i + 1
        # filtered references: the response at sample k to unit cos / sin channels
        step = harm[i, H_MU] * es * harm[i, H_MAG]
        ph = h * theta_k + harm[i, H_ARG]
        harm[i, H_WC] += step * math.cos(ph)
        harm[i, H_WS] += step * math.sin(ph)
        drive += harm[i, H_WC] * math.cos(h * theta_j) + harm[i, H_WS] * math.sin(h * theta_j)
    if harm.shape[0] and harm[0, H_DATA] != 0.0:
        harmonic_estimate(harm, theta_k, theta_j, e_s, adapt, latency, base_drive + drive,
                          pv[PV_PERIOD])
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
    the model copy's G_h, :func:`harmonic_steps`). s^2 is the steady noise (H_NOISE) plus
    H_TRANSIENT^2 x the change of the error at the other orders and of its mean. A pair whose
    change |y| is within 2 x the noise is skipped, and a revolution with a sample that did not
    adapt (invalid LDV, frozen) is not paired, nor one after a change of the revolution's
    length (``period``, in samples: the spindle speeds up). After each revolution the
    channels' |G_h|, arg G_h and steps are recomputed (the floor as in model mode, on the
    largest |G_h|).
    """
    n = harm.shape[0]
    c1, s1 = math.cos(theta_k), math.sin(theta_k)
    cj1, sj1 = math.cos(theta_j), math.sin(theta_j)
    ck, sk, cj, sj = c1, s1, cj1, sj1
    for i in range(n):
        # cos / sin of h theta by rotation (h = i + 1)
        harm[i, H_EACC_RE] += e_s * ck
        harm[i, H_EACC_IM] -= e_s * sk
        harm[i, H_UACC_RE] += drive * cj
        harm[i, H_UACC_IM] -= drive * sj
        ck, sk = ck * c1 - sk * s1, ck * s1 + sk * c1
        cj, sj = cj * cj1 - sj * sj1, cj * sj1 + sj * cj1
    harm[0, H_EACC_DC] += e_s
    if not adapt:
        harm[0, H_E_OK] = 0.0
    harm[0, H_COUNT] += 1.0
    count, block = harm[0, H_COUNT], harm[0, H_BLOCK]
    scale = 2.0 / block
    if count == block - latency:
        # the drive's revolution that is applied over the error's open revolution
        for i in range(n):
            harm[i, H_U_RE] = harm[i, H_UACC_RE] * scale
            harm[i, H_U_IM] = harm[i, H_UACC_IM] * scale
            harm[i, H_UACC_RE] = harm[i, H_UACC_IM] = 0.0
        harm[0, H_U_READY] = harm[0, H_U_FULL]  # the first drive block after switch-on is short
        harm[0, H_U_FULL] = 1.0
    if count < block:
        return
    ok = harm[0, H_E_OK] != 0.0 and harm[0, H_U_READY] != 0.0
    # a pair's noise at order h: the phasors' steady noise, plus a share of the change of the
    # error at the other orders and of its mean: a drive that changed leaves a transient (the
    # head loop settles in ~2 revolutions) that is not yet G U and leaks into every order
    dc = harm[0, H_EACC_DC] / block
    d0 = 2.0 * (dc - harm[0, H_EP_DC])  # on the phasors' scale
    change = d0 * d0
    for i in range(n):
        harm[i, H_EACC_RE] *= scale
        harm[i, H_EACC_IM] *= scale
        dr, di = harm[i, H_EACC_RE] - harm[i, H_EP_RE], harm[i, H_EACC_IM] - harm[i, H_EP_IM]
        change += dr * dr + di * di
    harm[0, H_EP_DC] = dc
    harm[0, H_EACC_DC] = 0.0
    k2 = harm[0, H_TRANSIENT] * harm[0, H_TRANSIENT]
    gate = ESTIMATE_GATE * ESTIMATE_GATE * harm[0, H_NOISE]
    for i in range(n):
        er, ei = harm[i, H_EACC_RE], harm[i, H_EACC_IM]
        harm[i, H_EACC_RE] = harm[i, H_EACC_IM] = 0.0
        ur, ui = harm[i, H_U_RE], harm[i, H_U_IM]
        xr, xi = ur - harm[i, H_UP_RE], ui - harm[i, H_UP_IM]
        yr, yi = harm[i, H_EP_RE] - er, harm[i, H_EP_IM] - ei  # -(E' - E) = G (U' - U)
        # a change within the noise is skipped: there the drive's change is the channel's
        # answer to the noise of E itself, which would bias G_h (closed-loop identification)
        if ok and harm[0, H_PAIRED] != 0.0 and yr * yr + yi * yi > gate:
            noise = harm[0, H_NOISE] + k2 * max(0.0, change - (yr * yr + yi * yi))
            harm[i, H_B_RE] += (xr * yr + xi * yi) / noise
            harm[i, H_B_IM] += (xr * yi - xi * yr) / noise
            harm[i, H_INFO] += (xr * xr + xi * xi) / noise
        harm[i, H_EP_RE], harm[i, H_EP_IM] = er, ei
        harm[i, H_UP_RE], harm[i, H_UP_IM] = ur, ui
    # the next revolution's length from the spindle's period now; while it changes (spin-up)
    # the disturbance D_h is not the same from one revolution to the next: no pair across it
    block_next = float(math.floor(period + 0.5))
    harm[0, H_PAIRED] = 1.0 if ok and block_next == block else 0.0
    harm[0, H_BLOCK] = block_next
    harm[0, H_COUNT] = 0.0
    harm[0, H_E_OK] = 1.0
    harm[0, H_U_READY] = 0.0
    harmonic_steps(harm)


@njit
def harmonic_steps(harm):
    """
    Set each channel's G_h, |G_h|, arg G_h and NLMS step (data mode).

    G_h = (G_m / V_m + b) / (1 / V_m + I): the model copy's G_m with variance V_m as the prior,
    combined with the least-squares information of the revolution pairs (b, I); an order the
    data has not seen follows the model copy, as in model mode.
    """
    top = 0.0
    for i in range(harm.shape[0]):
        v = harm[i, H_M_VAR]
        den = 1.0 + v * harm[i, H_INFO]
        harm[i, H_G_RE] = (harm[i, H_M_RE] + v * harm[i, H_B_RE]) / den
        harm[i, H_G_IM] = (harm[i, H_M_IM] + v * harm[i, H_B_IM]) / den
        harm[i, H_MAG] = math.hypot(harm[i, H_G_RE], harm[i, H_G_IM])
        harm[i, H_ARG] = math.atan2(harm[i, H_G_IM], harm[i, H_G_RE])
        top = max(top, harm[i, H_MAG])
    floor = harm[0, H_FLOOR] * top
    for i in range(harm.shape[0]):
        m = max(harm[i, H_MAG], floor)
        harm[i, H_MU] = harm[0, H_ALPHA] / (1e-12 + m * m)


def set_harmonic_gains(hm: np.ndarray, model_copy: np.ndarray, orders: np.ndarray,
                       period_samples: float, c) -> None:
    """
    Set the channels' response G_h and NLMS steps from a P_hat copy (once per new copy).

    ``hm``: the channels' rows (H_* columns), ``orders`` 1..n, ``period_samples`` the spindle
    period now, ``c`` the :class:`~nfodd_aic.controller_config.ControllerConfig`.
    ``harmonic_gain_estimate: data``: the copy's response is the prior of each order's
    estimate, combined with what the revolution pairs measured so far
    (:func:`harmonic_estimate`, :func:`harmonic_steps`). Its variance is (floor x max_h
    |G_h|)^2 at every order: an FIR identified from broadband training has about the same
    absolute error at every frequency, and the floor is that error's size, so the prior
    holds the strong once-around within ~10-20 % and leaves the weak orders (3 and up,
    |G_h| near or below the floor) to the data (a prior of 100 % at every order let the
    first, transient revolutions after switch-on turn the once-around's phase).
    """
    w = model_copy
    g = np.exp(-1j * np.outer(2.0 * math.pi * orders / period_samples, np.arange(w.size))) @ w
    mag = np.abs(g)
    floor = c.harmonic_gain_floor * mag.max()
    if c.harmonic_gain_estimate != "data":
        hm[:, H_MAG] = mag
        hm[:, H_ARG] = np.angle(g)
        hm[:, H_MU] = c.harmonic_alpha / (1e-12 + np.maximum(mag, floor) ** 2)
        return
    hm[:, H_M_RE], hm[:, H_M_IM] = g.real, g.imag
    hm[:, H_M_VAR] = floor ** 2
    if hm[0, H_DATA] == 0.0:
        # the first copy under control: the revolutions start here
        hm[0, H_BLOCK] = float(round(period_samples))
        hm[0, H_COUNT] = hm[0, H_U_READY] = hm[0, H_PAIRED] = hm[0, H_U_FULL] = 0.0
        hm[0, H_E_OK] = 1.0
        hm[0, H_NOISE] = (c.harmonic_estimate_noise_nm / C.AIC_UNIT_NM) ** 2
        hm[0, H_TRANSIENT] = c.harmonic_estimate_transient
        hm[0, H_ALPHA], hm[0, H_FLOOR] = c.harmonic_alpha, c.harmonic_gain_floor
        hm[0, H_DATA] = 1.0
    harmonic_steps(hm)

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
The plant: compensated PZT head loop + hysteresis + disk + air-bearing slider.

Sample contract (docs/architecture.md): ``PlantSim.step(drive_nm)`` returns the values at
t_k, before drive_nm acts; drive_nm is then held (ZOH) over [t_k, t_k+1) while the state
advances, so drive(k) first shows in sample k+1.

The experiments quoted in docs/plant.md are :mod:`nfodd_plant_sim.plant_report`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple, Optional, Sequence

import numpy as np

from nfodd_common.constants import SAMPLE_PERIOD_S
from nfodd_common.kernels import njit, view1, view2
from nfodd_common.params import ConfigError, from_mapping, to_mapping
from nfodd_common.state import StateLayout, array_slots, as_record, pack_named, record_view, \
    state_field

from .air_bearing import (SLIDER_STATE, AirBearingConfig, AirBearingSlider, slider_advance,
                          speed_factor)
from .disk import DISK_STATE, Disk, DiskConfig, disk_step
from .head import HeadConfig, HeadLoop, head_dc_gain_um_per_v, head_step
from .hysteresis import HysteresisConfig, PrandtlIshlinskii
from .supervisor import FaultConfig, Supervisor, SupervisorConfig, supervisor_quiet_step


_new_tuple = tuple.__new__

#: A flight must last this long to count as the take-off (one revolution at ~100 rad/s).
TAKEOFF_MIN_FLIGHT_S = 0.01


class PlantSample(NamedTuple):
    disk_nm: float            #: disk surface under the spot at t_k (z up, 0 = stopped disk)
    slider_nm: float          #: true slider position at t_k (same zero)
    flying_height_nm: float   #: slider - disk; <= 0 is contact
    spindle_index: float      #: 1.0 on the sample at/after theta crosses a multiple of 2 pi
    contact: bool             #: h <= 0 at t_k or on any integration sub-step of [t_k-1, t_k)
    head_nm: float            #: bender (G_p output) displacement at t_k
    pzt_voltage_v: float      #: PZT voltage held over [t_k-1, t_k) (C_p output, before hysteresis)
    supervisor_state: float = 0.0  #: supervisor state code after sample k (supervisor.STATE_CODES)


@dataclass
class PlantConfig:
    head: HeadConfig = field(default_factory=HeadConfig)
    hysteresis: HysteresisConfig = field(default_factory=HysteresisConfig)
    disk: DiskConfig = field(default_factory=DiskConfig)
    air_bearing: AirBearingConfig = field(default_factory=AirBearingConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)

    @classmethod
    def from_mapping(cls, values: Optional[Mapping[str, Any]] = None) -> "PlantConfig":
        return plant_config_from_mapping(values)


_SECTIONS = {"head": HeadConfig, "hysteresis": HysteresisConfig, "disk": DiskConfig,
             "air_bearing": AirBearingConfig, "supervisor": SupervisorConfig,
             "faults": FaultConfig}

#: flat field name -> section; field names are unique across sections so YAML can be flat
FIELD_SECTION: dict[str, str] = {}
for _sec, _typ in _SECTIONS.items():
    for _f in dataclasses.fields(_typ):
        if _f.name in FIELD_SECTION:
            raise RuntimeError(f"duplicate plant parameter name {_f.name}")
        FIELD_SECTION[_f.name] = _sec


def plant_config_from_mapping(values: Optional[Mapping[str, Any]] = None) -> PlantConfig:
    """
    Build a PlantConfig from overrides.

    Keys may be flat field names (``spinup_time_s``), dotted (``disk.spinup_time_s``) or a
    nested mapping per section (``{"disk": {...}}``). Every value is validated against its
    field's type and range (nfodd_common.params).
    """
    per: dict[str, dict] = {s: {} for s in _SECTIONS}
    for key, val in dict(values or {}).items():
        if key in _SECTIONS and isinstance(val, Mapping):
            for k2, v2 in val.items():
                if FIELD_SECTION.get(k2) != key:
                    raise ConfigError(f"plant: unknown parameter '{key}.{k2}'")
                per[key][k2] = v2
            continue
        name = key.split(".", 1)[1] if "." in key else key
        sec = FIELD_SECTION.get(name)
        if sec is None or ("." in key and key.split(".", 1)[0] != sec):
            raise ConfigError(f"plant: unknown parameter '{key}' "
                              f"(known: {', '.join(sorted(FIELD_SECTION))})")
        per[sec][name] = val
    return PlantConfig(**{s: from_mapping(t, per[s]) for s, t in _SECTIONS.items()})


def plant_config_to_mapping(cfg: PlantConfig) -> dict:
    """Flat dict of every plant parameter (the inverse of plant_config_from_mapping)."""
    out = {}
    for s in _SECTIONS:
        out.update(to_mapping(getattr(cfg, s)))
    return out


#: The arrays of the plant's packed buffer (:meth:`PlantSim._pack`), in order: the head
#: loop's (compensator sections, G_p coefficients and state, hysteresis thresholds / weights and
#: play states), the slider's, the disk's, the disk samples of the next step, the supervisor's
#: state and parameters, the plant's own state and its constants.
PLANT = array_slots("PlantArrays", "csec", "gba", "gs", "hrw", "hz", "slp", "sls", "dprm",
                    "dharm", "dbuf", "dst", "pst", "sup", "supp", "book", "const")
#: The disk samples k and k+1 the next step integrates between (values at t_k, t_k+1).
DISK_PAIR = StateLayout("disk samples of the next step", {
    "d0": "disk surface at t_k (um)", "w0": "omega at t_k (rad/s)", "th0": "theta at t_k",
    "idx0": "spindle index at t_k", "s0": "film speed factor at t_k",
    "d1": "disk surface at t_k+1 (um)", "w1": "omega at t_k+1 (rad/s)",
    "th1": "theta at t_k+1", "idx1": "spindle index at t_k+1",
    "s1": "film speed factor at t_k+1"})
#: The plant's constants (never change in a run).
PLANT_CONST = StateLayout("plant constants", {
    "closed": "1: closed head loop, 0: open", "olg": "open-loop gain (V/um)",
    "hw0": "hysteresis linear weight w0", "bearing": "1: air bearing on (slider on the disk)",
    "ts": "sample period (s)", "takeoff_n": "samples a flight lasts to count as the take-off",
    "loss_k": "first sample of the injected drive-loss fault (-1: none)"})
#: The plant's own state: the next step's disk sample, slider position and head displacement,
#: the contact bookkeeping (NaN: a time not reached yet; -1: no flight started), the next
#: sample, the last sample's omega / theta and the PZT voltage held over [t_k-1, t_k).
PLANT_STATE = StateLayout("plant state", {
    "d": "disk surface at the next sample (um)", "w": "omega at the next sample (rad/s)",
    "th": "theta at the next sample", "idx": "spindle index at the next sample",
    "z": "slider position at the next sample (m)",
    "y": "head displacement at the next sample (um)",
    "touched": "1: the last step touched the disk on a sub-step",
    "contact_samples": "samples in contact", "contact_events": "contact onsets",
    "first_contact": "time of the first contact (s; NaN: none)",
    "takeoff": "take-off time (s; NaN: not yet)",
    "first_touchdown": "first contact after the take-off (s; NaN: none)",
    "was_contact": "1: the last sample was in contact",
    "flight_start": "first sample of the current flight (-1: none)",
    "after_takeoff": "contact samples after the take-off",
    "k": "index of the next sample", "omega": "spindle speed at the last sample (rad/s)",
    "theta": "disk angle at the last sample (rad)",
    "v": "PZT voltage held over [t_k-1, t_k) (V)"})
_PAIR, _CONST, _STATE = DISK_PAIR.dtype, PLANT_CONST.dtype, PLANT_STATE.dtype
_DISK_ST, _SLIDER_ST = DISK_STATE.dtype, SLIDER_STATE.dtype
#: What :func:`plant_fast` did: declined (nothing changed), the whole sample, or its first
#: half (the supervisor's sample is not a quiet one: :meth:`PlantSim.finish_step` ends it).
PLANT_DECLINED, PLANT_DONE, PLANT_HALF = 0, 1, 2


@njit
def plant_advance(closed, olg, csec, gba, gs, hw0, hrw, hz, sp, sst, dprm, dharm, dbuf, dst,
                  pst, k_disk, drive_um):
    """
    Advance the plant over [t_k, t_k+1) with the drive of sample k (one call per sample).

    Head loop (:func:`head_step`), slider (:func:`slider_advance`) and the disk sample
    ``k_disk`` two samples ahead (:func:`disk_step`). ``pst`` holds the disk samples k and
    k+1 (:data:`DISK_PAIR`); on return they are k+1 and k+2. Returns (v(k), touched,
    disk_um, omega, theta, index, slider_m, head_um), the last six of sample k+1.
    """
    p = as_record(pst, _PAIR)
    y_um = gs[0]  # G_p's output y(k) (its filter state's first value)
    v = head_step(closed, olg, csec, gba, gs, hw0, hrw, hz, drive_um)
    touched = slider_advance(sp, sst, y_um, gs[0], p.d0, p.d1, p.s0, p.s1)
    p.d0, p.w0, p.th0, p.idx0, p.s0 = p.d1, p.w1, p.th1, p.idx1, p.s1
    dn, wn, thn, idxn = disk_step(dprm, dharm, dbuf, dst, k_disk)
    p.d1 = dn
    p.w1 = wn
    p.th1 = thn
    p.idx1 = idxn
    p.s1 = speed_factor(sp, wn)
    return v, touched, p.d0, p.w0, p.th0, p.idx0, as_record(sst, _SLIDER_ST).z, gs[0]


@njit
def plant_end_sample(A, k_disk, u_nm, w, th):
    """
    End sample k: the applied drive ``u_nm`` acts over [t_k, t_k+1) (:func:`plant_advance`).

    Keeps the next sample's disk, slider and head values, the last sample's omega / theta and
    the voltage v(k) in the plant's state and moves it to sample k + 1; returns the voltage
    held over [t_k-1, t_k) (the sample's output).
    """
    c = record_view(A, PLANT.const, _CONST)
    b = record_view(A, PLANT.book, _STATE)
    v, touched, d, w1, th1, idx, z, y = plant_advance(
        c.closed != 0.0, c.olg, view2(A, PLANT.csec), view2(A, PLANT.gba),
        view1(A, PLANT.gs), c.hw0, view2(A, PLANT.hrw), view1(A, PLANT.hz),
        view1(A, PLANT.slp), view1(A, PLANT.sls), view1(A, PLANT.dprm),
        view2(A, PLANT.dharm), view1(A, PLANT.dbuf), view1(A, PLANT.dst),
        view1(A, PLANT.pst), k_disk, u_nm * 1e-3)
    b.d = d
    b.w = w1
    b.th = th1
    b.idx = idx
    b.z = z
    b.y = y
    b.touched = 1.0 if touched else 0.0
    v_prev = b.v
    b.omega = w
    b.theta = th
    b.v = v
    b.k += 1.0
    return v_prev


@njit
def plant_sample_start(A, k, drive_nm, quiet_ok, sup_code):
    """
    Start sample k of :meth:`PlantSim.step`: its values at t_k and the contact bookkeeping.

    Then, if ``quiet_ok``, the supervisor's sample if it is a quiet one
    (:func:`supervisor_quiet_step`). Returns (applied drive, or NaN: the supervisor's sample
    is not a quiet one and :meth:`Supervisor.step_full` decides it, disk_nm, slider_nm,
    flying_height_nm, spindle_index, contact, head_nm, omega, theta). The caller ends the
    sample with :func:`plant_end_sample`.

    numba compiles :func:`supervisor_quiet_step` into this kernel, and its cache (keyed on this
    file) does not see a change of supervisor.py: after one, delete the install's ``*.nbi`` /
    ``*.nbc`` (or change this file) before the warm-up, or the old supervisor runs here.
    """
    c = record_view(A, PLANT.const, _CONST)
    bearing, ts, takeoff_n = c.bearing != 0.0, c.ts, int(c.takeoff_n)
    b = record_view(A, PLANT.book, _STATE)
    z_nm = b.z * 1e9
    d_nm = b.d * 1e3
    h_nm = z_nm - d_nm
    contact = bearing and (b.touched != 0.0 or h_nm <= 0.0)
    if contact:
        b.contact_samples += 1.0
        t = k * ts
        if b.was_contact == 0.0:
            b.contact_events += 1.0
            if not math.isnan(b.takeoff) and math.isnan(b.first_touchdown):
                b.first_touchdown = t
        if math.isnan(b.first_contact):
            b.first_contact = t
        if not math.isnan(b.takeoff):
            b.after_takeoff += 1.0
    else:
        if b.was_contact != 0.0:
            b.flight_start = k
        # take-off = start of the first flight that lasts TAKEOFF_MIN_FLIGHT_S (a lift-off
        # recaptured by the meniscus within a few samples is a skid, not a take-off)
        if math.isnan(b.takeoff) and b.flight_start >= 0.0 and \
                k - int(b.flight_start) + 1 >= takeoff_n:
            b.takeoff = int(b.flight_start) * ts
    b.was_contact = 1.0 if contact else 0.0
    idx, w, th, y_nm = b.idx, b.w, b.th, b.y * 1e3
    u = math.nan
    if quiet_ok:
        u = supervisor_quiet_step(view1(A, PLANT.sup), view1(A, PLANT.supp), k, drive_nm, h_nm,
                                  bearing, contact, sup_code)
    return u, d_nm, z_nm, h_nm, idx, contact, y_nm, w, th


@njit
def plant_fast(A, drive_nm, quiet_ok, sup_code):
    """
    Run the common sample of :meth:`PlantSim.step` compiled, or decline it with no side effect.

    Declines (PLANT_DECLINED) when the sample needs Python before the kernel: the drive-loss
    fault, a refill of the disk's flutter block, or no quiet supervisor sample possible
    (``quiet_ok`` False: supervisor off or latched). Else runs :func:`plant_sample_start`:
    PLANT_DONE with the sample complete (:func:`plant_end_sample`), or PLANT_HALF when the
    supervisor's sample was not a quiet one (the contact bookkeeping is done;
    :meth:`PlantSim.finish_step` runs the rest). Returns (status, disk_nm, slider_nm,
    flying_height_nm, spindle_index, contact, head_nm, the voltage held over [t_k-1, t_k),
    omega, theta).
    """
    c = record_view(A, PLANT.const, _CONST)
    b = record_view(A, PLANT.book, _STATE)
    ds = as_record(view1(A, PLANT.dst), _DISK_ST)
    k = int(b.k)
    kd = int(ds.next)
    loss = c.loss_k
    if not quiet_ok or (loss >= 0.0 and loss <= k) or kd % view1(A, PLANT.dbuf).size == 0:
        return PLANT_DECLINED, 0.0, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0.0
    ds.next = kd + 1
    u, d_nm, z_nm, h_nm, idx, contact, y_nm, w, th = plant_sample_start(
        A, k, drive_nm, True, sup_code)
    if u != u:
        return PLANT_HALF, d_nm, z_nm, h_nm, idx, contact, y_nm, b.v, w, th
    v_prev = plant_end_sample(A, kd, u, w, th)
    return PLANT_DONE, d_nm, z_nm, h_nm, idx, contact, y_nm, v_prev, w, th


class PlantSim:
    """
    Per-sample plant. Deterministic for a given (config, seed).

    A sample is one compiled call (:func:`plant_fast`) on one buffer holding the components'
    arrays, the supervisor's state and the plant's state (:data:`PLANT`); the per-sample
    physics is compiled only (:func:`plant_sample_start`, :func:`plant_end_sample`). Python
    runs what is not per-sample: the flutter block refill, the drive-loss fault's switch, and
    a supervisor sample that is not a quiet one (:meth:`Supervisor.step_full`, between the
    kernel's two halves: :meth:`finish_step`).
    """

    contact_samples = state_field("_rec", "contact_samples", int)
    contact_events = state_field("_rec", "contact_events", int)
    first_contact_time_s = state_field("_rec", "first_contact", float, math.nan)
    takeoff_time_s = state_field("_rec", "takeoff", float, math.nan)
    first_touchdown_time_s = state_field("_rec", "first_touchdown", float, math.nan)
    contact_samples_after_takeoff = state_field("_rec", "after_takeoff", int)
    k = state_field("_rec", "k", int, doc="index of the next sample")
    omega_rad_s = state_field("_rec", "omega", float, doc="spindle speed at the last sample")
    theta_rad = state_field("_rec", "theta", float, doc="disk angle at the last sample")
    voltage_v = state_field("_rec", "v", float, doc="PZT voltage held over [t_k-1, t_k)")

    def __init__(self, config: Optional[PlantConfig] = None, seed: int = 0,
                 ts: float = SAMPLE_PERIOD_S):
        self.config = cfg = config if config is not None else PlantConfig()
        self.seed = seed
        self.ts = ts
        rng = np.random.default_rng(seed)
        self.disk = Disk(cfg.disk, rng, ts)
        # hysteresis calibrated on the voltage amplitude that gives the reference loop
        # through G_p's DC gain (the PI secant gain is 1 there)
        self.gain_um_per_v = head_dc_gain_um_per_v()
        ref_amp_v = 0.5 * cfg.hysteresis.reference_pp_um / self.gain_um_per_v
        self.hysteresis = PrandtlIshlinskii.calibrated(cfg.hysteresis, ref_amp_v)
        self.head = HeadLoop(cfg.head, self.hysteresis, ts)
        self.slider = AirBearingSlider(cfg.air_bearing, self.disk.omega_full, ts)
        self._bearing = cfg.air_bearing.air_bearing_enabled
        d, w, th, idx = self.disk.step()
        d1, w1, th1, idx1 = self.disk.step()
        pst = np.array([d, w, th, idx, self.slider.speed_factor(w),
                        d1, w1, th1, idx1, self.slider.speed_factor(w1)])
        self.slider.rest_on(d, 0.0)
        book = PLANT_STATE.zeros()
        rec = PLANT_STATE.record(book)
        # disk sample, slider position (m) and head displacement (um) of the next step
        for f, x in zip(("d", "w", "th", "idx", "z", "y"),
                        (d, w, th, idx, self.slider.z, self.head.displacement_um())):
            rec[f] = x
        rec["omega"], rec["theta"] = w, th
        # contact bookkeeping (reported, never clipped)
        for f in ("first_contact", "takeoff", "first_touchdown"):
            rec[f] = math.nan
        rec["flight_start"] = -1.0
        self._takeoff_min_samples = int(round(TAKEOFF_MIN_FLIGHT_S / ts))
        # drive electronics between the drive input and the head loop (supervisor.py)
        self.supervisor = Supervisor(cfg.supervisor, ts, gap_guard=self._bearing)
        loss = cfg.faults.drive_loss_sample(ts)
        self._drive_loss_k = loss if loss is not None else -1
        const = np.array([self.head.closed, self.head.open_loop_gain,
                          self.hysteresis.w0, self._bearing, self.ts, self._takeoff_min_samples,
                          self._drive_loss_k], dtype=float)
        self._pack(pst, book, const)

    def _pack(self, pst: np.ndarray, book: np.ndarray, const: np.ndarray) -> None:
        """Move the components' arrays into one buffer (:data:`PLANT`); they use its views."""
        csec, gba, gs, hrw, hz = self.head.state_arrays()
        sl, dk, sup = self.slider, self.disk, self.supervisor
        A, v = pack_named(PLANT, {
            "csec": csec, "gba": gba, "gs": gs, "hrw": hrw, "hz": hz, "slp": sl.params,
            "sls": sl.state, "dprm": dk.prm, "dharm": dk.harm, "dbuf": dk.buf, "dst": dk.st,
            "pst": pst, "sup": sup.S, "supp": sup.SP, "book": book, "const": const})
        self.head.rebind(v["csec"], v["gba"], v["gs"], v["hrw"], v["hz"])
        sl.rebind(v["slp"], v["sls"])
        dk.rebind(v["dprm"], v["dharm"], v["dbuf"], v["dst"])
        sup.rebind(v["sup"], v["supp"])
        self._rec = PLANT_STATE.record(v["book"])
        self.packed = A  #: the buffer :func:`plant_fast` takes

    def step(self, drive_nm: Optional[float]) -> PlantSample:
        sup = self.supervisor
        if drive_nm is not None and sup.quiet_ok:
            r = plant_fast(self.packed, float(drive_nm), True, sup.code)
            if r[0] == PLANT_DONE:
                # (tuple.__new__: the NamedTuple without its Python-level constructor)
                return _new_tuple(PlantSample, (r[1], r[2], r[3], r[4], r[5], r[6], r[7],
                                                sup.code))
            if r[0] == PLANT_HALF:
                return self.finish_step(drive_nm, *r[1:])
        return self._declined_step(drive_nm)

    def finish_step(self, drive_nm, d_nm, z_nm, h_nm, idx, contact, y_nm, v_prev, w, th
                    ) -> PlantSample:
        """Finish a sample :func:`plant_fast` left at PLANT_HALF: the supervisor, the advance."""
        sup = self.supervisor
        u = sup.step_full(self.k, drive_nm, h_nm if self._bearing else None, contact)
        # drive(k) acts over [t_k, t_k+1)
        plant_end_sample(self.packed, self.disk.next_sample - 1, u, w, th)
        return _new_tuple(PlantSample, (d_nm, z_nm, h_nm, idx, contact, y_nm, v_prev, sup.code))

    def _declined_step(self, drive_nm: Optional[float]) -> PlantSample:
        """Run a sample :func:`plant_fast` declines: its Python part first, then the kernels."""
        k = self.k
        if 0 <= self._drive_loss_k <= k:
            drive_nm = None  # injected fault: no valid drive from here on
        sup = self.supervisor
        # the flutter block drawn before the step that needs it (as Disk.step does)
        kd = self.disk.take_sample()
        quiet = sup.quiet_ok and drive_nm is not None
        u, d_nm, z_nm, h_nm, idx, contact, y_nm, w, th = plant_sample_start(
            self.packed, k, float(drive_nm) if quiet else 0.0, quiet, sup.code)
        if u != u:
            u = sup.step_full(k, drive_nm, h_nm if self._bearing else None, contact)
        # drive(k) acts over [t_k, t_k+1)
        v_prev = plant_end_sample(self.packed, kd, u, w, th)
        return _new_tuple(PlantSample, (d_nm, z_nm, h_nm, idx, contact, y_nm, v_prev, sup.code))

    def run(self, drive_nm: Sequence[float]) -> dict:
        """Step through a whole drive sequence; dict of arrays, one entry per sample."""
        cols = {f: [] for f in PlantSample._fields}
        omega, theta = [], []
        k0 = self.k
        for x in drive_nm:
            smp = self.step(float(x))
            omega.append(self.omega_rad_s)
            theta.append(self.theta_rad)
            for f, v in zip(PlantSample._fields, smp):
                cols[f].append(v)
        out = {f: np.asarray(v, dtype=bool if f == "contact" else float) for f, v in cols.items()}
        out["omega_rad_s"] = np.asarray(omega, dtype=float)
        out["theta_rad"] = np.asarray(theta, dtype=float)
        out["t_s"] = (k0 + np.arange(len(out["disk_nm"]))) * self.ts
        return out

    def stats(self) -> dict:
        return {
            "contact_samples": self.contact_samples, "contact_events": self.contact_events,
            "first_contact_time_s": self.first_contact_time_s,
            "takeoff_time_s": self.takeoff_time_s,
            "first_touchdown_time_s": self.first_touchdown_time_s,
            "contact_samples_after_takeoff": self.contact_samples_after_takeoff,
            "supervisor_state": self.supervisor.state,  # details: self.supervisor.stats()
        }
